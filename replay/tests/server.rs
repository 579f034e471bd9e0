//! The server core in-process: eviction, de-duplication, refusals, rate limiting, memory budget.

use std::sync::Arc;
use std::time::{Duration, Instant};

use hippo_proto::config::AlgoConfig;
use hippo_proto::transport::boxed_zeroed;
use hippo_proto::{
    BatchStatus, LimitCause, MAX_BATCH, PROTOCOL_VERSION, PriorityItem, PriorityUpdate,
    SampleRequest, SampledBatch, TransitionKey, flags,
};
use hippo_replay::testkit::{ChunkId, chunk};
use hippo_replay::{InsertError, Inserted, StartError};
use hippo_replay::{ReplayConfig, ReplayServer};

fn cfg(capacity: usize) -> ReplayConfig {
    ReplayConfig {
        capacity_transitions: capacity,
        min_size_to_sample: 1,
        samples_per_insert: 0.0,
        sample_timeout_s: 0.0,
        insert_timeout_s: 0.0,
        metrics_port: 0,
        ..ReplayConfig::default()
    }
}

fn id(actor_id: u32, seq: u64) -> ChunkId {
    ChunkId {
        actor_id,
        incarnation: 1000 + actor_id as u64,
        seq,
    }
}

fn req(batch: u32, learner_version: u64) -> SampleRequest {
    SampleRequest {
        protocol: PROTOCOL_VERSION,
        batch,
        request_id: 1,
        learner_version,
        beta_is: 0.5,
        _reserved: 0,
    }
}

fn live_keys(s: &ReplayServer) -> Vec<TransitionKey> {
    let cap = s.config().capacity_transitions as u64;
    let mut keys = Vec::new();
    s.for_each_live(|m, _| {
        keys.push(TransitionKey {
            slot: m.generation % cap,
            generation: m.generation,
        })
    });
    keys
}

fn update(keys: &[TransitionKey], rho: f32) -> Box<PriorityUpdate> {
    let mut u = boxed_zeroed::<PriorityUpdate>();
    u.protocol = PROTOCOL_VERSION;
    u.len = keys.len() as u32;
    for (i, k) in keys.iter().enumerate() {
        u.items[i] = PriorityItem {
            key: *k,
            priority: rho,
            _reserved: 0,
        };
    }
    u
}

#[test]
fn fifo_eviction_at_capacity_and_stale_keys() {
    let s = ReplayServer::with_store(cfg(32), AlgoConfig::default()).unwrap();
    for seq in 0..2 {
        s.insert(&chunk(id(1, seq), 16, 0)).unwrap();
    }
    let old = live_keys(&s);
    assert_eq!(old.len(), 32);
    let r = s.insert(&chunk(id(1, 2), 16, 0)).unwrap();
    assert_eq!(
        r,
        Inserted::Stored {
            transitions: 16,
            fifo_evicted: 16,
            limiter_timed_out: false
        }
    );
    assert_eq!(s.len(), 32);
    // The oldest chunk (seq 0) is gone, seqs 1 and 2 remain, oldest first.
    let mut seqs = Vec::new();
    s.for_each_live(|m, _| seqs.push(m.seq));
    assert_eq!(seqs, [vec![1u64; 16], vec![2u64; 16]].concat());
    // Updates for the evicted chunk's keys are stale; for the survivors they apply.
    let rep = s.update_priorities(&update(&old, 2.0)).unwrap();
    assert_eq!((rep.applied, rep.stale), (16, 16));
    let c = s.counts();
    assert_eq!(
        (
            c.evicted_fifo,
            c.stored_transitions,
            c.priority_updates_stale
        ),
        (16, 48, 16)
    );
}

