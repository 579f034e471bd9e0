//! Intervention supervisor: decides per step whether the "human" takes over and what it does.
//!
//! The paper's human watched the agent and took the keyboard when it got stuck or unsafe, and
//! only early in training. [`Supervisor`] is that interface; [`ScriptedSupervisor`] stands in for
//! the person (triggers: stuck without progress, wall closer than D, target lost, collision;
//! actions from the scripted [`Expert`]); [`ChannelHuman`] lets a live person (keyboard, UI
//! process, network) drive through a `std::sync::mpsc` channel.
//!
//! Use: before each `Env::step`, call `supervisor.intervene(&view)`; `Some(a)` means the human
//! controls this step: `env.step(&a, true)`, else `env.step(&agent_action, false)`.
//!
//! The scripted supervisor's trigger / hand-back state machine runs on every `intervene` call,
//! whether or not it may act (a "shadow" takeover). It acts only while allowed: the budget and
//! the `active_*` limits still allow interventions and the takeover's coin said yes. The coin is
//! tossed once at each shadow takeover onset with the probability set by
//! [`ScriptedSupervisor::set_takeover_probability`] (the caller's run-wide schedule, see
//! [`takeover_probability`]) and holds for the whole takeover. When not allowed it returns `None`
//! and the shadow keeps running, so [`SupervisorStats::would_intervene_steps`] measures how often
//! the policy still needs help after the budget is spent or the schedule reached zero.
//!
//! The wall trigger is anatomy-aware: it fires when the clearance is below
//! `D_eff = min(D, wall_trigger_fraction × on-axis clearance)` ([`effective_wall_distance_m`]),
//! where the on-axis clearance is the lumen radius at the tip's arc length minus the tip radius.
//! A fixed D = 5 mm fires on the centreline of narrow sigmoid folds (ridge radius 10-12 mm, tip
//! radius 6 mm: on-axis clearance 4-6 mm), states no driver could avoid. The same `D_eff` decides
//! when it is safe to hand back.

use std::sync::mpsc::{Receiver, TryRecvError};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::colon::mix64;
use crate::endoscope::Action;
use crate::env::{Env, Privileged, StepInfo};
use crate::expert::{Expert, ExpertConfig};

/// What a supervisor may look at before a step.
#[derive(Clone, Copy, Debug)]
pub struct SupervisorView<'a> {
    /// Ground truth (colon, endoscope, distances; `target_visible` is the current L).
    pub privileged: Privileged<'a>,
    /// The previous step of this episode (`None` right after reset).
    pub last: Option<&'a StepInfo>,
    /// The current target vector (x, y, d, L), as the agent sees it.
    pub target: [f32; crate::target::TARGET_DIM],
}

