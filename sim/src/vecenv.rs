//! Many envs on one colon, stepped in parallel with rayon (one task per env).
//!
//! The colon and its wall mesh are built once and shared (`Arc`); each env keeps its own rapier
//! world, renderer buffers and state, so the envs are independent and each is deterministic.
//! With [`crate::env::ColonSpec::Family`] the shared colon is only a placeholder: every env
//! builds its own colon (and wall) at each reset, in parallel in [`VecEnv::reset`].

use std::sync::Arc;

use rayon::prelude::*;

use crate::endoscope::Action;
use crate::env::{Env, EnvConfig, EnvError, Step};
use crate::physics::Wall;

/// Errors of the vectorised API.
#[derive(Debug, thiserror::Error)]
pub enum VecEnvError {
    /// Building the shared colon or wall failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// An argument slice has the wrong length.
    #[error("{what}: {got} entries for {envs} envs")]
    Length {
        /// Which argument.
        what: &'static str,
        /// Its length.
        got: usize,
        /// Number of envs.
        envs: usize,
    },
    /// One env refused its step (the others stepped).
    #[error("env {index}: {source}")]
    Step {
        /// Index of the env.
        index: usize,
        /// Its error.
        source: EnvError,
    },
}

/// A batch of envs.
#[derive(Debug)]
pub struct VecEnv {
    envs: Vec<Env>,
}

impl VecEnv {
    /// `n` envs with the same configuration on one shared colon (for a family spec: the member of
    /// reset seed 0, replaced by each env at its resets).
    pub fn new(cfg: EnvConfig, n: usize) -> Result<VecEnv, VecEnvError> {
        let colon = Arc::new(cfg.colon.build().map_err(EnvError::from)?);
        let wall = Wall::from_colon(&colon).map_err(EnvError::from)?;
        let envs = (0..n)
            .map(|_| Env::with_shared(cfg.clone(), colon.clone(), wall.clone()))
            .collect();
        Ok(VecEnv { envs })
    }

    /// Number of envs.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// No env at all.
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// The envs.
    pub fn envs(&self) -> &[Env] {
        &self.envs
    }

    /// One env, mutably (e.g. to reset it after its episode ended).
    pub fn env_mut(&mut self, i: usize) -> Option<&mut Env> {
        self.envs.get_mut(i)
    }

    /// Resets every env, env i with `seeds[i]`.
    pub fn reset(&mut self, seeds: &[u64]) -> Result<(), VecEnvError> {
        self.check("seeds", seeds.len())?;
        self.envs
            .par_iter_mut()
            .zip(seeds.par_iter())
            .for_each(|(e, &s)| {
                e.reset(s);
            });
        Ok(())
    }

    /// Steps every env with its action (`human[i]`: env i is under human control). All envs
    /// step even if one fails; the first failure (lowest index) is returned.
    pub fn step(&mut self, actions: &[Action], human: &[bool]) -> Result<(), VecEnvError> {
        self.check("actions", actions.len())?;
        self.check("human", human.len())?;
        let first_err = self
            .envs
            .par_iter_mut()
            .zip(actions.par_iter().zip(human.par_iter()))
            .enumerate()
            .map(|(i, (e, (a, &h)))| e.step(a, h).err().map(|err| (i, err)))
            .reduce(
                || None,
                |a, b| match (a, b) {
                    (Some(x), Some(y)) => Some(if x.0 <= y.0 { x } else { y }),
                    (x, None) => x,
                    (None, y) => y,
                },
            );
        match first_err {
            Some((index, source)) => Err(VecEnvError::Step { index, source }),
            None => Ok(()),
        }
    }

    /// The last step of env i.
    pub fn last_step(&self, i: usize) -> Option<&Step> {
        self.envs.get(i).map(Env::last_step)
    }

    fn check(&self, what: &'static str, got: usize) -> Result<(), VecEnvError> {
        if got != self.envs.len() {
            return Err(VecEnvError::Length {
                what,
                got,
                envs: self.envs.len(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::expert::Expert;

    #[test]
    fn parallel_envs_match_a_single_env() {
        let cfg = EnvConfig::default();
        let mut vec = VecEnv::new(cfg.clone(), 3).unwrap();
        vec.reset(&[4, 9, 4]).unwrap();
        let mut single = Env::new(cfg).unwrap();
        single.reset(9);
        let human = [false, true, false];
        for _ in 0..60 {
            let actions: Vec<Action> = vec
                .envs()
                .iter()
                .map(|e| Expert::default().act(&e.privileged()))
                .collect();
            vec.step(&actions, &human).unwrap();
            let s = single.step(&actions[1], true).unwrap();
            assert_eq!(vec.last_step(1).unwrap().info, s.info);
            assert_eq!(vec.last_step(1).unwrap().obs, s.obs);
        }
        // Same seed, same actions: envs 0 and 2 are identical.
        assert_eq!(
            vec.last_step(0).unwrap().info,
            vec.last_step(2).unwrap().info
        );
        assert_ne!(
            vec.last_step(0).unwrap().info,
            vec.last_step(1).unwrap().info
        );
    }

    #[test]
    fn family_envs_get_their_own_colons() {
        use crate::colon::FamilyComplexity;
        use crate::env::ColonSpec;
        let cfg = EnvConfig {
            colon: ColonSpec::Family {
                seed: 1,
                complexity: FamilyComplexity::Simple,
            },
            ..EnvConfig::default()
        };
        let mut vec = VecEnv::new(cfg.clone(), 3).unwrap();
        vec.reset(&[4, 9, 4]).unwrap();
        let len = |i: usize| vec.envs()[i].colon().length_m();
        assert_eq!(len(0), len(2));
        assert_ne!(len(0), len(1));
        let mut single = Env::new(cfg).unwrap();
        single.reset(9);
        assert_eq!(
            single.colon().centerline(),
            vec.envs()[1].colon().centerline()
        );
        for _ in 0..20 {
            let actions: Vec<Action> = vec
                .envs()
                .iter()
                .map(|e| Expert::default().act(&e.privileged()))
                .collect();
            vec.step(&actions, &[false; 3]).unwrap();
            let s = single.step(&actions[1], false).unwrap();
            assert_eq!(vec.last_step(1).unwrap().info, s.info);
            assert_eq!(vec.last_step(1).unwrap().obs, s.obs);
        }
    }

    #[test]
    fn length_mismatch_and_step_errors() {
        let mut vec = VecEnv::new(EnvConfig::default(), 2).unwrap();
        assert!(matches!(
            vec.reset(&[1]),
            Err(VecEnvError::Length {
                what: "seeds",
                got: 1,
                envs: 2
            })
        ));
        vec.reset(&[1, 2]).unwrap();
        assert!(matches!(
            vec.step(&[Action::IDLE], &[false, false]),
            Err(VecEnvError::Length {
                what: "actions",
                ..
            })
        ));
        let bad = Action::translate([3.0, 0.0, 0.0]);
        match vec.step(&[Action::IDLE, bad], &[false, false]) {
            Err(VecEnvError::Step { index: 1, .. }) => {}
            other => panic!("{other:?}"),
        }
        // Env 0 stepped anyway.
        assert_eq!(vec.envs()[0].privileged().steps, 1);
        assert_eq!(vec.envs()[1].rejected_actions(), 1);
    }
}
