//! Multi-step credit assignment, end to end through the real update path: a tiny chain MDP acted
//! by `Policy::act`, cut into chunks (`StepRecord`s with every field), targets from the replay's
//! `targets::chunk_targets`, minibatches through `Columns` and `Learner::update` (the HI-PPO loss
//! and Adam).
//!
//! The chain: positions 0..6, the goal at 6. The observation's state vector is the one-hot of
//! the position (images are blank). At position k < 5 the bend k mod 4 moves one step on; at
//! position 5 the tip must *translate* forward (bend "none" and tanh(u)_0 > 0); every other action
//! stays in place. Reward 1 on reaching the goal (terminated), 0 otherwise; episodes are cut after
//! `HORIZON` steps (truncated) and chunks at 16 steps, so targets bootstrap across chunks. The
//! reward comes only after six correct decisions in a row, so the advantage of the first move
//! exists only through the return; with one-step TD (lambda = 0, n = 1) it must first travel
//! back through the value function one state per round of updates.

use hippo_learner::AdamConfig;
use hippo_learner::LossConfig;
use hippo_learner::{Columns, Row};
use hippo_learner::{Learner, PriorityParams};
use hippo_model::{ModelConfig, ObsBatch, Policy, set_threads};
use hippo_proto::TARGET_DIM;
use hippo_proto::config::AlgoConfig;
use hippo_proto::transport::boxed_zeroed;
use hippo_proto::{BEND_NONE, CHUNK_LEN, Chunk, ChunkHeader, PROTOCOL_VERSION, StepRecord, flags};
use hippo_replay::{StepTargets, chunk_targets};
use tch::{Device, Kind, Tensor};

const GOAL: usize = 6;
const HORIZON: usize = 24;
const ENVS: usize = 32;
const ITERATIONS: usize = 30;
const EPOCHS: usize = 3;
const MINIBATCH: usize = 256;

const PRIO: PriorityParams = PriorityParams {
    gap_beta: 1.0,
    epsilon: 0.01,
};

fn obs_of(pos: usize) -> [f32; TARGET_DIM] {
    std::array::from_fn(|k| if k == pos { 1.0 } else { 0.0 })
}

/// The chain's transition: the next position.
fn step_env(pos: usize, bend: u8, action: [f32; 3]) -> usize {
    let forward = if pos < GOAL - 1 {
        bend as usize == pos % 4
    } else {
        bend == BEND_NONE && action[0] > 0.0
    };
    if forward { pos + 1 } else { pos }
}

/// Steps from the start to the goal under the greedy policy, or None within `HORIZON`.
fn greedy_steps_to_goal(policy: &Policy, blank: &[u8]) -> Option<usize> {
    let mut pos = 0;
    for t in 0..HORIZON {
        let g = policy
            .act_greedy(&ObsBatch {
                rgb: blank,
                target: &[obs_of(pos)],
            })
            .unwrap();
        pos = step_env(pos, g.bend[0], g.action[0]);
        if pos == GOAL {
            return Some(t + 1);
        }
    }
    None
}

struct Outcome {
    greedy_steps: Option<usize>,
    /// Fraction of the episodes ended in the last 5 iterations that reached the goal.
    late_success: f64,
}

/// One env's episode in progress and its open chunk.
struct Env {
    pos: usize,
    t: usize,
    episode: u64,
    chunk: Vec<StepRecord>,
}

