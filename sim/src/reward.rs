//! The paper's base reward (eq. 1) and the episode's terminal conditions.
//!
//! `r = 1 - ||p_target - p_c|| / D_max` when the target is visible (L = 1), `-0.5` when it is lost,
//! `+10` on reaching the cecum end, `-10` on returning to the start without a human in control.
//! The Reward-Penalty Adjustment (RPA, -2.5 at intervention onset) is *not* applied here: the
//! learner adds it, because only it knows the intervention mask it trains with.
//!
//! On top of eq. 1 the env pays a progress reward ([`progress_reward`]): eq. 1 alone pays about 1
//! per step for standing still with the lumen centred, while the +10 at the cecum is ~1,500 steps
//! away and worth nothing after discounting, so a policy learns to stand still. The progress term
//! pays `progress_reward_total` over a full traversal, only for newly reached arc length, so
//! moving back and forth earns nothing. `progress_reward_total = 0` gives the paper's eq. 1.

use crate::render::{IMG_H, IMG_W};
use serde::{Deserialize, Serialize};

/// Reward and termination constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Normalisation of the pixel distance, px: half the image width, as in the paper.
    pub d_max_px: f32,
    /// Image centre p_c, px, as in the paper.
    pub center_px: [f32; 2],
    /// Reward while the target is lost (L = 0), as in the paper.
    pub lost_reward: f32,
    /// Terminal bonus on reaching the cecum end, as in the paper.
    pub goal_reward: f32,
    /// Terminal penalty on returning to the start without intervention, as in the paper.
    pub return_penalty: f32,
    /// The goal is reached when the tip's arc length is within this of the centreline's end, m. The
    /// cecum is a blind sac; the detector's far part (depth > 30 mm) vanishes about 30 mm before
    /// its end (the target is then lost and the safety override freezes the tip), so the zone must
    /// reach further back than that while staying well inside the 60-80 mm cecum.
    pub goal_zone_m: f64,
    /// "Back at the start": arc length within this of the start, m.
    pub start_zone_m: f64,
    /// The return-to-start rule is armed once the tip got this far beyond the start, m, so that the
    /// very first steps, which begin in the start zone, do not end it.
    pub start_arm_m: f64,
    /// Episode time limit in steps (truncation); the scripted expert needs 1,440-1,560 steps on
    /// presets 1-3 and the real mesh.
    pub max_episode_steps: u32,
    /// Optional perforation limit: a contact force above this terminates the episode, N; `"off"`:
    /// none. The tip is never pushed deeper than the physics' penetration bound, so the force
    /// cannot exceed `stiffness × max_penetration` anyway.
    #[schemars(with = "Option<f64>")]
    #[serde(with = "hippo_config::off")]
    pub perforation_force_n: Option<f64>,
    /// Reward units paid for a full traversal from the start arc length to the centreline's end,
    /// paid per step for newly reached arc length (see [`progress_reward`]). Sized so that with
    /// about 1 mm per step it pays about 0.4 per forward millimetre on the presets (1.4-1.6 m), the
    /// same order as the centring reward of eq. 1, so moving forward pays as much as staying
    /// centred. 0.0 gives the paper's exact eq. 1.
    pub progress_reward_total: f32,
    /// Reward per step at contact with the wall, and the weight of the wall term inside the safety
    /// distance (see [`wall_reward`] and `wall_penalty_graded`); <= 0. Sized to the best eq. 1
    /// reward, so that the progress reward cannot be bought by sliding along the wall (the policy
    /// did, S ~ 0.5, once interventions, and with them the paper's only safety signal, stopped).
    /// 0.0 turns it off (the paper's reward).
    pub wall_penalty: f32,
    /// Shape of the wall term inside the safety distance d: true pays `wall_penalty x min(2, (d -
    /// clearance) / d)`, 0 at d, the full penalty at contact and up to twice that while indenting
    /// the wall; false pays the flat `wall_penalty` (a cliff at d). The flat term has no slope
    /// inside d, and the centring term is 0 at the wall, so a tip sliding along the wall saw the
    /// same reward for every small move and never learned to leave it (measured: clearance -2 to -4
    /// mm for most of an evaluation episode).
    pub wall_penalty_graded: bool,
    /// Safety distance D of the wall term: tip-surface-to-wall clearance, m; the paper's violation
    /// distance of the Security score.
    pub wall_distance_m: f64,
    /// The distance is lowered to this fraction of the on-axis clearance where the lumen is
    /// narrower than that (a fold of 10 mm radius leaves 4 mm around a 6 mm tip on its axis: no one
    /// could keep 5 mm there), as the supervisor's wall trigger does.
    pub wall_distance_fraction: f64,
    /// Reward per step for keeping the tip on the lumen's axis: `centring_reward x (1 - d / c)`, d
    /// the tip's distance from the centreline, c the on-axis clearance (lumen radius minus tip
    /// radius), clamped at 0 (see [`centring_reward`]). Eq. 1 centres the *target in the image*
    /// (where the camera points), not the tip in the lumen; the wall term is a cliff at the safety
    /// distance with no slope before it. This gives the slope: trained without it, policies drove
    /// 8-12 mm off the axis (ATE) with the wall within 5 mm on ~80 % of the steps (S ~ 0.6),
    /// against the expert's 0.4 mm and S 0.94-1.0. 0 turns it off.
    pub centring_reward: f32,
    /// The paper's reward exactly (eq. 1 and the terminal terms): the progress and wall terms pay 0
    /// whatever their weights. One switch on purpose; runs use ours because the paper's reward
    /// gives no reason to advance (ARCHITECTURE.md, "Reward").
    pub paper: bool,
    /// Cut the episode (truncation, as the time limit) after this many steps in which the largest
    /// arc length reached did not grow by `stall_progress_m`; `"off"`: never. A tip stuck against
    /// the wall used to spend the rest of its 6,000 steps there: four expert traversals' worth of
    /// identical data and sim time. The expert never needs more than a few dozen steps without
    /// progress.
    #[schemars(with = "Option<u32>")]
    #[serde(with = "hippo_config::off")]
    pub stall_steps: Option<u32>,
    /// Progress that resets the stall clock, m.
    pub stall_progress_m: f64,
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
            progress_reward_total: 600.0,
            wall_penalty: -1.0,
            wall_penalty_graded: true,
            wall_distance_m: 0.005,
            wall_distance_fraction: 0.5,
            centring_reward: 0.5,
            paper: false,
            stall_steps: Some(600),
            stall_progress_m: 0.005,
        }
    }
}

