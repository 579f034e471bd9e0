//! The training loop against a scripted fake replay and against the real replay server
//! (`hippo_replay::ReplayServer`, in process): waits and timeouts are counted and never hang,
//! priorities go back keyed by transition, weights go out with increasing versions, checkpoints
//! and the JSON-lines log are written.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use hippo_learner::CheckpointConfig;
use hippo_learner::Learner;
use hippo_learner::LearnerConfig;
use hippo_learner::LearnerMetrics;
use hippo_learner::{Answer, LinkError, RecordingWeights, ReplayLink};
use hippo_learner::{StopReason, TrainError, Trainer};
use hippo_model::{ModelConfig, ObsBatch, Policy, set_threads};
use hippo_proto::TARGET_DIM;
use hippo_proto::config::AlgoConfig;
use hippo_proto::transport::boxed_zeroed;
use hippo_proto::{
    CHUNK_LEN, Chunk, LimitCause, OBS_BYTES, PROTOCOL_VERSION, PriorityItem, SampleRequest,
    SampledTransition, TransitionKey, flags,
};
use in_process::InProcessReplay;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod in_process;

/// 128x128 inputs (the wire size) with a small network.
fn small_model() -> ModelConfig {
    ModelConfig {
        obs_side: 128,
        conv_channels: [4, 8, 8],
        feature_dim: 16,
        hidden_dim: 32,
        log_std_init: -0.5,
        bend_none_prior: 0.2,
    }
}

/// A fresh folder, removed with the returned guard.
fn dir(name: &str) -> tempfile::TempDir {
    hippo_testkit::tempdir(&format!("learner-trainer-{name}"))
}

fn config(d: &std::path::Path, algo: AlgoConfig) -> CheckpointConfig {
    let learner = LearnerConfig {
        model: small_model(),
        batch_size: 16,
        checkpoint_every: 2,
        checkpoint_path: d.join("ck.hck"),
        log_path: d.join("train.jsonl"),
        sample_timeout_s: 0.5,
        metrics_port: 0,
        ..Default::default()
    };
    CheckpointConfig { algo, learner }
}

fn trainer<R: ReplayLink>(c: &CheckpointConfig, replay: R) -> Trainer<R, RecordingWeights> {
    set_threads(1);
    let l = Learner::new(
        &c.learner.model,
        tch::Device::Cpu,
        0,
        c.learner.adam_config(),
        c.learner.loss_config(&c.algo),
        c.learner.max_grad_norm,
    )
    .unwrap();
    let m = LearnerMetrics::register(&prometheus::Registry::new()).unwrap();
    Trainer::new(l, replay, RecordingWeights::default(), c.clone(), m).unwrap()
}

enum Step {
    NoAnswer,
    RateLimited,
    /// A refusal with the replay's cause.
    Limited(LimitCause),
    Batch,
    BadRequest,
}

/// Answers from a script; records requests and priorities.
struct Scripted {
    script: VecDeque<Step>,
    items: Vec<SampledTransition>,
    requests: Vec<SampleRequest>,
    priorities: Vec<Vec<PriorityItem>>,
    delay: Duration,
    batches_served: u64,
}

impl Scripted {
    fn new(script: Vec<Step>) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let items = (0..16)
            .map(|i| {
                let mut t = *boxed_zeroed::<SampledTransition>();
                rng.fill(&mut t.step.rgb[..]);
                t.key = TransitionKey {
                    slot: 100 + i,
                    generation: 7,
                };
                t.step.policy_bend = (i % 5) as u8;
                t.step.policy_logp = -4.0;
                t.step.policy_logp_bend = -1.6;
                t.step.value_agent = 0.2;
                t.adv_rl = 0.1 * i as f32 - 0.5;
                if i % 4 == 0 {
                    t.step.flags = flags::INTERVENTION;
                    // Items 8 and 12 have A^RL = 0.3, 0.7 > 0: a gap that still subtracted A^RL
                    // (the paper's form) would fall below max(0, A^H) = 1.5 there.
                    t.adv_h = 1.5;
                } else if i % 4 == 1 {
                    t.step.flags = flags::SAFETY_OVERRIDE;
                }
                t.reward_rpa = 0.25;
                t.v_target = 0.3;
                t.ret = 0.3;
                t.is_weight = 1.0;
                t
            })
            .collect();
        Scripted {
            script: script.into(),
            items,
            requests: vec![],
            priorities: vec![],
            delay: Duration::ZERO,
            batches_served: 0,
        }
    }
}