fn train(gae_lambda: f32, n_step: u32) -> Outcome {
    set_threads(1);
    let cfg = ModelConfig::tiny();
    let algo = AlgoConfig {
        gamma: 0.9,
        gae_lambda,
        n_step,
        rpa: false,
        ..AlgoConfig::default()
    };
    let loss = {
        let mut c = LossConfig::default();
        c.algo.bcs = false;
        c.algo.kl = false;
        c.algo.per = false;
        c
    };
    let adam = AdamConfig {
        lr: 3e-3,
        ..AdamConfig::default()
    };
    let mut learner = Learner::new(&cfg, Device::Cpu, 11, adam, loss, 0.5).unwrap();
    let mut actor = Policy::new(&cfg, Device::Cpu, 0, 12).unwrap();
    let blank = vec![0u8; ENVS * cfg.obs_bytes()];
    let mut envs: Vec<Env> = (0..ENVS)
        .map(|i| Env {
            pos: 0,
            t: 0,
            episode: i as u64,
            chunk: vec![],
        })
        .collect();
    let mut next_episode = ENVS as u64;
    let (mut ended, mut reached) = (0usize, 0usize);
    let mut seq = 0u64;
    for iter in 0..ITERATIONS {
        let version = learner.version();
        actor
            .load_weights(&learner.weights_bytes().unwrap())
            .unwrap();
        let mut chunks: Vec<Box<Chunk>> = vec![];
        let mut close = |env: &mut Env, bootstrap: f32, chunks: &mut Vec<Box<Chunk>>| {
            let mut c = boxed_zeroed::<Chunk>();
            let len = env.chunk.len();
            c.steps[..len].copy_from_slice(&env.chunk);
            c.header = ChunkHeader {
                protocol: PROTOCOL_VERSION,
                actor_id: 1,
                env_id: 0,
                len: len as u32,
                episode_id: env.episode,
                first_step: (env.t - len) as u64,
                policy_version: version,
                seq,
                incarnation: 1,
            };
            c.bootstrap_value = bootstrap;
            seq += 1;
            c.validate().unwrap();
            chunks.push(c);
            env.chunk.clear();
        };
        for _ in 0..CHUNK_LEN {
            let targets: Vec<[f32; TARGET_DIM]> = envs.iter().map(|e| obs_of(e.pos)).collect();
            let a = actor
                .act(&ObsBatch {
                    rgb: &blank,
                    target: &targets,
                })
                .unwrap();
            for (i, env) in envs.iter_mut().enumerate() {
                let next = step_env(env.pos, a.bend[i], a.action[i]);
                let mut s = *boxed_zeroed::<StepRecord>();
                s.policy_version = version;
                s.target = targets[i];
                s.policy_translation_raw = a.raw[i];
                s.exec_translation = if a.bend[i] == BEND_NONE {
                    a.action[i]
                } else {
                    [0.0; 3]
                };
                s.policy_logp = a.logp[i];
                s.policy_logp_bend = a.logp_bend[i];
                s.value = a.value[i];
                s.value_agent = a.value_agent[i];
                s.policy_bend = a.bend[i];
                s.exec_bend = a.bend[i];
                s.human_bend = BEND_NONE;
                s.reward = if next == GOAL { 1.0 } else { 0.0 };
                env.t += 1;
                env.pos = next;
                let done = next == GOAL || env.t == HORIZON;
                if next == GOAL {
                    s.flags |= flags::TERMINATED;
                } else if done {
                    s.flags |= flags::TRUNCATED;
                }
                env.chunk.push(s);
                if done {
                    if iter + 5 >= ITERATIONS {
                        ended += 1;
                        reached += (next == GOAL) as usize;
                    }
                    // A truncated episode bootstraps from V of the state it was cut in: the
                    // value head's estimate, taken with the same weights.
                    let boot = if next == GOAL {
                        0.0
                    } else {
                        actor
                            .act_greedy(&ObsBatch {
                                rgb: &blank[..cfg.obs_bytes()],
                                target: &[obs_of(next)],
                            })
                            .unwrap()
                            .value[0]
                    };
                    close(env, boot, &mut chunks);
                    env.pos = 0;
                    env.t = 0;
                    env.episode = next_episode;
                    next_episode += 1;
                }
            }
        }
        // Chunks cut mid-episode bootstrap from V(s_{t+16}).
        let targets: Vec<[f32; TARGET_DIM]> = envs.iter().map(|e| obs_of(e.pos)).collect();
        let v = actor
            .act_greedy(&ObsBatch {
                rgb: &blank,
                target: &targets,
            })
            .unwrap()
            .value;
        for (i, env) in envs.iter_mut().enumerate() {
            if !env.chunk.is_empty() {
                close(env, v[i], &mut chunks);
            }
        }
        // Targets as the replay server computes them at insert.
        let mut rows = vec![];
        for c in &chunks {
            let mut out = [StepTargets::default(); CHUNK_LEN];
            let n = chunk_targets(c, &algo, 1.0, &mut out).unwrap();
            for (s, t) in c.steps[..n].iter().zip(&out[..n]) {
                rows.push(Row {
                    target: s.target,
                    policy_raw: s.policy_translation_raw,
                    policy_bend: s.policy_bend,
                    behaviour_logp: s.policy_logp,
                    behaviour_logp_bend: s.policy_logp_bend,
                    human_bend: BEND_NONE,
                    adv_rl: t.adv_rl,
                    ret: t.ret,
                    v_target: t.v_target,
                    reward_rpa: t.reward_rpa,
                    is_weight: 1.0,
                    behaviour_value: s.value,
                    ..Default::default()
                });
            }
        }
        for _ in 0..EPOCHS {
            for mb in rows.chunks(MINIBATCH) {
                let mut cols = Columns::with_capacity(mb.len());
                for r in mb {
                    cols.push(Row {
                        lag: learner.version() - version,
                        ..*r
                    })
                    .unwrap();
                }
                let obs = Tensor::zeros(
                    [mb.len() as i64, cfg.obs_side as i64, cfg.obs_side as i64, 3],
                    (Kind::Uint8, Device::Cpu),
                );
                let (b, info) = cols.into_batch(obs, Device::Cpu).unwrap();
                let r = learner.update(&b, &info, PRIO).unwrap();
                assert!(!r.skipped);
            }
        }
    }
    actor
        .load_weights(&learner.weights_bytes().unwrap())
        .unwrap();
    Outcome {
        greedy_steps: greedy_steps_to_goal(&actor, &blank[..cfg.obs_bytes()]),
        late_success: reached as f64 / ended.max(1) as f64,
    }
}

#[test]
fn gae_returns_teach_a_chain_that_one_step_td_does_not_learn_in_the_same_budget() {
    let gae = train(0.95, 5);
    let td = train(0.0, 1);
    eprintln!(
        "chain: GAE(0.95) greedy {:?}, late success {:.3}; TD(0) greedy {:?}, late success {:.3}",
        gae.greedy_steps, gae.late_success, td.greedy_steps, td.late_success
    );
    // The greedy policy walks the chain in the minimum 6 steps (the last one a translation), and
    // the sampled policy of the last iterations reaches the goal in most episodes.
    assert_eq!(gae.greedy_steps, Some(GOAL));
    assert!(gae.late_success > 0.8, "{}", gae.late_success);
    // One-step TD with the same data budget has not solved it: its greedy policy does not walk
    // the chain optimally and its sampled policy reaches the goal less often.
    assert_ne!(td.greedy_steps, Some(GOAL));
    assert!(
        td.late_success < gae.late_success,
        "TD {} vs GAE {}",
        td.late_success,
        gae.late_success
    );
}