impl RewardConfig {
    /// The largest |reward| one step can pay under these settings: the sum of each term's
    /// largest magnitude (eq. 1's dense term over every pixel the target can be at, the larger
    /// terminal term, the whole progress reward at once, the graded wall term's twice
    /// `wall_penalty`, the centring term). A bound, not the typical value (a few tens with the
    /// defaults); a consumer with its own limit on rewards compares it with that.
    pub fn max_abs_step_reward(&self) -> f64 {
        let (w, h) = (IMG_W as f64, IMG_H as f64);
        let [cx, cy] = self.center_px.map(f64::from);
        let far_px = [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
            .iter()
            .map(|(x, y)| (x - cx).hypot(y - cy))
            .fold(0.0, f64::max);
        let visible = 1.0 + far_px / f64::from(self.d_max_px);
        let dense = visible.max(f64::from(self.lost_reward).abs());
        let terminal = f64::from(self.goal_reward.abs().max(self.return_penalty.abs()));
        let (progress, wall) = if self.paper {
            (0.0, 0.0)
        } else {
            (
                f64::from(self.progress_reward_total).abs(),
                2.0 * f64::from(self.wall_penalty).abs(),
            )
        };
        dense + terminal + progress + wall + f64::from(self.centring_reward).abs()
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
    /// No new arc length for `stall_steps` steps (truncated, not terminated).
    Stalled,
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
        matches!(self, Outcome::TimeLimit | Outcome::Stalled)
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
    /// Steps since the largest arc length last grew by `stall_progress_m`.
    pub steps_without_progress: u32,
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
    if cfg
        .stall_steps
        .is_some_and(|n| p.steps_without_progress >= n)
    {
        return Outcome::Stalled;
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

/// The anatomy-aware safety distance: `min(D, fraction * max(r - r_tip, 0))`, m, where r is the
/// lumen radius at the tip and r_tip the tip radius (on the axis the clearance is r - r_tip).
pub fn effective_wall_distance_m(
    d_m: f64,
    fraction: f64,
    lumen_radius_m: f64,
    tip_radius_m: f64,
) -> f64 {
    let on_axis_clearance_m = (lumen_radius_m - tip_radius_m).max(0.0);
    d_m.min(fraction * on_axis_clearance_m)
}

/// The wall term of a step when the clearance (m) is below the effective safety distance d
/// ([`effective_wall_distance_m`] with `wall_distance_m` and `wall_distance_fraction`), else 0:
/// `wall_penalty x min(2, (d - clearance) / d)` with `wall_penalty_graded`, the flat
/// `wall_penalty` without.
pub fn wall_reward(
    clearance_m: f64,
    lumen_radius_m: f64,
    tip_radius_m: f64,
    cfg: &RewardConfig,
) -> f32 {
    let d = effective_wall_distance_m(
        cfg.wall_distance_m,
        cfg.wall_distance_fraction,
        lumen_radius_m,
        tip_radius_m,
    );
    if cfg.paper || clearance_m.is_nan() || clearance_m >= d {
        return 0.0;
    }
    if !cfg.wall_penalty_graded || d <= 0.0 {
        return cfg.wall_penalty;
    }
    (f64::from(cfg.wall_penalty) * ((d - clearance_m) / d).min(2.0)) as f32
}

/// The centring term of a step: `centring_reward * max(0, 1 - axis_distance / on_axis_clearance)`
/// with on_axis_clearance = lumen radius - tip radius (m); 0 where the lumen is no wider than the
/// tip, and 0 with `paper`.
pub fn centring_reward(
    axis_distance_m: f64,
    lumen_radius_m: f64,
    tip_radius_m: f64,
    cfg: &RewardConfig,
) -> f32 {
    let room = lumen_radius_m - tip_radius_m;
    if cfg.paper || room <= 0.0 || !axis_distance_m.is_finite() {
        return 0.0;
    }
    (f64::from(cfg.centring_reward) * (1.0 - axis_distance_m / room).max(0.0)) as f32
}

/// The progress reward of a step:
/// `progress_reward_total * (max_s_new - max_s_old) / (length_m - start_s_m)`, where `max_s` is the
/// largest arc length reached so far in the episode (m). Only newly reached arc length pays (a
/// step that does not beat the record pays 0, never a negative amount); a degenerate colon
/// (`length_m <= start_s_m`) pays 0.
pub fn progress_reward(
    max_s_old_m: f64,
    max_s_new_m: f64,
    start_s_m: f64,
    length_m: f64,
    cfg: &RewardConfig,
) -> f32 {
    let span = length_m - start_s_m;
    let gained = max_s_new_m - max_s_old_m;
    if cfg.paper || span.is_nan() || gained.is_nan() || span <= 0.0 || gained <= 0.0 {
        return 0.0;
    }
    (f64::from(cfg.progress_reward_total) * gained / span) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn centring_term_by_hand() {
        let cfg = RewardConfig::default();
        // r 18 mm, tip 6 mm: 12 mm of room. On the axis 0.5; 3 mm off 0.5 * 0.75 = 0.375;
        // 12 mm off (touching) and beyond: 0.
        assert_eq!(centring_reward(0.0, 0.018, 0.006, &cfg), 0.5);
        assert!((centring_reward(0.003, 0.018, 0.006, &cfg) - 0.375).abs() < 1e-6);
        assert_eq!(centring_reward(0.012, 0.018, 0.006, &cfg), 0.0);
        assert_eq!(centring_reward(0.020, 0.018, 0.006, &cfg), 0.0);
        // No room at all, or the paper's reward: 0.
        assert_eq!(centring_reward(0.0, 0.006, 0.006, &cfg), 0.0);
        let paper = RewardConfig {
            paper: true,
            ..RewardConfig::default()
        };
        assert_eq!(centring_reward(0.0, 0.018, 0.006, &paper), 0.0);
    }

    #[test]
    fn wall_term_uses_the_anatomy_aware_distance() {
        let cfg = RewardConfig {
            wall_penalty_graded: false,
            ..RewardConfig::default()
        };
        // Wide lumen (r 20 mm, tip 6 mm: on-axis 14 mm, half is 7 mm > 5 mm): D = 5 mm.
        assert_eq!(effective_wall_distance_m(0.005, 0.5, 0.020, 0.006), 0.005);
        assert_eq!(wall_reward(0.0049, 0.020, 0.006, &cfg), -1.0);
        assert_eq!(wall_reward(0.0051, 0.020, 0.006, &cfg), 0.0);
        // Narrow fold (r 10 mm: on-axis 4 mm, half is 2 mm): D = 2 mm, so 3 mm is safe there.
        assert!((effective_wall_distance_m(0.005, 0.5, 0.010, 0.006) - 0.002).abs() < 1e-12);
        assert_eq!(wall_reward(0.003, 0.010, 0.006, &cfg), 0.0);
        assert_eq!(wall_reward(0.0015, 0.010, 0.006, &cfg), -1.0);
        // A lumen no wider than the tip: D = 0, never charged (nothing to avoid).
        assert_eq!(wall_reward(0.0, 0.005, 0.006, &cfg), 0.0);
        // The paper's reward: no wall term.
        let paper = RewardConfig {
            paper: true,
            ..RewardConfig::default()
        };
        assert_eq!(wall_reward(0.0, 0.020, 0.006, &paper), 0.0);
        assert_eq!(progress_reward(0.1, 0.2, 0.0, 1.0, &paper), 0.0);
        assert!(progress_reward(0.1, 0.2, 0.0, 1.0, &cfg) > 0.0);
        // Off.
        let off = RewardConfig {
            wall_penalty: 0.0,
            ..RewardConfig::default()
        };
        assert_eq!(wall_reward(0.0, 0.020, 0.006, &off), 0.0);
    }

    #[test]
    fn graded_wall_term_by_hand() {
        let cfg = RewardConfig::default();
        assert!(cfg.wall_penalty_graded);
        let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
        // Wide lumen, d = 5 mm: -1 x (5 - c) / 5 for c < 5 mm, capped at -2.
        assert_eq!(wall_reward(0.0051, 0.020, 0.006, &cfg), 0.0);
        assert_eq!(wall_reward(0.005, 0.020, 0.006, &cfg), 0.0);
        assert!(close(wall_reward(0.004, 0.020, 0.006, &cfg), -0.2));
        assert!(close(wall_reward(0.0025, 0.020, 0.006, &cfg), -0.5));
        assert!(close(wall_reward(0.0, 0.020, 0.006, &cfg), -1.0));
        assert!(close(wall_reward(-0.003, 0.020, 0.006, &cfg), -1.6));
        assert!(close(wall_reward(-0.009, 0.020, 0.006, &cfg), -2.0));
        // Narrow fold, d = 2 mm: at 1 mm half the penalty.
        assert!(close(wall_reward(0.001, 0.010, 0.006, &cfg), -0.5));
        // The weight scales it; NaN clearance pays nothing.
        let half = RewardConfig {
            wall_penalty: -0.5,
            ..RewardConfig::default()
        };
        assert!(close(wall_reward(0.0, 0.020, 0.006, &half), -0.5));
        assert_eq!(wall_reward(f64::NAN, 0.020, 0.006, &cfg), 0.0);
    }

    fn progress(s: f64) -> Progress {
        Progress {
            s_m: s,
            start_s_m: 0.005,
            max_s_m: s.max(0.005),
            length_m: 1.5,
            contact_force_n: 0.0,
            human: false,
            steps: 10,
            steps_without_progress: 0,
        }
    }

    #[test]
    fn a_stalled_episode_is_truncated() {
        let cfg = RewardConfig::default();
        let mut p = progress(0.5);
        p.steps_without_progress = 599;
        assert_eq!(outcome(&p, &cfg), Outcome::Running);
        p.steps_without_progress = 600;
        assert_eq!(outcome(&p, &cfg), Outcome::Stalled);
        assert!(Outcome::Stalled.truncated() && !Outcome::Stalled.terminated());
        // Success still wins; off means never.
        p.s_m = 1.5;
        assert_eq!(outcome(&p, &cfg), Outcome::ReachedCecum);
        let off = RewardConfig {
            stall_steps: None,
            ..RewardConfig::default()
        };
        let mut p = progress(0.5);
        p.steps_without_progress = 5_000;
        assert_eq!(outcome(&p, &off), Outcome::Running);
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
    fn progress_reward_values() {
        let cfg = RewardConfig::default();
        assert_eq!(cfg.progress_reward_total, 600.0);
        // 1 mm of new arc length on a 1.51 m colon starting at 0.01 m: 600 * 0.001 / 1.5 = 0.4.
        let r = progress_reward(0.200, 0.201, 0.01, 1.51, &cfg);
        assert!((r - 0.4).abs() < 1e-5, "{r}");
        // 2.5 mm: 600 * 0.0025 / 1.5 = 1.0.
        let r = progress_reward(0.300, 0.3025, 0.01, 1.51, &cfg);
        assert!((r - 1.0).abs() < 1e-5, "{r}");
        // No new record (moving back, or forward below the record): nothing, never negative.
        assert_eq!(progress_reward(0.300, 0.300, 0.01, 1.51, &cfg), 0.0);
        assert_eq!(progress_reward(0.300, 0.299, 0.01, 1.51, &cfg), 0.0);
        // The whole traversal pays the total: 600 * 1.5 / 1.5.
        let r = progress_reward(0.01, 1.51, 0.01, 1.51, &cfg);
        assert!((r - 600.0).abs() < 1e-3, "{r}");
        // Degenerate colon and the paper's exact eq. 1.
        assert_eq!(progress_reward(0.0, 0.1, 0.5, 0.5, &cfg), 0.0);
        let off = RewardConfig {
            progress_reward_total: 0.0,
            ..RewardConfig::default()
        };
        assert_eq!(progress_reward(0.200, 0.201, 0.01, 1.51, &off), 0.0);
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