impl ReplayLink for Scripted {
    fn sample(&mut self, req: &SampleRequest, _t: Duration) -> Result<Answer<'_>, LinkError> {
        self.requests.push(*req);
        std::thread::sleep(self.delay);
        match self.script.pop_front().unwrap_or(Step::NoAnswer) {
            Step::NoAnswer => Ok(Answer::NoAnswer),
            Step::RateLimited => Ok(Answer::RateLimited {
                cause: LimitCause::Unknown,
                replay_size: 0,
            }),
            Step::Limited(cause) => Ok(Answer::RateLimited {
                cause,
                replay_size: 3,
            }),
            Step::BadRequest => Ok(Answer::BadRequest),
            Step::Batch => {
                self.batches_served += 1;
                for it in &mut self.items {
                    it.policy_version = req.learner_version;
                }
                Ok(Answer::Batch {
                    items: &self.items[..req.batch as usize],
                    replay_size: self.items.len() as u64,
                })
            }
        }
    }

    fn send_priorities(&mut self, items: &[PriorityItem]) -> Result<(), LinkError> {
        self.priorities.push(items.to_vec());
        Ok(())
    }
}

#[test]
fn the_loop_counts_waits_and_sends_priorities_weights_checkpoints_and_log_lines() {
    let d_guard = dir("loop");
    let d = d_guard.path();
    let mut c = config(d, AlgoConfig::default());
    c.learner.max_updates = 3;
    let script = vec![
        Step::NoAnswer,
        Step::RateLimited,
        Step::Batch,
        Step::Batch,
        Step::RateLimited,
        Step::Batch,
    ];
    let mut t = trainer(&c, Scripted::new(script));
    let (reason, s) = t.run(|| false).unwrap();
    assert_eq!(reason, StopReason::MaxUpdates);
    assert_eq!(
        (s.updates, s.rate_limited, s.no_answer, s.link_errors),
        (3, 2, 1, 0)
    );
    // Weights: once at start, then after every update, versions 0, 1, 2, 3.
    let versions: Vec<u64> = t.weights.published.iter().map(|(v, _)| *v).collect();
    assert_eq!(versions, vec![0, 1, 2, 3]);
    assert_eq!(s.weights_published, 4);
    // Requests carry the version being trained and increasing ids; beta_IS is annealed.
    let r = &t.replay.requests;
    assert_eq!(
        r.iter().map(|q| q.learner_version).collect::<Vec<_>>(),
        vec![0, 0, 0, 1, 2, 2]
    );
    assert!(r.windows(2).all(|w| w[1].request_id > w[0].request_id));
    assert!(
        r.iter()
            .all(|q| q.batch == 16 && q.protocol == PROTOCOL_VERSION)
    );
    assert!(r[0].beta_is == c.learner.beta_is_start && r[5].beta_is > r[0].beta_is);
    // One priority message per update, keyed by the batch's transitions, all rho >= eps > 0,
    // and the human items carry at least beta * max(0, A^H).
    assert_eq!(t.replay.priorities.len(), 3);
    for p in &t.replay.priorities {
        let keys: Vec<TransitionKey> = p.iter().map(|i| i.key).collect();
        let want: Vec<TransitionKey> = t.replay.items.iter().map(|i| i.key).collect();
        assert_eq!(keys, want);
        for (it, src) in p.iter().zip(&t.replay.items) {
            assert!(it.priority >= c.algo.per_epsilon);
            if src.step.intervened() {
                let gap = hippo_replay_client::human_gap(src.adv_h, true);
                assert_eq!(gap, 1.5);
                assert!(it.priority >= c.algo.per_gap_beta * gap + c.algo.per_epsilon - 1e-6);
            }
        }
    }
    // Checkpoints at update 2 and at exit; the file resumes to version 3.
    assert_eq!(s.checkpoints, 2);
    let ck = hippo_learner::load_checkpoint(&c.learner.checkpoint_path).unwrap();
    assert_eq!(ck.counters.updates, 3);
    assert_eq!(ck.counters.samples, 48);
    assert_eq!(ck.counters.human_samples, 12);
    // The log: one JSON object per update with the reported figures.
    let log = std::fs::read_to_string(&c.learner.log_path).unwrap();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    for (i, l) in lines.iter().enumerate() {
        assert_eq!(l["update"], i as u64 + 1);
        assert_eq!(l["version"], i as u64 + 1);
        // 16 sampled rows plus `learner.demo_rows` (32) drawn from the demonstration memory,
        // which holds the 4 human items from the first batch on; the fractions, the counters
        // and the priorities above are of the sampled rows only.
        assert_eq!(l["batch"], 16 + 32);
        assert_eq!(l["demo_steps"], 32);
        assert_eq!(l["human_fraction"], 0.25);
        // Every item has r' = 0.25.
        assert_eq!(l["reward_rpa_mean"], 0.25);
        // Agent items i = 1..16 without i % 4 == 0: 12; bend 4 at i = 4, 9, 14, of which 4 is
        // human and 9 (i % 4 == 1) overridden: 1 of 12 translated.
        let f = l["translation_acted_fraction"].as_f64().unwrap();
        assert!((f - 1.0 / 12.0).abs() < 1e-9, "{f}");
        // Human items 0, 4, 8, 12, each with A^H = 1.5.
        assert_eq!(l["human_gap_mean"], 1.5);
        for k in [
            "loss",
            "ppo_objective",
            "value_loss",
            "entropy",
            "bcs_similarity",
            "kl_imitation",
            "approx_kl",
            "clip_fraction",
            "explained_variance",
            "value_agent_loss",
            "explained_variance_agent",
            "translation_acted_fraction",
            "bc_bend_agreement",
            "bc_translation_cosine",
            "omega_sum",
            "human_gap_mean",
            "return_abs_mean",
            "reward_rpa_mean",
            "grad_norm",
            "lag_mean",
            "samples_per_s",
            "updates_per_s",
        ] {
            assert!(l[k].as_f64().is_some_and(f64::is_finite), "{k} in {l}");
        }
    }
    // Metrics agree with the summary.
    assert_eq!(t.metrics.updates.get(), 3);
    assert_eq!(
        t.metrics
            .sample_failures
            .with_label_values(&["rate_limited"])
            .get(),
        2
    );
    assert_eq!(
        t.metrics
            .sample_failures
            .with_label_values(&["no_answer"])
            .get(),
        1
    );
    assert_eq!(t.metrics.policy_version.get(), 3);
    assert_eq!(t.metrics.lag.get_sample_count(), 48);
}