impl<'a> SupervisorView<'a> {
    /// The view of an env before its next step.
    pub fn of(env: &'a Env) -> SupervisorView<'a> {
        let p = env.privileged();
        SupervisorView {
            last: (p.steps > 0).then(|| &env.last_step().info),
            privileged: p,
            target: env.target().vector,
        }
    }
}

/// Decides who controls the next step.
pub trait Supervisor {
    /// `Some(action)`: the human controls this step with `action`; `None`: the agent does.
    fn intervene(&mut self, view: &SupervisorView<'_>) -> Option<Action>;
    /// A new episode starts.
    fn on_reset(&mut self) {}
}

/// Never intervenes (pure RL).
#[derive(Clone, Copy, Debug, Default)]
pub struct NoSupervisor;

impl Supervisor for NoSupervisor {
    fn intervene(&mut self, _view: &SupervisorView<'_>) -> Option<Action> {
        None
    }
}

/// Triggers, hand-back rule, budget and schedule of the scripted supervisor.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Stuck: the best arc length did not improve by `stuck_progress_m` for this many steps.
    pub stuck_steps: u32,
    /// Progress that counts as "not stuck", m.
    pub stuck_progress_m: f64,
    /// Take over when the clearance falls below this (D), m; `"off"` disables.
    #[schemars(with = "Option<f64>")]
    #[serde(with = "hippo_config::off")]
    pub violation_distance_m: Option<f64>,
    /// Take over after this many consecutive lost-target steps; `"off"` disables. Short enough to
    /// act before the safety override's 5 s retraction.
    #[schemars(with = "Option<u32>")]
    #[serde(with = "hippo_config::off")]
    pub lost_steps: Option<u32>,
    /// Take over on a collision (contact onset).
    pub on_collision: bool,
    /// A takeover lasts at least this many steps.
    pub min_takeover_steps: u32,
    /// ... and at most this many, safe or not.
    pub max_takeover_steps: u32,
    /// Total intervened steps over the supervisor's life; `"off"`: unlimited. A caller that splits
    /// `run_budget_steps` over its envs sets this to each env's share. Once spent the supervisor
    /// stops acting; its shadow keeps counting.
    #[schemars(with = "Option<u64>")]
    #[serde(with = "hippo_config::off")]
    pub budget_steps: Option<u64>,
    /// Active only during the first this many env steps it sees; `"off"`: always, leaving it to the
    /// learner's schedule (the paper intervened only early in training).
    #[schemars(with = "Option<u64>")]
    #[serde(with = "hippo_config::off")]
    pub active_env_steps: Option<u64>,
    /// Active only during the first this many episodes; `"off"`: always.
    #[schemars(with = "Option<u64>")]
    #[serde(with = "hippo_config::off")]
    pub active_episodes: Option<u64>,
    /// The stand-in human's policy.
    pub expert: ExpertConfig,
    /// The wall trigger's distance is `min(D, wall_trigger_fraction × on-axis clearance)`, where
    /// the on-axis clearance is the lumen radius at the tip's arc length minus the tip radius. In a
    /// narrow fold the tip must then be off the axis by more than (1 - fraction) of its room before
    /// the supervisor calls it "too close"; where the lumen is wide (on-axis clearance ≥ D /
    /// fraction) D itself applies.
    pub wall_trigger_fraction: f64,
    /// Seed of the takeover coin (mixed with the supervisor's salt, see
    /// [`ScriptedSupervisor::with_salt`]).
    pub seed: u64,
    /// Run-wide schedule of the takeover probability, computed by the caller with
    /// [`takeover_probability`].
    pub schedule: InterventionSchedule,
    /// [`InterventionSchedule::Linear`]: the takeover probability decays from 1 at the run start to
    /// 0 at this fraction of the planned run length, so that, as in the paper, the supervisor
    /// intervenes only early in training.
    pub decay_end_fraction: f64,
    /// Run-wide cap of intervened steps, split evenly by the caller over all envs of the run (each
    /// env's share becomes its supervisor's `budget_steps`); `"off"`: no run-wide cap.
    #[schemars(with = "Option<u64>")]
    #[serde(with = "hippo_config::off")]
    pub run_budget_steps: Option<u64>,
}

/// How the takeover probability evolves over a run (see [`takeover_probability`]).
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum InterventionSchedule {
    /// Always 1: every shadow takeover is executed (while the budget lasts).
    Constant,
    /// 1 at the run start, decaying linearly to 0 at `decay_end_fraction` of the run.
    #[default]
    Linear,
}

/// The takeover probability at `elapsed_fraction` of the planned run length (`None` when the
/// run has no planned length, or a non-finite value: 1.0, nothing to decay against).
/// `Linear`: `clamp(1 - elapsed / decay_end_fraction, 0, 1)`; a `decay_end_fraction ≤ 0` means
/// 0 from the start.
pub fn takeover_probability(
    schedule: InterventionSchedule,
    decay_end_fraction: f64,
    elapsed_fraction: Option<f64>,
) -> f64 {
    let Some(elapsed) = elapsed_fraction.filter(|e| e.is_finite()) else {
        return 1.0;
    };
    match schedule {
        InterventionSchedule::Constant => 1.0,
        InterventionSchedule::Linear => {
            if decay_end_fraction.is_nan() || decay_end_fraction <= 0.0 {
                return 0.0;
            }
            (1.0 - elapsed / decay_end_fraction).clamp(0.0, 1.0)
        }
    }
}

/// The anatomy-aware safety distance (defined with the reward's wall term, which uses it too).
pub use crate::reward::effective_wall_distance_m;

impl Default for SupervisorConfig {
    fn default() -> Self {
        SupervisorConfig {
            stuck_steps: 100,
            stuck_progress_m: 0.005,
            violation_distance_m: Some(0.005),
            lost_steps: Some(10),
            on_collision: true,
            min_takeover_steps: 20,
            max_takeover_steps: 200,
            budget_steps: Some(50_000),
            active_env_steps: None,
            active_episodes: None,
            expert: ExpertConfig::default(),
            wall_trigger_fraction: 0.5,
            seed: 0,
            schedule: InterventionSchedule::Linear,
            decay_end_fraction: 0.5,
            run_budget_steps: Some(200_000),
        }
    }
}

/// Why the scripted supervisor took over.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Trigger {
    /// No progress for `stuck_steps`.
    Stuck,
    /// Clearance below `D_eff` (see [`effective_wall_distance_m`]).
    WallTooClose,
    /// Target lost for `lost_steps`.
    TargetLost,
    /// Contact onset.
    Collision,
}

