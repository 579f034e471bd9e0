//! The learner's transport links against the real replay service over shared memory, in one
//! process (three iceoryx2 nodes: replay, learner, and an actor-side weights subscriber).

use std::sync::Arc;
use std::time::{Duration, Instant};

use hippo_learner::CheckpointConfig;
use hippo_learner::Learner;
use hippo_learner::LearnerConfig;
use hippo_learner::LearnerMetrics;
use hippo_learner::{StopReason, Trainer};
use hippo_learner::{TransportReplay, TransportWeights};
use hippo_model::{ModelConfig, Policy, set_threads};
use hippo_proto::config::{AlgoConfig, RunConfig};
use hippo_proto::transport::boxed_zeroed;
use hippo_proto::transport::{Transport, TransportMetrics, TransportOptions};
use hippo_proto::{CHUNK_LEN, Chunk, ChunkHeader, PROTOCOL_VERSION, flags};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn transport(run: &RunConfig, name: &str) -> Transport {
    let opts = TransportOptions {
        send_deadline_ms: 1000,
        ..Default::default()
    };
    Transport::new(run, name, opts, TransportMetrics::unregistered().unwrap()).unwrap()
}

fn chunk(k: u64, rng: &mut ChaCha8Rng) -> Box<Chunk> {
    let mut c = boxed_zeroed::<Chunk>();
    for (i, s) in c.steps.iter_mut().enumerate() {
        rng.fill(&mut s.rgb[..]);
        s.policy_logp = -3.0;
        s.policy_logp_bend = -1.0;
        s.policy_bend = (i % 5) as u8;
        s.human_bend = 4;
        s.exec_bend = s.policy_bend;
        s.reward = rng.random_range(-0.5..1.0);
        s.value = rng.random_range(-0.5..0.5);
        s.value_agent = s.value;
        if i % 4 == 1 {
            s.flags = flags::INTERVENTION | flags::RPA_ONSET;
            s.human_translation = [0.2, -0.1, 0.4];
        }
    }
    c.header = ChunkHeader {
        protocol: PROTOCOL_VERSION,
        actor_id: 3,
        env_id: 0,
        len: CHUNK_LEN as u32,
        episode_id: k,
        first_step: 0,
        policy_version: 0,
        seq: k,
        incarnation: 9,
    };
    c
}

#[test]
fn trains_over_shared_memory_and_actors_receive_the_weights() {
    set_threads(1);
    let run = RunConfig::for_run(format!("lrn-tr-{}", std::process::id()));
    let d_guard = hippo_testkit::tempdir("learner-transport");
    let d = d_guard.path();
    let algo = AlgoConfig::default();

    let rcfg = hippo_replay::ReplayConfig {
        capacity_transitions: 512,
        min_size_to_sample: 64,
        samples_per_insert: 0.0,
        sample_timeout_s: 0.2,
        metrics_port: 0,
        ..Default::default()
    };
    let server = Arc::new(hippo_replay::ReplayServer::with_store(rcfg, algo.clone()).unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for k in 0..8 {
        server.insert(&chunk(k, &mut rng)).unwrap();
    }
    let service = hippo_replay::Service::start(server.clone(), transport(&run, "replay")).unwrap();

    let model = ModelConfig {
        obs_side: 128,
        conv_channels: [4, 8, 8],
        feature_dim: 16,
        hidden_dim: 32,
        log_std_init: -0.5,
        bend_none_prior: 0.2,
    };
    let learner_cfg = LearnerConfig {
        model: model.clone(),
        batch_size: 32,
        max_updates: 3,
        sample_timeout_s: 2.0,
        checkpoint_every: 0,
        checkpoint_path: d.join("ck.hck"),
        log_path: d.join("train.jsonl"),
        ..Default::default()
    };
    let tl = transport(&run, "learner");
    let actor_side = transport(&run, "actor");
    let mut weights_sub = actor_side.weights_subscriber().unwrap();
    let l = Learner::new(
        &model,
        tch::Device::Cpu,
        0,
        learner_cfg.adam_config(),
        learner_cfg.loss_config(&algo),
        0.5,
    )
    .unwrap();
    let len = l.weights_bytes().unwrap().len();
    let replay = TransportReplay::new(&tl, Duration::from_secs(2)).unwrap();
    let weights = TransportWeights::new(&tl, len).unwrap();
    let m = LearnerMetrics::register(&prometheus::Registry::new()).unwrap();
    let mut t = Trainer::new(
        l,
        replay,
        weights,
        CheckpointConfig {
            algo,
            learner: learner_cfg,
        },
        m,
    )
    .unwrap();
    let (reason, s) = t.run(|| false).unwrap();
    assert_eq!(
        (reason, s.updates, s.no_answer, s.rate_limited),
        (StopReason::MaxUpdates, 3, 0, 0)
    );

    // Priorities travel asynchronously: wait for the replay to have applied all of them.
    let end = Instant::now() + Duration::from_secs(10);
    while server.counts().priority_updates_applied < 96 && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(10));
    }
    let c = server.counts();
    assert_eq!(
        (
            c.batches_ok,
            c.sampled_transitions,
            c.priority_updates_applied
        ),
        (3, 96, 96)
    );
    assert_eq!(c.priority_updates_stale, 0);

    // The actor side gets the newest weights (version 3) and can build the policy from them.
    let w = weights_sub
        .wait_latest(Duration::from_secs(5))
        .unwrap()
        .expect("weights");
    assert_eq!(w.version(), 3);
    assert_eq!(w.bytes(), &t.learner.weights_bytes().unwrap()[..]);
    let p = Policy::from_weights(w.bytes(), tch::Device::Cpu, 0).unwrap();
    assert_eq!(p.net().config(), &model);
    drop(w);

    service.stop().unwrap();
    drop(t);
    drop(weights_sub);
    drop(actor_side);
    drop(tl);
    let left = hippo_proto::transport::leftovers(&run.run_id);
    assert!(left.is_empty(), "left behind: {left:?}");
}