#[test]
fn a_stop_request_ends_the_loop_with_a_checkpoint() {
    let d_guard = dir("stop");
    let d = d_guard.path();
    let c = config(d, AlgoConfig::default());
    let mut t = trainer(&c, Scripted::new((0..10).map(|_| Step::Batch).collect()));
    let mut calls = 0;
    let (reason, s) = t
        .run(|| {
            calls += 1;
            calls > 3
        })
        .unwrap();
    assert_eq!(reason, StopReason::Requested);
    assert_eq!(s.updates, 3);
    assert_eq!(
        hippo_learner::load_checkpoint(&c.learner.checkpoint_path)
            .unwrap()
            .counters
            .updates,
        3
    );
}

#[test]
fn a_silent_replay_is_a_clear_error_not_a_hang() {
    let d_guard = dir("silent");
    let d = d_guard.path();
    let mut c = config(d, AlgoConfig::default());
    c.learner.give_up_after_s = 0.3;
    let mut replay = Scripted::new(vec![]);
    replay.delay = Duration::from_millis(50);
    let mut t = trainer(&c, replay);
    let start = Instant::now();
    match t.run(|| false) {
        Err(TrainError::ReplaySilent { waited_s, detail }) => {
            assert!(waited_s >= 0.3 && start.elapsed() < Duration::from_secs(5));
            assert!(detail.contains("requests without an answer"), "{detail}");
        }
        other => panic!("expected ReplaySilent, got {other:?}"),
    }
    let mut t = trainer(&c, Scripted::new(vec![Step::BadRequest]));
    assert!(matches!(t.run(|| false), Err(TrainError::BadRequest)));
}