/// Counters of a scripted supervisor.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SupervisorStats {
    /// Env steps seen (calls to `intervene`).
    pub env_steps: u64,
    /// Episodes seen (calls to `on_reset`).
    pub episodes: u64,
    /// Steps the human controlled.
    pub intervened_steps: u64,
    /// Takeovers executed (started and allowed at their onset), per trigger: stuck, wall, lost,
    /// collision.
    pub takeovers: [u64; 4],
    /// Steps on which the supervisor would be in control if it were always allowed (the shadow
    /// state machine; includes the intervened steps).
    pub would_intervene_steps: u64,
    /// Shadow takeovers started, allowed or not, per trigger (same order as `takeovers`).
    pub would_takeovers: [u64; 4],
    /// Shadow takeovers whose coin said no (the schedule's probability declined them).
    pub declined_takeovers: u64,
}

/// The scripted stand-in for a person.
#[derive(Clone, Debug)]
pub struct ScriptedSupervisor {
    cfg: SupervisorConfig,
    expert: Expert,
    stats: SupervisorStats,
    best_s_m: f64,
    since_progress: u32,
    lost_run: u32,
    /// Steps into the current shadow takeover, `None` when the supervisor would not be in
    /// control.
    takeover: Option<u32>,
    /// The coin of the current shadow takeover said "execute it".
    executed: bool,
    /// The supervisor controls the step just decided (last `intervene` returned `Some`).
    acting: bool,
    takeover_probability: f64,
    rng: ChaCha8Rng,
}

impl ScriptedSupervisor {
    /// A supervisor with the given rules (salt 0).
    pub fn new(cfg: SupervisorConfig) -> ScriptedSupervisor {
        ScriptedSupervisor::with_salt(cfg, 0)
    }

    /// A supervisor whose takeover coin is seeded from `cfg.seed` mixed with `salt`, so that the
    /// supervisors of a run's envs (one salt each) toss independent coins.
    pub fn with_salt(cfg: SupervisorConfig, salt: u64) -> ScriptedSupervisor {
        let rng = ChaCha8Rng::seed_from_u64(mix64(cfg.seed ^ mix64(salt ^ 0x5EED_C014)));
        ScriptedSupervisor {
            expert: Expert::new(cfg.expert.clone()),
            cfg,
            stats: SupervisorStats::default(),
            best_s_m: f64::NEG_INFINITY,
            since_progress: 0,
            lost_run: 0,
            takeover: None,
            executed: false,
            acting: false,
            takeover_probability: 1.0,
            rng,
        }
    }

    /// Sets the probability that a shadow takeover starting from now on is executed, clamped
    /// to [0, 1] (NaN counts as 1, no schedule). Default 1. A takeover under way keeps its coin.
    pub fn set_takeover_probability(&mut self, p: f64) {
        self.takeover_probability = if p.is_nan() { 1.0 } else { p.clamp(0.0, 1.0) };
    }

    /// The probability in use (see [`ScriptedSupervisor::set_takeover_probability`]).
    pub fn takeover_probability(&self) -> f64 {
        self.takeover_probability
    }

    /// Whether the supervisor would be in control of the step just decided if it were allowed
    /// (true also when it is).
    pub fn would_intervene_now(&self) -> bool {
        self.takeover.is_some()
    }

    /// Whether the supervisor controls the step just decided.
    pub fn intervening_now(&self) -> bool {
        self.acting
    }