#[test]
fn lag_eviction_on_request_and_at_insert() {
    let algo = AlgoConfig {
        max_policy_lag: 2,
        ..AlgoConfig::default()
    };
    let s = ReplayServer::with_store(cfg(64), algo).unwrap();
    for v in 0..5u64 {
        s.insert(&chunk(id(1, v), 4, v)).unwrap();
    }
    assert_eq!(s.len(), 20);
    // Learner at version 4, max lag 2: versions 0 and 1 (lag 4 and 3) go, 2..=4 stay.
    let mut b = boxed_zeroed::<SampledBatch>();
    assert_eq!(s.sample(&req(64, 4), &mut b), BatchStatus::Ok);
    assert_eq!(s.len(), 12);
    assert!(b.valid_items().iter().all(|t| t.policy_version >= 2));
    assert_eq!(b.header.replay_size, 12);
    // Arriving already too old: counted, not stored.
    assert_eq!(
        s.insert(&chunk(id(1, 5), 4, 1)).unwrap(),
        Inserted::TooOld { transitions: 4 }
    );
    // Lag exactly max_policy_lag is still fine.
    assert!(matches!(
        s.insert(&chunk(id(1, 6), 4, 2)).unwrap(),
        Inserted::Stored { .. }
    ));
    let c = s.counts();
    assert_eq!(
        (c.evicted_lag, c.evicted_lag_at_insert, s.len()),
        (8, 4, 16)
    );
    // The lag histogram saw 64 samples with lags 0..=2.
    let text = s.metrics().render();
    assert!(text.contains("hippo_replay_policy_lag_count 64"), "{text}");
    assert!(
        text.contains("hippo_replay_policy_lag_bucket{le=\"2\"} 64"),
        "{text}"
    );
    assert!(
        text.contains("hippo_replay_evicted_total{cause=\"lag\"} 8"),
        "{text}"
    );
}

#[test]
fn lag_eviction_skips_slots_already_overwritten() {
    let algo = AlgoConfig {
        max_policy_lag: 2,
        ..AlgoConfig::default()
    };
    let s = ReplayServer::with_store(cfg(16), algo).unwrap();
    s.insert(&chunk(id(1, 0), 16, 0)).unwrap();
    s.insert(&chunk(id(1, 1), 16, 5)).unwrap(); // overwrites every version-0 slot
    let mut b = boxed_zeroed::<SampledBatch>();
    assert_eq!(s.sample(&req(8, 5), &mut b), BatchStatus::Ok);
    let c = s.counts();
    assert_eq!((c.evicted_fifo, c.evicted_lag, s.len()), (16, 0, 16));
}

