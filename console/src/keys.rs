//! The paper's keys ("Human intervention commands and their corresponding keys") as actions.
//!
//! Arrows translate in the tip frame: up forward (+z, along the view), down backward, left and
//! right sideways (x is image right). B with an arrow bends instead: up is the forward bend (the
//! view turns towards image up), down backward, left, right (bend codes 0-3). The longer a key is
//! held, the larger the command: a translation starts at `min_command` and grows linearly to 1
//! over `full_command_after_s`; a bend is 5 degrees per step, so holding it longer bends further.
//! Bends exclude translation (the action space's mode-exclusive rule).

use std::time::{Duration, Instant};

use hippo_proto::BEND_NONE;

/// An arrow key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arrow {
    Up,
    Down,
    Left,
    Right,
}

impl Arrow {
    /// The browser's `KeyboardEvent.key` name.
    pub fn from_key(key: &str) -> Option<Arrow> {
        match key {
            "ArrowUp" => Some(Arrow::Up),
            "ArrowDown" => Some(Arrow::Down),
            "ArrowLeft" => Some(Arrow::Left),
            "ArrowRight" => Some(Arrow::Right),
            _ => None,
        }
    }

    fn bend(self) -> u8 {
        match self {
            Arrow::Up => 0,
            Arrow::Down => 1,
            Arrow::Left => 2,
            Arrow::Right => 3,
        }
    }

    fn translation(self, s: f32) -> [f32; 3] {
        match self {
            Arrow::Up => [0.0, 0.0, s],
            Arrow::Down => [0.0, 0.0, -s],
            Arrow::Left => [-s, 0.0, 0.0],
            Arrow::Right => [s, 0.0, 0.0],
        }
    }
}

/// How a held key's command grows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ramp {
    pub min_command: f32,
    pub full_after: Duration,
}

impl Ramp {
    /// The translation command after a key was held for `held`.
    pub fn magnitude(&self, held: Duration) -> f32 {
        if held >= self.full_after {
            return 1.0;
        }
        let frac = (held.as_secs_f64() / self.full_after.as_secs_f64()) as f32;
        (self.min_command + (1.0 - self.min_command) * frac).clamp(0.0, 1.0)
    }
}

/// The keys one browser holds.
#[derive(Debug, Clone, Default)]
pub struct Keys {
    /// The arrow that acts (the one pressed last) and when it went down.
    arrow: Option<(Arrow, Instant)>,
    /// Other arrows still held, so that releasing the newest gives control back to them.
    others: Vec<Arrow>,
    b: bool,
}

impl Keys {
    /// A key went down (`true`) or up; returns false for a key that is not one of the paper's.
    pub fn set(&mut self, key: &str, down: bool, now: Instant) -> bool {
        if key == "b" || key == "B" {
            self.b = down;
            return true;
        }
        let Some(a) = Arrow::from_key(key) else {
            return false;
        };
        match (down, self.arrow) {
            (true, Some((cur, _))) if cur == a => {}
            (true, cur) => {
                if let Some((c, _)) = cur {
                    self.others.push(c);
                }
                self.others.retain(|o| *o != a);
                self.arrow = Some((a, now));
            }
            (false, Some((cur, _))) if cur == a => {
                // The key held before takes over, its hold counted afresh.
                self.arrow = self.others.pop().map(|o| (o, now));
            }
            (false, _) => self.others.retain(|o| *o != a),
        }
        true
    }

    /// Every key is up.
    pub fn clear(&mut self) {
        *self = Keys::default();
    }

    /// An arrow is held (B alone commands nothing).
    pub fn active(&self) -> bool {
        self.arrow.is_some()
    }

    /// The command now: (translation, bend), `None` with no arrow held.
    pub fn command(&self, ramp: &Ramp, now: Instant) -> Option<([f32; 3], u8)> {
        let (a, since) = self.arrow?;
        if self.b {
            Some(([0.0; 3], a.bend()))
        } else {
            let s = ramp.magnitude(now.saturating_duration_since(since));
            Some((a.translation(s), BEND_NONE))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RAMP: Ramp = Ramp {
        min_command: 0.2,
        full_after: Duration::from_secs(2),
    };

    #[test]
    fn arrows_translate_longer_holds_command_more_and_b_bends() {
        let t0 = Instant::now();
        let mut k = Keys::default();
        assert_eq!(k.command(&RAMP, t0), None);
        assert!(k.set("ArrowUp", true, t0));
        assert_eq!(k.command(&RAMP, t0), Some(([0.0, 0.0, 0.2], BEND_NONE)));
        let (t, _) = k.command(&RAMP, t0 + Duration::from_secs(1)).unwrap();
        assert!((t[2] - 0.6).abs() < 1e-6, "{t:?}");
        assert_eq!(
            k.command(&RAMP, t0 + Duration::from_secs(5)),
            Some(([0.0, 0.0, 1.0], BEND_NONE))
        );
        // B with the held arrow: the forward (upward) bend, no translation.
        k.set("b", true, t0);
        assert_eq!(k.command(&RAMP, t0), Some(([0.0; 3], 0)));
        k.set("ArrowLeft", true, t0);
        assert_eq!(k.command(&RAMP, t0), Some(([0.0; 3], 2)));
        k.set("b", false, t0);
        assert_eq!(k.command(&RAMP, t0), Some(([-0.2, 0.0, 0.0], BEND_NONE)));
        // Releasing the newest arrow gives the one still held back.
        k.set("ArrowLeft", false, t0);
        assert_eq!(k.command(&RAMP, t0), Some(([0.0, 0.0, 0.2], BEND_NONE)));
        k.set("ArrowUp", false, t0);
        assert!(!k.active());
        assert!(!k.set("x", true, t0));
        k.set("ArrowDown", true, t0);
        k.set("ArrowRight", true, t0);
        k.set("b", true, t0);
        assert_eq!(k.command(&RAMP, t0), Some(([0.0; 3], 3)));
        k.set("ArrowRight", false, t0);
        assert_eq!(k.command(&RAMP, t0), Some(([0.0; 3], 1)));
    }
}