    /// The wall trigger's distance at the tip's arc length, m (`None`: trigger disabled).
    pub fn wall_distance_m(&self, p: &Privileged<'_>) -> Option<f64> {
        self.cfg.violation_distance_m.map(|d| {
            effective_wall_distance_m(
                d,
                self.cfg.wall_trigger_fraction,
                p.colon.radius_at(p.s_m),
                p.tip_radius_m,
            )
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> &SupervisorStats {
        &self.stats
    }

    /// Whether the budget and the `active_*` limits still allow interventions (the takeover's
    /// coin comes on top, see the module docs).
    pub fn active(&self) -> bool {
        let c = &self.cfg;
        c.budget_steps
            .is_none_or(|b| self.stats.intervened_steps < b)
            && c.active_env_steps.is_none_or(|k| self.stats.env_steps <= k)
            && c.active_episodes.is_none_or(|k| self.stats.episodes <= k)
    }

    fn trigger(&self, v: &SupervisorView<'_>) -> Option<Trigger> {
        let c = &self.cfg;
        if self.since_progress >= c.stuck_steps {
            return Some(Trigger::Stuck);
        }
        if let Some(d) = self.wall_distance_m(&v.privileged)
            && v.last.is_some()
            && v.privileged.clearance_m < d
        {
            return Some(Trigger::WallTooClose);
        }
        if let Some(n) = c.lost_steps
            && self.lost_run >= n
        {
            return Some(Trigger::TargetLost);
        }
        if c.on_collision && v.last.is_some_and(|l| l.collision) {
            return Some(Trigger::Collision);
        }
        None
    }

    fn safe(&self, v: &SupervisorView<'_>) -> bool {
        let p = &v.privileged;
        let clear = self.wall_distance_m(p).is_none_or(|d| p.clearance_m >= d);
        clear && p.target_visible && !v.last.is_some_and(|l| l.in_contact)
    }
}

impl Supervisor for ScriptedSupervisor {
    fn intervene(&mut self, v: &SupervisorView<'_>) -> Option<Action> {
        self.stats.env_steps += 1;
        let s = v.privileged.s_m;
        if s > self.best_s_m + self.cfg.stuck_progress_m {
            self.best_s_m = s;
            self.since_progress = 0;
        } else {
            self.since_progress = self.since_progress.saturating_add(1);
        }
        self.lost_run = if v.privileged.target_visible {
            0
        } else {
            self.lost_run.saturating_add(1)
        };
        // The shadow state machine runs whether or not the supervisor may act.
        let next = match self.takeover {
            Some(n) => {
                let done = n >= self.cfg.max_takeover_steps
                    || (n >= self.cfg.min_takeover_steps && self.safe(v));
                if done { None } else { Some(n + 1) }
            }
            None => self.trigger(v).map(|t| {
                self.stats.would_takeovers[t as usize] += 1;
                // The coin is tossed at every onset, whatever the probability, so the stream of
                // coins does not depend on the schedule.
                let coin: f64 = self.rng.random();
                self.executed = coin < self.takeover_probability;
                if !self.executed {
                    self.stats.declined_takeovers += 1;
                } else if self.active() {
                    self.stats.takeovers[t as usize] += 1;
                }
                // Progress made during the takeover counts; the stuck clock restarts (also in
                // the shadow, or the stuck trigger would fire again at once after it).
                self.since_progress = 0;
                1
            }),
        };
        self.takeover = next;
        if next.is_none() {
            self.executed = false;
        }
        self.acting = next.is_some() && self.executed && self.active();
        if next.is_some() {
            self.stats.would_intervene_steps += 1;
        }
        if !self.acting {
            return None;
        }
        self.stats.intervened_steps += 1;
        Some(self.expert.act(&v.privileged))
    }

    fn on_reset(&mut self) {
        self.stats.episodes += 1;
        self.best_s_m = f64::NEG_INFINITY;
        self.since_progress = 0;
        self.lost_run = 0;
        self.takeover = None;
        self.executed = false;
        self.acting = false;
    }
}

/// A command from a live person.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HumanCommand {
    /// Take (or keep) control with this action until the next command.
    Act(Action),
    /// Hand control back to the agent.
    Release,
}

/// A live human behind a channel: the person's input loop sends [`HumanCommand`]s, the actor
/// polls without blocking. A held key repeats its action every step until released, as in the
/// paper's keyboard interface. Invalid actions from the person are counted and ignored.
#[derive(Debug)]
pub struct ChannelHuman {
    rx: Receiver<HumanCommand>,
    current: Option<Action>,
    rejected: u64,
    disconnected: bool,
}

impl ChannelHuman {
    /// Wraps the receiving end of the person's command channel.
    pub fn new(rx: Receiver<HumanCommand>) -> ChannelHuman {
        ChannelHuman {
            rx,
            current: None,
            rejected: 0,
            disconnected: false,
        }
    }

    /// Invalid actions received (and ignored).
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// The sender went away (control then stays with the agent).
    pub fn disconnected(&self) -> bool {
        self.disconnected
    }
}

impl Supervisor for ChannelHuman {
    fn intervene(&mut self, _view: &SupervisorView<'_>) -> Option<Action> {
        loop {
            match self.rx.try_recv() {
                Ok(HumanCommand::Act(a)) => {
                    if a.validate().is_ok() {
                        self.current = Some(a);
                    } else {
                        self.rejected += 1;
                    }
                }
                Ok(HumanCommand::Release) => self.current = None,
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    self.disconnected = true;
                    self.current = None;
                    break;
                }
            }
        }
        self.current
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::endoscope::BEND_NONE;
    use crate::env::EnvConfig;
    use std::sync::mpsc::channel;

    fn quiet() -> SupervisorConfig {
        SupervisorConfig {
            violation_distance_m: None,
            lost_steps: None,
            on_collision: false,
            ..SupervisorConfig::default()
        }
    }

    /// Runs `steps` steps of an agent that always sends `agent`, under `sup`.
    fn drive(sup: &mut dyn Supervisor, agent: Action, steps: usize) -> (Env, Vec<bool>) {
        let mut env = Env::new(EnvConfig::default()).unwrap();
        env.reset(2);
        sup.on_reset();
        let mut human = Vec::new();
        for _ in 0..steps {
            let h = sup.intervene(&SupervisorView::of(&env));
            human.push(h.is_some());
            let a = h.unwrap_or(agent);
            let s = env.step(&a, h.is_some()).unwrap();
            assert_eq!(s.info.human, h.is_some());
            if s.episode.is_some() {
                break;
            }
        }
        (env, human)
    }

    #[test]
    fn takes_over_when_stuck_and_hands_back_when_safe() {
        let mut sup = ScriptedSupervisor::new(SupervisorConfig {
            stuck_steps: 30,
            ..quiet()
        });
        let (env, human) = drive(&mut sup, Action::IDLE, 80);
        // Calls 1-30: the agent idles (the 31st call sees 30 steps without progress).
        assert!(human[..30].iter().all(|h| !h));
        // 20 steps of expert driving (min_takeover_steps), then back to the agent: safe.
        assert!(human[30..50].iter().all(|&h| h), "{human:?}");
        assert!(!human[50]);
        // Idle again, the agent is stuck again 30 steps after the human's last progress.
        assert!(sup.stats().takeovers[0] >= 1);
        assert_eq!(sup.stats().takeovers[1..], [0, 0, 0]);
        assert!(sup.stats().intervened_steps >= 20);
        // The human made progress.
        assert!(env.privileged().s_m > 0.02, "{}", env.privileged().s_m);
    }

    #[test]
    fn budget_caps_the_intervened_steps() {
        let mut sup = ScriptedSupervisor::new(SupervisorConfig {
            stuck_steps: 5,
            min_takeover_steps: 3,
            budget_steps: Some(25),
            ..quiet()
        });
        let (_, human) = drive(&mut sup, Action::IDLE, 300);
        assert_eq!(human.iter().filter(|&&h| h).count(), 25);
        assert_eq!(sup.stats().intervened_steps, 25);
        assert!(!sup.active());
    }

    #[test]
    fn schedule_limits_interventions_to_the_first_env_steps() {
        let mut sup = ScriptedSupervisor::new(SupervisorConfig {
            stuck_steps: 5,
            min_takeover_steps: 3,
            active_env_steps: Some(40),
            ..quiet()
        });
        let (_, human) = drive(&mut sup, Action::IDLE, 200);
        assert!(human[..40].iter().any(|&h| h));
        assert!(human[40..].iter().all(|&h| !h));
        let mut sup = ScriptedSupervisor::new(SupervisorConfig {
            stuck_steps: 5,
            active_episodes: Some(0),
            ..quiet()
        });
        // Episode 1 is beyond "the first 0 episodes".
        let (_, human) = drive(&mut sup, Action::IDLE, 60);
        assert!(human.iter().all(|&h| !h));
    }

    #[test]
    fn takes_over_on_collision() {
        let mut sup = ScriptedSupervisor::new(SupervisorConfig {
            on_collision: true,
            ..quiet()
        });
        let push = Action {
            translation: [1.0, 0.0, 0.0],
            bend: BEND_NONE,
        };
        let (env, human) = drive(&mut sup, push, 40);
        let first = human.iter().position(|&h| h).unwrap();
        assert_eq!(sup.stats().takeovers, [0, 0, 0, 1]);
        // The takeover starts right after the onset step.
        assert!(first > 3);
        assert!(env.episode_metrics().total.collisions >= 1);
    }

    #[test]
    fn takes_over_when_the_wall_is_too_close() {
        let mut sup = ScriptedSupervisor::new(SupervisorConfig {
            violation_distance_m: Some(0.005),
            ..quiet()
        });
        let push = Action {
            translation: [1.0, 0.0, 0.0],
            bend: BEND_NONE,
        };
        let (_, human) = drive(&mut sup, push, 40);
        assert!(human.iter().any(|&h| h));
        let t = sup.stats().takeovers;
        assert!(t[Trigger::WallTooClose as usize] >= 1);
        assert_eq!(t[Trigger::WallTooClose as usize], t.iter().sum::<u64>());
    }

    #[test]
    fn takeover_probability_values() {
        use InterventionSchedule::{Constant, Linear};
        assert_eq!(takeover_probability(Linear, 0.5, None), 1.0);
        assert_eq!(takeover_probability(Linear, 0.5, Some(0.0)), 1.0);
        // 1 - 0.1 / 0.5 = 0.8; 1 - 0.25 / 0.5 = 0.5; 1 - 0.2 / 0.8 = 0.75.
        assert!((takeover_probability(Linear, 0.5, Some(0.1)) - 0.8).abs() < 1e-12);
        assert_eq!(takeover_probability(Linear, 0.5, Some(0.25)), 0.5);
        assert_eq!(takeover_probability(Linear, 0.8, Some(0.2)), 0.75);
        // At and after the decay end: 0; before the start: clamped to 1.
        assert_eq!(takeover_probability(Linear, 0.5, Some(0.5)), 0.0);
        assert_eq!(takeover_probability(Linear, 0.5, Some(0.9)), 0.0);
        assert_eq!(takeover_probability(Linear, 0.5, Some(-0.2)), 1.0);
        assert_eq!(takeover_probability(Linear, 0.0, Some(0.0)), 0.0);
        assert_eq!(takeover_probability(Linear, 0.5, Some(f64::NAN)), 1.0);
        assert_eq!(takeover_probability(Constant, 0.5, Some(0.9)), 1.0);
        assert_eq!(takeover_probability(Constant, 0.5, None), 1.0);
        let c = SupervisorConfig::default();
        assert_eq!(
            (c.schedule, c.decay_end_fraction, c.run_budget_steps, c.seed),
            (Linear, 0.5, Some(200_000), 0)
        );
        let c: SupervisorConfig =
            toml::from_str("schedule = \"constant\"\nwall_trigger_fraction = 0.3").unwrap();
        assert_eq!((c.schedule, c.wall_trigger_fraction), (Constant, 0.3));
    }

    #[test]
    fn set_takeover_probability_clamps() {
        let mut sup = ScriptedSupervisor::new(quiet());
        assert_eq!(sup.takeover_probability(), 1.0);
        sup.set_takeover_probability(1.7);
        assert_eq!(sup.takeover_probability(), 1.0);
        sup.set_takeover_probability(-0.3);
        assert_eq!(sup.takeover_probability(), 0.0);
        sup.set_takeover_probability(0.25);
        assert_eq!(sup.takeover_probability(), 0.25);
        sup.set_takeover_probability(f64::NAN);
        assert_eq!(sup.takeover_probability(), 1.0);
    }

    #[test]
    fn effective_wall_distance_values() {
        // Ridge radius 11 mm, tip 6 mm: on-axis clearance 5 mm, half of it 2.5 mm < D = 5 mm.
        let d = effective_wall_distance_m(0.005, 0.5, 0.011, 0.006);
        assert!((d - 0.0025).abs() < 1e-15, "{d}");
        // Wide lumen (20 mm): half of 14 mm is 7 mm, D = 5 mm applies.
        assert_eq!(effective_wall_distance_m(0.005, 0.5, 0.020, 0.006), 0.005);
        // Lumen narrower than the tip: 0 (only contact counts).
        assert_eq!(effective_wall_distance_m(0.005, 0.5, 0.005, 0.006), 0.0);
        // Fraction 1: the whole on-axis clearance, 4 mm.
        let d = effective_wall_distance_m(0.005, 1.0, 0.010, 0.006);
        assert!((d - 0.004).abs() < 1e-15, "{d}");
    }

    /// Drives like `drive` but records (human, would-intervene) per step.
    fn drive_shadow(sup: &mut ScriptedSupervisor, steps: usize) -> Vec<(bool, bool)> {
        let mut env = Env::new(EnvConfig::default()).unwrap();
        env.reset(2);
        sup.on_reset();
        let mut out = Vec::new();
        for _ in 0..steps {
            let h = sup.intervene(&SupervisorView::of(&env));
            assert_eq!(h.is_some(), sup.intervening_now());
            out.push((h.is_some(), sup.would_intervene_now()));
            let s = env.step(&h.unwrap_or(Action::IDLE), h.is_some()).unwrap();
            if s.episode.is_some() {
                break;
            }
        }
        out
    }

    #[test]
    fn the_shadow_keeps_running_when_the_budget_is_spent() {
        let mut sup = ScriptedSupervisor::new(SupervisorConfig {
            stuck_steps: 30,
            budget_steps: Some(0),
            ..quiet()
        });
        let steps = drive_shadow(&mut sup, 120);
        assert!(steps.iter().all(|&(h, _)| !h), "never allowed to act");
        // The agent idles: the shadow takes over at call 31 for min_takeover_steps (the idle
        // tip at the start is safe), hands back at call 51, and is stuck again 30 calls after
        // its onset (calls 61 and 91).
        let would: Vec<bool> = steps.iter().map(|&(_, w)| w).collect();
        assert!(would[..30].iter().all(|w| !w));
        assert!(would[30..50].iter().all(|&w| w), "{would:?}");
        assert!(would[50..60].iter().all(|w| !w), "{would:?}");
        assert!(would[60..80].iter().all(|&w| w), "{would:?}");
        assert!(would[90..110].iter().all(|&w| w), "{would:?}");
        assert!(would[110..].iter().all(|w| !w), "{would:?}");
        let st = sup.stats();
        assert_eq!(st.intervened_steps, 0);
        assert_eq!(st.takeovers, [0; 4]);
        assert_eq!(st.would_takeovers, [3, 0, 0, 0]);
        assert_eq!(
            st.would_intervene_steps,
            would.iter().filter(|&&w| w).count() as u64
        );
        assert_eq!(st.would_intervene_steps, 20 * 3);
    }

    #[test]
    fn the_coin_decides_whole_takeovers_deterministically() {
        let cfg = SupervisorConfig {
            stuck_steps: 5,
            min_takeover_steps: 3,
            seed: 9,
            ..quiet()
        };
        let run = |salt: u64, p: f64| {
            let mut sup = ScriptedSupervisor::with_salt(cfg.clone(), salt);
            sup.set_takeover_probability(p);
            let steps = drive_shadow(&mut sup, 400);
            (steps, *sup.stats())
        };
        let (a, sa) = run(1, 0.5);
        assert_eq!(run(1, 0.5), (a.clone(), sa));
        // Every shadow takeover (a run of would-intervene steps) is executed whole or not at all.
        let mut executed = 0;
        let mut declined = 0;
        let mut i = 0;
        while i < a.len() {
            if !a[i].1 {
                assert!(!a[i].0, "acting outside a shadow takeover at {i}");
                i += 1;
                continue;
            }
            let first = a[i].0;
            while i < a.len() && a[i].1 {
                assert_eq!(a[i].0, first, "decision changed inside a takeover at {i}");
                i += 1;
            }
            if first { executed += 1 } else { declined += 1 }
        }
        assert!(executed > 0 && declined > 0, "{executed} {declined}");
        assert_eq!(sa.takeovers.iter().sum::<u64>(), executed);
        assert_eq!(sa.declined_takeovers, declined);
        assert_eq!(sa.would_takeovers.iter().sum::<u64>(), executed + declined);
        assert_eq!(
            sa.intervened_steps,
            a.iter().filter(|&&(h, _)| h).count() as u64
        );
        // Another salt tosses other coins.
        assert_ne!(run(2, 0.5).0, a);
        // Probability 0: nothing executed; 1: everything.
        let (z, sz) = run(1, 0.0);
        assert!(z.iter().all(|&(h, _)| !h));
        assert_eq!(
            sz.declined_takeovers,
            sz.would_takeovers.iter().sum::<u64>()
        );
        let (_, so) = run(1, 1.0);
        assert_eq!(so.declined_takeovers, 0);
        assert_eq!(so.takeovers, so.would_takeovers);
    }

    /// A view of `env` with the tip moved (in the supervisor's eyes) to arc length `s_m` with
    /// clearance `clearance_m`.
    fn view_at(env: &Env, s_m: f64, clearance_m: f64) -> SupervisorView<'_> {
        let mut v = SupervisorView::of(env);
        v.privileged.s_m = s_m;
        v.privileged.clearance_m = clearance_m;
        v.privileged.target_visible = true;
        v
    }

    #[test]
    fn the_wall_trigger_spares_the_axis_of_a_narrow_fold() {
        let mut env = Env::new(EnvConfig::default()).unwrap();
        env.reset(0);
        env.step(&Action::IDLE, false).unwrap();
        assert!(!env.last_step().info.in_contact && !env.last_step().info.collision);
        // The narrowest ridge of preset 1 (away from the anus and the cecum cap).
        let colon = env.colon();
        let len = colon.length_m();
        let (s, r) = colon
            .centerline()
            .iter()
            .filter(|c| c.s_m > 0.05 && c.s_m < len - 0.1)
            .map(|c| (c.s_m, colon.radius_at(c.s_m)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        let tip = env.config().physics.tip_radius_m;
        let on_axis = r - tip;
        // Narrow: half the on-axis clearance is below D = 5 mm.
        assert!(on_axis < 0.010 && on_axis > 0.0, "r = {r}");
        let d_eff = 0.5 * on_axis;
        // On the axis (clearance = on-axis clearance, capped below D so that the old rule fires).
        let c_axis = on_axis.min(0.0049);
        let wall = SupervisorConfig {
            violation_distance_m: Some(0.005),
            ..quiet()
        };
        let mut sup = ScriptedSupervisor::new(wall.clone());
        let v = view_at(&env, s, c_axis);
        assert!((sup.wall_distance_m(&v.privileged).unwrap() - d_eff).abs() < 1e-12);
        assert_eq!(sup.intervene(&v), None);
        assert!(!sup.would_intervene_now());
        // Closer than D_eff: it fires.
        assert!(sup.intervene(&view_at(&env, s, d_eff - 0.0002)).is_some());
        assert_eq!(sup.stats().takeovers[Trigger::WallTooClose as usize], 1);
        // With D itself (fraction large enough) the axis position fires.
        let mut old = ScriptedSupervisor::new(SupervisorConfig {
            wall_trigger_fraction: 100.0,
            ..wall.clone()
        });
        assert!(old.intervene(&view_at(&env, s, c_axis)).is_some());
        // The hand-back uses D_eff too: after a stuck takeover at the fold's axis it hands back
        // after min_takeover_steps; with D it would wait for the clearance D.
        let stuck = SupervisorConfig {
            stuck_steps: 3,
            min_takeover_steps: 4,
            ..wall
        };
        for (fraction, hands_back) in [(0.5, true), (100.0, false)] {
            let mut sup = ScriptedSupervisor::new(SupervisorConfig {
                wall_trigger_fraction: fraction,
                ..stuck.clone()
            });
            let v = view_at(&env, s, c_axis);
            let would: Vec<bool> = (0..12)
                .map(|_| {
                    sup.intervene(&v);
                    sup.would_intervene_now()
                })
                .collect();
            if hands_back {
                // Calls 1-3 idle, 4 stuck onset, steps 1-4 of the takeover, back at call 8; the
                // stuck clock restarted at the onset, so call 9 (5 calls later) starts another.
                assert_eq!(
                    would,
                    [
                        false, false, false, true, true, true, true, false, true, true, true, true
                    ]
                );
            } else {
                assert!(would.iter().all(|&w| w), "{would:?}");
            }
        }
    }

    #[test]
    fn no_supervisor_never_intervenes() {
        let (_, human) = drive(&mut NoSupervisor, Action::IDLE, 30);
        assert!(human.iter().all(|&h| !h));
    }

    #[test]
    fn channel_human_holds_and_releases() {
        let env = {
            let mut e = Env::new(EnvConfig::default()).unwrap();
            e.reset(0);
            e
        };
        let (tx, rx) = channel();
        let mut h = ChannelHuman::new(rx);
        let view = SupervisorView::of(&env);
        assert_eq!(h.intervene(&view), None);
        let fwd = Action::translate([0.0, 0.0, 1.0]);
        tx.send(HumanCommand::Act(fwd)).unwrap();
        assert_eq!(h.intervene(&view), Some(fwd));
        // Held: repeats without new input.
        assert_eq!(h.intervene(&view), Some(fwd));
        // An invalid action is counted and ignored.
        tx.send(HumanCommand::Act(Action::bend(7))).unwrap();
        assert_eq!(h.intervene(&view), Some(fwd));
        assert_eq!(h.rejected(), 1);
        tx.send(HumanCommand::Release).unwrap();
        assert_eq!(h.intervene(&view), None);
        tx.send(HumanCommand::Act(fwd)).unwrap();
        drop(tx);
        // A hang-up hands control back, even right after an `Act`.
        assert_eq!(h.intervene(&view), None);
        assert!(h.disconnected());
    }
}
