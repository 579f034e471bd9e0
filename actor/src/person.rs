//! A person's control of one env, from the console's commands.
//!
//! While a key is held the person controls the env (M_t = 1) with the held key's action. When
//! every key is up the person keeps the env for `grace` (the tip holds still: the idle action,
//! still M_t = 1), so that a key pressed again at once does not bounce control to the policy and
//! back; then the policy is back. A person who leaves (`ABANDON`: the browser went away) hands
//! back at once, and so does a hold whose commands stop coming for `lapse` (the console died):
//! a person can never keep an env by going silent.

use std::time::{Duration, Instant};

use hippo_proto::command;
use hippo_sim::endoscope::Action;

#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    Policy,
    Holding {
        action: Action,
        last_command: Instant,
    },
    Grace {
        until: Instant,
    },
}

/// The person's control of one env.
#[derive(Debug, Clone)]
pub struct PersonControl {
    grace: Duration,
    lapse: Duration,
    state: State,
}

impl PersonControl {
    pub fn new(grace: Duration, lapse: Duration) -> PersonControl {
        PersonControl {
            grace,
            lapse,
            state: State::Policy,
        }
    }

    /// Applies one validated command (`kind` of `hippo_proto::command`) received at `now`.
    pub fn command(&mut self, kind: u8, action: Action, now: Instant) {
        self.state = match kind {
            command::HOLD => State::Holding {
                action,
                last_command: now,
            },
            command::RELEASE => match self.state {
                State::Policy => State::Policy,
                State::Grace { until } => State::Grace { until },
                State::Holding { .. } => State::Grace {
                    until: now + self.grace,
                },
            },
            _ => State::Policy,
        };
    }

    /// The person's action for the step about to be taken at `now`, `None` when the policy acts.
    pub fn action(&mut self, now: Instant) -> Option<Action> {
        match self.state {
            State::Policy => None,
            State::Holding {
                action,
                last_command,
            } => {
                if now.duration_since(last_command) > self.lapse {
                    self.state = State::Policy;
                    None
                } else {
                    Some(action)
                }
            }
            State::Grace { until } => {
                if now >= until {
                    self.state = State::Policy;
                    None
                } else {
                    Some(Action::IDLE)
                }
            }
        }
    }

    /// The person holds the env now (a key held or within the grace period).
    pub fn in_control(&self) -> bool {
        self.state != State::Policy
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    fn forward(s: f32) -> Action {
        Action::translate([0.0, 0.0, s])
    }

    #[test]
    fn a_hold_controls_the_release_waits_the_grace_then_the_policy_is_back() {
        let t0 = Instant::now();
        let mut p = PersonControl::new(300 * MS, 1000 * MS);
        assert_eq!(p.action(t0), None);
        p.command(command::HOLD, forward(0.4), t0);
        assert_eq!(p.action(t0 + 10 * MS), Some(forward(0.4)));
        p.command(command::RELEASE, Action::IDLE, t0 + 100 * MS);
        assert_eq!(p.action(t0 + 200 * MS), Some(Action::IDLE));
        assert!(p.in_control());
        assert_eq!(p.action(t0 + 400 * MS), None);
        assert!(!p.in_control());
        // A release with nothing held does not take the env.
        p.command(command::RELEASE, Action::IDLE, t0 + 500 * MS);
        assert_eq!(p.action(t0 + 510 * MS), None);
    }

    #[test]
    fn leaving_or_going_silent_hands_back_at_once() {
        let t0 = Instant::now();
        let mut p = PersonControl::new(300 * MS, 1000 * MS);
        p.command(command::HOLD, forward(1.0), t0);
        p.command(command::ABANDON, Action::IDLE, t0 + 10 * MS);
        assert_eq!(p.action(t0 + 11 * MS), None);
        // A hold whose commands stop: back to the policy after the lapse, with no grace.
        p.command(command::HOLD, forward(1.0), t0);
        assert!(p.action(t0 + 900 * MS).is_some());
        assert_eq!(p.action(t0 + 1001 * MS), None);
    }
}
