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

use std::sync::mpsc::{Receiver, TryRecvError};

use serde::{Deserialize, Serialize};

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
    pub target: [f32; 4],
}

impl<'a> SupervisorView<'a> {
    /// The view of an env before its next step.
    pub fn of(env: &'a Env) -> SupervisorView<'a> {
        let p = env.privileged();
        SupervisorView {
            last: (p.steps > 0).then(|| &env.last_step().info),
            privileged: p,
            target: env.observation().target,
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
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SupervisorConfig {
    /// Stuck: the best arc length did not improve by `stuck_progress_m` for this many steps.
    /// Default 100 (10 s).
    pub stuck_steps: u32,
    /// Progress that counts as "not stuck", m. Default 0.005.
    pub stuck_progress_m: f64,
    /// Take over when the clearance falls below this (D), m; `None` disables. Default 0.005.
    pub violation_distance_m: Option<f64>,
    /// Take over after this many consecutive lost-target steps; `None` disables. Default 10
    /// (1 s: before the safety override's 5 s retraction).
    pub lost_steps: Option<u32>,
    /// Take over on a collision (contact onset). Default true.
    pub on_collision: bool,
    /// A takeover lasts at least this many steps. Default 20.
    pub min_takeover_steps: u32,
    /// ... and at most this many, safe or not. Default 200.
    pub max_takeover_steps: u32,
    /// Total intervened steps over the supervisor's life; `None` = unlimited. Default 50,000.
    pub budget_steps: Option<u64>,
    /// Active only during the first this many env steps it sees; `None` = always. Default
    /// `None` (the learner's schedule decides; the paper intervened only early in training).
    pub active_env_steps: Option<u64>,
    /// Active only during the first this many episodes; `None` = always. Default `None`.
    pub active_episodes: Option<u64>,
    /// The stand-in human's policy.
    pub expert: ExpertConfig,
}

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
        }
    }
}

/// Why the scripted supervisor took over.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Trigger {
    /// No progress for `stuck_steps`.
    Stuck,
    /// Clearance below D.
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
    /// Takeovers started, per trigger: stuck, wall, lost, collision.
    pub takeovers: [u64; 4],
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
    /// Steps into the current takeover, `None` when the agent drives.
    takeover: Option<u32>,
}

impl ScriptedSupervisor {
    /// A supervisor with the given rules.
    pub fn new(cfg: SupervisorConfig) -> ScriptedSupervisor {
        ScriptedSupervisor {
            expert: Expert::new(cfg.expert.clone()),
            cfg,
            stats: SupervisorStats::default(),
            best_s_m: f64::NEG_INFINITY,
            since_progress: 0,
            lost_run: 0,
            takeover: None,
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> &SupervisorStats {
        &self.stats
    }

    /// Whether the schedule and the budget still allow interventions.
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
        if let Some(d) = c.violation_distance_m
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
        let clear = self
            .cfg
            .violation_distance_m
            .is_none_or(|d| p.clearance_m >= d);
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
        if !self.active() {
            self.takeover = None;
            return None;
        }
        let next = match self.takeover {
            Some(n) => {
                let done = n >= self.cfg.max_takeover_steps
                    || (n >= self.cfg.min_takeover_steps && self.safe(v));
                if done { None } else { Some(n + 1) }
            }
            None => self.trigger(v).map(|t| {
                self.stats.takeovers[t as usize] += 1;
                // Progress made by the human counts; the stuck clock restarts.
                self.since_progress = 0;
                1
            }),
        };
        self.takeover = next;
        next.map(|_| {
            self.stats.intervened_steps += 1;
            self.expert.act(&v.privileged)
        })
    }

    fn on_reset(&mut self) {
        self.stats.episodes += 1;
        self.best_s_m = f64::NEG_INFINITY;
        self.since_progress = 0;
        self.lost_run = 0;
        self.takeover = None;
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