/// Chunks acted by `policy` on random images, a quarter of the steps under a takeover.
fn chunks(policy: &mut Policy, n: usize, seed: u64) -> Vec<Box<Chunk>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    for k in 0..n {
        let mut c = boxed_zeroed::<Chunk>();
        let rgb: Vec<u8> = (0..CHUNK_LEN * OBS_BYTES).map(|_| rng.random()).collect();
        let target: Vec<[f32; TARGET_DIM]> = (0..CHUNK_LEN)
            .map(|_| std::array::from_fn(|_| rng.random_range(-1.0..1.0)))
            .collect();
        let a = policy
            .act(&ObsBatch {
                rgb: &rgb,
                target: &target,
            })
            .unwrap();
        for i in 0..CHUNK_LEN {
            let s = &mut c.steps[i];
            s.rgb
                .copy_from_slice(&rgb[i * OBS_BYTES..(i + 1) * OBS_BYTES]);
            s.target = target[i];
            s.policy_translation_raw = a.raw[i];
            s.policy_bend = a.bend[i];
            s.policy_logp = a.logp[i];
            s.policy_logp_bend = a.logp_bend[i];
            s.value = a.value[i];
            s.value_agent = a.value_agent[i];
            s.reward = rng.random_range(-0.5..1.0);
            let human = (4..8).contains(&i);
            if human {
                s.flags = flags::INTERVENTION | if i == 4 { flags::RPA_ONSET } else { 0 };
                // Steps 4, 5 translate; 6, 7 bend (the human translation is then zero).
                if i < 6 {
                    s.human_translation = [0.5, 0.0, -0.5];
                    s.human_bend = 4;
                } else {
                    s.human_bend = 2;
                }
                s.exec_translation = s.human_translation;
                s.exec_bend = s.human_bend;
            } else {
                s.human_bend = 4;
                s.exec_translation = a.action[i];
                s.exec_bend = a.bend[i];
            }
        }
        c.header = hippo_proto::ChunkHeader {
            protocol: PROTOCOL_VERSION,
            actor_id: 1,
            env_id: (k % 4) as u32,
            len: CHUNK_LEN as u32,
            episode_id: k as u64,
            first_step: 0,
            policy_version: 0,
            seq: k as u64,
            incarnation: 42,
        };
        c.bootstrap_value = 0.1;
        out.push(c);
    }
    out
}

fn replay_server(algo: &AlgoConfig) -> Arc<hippo_replay::ReplayServer> {
    let cfg = hippo_replay::ReplayConfig {
        capacity_transitions: 1024,
        min_size_to_sample: 256,
        samples_per_insert: 0.0,
        sample_timeout_s: 0.1,
        metrics_port: 0,
        ..Default::default()
    };
    Arc::new(hippo_replay::ReplayServer::with_store(cfg, algo.clone()).unwrap())
}

#[test]
fn trains_against_the_real_replay_server() {
    let d_guard = dir("replay");
    let d = d_guard.path();
    let algo = AlgoConfig::default();
    let mut c = config(d, algo.clone());
    c.learner.max_updates = 4;
    let server = replay_server(&algo);
    let mut actor = Policy::new(&small_model(), tch::Device::Cpu, 0, 3).unwrap();
    for ch in chunks(&mut actor, 20, 1) {
        server.insert(&ch).unwrap();
    }
    assert_eq!(server.len(), 320);
    let mut t = trainer(&c, InProcessReplay::new(server.clone()));
    let (reason, s) = t.run(|| false).unwrap();
    assert_eq!((reason, s.updates), (StopReason::MaxUpdates, 4));
    let counts = server.counts();
    assert_eq!(counts.batches_ok, 4);
    assert_eq!(counts.sampled_transitions, 64);
    assert_eq!(counts.priority_updates_applied, 64);
    assert_eq!(counts.priority_updates_stale, 0);
    assert!(counts.rejected.is_empty(), "{:?}", counts.rejected);
    // Data acted at version 0, trained at versions 0..3: lags 0..3 were seen.
    assert_eq!(t.metrics.lag.get_sample_count(), 64);
    assert_eq!(t.learner.counters.samples, 64);
    assert!(t.learner.counters.human_samples > 0 && t.learner.counters.human_samples < 64);
}

#[test]
fn lag_eviction_starves_the_learner_into_a_clear_error() {
    // max_policy_lag 2: once the learner reaches version 3 the replay evicts everything acted
    // at version 0, answers RateLimited, and the learner gives up after give_up_after_s.
    let d_guard = dir("lag");
    let d = d_guard.path();
    let algo = AlgoConfig {
        max_policy_lag: 2,
        ..AlgoConfig::default()
    };
    let mut c = config(d, algo.clone());
    c.learner.give_up_after_s = 0.5;
    let server = replay_server(&algo);
    let mut actor = Policy::new(&small_model(), tch::Device::Cpu, 0, 3).unwrap();
    for ch in chunks(&mut actor, 20, 2) {
        server.insert(&ch).unwrap();
    }
    let mut t = trainer(&c, InProcessReplay::new(server.clone()));
    match t.run(|| false) {
        Err(TrainError::ReplaySilent { detail, .. }) => {
            assert!(detail.contains("rate-limited"), "{detail}")
        }
        other => panic!("expected ReplaySilent, got {other:?}"),
    }
    assert_eq!(t.learner.counters.updates, 3);
    let counts = server.counts();
    assert_eq!(counts.evicted_lag, 320);
    assert!(counts.batches_rate_limited >= 1);
    assert!(
        t.metrics
            .sample_failures
            .with_label_values(&["rate_limited"])
            .get()
            >= 1
    );
}

