//! The paper's base reward (eq. 1) and the episode's terminal conditions.
//!
//! `r = 1 - ||p_target - p_c|| / D_max` when the target is visible (L = 1), `-0.5` when it is lost,
//! `+10` on reaching the cecum end, `-10` on returning to the start without a human in control.
//! The Reward-Penalty Adjustment (RPA, -2.5 at intervention onset) is *not* applied here: the
//! learner adds it, because only it knows the intervention mask it trains with.

use serde::{Deserialize, Serialize};

/// Reward and termination constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RewardConfig {
    /// Normalisation of the pixel distance, px. Default 64 (half the image width, paper).
    pub d_max_px: f32,
    /// Image centre p_c, px. Default (64, 64) (paper).
    pub center_px: [f32; 2],
    /// Reward while the target is lost (L = 0). Default -0.5 (paper).
    pub lost_reward: f32,
    /// Terminal bonus on reaching the cecum end. Default +10 (paper).
    pub goal_reward: f32,
    /// Terminal penalty on returning to the start without intervention. Default -10 (paper).
    pub return_penalty: f32,
    /// The goal is reached when the tip's arc length is within this of the centreline's end, m.
    /// Default 0.04: the cecum is a blind sac; the detector's far part (depth > 30 mm) vanishes
    /// about 30 mm before its end (the target is then lost and the safety override freezes the
    /// tip), and 40 mm is still well inside the 60-80 mm cecum.
    pub goal_zone_m: f64,
    /// "Back at the start": arc length within this of the start, m. Default 0.01.
    pub start_zone_m: f64,
    /// The return-to-start rule is armed once the tip got this far beyond the start, m.
    /// Default 0.03 (so the very first steps, which begin in the start zone, do not end it).
    pub start_arm_m: f64,
    /// Episode time limit in steps (truncation). Default 6000 (600 s; the scripted expert needs
    /// 1,440-1,560 steps on presets 1-3 and the real mesh).
    pub max_episode_steps: u32,
    /// Optional perforation limit: a contact force above this terminates the episode, N.
    /// Default `None` (off). The tip is never pushed deeper than the physics' penetration bound,
    /// so the force cannot exceed `stiffness × max_penetration` anyway.
    pub perforation_force_n: Option<f64>,
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            d_max_px: 64.0,
            center_px: [64.0, 64.0],
            lost_reward: -0.5,
            goal_reward: 10.0,
            return_penalty: -10.0,
            goal_zone_m: 0.04,
            start_zone_m: 0.01,
            start_arm_m: 0.03,
            max_episode_steps: 6000,
            perforation_force_n: None,
        }
    }
}

/// How an episode ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Outcome {
    /// Still going.
    Running,
    /// Reached the cecum end (success, terminated).
    ReachedCecum,
    /// Came back to the start while the agent was in control (terminated).
    ReturnedToStart,
    /// Contact force above the perforation limit (terminated).
    Perforation,
    /// Time limit (truncated, not terminated).
    TimeLimit,
}

impl Outcome {
    /// A terminal state of the MDP (bootstrapping stops).
    pub fn terminated(self) -> bool {
        matches!(
            self,
            Outcome::ReachedCecum | Outcome::ReturnedToStart | Outcome::Perforation
        )
    }

    /// Cut by the time limit (bootstrapping continues).
    pub fn truncated(self) -> bool {
        self == Outcome::TimeLimit
    }
}

/// Dense part of eq. 1 from the detected target.
pub fn target_reward(visible: bool, p_target_px: [f32; 2], cfg: &RewardConfig) -> f32 {
    if !visible {
        return cfg.lost_reward;
    }
    let dx = p_target_px[0] - cfg.center_px[0];
    let dy = p_target_px[1] - cfg.center_px[1];
    1.0 - (dx * dx + dy * dy).sqrt() / cfg.d_max_px
}

/// What the termination rules need to know about the step just taken.
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    /// Arc length of the tip now, m.
    pub s_m: f64,
    /// Arc length at the start pose, m.
    pub start_s_m: f64,
    /// Largest arc length reached in this episode so far (including now), m.
    pub max_s_m: f64,
    /// Centreline length, m.
    pub length_m: f64,
    /// Contact force now, N.
    pub contact_force_n: f64,
    /// The step was under human control.
    pub human: bool,
    /// Steps taken in the episode, including this one.
    pub steps: u32,
}

