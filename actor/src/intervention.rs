//! The intervention flag M_t of each env and the RPA onset it implies.

/// Tracks M_{t-1} for one env.
#[derive(Debug, Clone, Copy, Default)]
pub struct InterventionTrack {
    previous: bool,
}

impl InterventionTrack {
    /// Records M_t and returns whether the RPA onset condition (M_t = 1 and M_{t-1} = 0) holds.
    pub fn step(&mut self, intervened: bool) -> bool {
        let onset = intervened && !self.previous;
        self.previous = intervened;
        onset
    }

    /// A new episode: M_{-1} = 0, so a takeover on its first step is an onset.
    pub fn reset(&mut self) {
        self.previous = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn onsets_only_on_rising_edges() {
        let mut t = InterventionTrack::default();
        let m = [false, true, true, false, true, false, false, true];
        let onsets: Vec<bool> = m.iter().map(|&x| t.step(x)).collect();
        assert_eq!(
            onsets,
            vec![false, true, false, false, true, false, false, true]
        );
        t.reset();
        assert!(
            t.step(true),
            "first step of an episode under takeover is an onset"
        );
    }
}