#[test]
fn versions_never_repeat_across_learner_incarnations() {
    // Reservations of 100 versions, max_policy_lag 8 (the default).
    assert_eq!(hippo_learner::VERSION_RESERVATION, 100);
    let d_guard = dir("versions");
    let d = d_guard.path();
    let mut c = config(d, AlgoConfig::default());
    c.learner.checkpoint_every = 0;
    c.learner.max_updates = 3;
    let published = |t: &Trainer<Scripted, RecordingWeights>| -> Vec<u64> {
        t.weights.published.iter().map(|(v, _)| *v).collect()
    };
    // The first incarnation publishes 0..=3; the ledger reserved 0..=100 before version 0 went
    // out.
    let mut first = trainer(&c, Scripted::new((0..3).map(|_| Step::Batch).collect()));
    first.run(|| false).unwrap();
    assert_eq!(published(&first), vec![0, 1, 2, 3]);
    drop(first);
    let ledger = d.join("ck.versions");
    assert_eq!(std::fs::read_to_string(&ledger).unwrap(), "100\n");
    // Killed before it wrote a checkpoint: the restarted learner starts afresh, at 0 updates,
    // but its versions continue above everything the first may have published, past the lag
    // limit: 100 + 8 + 1 = 109. Then one per update; 109 > 100 reserves up to 209.
    for p in [
        c.learner.checkpoint_path.clone(),
        hippo_learner::previous_checkpoint_path(&c.learner.checkpoint_path),
    ] {
        let _ = std::fs::remove_file(p);
    }
    c.learner.max_updates = 2;
    let mut second = trainer(&c, Scripted::new((0..2).map(|_| Step::Batch).collect()));
    second.run(|| false).unwrap();
    assert_eq!(published(&second), vec![109, 110, 111]);
    // Lags count from those versions: the requests carry them.
    let asked: Vec<u64> = second
        .replay
        .requests
        .iter()
        .map(|r| r.learner_version)
        .collect();
    assert_eq!(asked, vec![109, 110]);
    assert_eq!(second.learner.counters.updates, 2);
    drop(second);
    assert_eq!(std::fs::read_to_string(&ledger).unwrap(), "209\n");
    // Resumed from its checkpoint (version 111): above 209 + 8 = 217, never 112 again.
    let ck = hippo_learner::load_checkpoint(&c.learner.checkpoint_path).unwrap();
    assert_eq!((ck.counters.updates, ck.counters.version_offset), (2, 109));
    let resumed = ck
        .restore(
            tch::Device::Cpu,
            c.learner.adam_config(),
            c.learner.loss_config(&c.algo),
            c.learner.max_grad_norm,
        )
        .unwrap();
    assert_eq!(resumed.version(), 111);
    c.learner.max_updates = 3;
    let m = LearnerMetrics::register(&prometheus::Registry::new()).unwrap();
    let replay = Scripted::new(vec![Step::Batch]);
    let mut third =
        Trainer::new(resumed, replay, RecordingWeights::default(), c.clone(), m).unwrap();
    third.run(|| false).unwrap();
    assert_eq!(published(&third), vec![218, 219]);
    assert_eq!(third.learner.counters.updates, 3);
}