/// The outcome of a step. Success wins over the other rules; the time limit comes last.
pub fn outcome(p: &Progress, cfg: &RewardConfig) -> Outcome {
    if p.s_m >= p.length_m - cfg.goal_zone_m {
        return Outcome::ReachedCecum;
    }
    if let Some(limit) = cfg.perforation_force_n
        && p.contact_force_n > limit
    {
        return Outcome::Perforation;
    }
    let armed = p.max_s_m >= p.start_s_m + cfg.start_arm_m;
    if armed && !p.human && p.s_m <= p.start_s_m + cfg.start_zone_m {
        return Outcome::ReturnedToStart;
    }
    if p.steps >= cfg.max_episode_steps {
        return Outcome::TimeLimit;
    }
    Outcome::Running
}

/// The base reward of a step: eq. 1 plus the terminal bonus or penalty of its outcome.
pub fn step_reward(
    visible: bool,
    p_target_px: [f32; 2],
    outcome: Outcome,
    cfg: &RewardConfig,
) -> f32 {
    let dense = target_reward(visible, p_target_px, cfg);
    match outcome {
        Outcome::ReachedCecum => dense + cfg.goal_reward,
        Outcome::ReturnedToStart => dense + cfg.return_penalty,
        _ => dense,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn progress(s: f64) -> Progress {
        Progress {
            s_m: s,
            start_s_m: 0.005,
            max_s_m: s.max(0.005),
            length_m: 1.5,
            contact_force_n: 0.0,
            human: false,
            steps: 10,
        }
    }

    #[test]
    fn dense_reward_values() {
        let cfg = RewardConfig::default();
        assert_eq!(target_reward(true, [64.0, 64.0], &cfg), 1.0);
        // 32 px right: 1 - 32/64 = 0.5.
        assert_eq!(target_reward(true, [96.0, 64.0], &cfg), 0.5);
        // (3, 4) * 8 = 40 px away: 1 - 40/64 = 0.375.
        assert_eq!(target_reward(true, [64.0 + 24.0, 64.0 - 32.0], &cfg), 0.375);
        // Corner (0, 0): 1 - 64 sqrt 2 / 64 = 1 - sqrt 2 (not clamped, as in the paper).
        let corner = target_reward(true, [0.0, 0.0], &cfg);
        assert!((corner - (1.0 - 2f32.sqrt())).abs() < 1e-6);
        assert_eq!(target_reward(false, [64.0, 64.0], &cfg), -0.5);
        assert_eq!(target_reward(false, [0.0, 0.0], &cfg), -0.5);
    }

    #[test]
    fn terminal_rewards() {
        let cfg = RewardConfig::default();
        assert_eq!(
            step_reward(true, [64.0, 64.0], Outcome::ReachedCecum, &cfg),
            11.0
        );
        assert_eq!(
            step_reward(false, [0.0, 0.0], Outcome::ReturnedToStart, &cfg),
            -10.5
        );
        assert_eq!(
            step_reward(true, [96.0, 64.0], Outcome::TimeLimit, &cfg),
            0.5
        );
        assert_eq!(
            step_reward(true, [96.0, 64.0], Outcome::Perforation, &cfg),
            0.5
        );
    }

    #[test]
    fn outcome_rules() {
        let cfg = RewardConfig::default();
        // Goal zone: within 40 mm of the end.
        assert_eq!(outcome(&progress(1.46), &cfg), Outcome::ReachedCecum);
        assert_eq!(outcome(&progress(1.459), &cfg), Outcome::Running);
        // Start zone before arming: the first steps do not end the episode.
        let mut p = progress(0.006);
        p.max_s_m = 0.02;
        assert_eq!(outcome(&p, &cfg), Outcome::Running);
        // Armed (got 30 mm past the start) and back within 10 mm of it: -10, terminated.
        p.max_s_m = 0.2;
        assert_eq!(outcome(&p, &cfg), Outcome::ReturnedToStart);
        assert!(Outcome::ReturnedToStart.terminated());
        // ... unless a human was driving.
        p.human = true;
        assert_eq!(outcome(&p, &cfg), Outcome::Running);
        // Time limit: truncation, not termination.
        let mut p = progress(0.5);
        p.steps = cfg.max_episode_steps;
        assert_eq!(outcome(&p, &cfg), Outcome::TimeLimit);
        assert!(Outcome::TimeLimit.truncated() && !Outcome::TimeLimit.terminated());
        // Perforation only when configured.
        let mut p = progress(0.5);
        p.contact_force_n = 5.0;
        assert_eq!(outcome(&p, &cfg), Outcome::Running);
        let cfg = RewardConfig {
            perforation_force_n: Some(2.0),
            ..RewardConfig::default()
        };
        assert_eq!(outcome(&p, &cfg), Outcome::Perforation);
        p.contact_force_n = 2.0;
        assert_eq!(outcome(&p, &cfg), Outcome::Running);
    }
}