#[test]
fn malformed_chunks_are_refused_and_counted_by_cause() {
    let s = ReplayServer::with_store(cfg(64), AlgoConfig::default()).unwrap();
    let mut bad = chunk(id(1, 0), 4, 0);
    bad.steps[2].value = f32::NAN;
    assert!(matches!(s.insert(&bad), Err(InsertError::Invalid { .. })));
    let mut bad = chunk(id(1, 1), 4, 0);
    bad.header.len = 0;
    assert_eq!(s.insert(&bad).unwrap_err().cause(), "bad_length");
    let mut bad = chunk(id(1, 2), 4, 0);
    bad.header.protocol = 99;
    assert_eq!(s.insert(&bad).unwrap_err().cause(), "protocol");
    let mut bad = chunk(id(1, 3), 4, 0);
    bad.steps[1].flags |= flags::TERMINATED;
    assert_eq!(s.insert(&bad).unwrap_err().cause(), "episode_end_inside");
    let mut bad = chunk(id(1, 4), 4, 0);
    bad.steps[0].exec_bend = 9;
    assert_eq!(s.insert(&bad).unwrap_err().cause(), "out_of_range");
    // The same actor's next good chunk is stored: one bad message stalls nothing.
    s.insert(&chunk(id(1, 5), 4, 0)).unwrap();
    let c = s.counts();
    assert_eq!(c.received_chunks, 6);
    assert_eq!(c.stored_chunks, 1);
    let want: Vec<(String, u64)> = [
        ("bad_length", 1),
        ("episode_end_inside", 1),
        ("not_finite", 1),
        ("out_of_range", 1),
        ("protocol", 1),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    assert_eq!(c.rejected.into_iter().collect::<Vec<_>>(), want);
    // Refused chunks never reached the sequence tracker: seqs 0..=4 count as missing.
    assert_eq!(s.summary().streams[0].missing, 5);
}

#[test]
fn duplicates_refused_restarts_accepted() {
    let s = ReplayServer::with_store(cfg(64), AlgoConfig::default()).unwrap();
    for seq in 0..3 {
        s.insert(&chunk(id(1, seq), 2, 0)).unwrap();
    }
    assert!(matches!(
        s.insert(&chunk(id(1, 1), 2, 0)),
        Err(InsertError::Duplicate { seq: 1, .. })
    ));
    // The same actor restarted: new incarnation, seq from 0.
    let restarted = ChunkId {
        actor_id: 1,
        incarnation: 77,
        seq: 0,
    };
    s.insert(&chunk(restarted, 2, 0)).unwrap();
    let sum = s.summary();
    assert_eq!(sum.counts.stored_chunks, 4);
    assert_eq!(sum.counts.rejected.get("duplicate"), Some(&1));
    let streams: Vec<_> = sum
        .streams
        .iter()
        .map(|s| (s.incarnation, s.accepted, s.duplicates))
        .collect();
    assert_eq!(streams, vec![(77, 1, 0), (1001, 3, 1)]);
}

#[test]
fn bad_requests_and_bad_priorities_are_refused() {
    let s = ReplayServer::with_store(cfg(64), AlgoConfig::default()).unwrap();
    s.insert(&chunk(id(1, 0), 16, 0)).unwrap();
    let mut b = boxed_zeroed::<SampledBatch>();
    assert_eq!(s.sample(&req(0, 0), &mut b), BatchStatus::BadRequest);
    assert_eq!(
        s.sample(&req(MAX_BATCH as u32 + 1, 0), &mut b),
        BatchStatus::BadRequest
    );
    let mut r = req(4, 0);
    r.beta_is = 2.0;
    assert_eq!(s.sample(&r, &mut b), BatchStatus::BadRequest);
    assert_eq!(b.header.status, BatchStatus::BadRequest as u32);
    assert_eq!(b.header.len, 0);
    let keys = live_keys(&s);
    assert!(s.update_priorities(&update(&keys, 0.0)).is_err());
    assert!(s.update_priorities(&update(&keys, f32::NAN)).is_err());
    let c = s.counts();
    assert_eq!(c.batches_bad_request, 3);
    assert_eq!(c.rejected.get("out_of_range"), Some(&3));
    assert_eq!(c.rejected.get("bad_length"), Some(&2));
    assert_eq!(c.priority_updates_applied, 0);
}

#[test]
fn learner_gets_rate_limited_not_a_hang() {
    let c = ReplayConfig {
        min_size_to_sample: 32,
        sample_timeout_s: 0.1,
        ..cfg(64)
    };
    let s = ReplayServer::with_store(c, AlgoConfig::default()).unwrap();
    s.insert(&chunk(id(1, 0), 16, 0)).unwrap(); // 16 < min size 32
    let mut b = boxed_zeroed::<SampledBatch>();
    let t = Instant::now();
    assert_eq!(s.sample(&req(8, 0), &mut b), BatchStatus::RateLimited);
    assert!(
        t.elapsed() >= Duration::from_millis(100),
        "waited its timeout first"
    );
    assert_eq!(b.header.status, BatchStatus::RateLimited as u32);
    assert_eq!(b.header.limited_by, LimitCause::BelowMinSize as u32);
    assert_eq!(b.header.replay_size, 16);
    s.insert(&chunk(id(1, 1), 16, 0)).unwrap();
    assert_eq!(s.sample(&req(8, 0), &mut b), BatchStatus::Ok);
    let c = s.counts();
    assert_eq!(
        (c.sample_timeouts, c.batches_rate_limited, c.batches_ok),
        (1, 1, 1)
    );
}

/// min size 16, ratio 1, tolerance at its minimum 136: min_diff = -120, max_diff = 152.
fn ratio_cfg(insert_timeout_s: f64, sample_timeout_s: f64) -> ReplayConfig {
    ReplayConfig {
        min_size_to_sample: 16,
        samples_per_insert: 1.0,
        rate_tolerance_samples: ReplayConfig::min_tolerance(1.0),
        insert_timeout_s,
        sample_timeout_s,
        ..cfg(4096)
    }
}

#[test]
fn inserts_without_a_consumer_wait_out_their_timeout_and_are_kept() {
    let s = ReplayServer::with_store(ratio_cfg(0.02, 0.0), AlgoConfig::default()).unwrap();
    // Inserts of 16 proceed while inserted + 16 <= 152: 9 chunks (144). The next 3 wait out
    // their timeout and are stored anyway.
    let mut timed_out = 0;
    for seq in 0..12 {
        if let Inserted::Stored {
            limiter_timed_out: true,
            ..
        } = s.insert(&chunk(id(1, seq), 16, 0)).unwrap()
        {
            timed_out += 1;
        }
    }
    let c = s.counts();
    assert_eq!(timed_out, 3);
    assert_eq!(
        (c.insert_waits, c.insert_timeouts, c.stored_transitions),
        (3, 3, 192)
    );
    assert_eq!(s.len(), 192);
}

#[test]
fn a_consumer_keeps_the_ratio_and_releases_inserts() {
    let s =
        Arc::new(ReplayServer::with_store(ratio_cfg(30.0, 0.5), AlgoConfig::default()).unwrap());
    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let consumer = {
        let (s, done) = (s.clone(), done.clone());
        std::thread::spawn(move || {
            let mut b = boxed_zeroed::<SampledBatch>();
            let mut batches = 0u64;
            // Sample while the producer runs; once it is done, until the limiter says no.
            loop {
                let finished = done.load(std::sync::atomic::Ordering::SeqCst);
                match s.sample(&req(64, 0), &mut b) {
                    BatchStatus::Ok => batches += 1,
                    _ if finished => break,
                    _ => {}
                }
            }
            batches
        })
    };
    for seq in 0..100 {
        s.insert(&chunk(id(1, seq), 16, 0)).unwrap();
    }
    done.store(true, std::sync::atomic::Ordering::SeqCst);
    let batches = consumer.join().unwrap();
    let c = s.counts();
    assert_eq!(
        c.insert_timeouts, 0,
        "the consumer always freed the producer in time"
    );
    assert_eq!(c.sampled_transitions, batches * 64);
    // Final state: the last batch of 64 was refused, so min_diff <= I - S < min_diff + 64,
    // with I = 1600, min_diff = 16 - 136 = -120.
    let diff = 1600i64 - c.sampled_transitions as i64;
    assert!(
        (-120..-120 + 64).contains(&diff),
        "diff {diff}, sampled {}",
        c.sampled_transitions
    );
}

#[test]
fn an_insert_blocked_by_the_ratio_is_released_by_a_sample() {
    let s =
        Arc::new(ReplayServer::with_store(ratio_cfg(30.0, 0.0), AlgoConfig::default()).unwrap());
    for seq in 0..9 {
        s.insert(&chunk(id(1, seq), 16, 0)).unwrap();
    }
    let producer = {
        let s = s.clone();
        std::thread::spawn(move || s.insert(&chunk(id(1, 9), 16, 0)).unwrap())
    };
    // Wait until the producer is parked in the limiter, then let one sample through.
    let parked = || {
        s.metrics()
            .limiter_waits
            .with_label_values(&["insert"])
            .get()
            == 1
    };
    while !parked() {
        assert!(!producer.is_finished(), "the insert should have waited");
        std::thread::sleep(Duration::from_millis(1));
    }
    let mut b = boxed_zeroed::<SampledBatch>();
    assert_eq!(s.sample(&req(64, 0), &mut b), BatchStatus::Ok);
    assert_eq!(
        producer.join().unwrap(),
        Inserted::Stored {
            transitions: 16,
            fifo_evicted: 0,
            limiter_timed_out: false
        }
    );
    let c = s.counts();
    assert_eq!((c.insert_waits, c.insert_timeouts), (1, 0));
}

#[test]
fn shutdown_ends_a_long_wait() {
    // Nothing is inserted: the sample would wait its hour for the first transition.
    let c = ReplayConfig {
        min_size_to_sample: 64,
        sample_timeout_s: 3600.0,
        ..cfg(64)
    };
    let s = Arc::new(ReplayServer::with_store(c, AlgoConfig::default()).unwrap());
    let waiter = {
        let s = s.clone();
        std::thread::spawn(move || {
            let mut b = boxed_zeroed::<SampledBatch>();
            (s.sample(&req(8, 0), &mut b), b.header.limited_by)
        })
    };
    while s
        .metrics()
        .limiter_waits
        .with_label_values(&["sample"])
        .get()
        == 0
    {
        std::thread::sleep(Duration::from_millis(1));
    }
    s.shutdown();
    let (status, limited_by) = waiter.join().unwrap();
    assert_eq!(status, BatchStatus::RateLimited);
    assert_eq!(limited_by, LimitCause::Empty as u32);
}

#[test]
fn targets_travel_with_the_sample() {
    let algo = AlgoConfig {
        gamma: 0.5,
        gae_lambda: 0.5,
        n_step: 2,
        ..AlgoConfig::default()
    };
    for normalize_returns in [false, true] {
        let algo = AlgoConfig {
            normalize_returns,
            ..algo.clone()
        };
        targets_travel_with(&algo);
    }
}

fn targets_travel_with(algo: &AlgoConfig) {
    let s = ReplayServer::with_store(cfg(8), algo.clone()).unwrap();
    let c = chunk(id(1, 0), 3, 7);
    s.insert(&c).unwrap();
    // The scale the server used: that of a fresh scaler after this one chunk (1 when off).
    let scale = if algo.normalize_returns {
        let mut sc = hippo_replay::ReturnScaler::new(algo.gamma as f64);
        let sc_scale = sc.observe_chunk(&c, |st| hippo_replay::rpa_reward(st, algo));
        assert!(sc_scale != 1.0, "the test must see a real scale");
        sc_scale
    } else {
        1.0
    };
    let mut want = [hippo_replay::StepTargets::default(); hippo_proto::CHUNK_LEN];
    hippo_replay::chunk_targets(&c, algo, scale, &mut want).unwrap();
    let mut b = boxed_zeroed::<SampledBatch>();
    assert_eq!(s.sample(&req(64, 7), &mut b), BatchStatus::Ok);
    for t in b.valid_items() {
        let i = t.key.slot as usize;
        assert_eq!(
            (t.adv_rl, t.adv_h, t.v_target, t.ret, t.reward_rpa),
            (
                want[i].adv_rl,
                want[i].adv_h,
                want[i].v_target,
                want[i].ret,
                want[i].reward_rpa
            )
        );
        assert_eq!(t.policy_version, 7);
        assert_eq!(t.step.rgb[..21], c.steps[i].rgb[..21]);
    }
}

#[test]
fn a_store_larger_than_the_machine_is_refused() {
    let c = ReplayConfig {
        capacity_transitions: 100_000_000,
        ..ReplayConfig::default()
    };
    match ReplayServer::new(c, AlgoConfig::default()) {
        Err(StartError::Memory(e)) => assert!(
            e.to_string().contains("lower replay.capacity_transitions"),
            "{e}"
        ),
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("a 4.9 TB store was accepted"),
    }
}

#[test]
fn rpa_penalties_are_counted_where_they_are_charged() {
    // testkit's chunk marks steps 0, 3, 6, 9, 12 and 15 as intervention onsets: 6 of 16.
    for (rpa, want) in [(true, 6), (false, 0)] {
        let algo = AlgoConfig {
            rpa,
            ..AlgoConfig::default()
        };
        let s = ReplayServer::new(cfg(64), algo).unwrap();
        s.insert(&chunk(id(0, 0), 16, 0)).unwrap();
        assert_eq!(s.counts().rpa_penalized_steps, want, "rpa = {rpa}");
        let text = s.metrics().render();
        let line = format!("hippo_replay_rpa_penalized_steps_total {want}");
        assert!(text.contains(&line), "rpa = {rpa}: no {line:?}");
    }
}

#[test]
fn absurd_wire_values_are_refused_counted_and_change_nothing() {
    let s = ReplayServer::with_store(cfg(64), AlgoConfig::default()).unwrap();
    s.insert(&chunk(id(1, 0), 4, 0)).unwrap();
    // A finite but absurd reward: before the bound it was stored, and every batch holding it
    // overflowed the learner's loss.
    let mut bad = chunk(id(1, 1), 4, 0);
    bad.steps[2].reward = 1e30;
    let e = s.insert(&bad).unwrap_err();
    assert_eq!(e.cause(), "out_of_range");
    assert!(e.to_string().contains("reward"), "{e}");
    // Integers receivers compute with: seq + 1, first_step + i.
    let mut bad = chunk(id(1, 2), 4, 0);
    bad.header.seq = u64::MAX;
    assert_eq!(s.insert(&bad).unwrap_err().cause(), "out_of_range");
    let mut bad = chunk(id(1, 3), 4, 0);
    bad.header.first_step = u64::MAX;
    assert_eq!(s.insert(&bad).unwrap_err().cause(), "out_of_range");
    s.insert(&chunk(id(1, 4), 4, 0)).unwrap();
    let c = s.counts();
    assert_eq!((c.received_chunks, c.stored_chunks, s.len()), (5, 2, 8));
    assert_eq!(
        c.rejected.into_iter().collect::<Vec<_>>(),
        vec![("out_of_range".to_string(), 3)]
    );
    let st = &s.summary().streams[0];
    assert_eq!((st.accepted, st.missing, st.next_seq), (2, 3, 5));
    let mut steps = Vec::new();
    s.for_each_live(|m, _| steps.push(m.step_in_episode));
    assert_eq!(steps, [0, 1, 2, 3, 0, 1, 2, 3]);
}

#[test]
fn actor_ids_beyond_the_run_s_slots_create_no_metric_series() {
    let s = ReplayServer::with_store(cfg(256), AlgoConfig::default()).unwrap();
    let ids = 40u32;
    let mut refused = 0;
    for a in 0..ids {
        match s.insert(&chunk(id(a, 0), 1, 0)) {
            Ok(_) => {}
            Err(e) => {
                assert_eq!(e.cause(), "out_of_range", "actor {a}: {e}");
                refused += 1;
            }
        }
    }
    let slots = hippo_proto::transport::spec::MAX_ACTORS as u32;
    assert_eq!(refused, ids - slots);
    let text = s.metrics().render();
    let series: Vec<&str> = text
        .lines()
        .filter(|l| l.starts_with("hippo_replay_actor_inserted_chunks_total{"))
        .collect();
    assert_eq!(series.len(), slots as usize, "{series:?}");
    let c = s.counts();
    assert_eq!(c.stored_chunks, slots as u64);
    assert_eq!(
        c.rejected.get("out_of_range"),
        Some(&((ids - slots) as u64))
    );
    assert_eq!(s.summary().streams.len(), slots as usize);
}

#[test]
fn an_implausible_learner_version_is_refused_and_leaves_the_store_intact() {
    let s = ReplayServer::with_store(cfg(64), AlgoConfig::default()).unwrap();
    for seq in 0..4 {
        s.insert(&chunk(id(1, seq), 4, 3)).unwrap();
    }
    let mut b = boxed_zeroed::<SampledBatch>();
    assert_eq!(s.sample(&req(8, 4), &mut b), BatchStatus::Ok);
    // Before the check this evicted all 16 transitions as lagging.
    assert_eq!(s.sample(&req(8, u64::MAX), &mut b), BatchStatus::BadRequest);
    assert_eq!(b.header.len, 0);
    let anchor = 4;
    let too_far = anchor + hippo_replay::MAX_VERSION_LEAD + 1;
    assert_eq!(s.sample(&req(8, too_far), &mut b), BatchStatus::BadRequest);
    let c = s.counts();
    assert_eq!((s.len(), c.evicted_lag), (16, 0));
    assert_eq!((c.batches_ok, c.batches_bad_request), (1, 2));
    assert_eq!(c.rejected.get("implausible_version"), Some(&2));
    assert_eq!(s.summary().learner_version, Some(4));
    // A restarted learner may go back; nothing is evicted by that.
    assert_eq!(s.sample(&req(8, 0), &mut b), BatchStatus::Ok);
    assert_eq!(s.summary().learner_version, Some(0));
    // A chunk claiming a version far ahead would make such a request plausible: refused too.
    let e = s.insert(&chunk(id(1, 4), 4, u64::MAX)).unwrap_err();
    assert_eq!(e.cause(), "implausible_version");
    assert!(e.to_string().contains("implausible"), "{e}");
    let c = s.counts();
    assert_eq!((s.len(), c.stored_chunks, c.evicted_lag), (16, 4, 0));
    assert_eq!(c.rejected.get("implausible_version"), Some(&3));
    // Within the lead a version is believed, and lag eviction acts as before.
    let lead = 3 + hippo_replay::MAX_VERSION_LEAD;
    assert_eq!(s.sample(&req(8, lead), &mut b), BatchStatus::RateLimited);
    assert_eq!((s.len(), s.counts().evicted_lag), (0, 16));
    assert!(
        s.metrics()
            .render()
            .contains("hippo_replay_rejected_total{cause=\"implausible_version\"} 3")
    );
}