#[test]
fn a_starved_learner_names_the_cause_in_its_gauges_and_next_log_line() {
    let d_guard = dir("starved");
    let d = d_guard.path();
    let mut c = config(d, AlgoConfig::default());
    c.learner.max_updates = 2;
    // Each answer takes 20 ms, so the wait after the first batch passes 10 ms at its first
    // refusal.
    c.learner.starved_after_s = 0.01;
    let script = vec![
        Step::Batch,
        Step::Limited(LimitCause::SampleRatio),
        Step::Limited(LimitCause::TooOldChunks),
        Step::Batch,
    ];
    let mut replay = Scripted::new(script);
    replay.delay = Duration::from_millis(20);
    let mut t = trainer(&c, replay);
    t.run(|| false).unwrap();
    let log = std::fs::read_to_string(&c.learner.log_path).unwrap();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    // The first batch came at once; the second after two refusals, the last for too-old chunks.
    assert!(lines[0].get("starved_by").is_none(), "{}", lines[0]);
    assert_eq!(lines[0]["starved_s"], 0.0);
    assert_eq!(lines[1]["starved_by"], "too_old_chunks");
    assert!(
        lines[1]["starved_s"].as_f64().unwrap() >= 0.04,
        "{}",
        lines[1]
    );
    // The gauges went back to 0 with the batch.
    assert_eq!(t.metrics.starved_seconds.get(), 0.0);
    for name in hippo_learner::Starvation::NAMES {
        assert_eq!(
            t.metrics.starved.with_label_values(&[name]).get(),
            0,
            "{name}"
        );
    }
    let why = hippo_learner::Starvation::Limited {
        cause: LimitCause::TooOldChunks,
        replay_size: 3,
    };
    assert!(
        why.explain().contains("algo.max_policy_lag"),
        "{}",
        why.explain()
    );
}

/// The in-process replay, fed one more chunk acted at version 0 before each request once the
/// learner has published version 3: as an actor still acting with old weights would.
struct Feeding {
    inner: InProcessReplay,
    server: Arc<hippo_replay::ReplayServer>,
    old: Vec<Box<Chunk>>,
}

impl ReplayLink for Feeding {
    fn sample(&mut self, req: &SampleRequest, t: Duration) -> Result<Answer<'_>, LinkError> {
        if req.learner_version >= 3
            && let Some(c) = self.old.pop()
        {
            let _ = self.server.insert(&c);
        }
        self.inner.sample(req, t)
    }

    fn send_priorities(&mut self, items: &[PriorityItem]) -> Result<(), LinkError> {
        self.inner.send_priorities(items)
    }
}

#[test]
fn a_starved_learner_says_which_replay_counter_stops_it() {
    // max_policy_lag 2: at version 3 the replay evicts everything acted at version 0.
    let algo = AlgoConfig {
        max_policy_lag: 2,
        ..AlgoConfig::default()
    };
    for feed in [false, true] {
        let d_guard = dir("starved-real");
        let d = d_guard.path();
        let mut c = config(d, algo.clone());
        c.learner.give_up_after_s = 0.5;
        // Below the replay's own wait (0.1 s): the first refusal is a starvation.
        c.learner.starved_after_s = 0.05;
        let server = replay_server(&algo);
        let mut actor = Policy::new(&small_model(), tch::Device::Cpu, 0, 3).unwrap();
        let mut all = chunks(&mut actor, 40, 3);
        let old = all.split_off(20);
        for ch in &all {
            server.insert(ch).unwrap();
        }
        let inner = InProcessReplay::new(server.clone());
        let detail = if feed {
            let link = Feeding {
                inner,
                server: server.clone(),
                old,
            };
            let mut t = trainer(&c, link);
            let e = t.run(|| false);
            assert_eq!(
                t.metrics
                    .starved
                    .with_label_values(&["too_old_chunks"])
                    .get(),
                1
            );
            assert!(t.metrics.starved_seconds.get() > 0.0);
            e
        } else {
            let mut t = trainer(&c, inner);
            let e = t.run(|| false);
            assert_eq!(
                t.metrics.starved.with_label_values(&["lag_evicted"]).get(),
                1
            );
            assert_eq!(
                t.metrics
                    .starved
                    .with_label_values(&["too_old_chunks"])
                    .get(),
                0
            );
            e
        };
        let detail = match detail {
            Err(TrainError::ReplaySilent { detail, .. }) => detail,
            other => panic!("expected ReplaySilent, got {other:?}"),
        };
        let counts = server.counts();
        if feed {
            // Chunks kept coming and were dropped as too old: that is what stops the learner.
            assert!(counts.too_old_chunks >= 1, "{counts:?}");
            assert!(detail.contains("too old"), "{detail}");
            assert!(detail.contains("lag_at_insert"), "{detail}");
        } else {
            assert_eq!(counts.too_old_chunks, 0);
            assert_eq!(counts.evicted_lag, 320);
            assert!(detail.contains("lag eviction emptied"), "{detail}");
        }
    }
}
