//! The transport inside one process: round trip, validation, weights, leftovers.

use std::time::Duration;

use hippo_proto::config::RunConfig;
use hippo_proto::transport::{
    self, PortOptions, Publisher, Transport, TransportError, TransportMetrics, TransportOptions,
};
use hippo_proto::*;

fn run_id(tag: &str) -> String {
    format!("ut-{tag}-{}", std::process::id())
}

fn transport(run: &str, name: &str) -> Transport {
    let run = RunConfig::for_run(run);
    Transport::new(
        &run,
        name,
        TransportOptions::default(),
        TransportMetrics::unregistered().unwrap(),
    )
    .unwrap()
}

fn fill_chunk(c: &mut Chunk, seq: u64) {
    c.header = ChunkHeader {
        protocol: PROTOCOL_VERSION,
        actor_id: 1,
        env_id: 0,
        len: 2,
        episode_id: 0,
        first_step: seq * 2,
        policy_version: 0,
        seq,
        incarnation: 7,
    };
    c.bootstrap_value = 0.0;
    c._reserved = 0;
    for s in &mut c.steps[..2] {
        s.rgb.fill(seq as u8);
        s.target = [0.0; hippo_proto::TARGET_DIM];
        s.policy_translation_raw = [0.0; 3];
        s.exec_translation = [0.0; 3];
        s.human_translation = [0.0; 3];
        s.policy_logp = -1.0;
        s.reward = 0.5;
        s.value = 0.1;
        s.wall_distance_m = 0.01;
        s.contact_force_n = 0.0;
        s.policy_bend = BEND_NONE;
        s.exec_bend = BEND_NONE;
        s.human_bend = BEND_NONE;
        s.flags = 0;
    }
}

#[test]
fn chunks_round_trip_and_invalid_ones_are_counted() {
    let run = run_id("rt");
    {
        let t = transport(&run, "rt");
        let mut sub = t.subscriber::<Chunk>().unwrap();
        let mut publ = t.publisher::<Chunk>().unwrap();
        assert_eq!(
            publ.service_name(),
            format!("hippo/v{PROTOCOL_VERSION}/transitions")
        );
        for seq in 0..5u64 {
            publ.send_with(|c| fill_chunk(c, seq)).unwrap();
            let got = sub
                .receive(Duration::from_secs(5))
                .unwrap()
                .expect("a chunk");
            assert_eq!(got.header.seq, seq);
            assert!(
                got.valid_steps()
                    .iter()
                    .all(|s| s.rgb.iter().all(|b| *b == seq as u8))
            );
        }
        publ.send_with(|c| {
            fill_chunk(c, 5);
            c.steps[1].reward = f32::NAN;
        })
        .unwrap();
        match sub.receive(Duration::from_secs(5)) {
            Err(TransportError::Rejected { cause, .. }) => assert_eq!(cause.cause(), "not_finite"),
            other => panic!(
                "expected a rejection, got {:?}",
                other.map(|o| o.map(|c| c.header.seq))
            ),
        }
        publ.send_with(|c| fill_chunk(c, 6)).unwrap();
        assert_eq!(
            sub.receive(Duration::from_secs(5))
                .unwrap()
                .unwrap()
                .header
                .seq,
            6
        );
        assert_eq!(t.metrics().rejected_count("transitions", "not_finite"), 1);
        assert_eq!(t.metrics().delivered_count("transitions"), 6);
        assert_eq!(t.metrics().sent_count("transitions"), 7);
        // Nothing more: the receive times out empty-handed.
        assert!(sub.receive(Duration::from_millis(50)).unwrap().is_none());
    }
    assert_eq!(transport::leftovers(&run), Vec::<std::path::PathBuf>::new());
}

#[test]
fn send_without_subscriber_times_out_and_counts() {
    let run = run_id("nosub");
    {
        let t = transport(&run, "nosub");
        let opts = PortOptions {
            send_deadline: Some(Duration::from_millis(100)),
            ..Default::default()
        };
        let mut publ = t
            .port::<Publisher<Chunk>>(&transport::spec::TRANSITIONS, &opts)
            .unwrap();
        let err = publ.send_with(|c| fill_chunk(c, 0)).unwrap_err();
        assert!(matches!(err, TransportError::SendTimeout { .. }), "{err}");
        assert!(!err.is_fatal());
        assert_eq!(t.metrics().timeout_count("transitions"), 1);
    }
    assert!(transport::leftovers(&run).is_empty());
}

#[test]
fn weights_reach_a_late_subscriber_and_bad_checksums_are_refused() {
    let run = run_id("w");
    {
        let t = transport(&run, "w");
        let mut wp = t.weights_publisher(1024).unwrap();
        let payload: Vec<u8> = (0..3000u32).map(|i| (i * 7) as u8).collect();
        // Published before anyone listens; larger than the initial slice (grows).
        assert_eq!(wp.publish(3, &payload).unwrap(), 0);
        let mut ws = t.weights_subscriber().unwrap();
        let w = ws
            .wait_latest(Duration::from_secs(5))
            .unwrap()
            .expect("history sample");
        assert_eq!(w.version(), 3);
        assert_eq!(w.bytes(), &payload[..]);
        drop(w);
        // Same version again is not handed out twice; a corrupt one is refused and counted.
        wp.publish(3, &payload).unwrap();
        assert!(ws.try_latest().unwrap().is_none());
        let mut bad = WeightsHeader::for_payload(9, &payload);
        bad.checksum ^= 1;
        wp.publish_raw(bad, &payload).unwrap();
        match ws.wait_latest(Duration::from_secs(5)) {
            Err(TransportError::Rejected {
                cause: WireError::Checksum { .. },
                ..
            }) => {}
            other => panic!(
                "expected a checksum refusal, got {:?}",
                other.map(|w| w.map(|w| w.version()))
            ),
        }
        assert_eq!(t.metrics().rejected_count("weights", "checksum"), 1);
        bad = WeightsHeader::for_payload(10, &payload);
        bad.protocol = 999;
        wp.publish_raw(bad, &payload).unwrap();
        assert!(matches!(
            ws.wait_latest(Duration::from_secs(5)),
            Err(TransportError::Rejected {
                cause: WireError::ProtocolMismatch { found: 999, .. },
                ..
            })
        ));
        wp.publish_with(4, 10, |b| b.fill(1)).unwrap();
        assert_eq!(
            ws.wait_latest(Duration::from_secs(5))
                .unwrap()
                .unwrap()
                .bytes(),
            &[1u8; 10]
        );
    }
    assert!(transport::leftovers(&run).is_empty());
}

/// The borrow limit of the weights service (one sample per subscriber) is reached as soon as a
/// sample is held while another waits: in an actor, when new weights land between the two
/// receives of one `try_latest`. That was `Err(ExceedsMaxBorrows)`, fatal, and killed actors in
/// normal runs. Now the waiting sample stays queued for the next call, and the deferral is
/// counted.
#[test]
fn weights_arriving_while_one_is_held_wait_for_the_next_call() {
    let run = run_id("wb");
    {
        let t = transport(&run, "wb");
        let mut wp = t.weights_publisher(64).unwrap();
        let mut ws = t.weights_subscriber().unwrap();
        wp.publish(1, &[1u8; 16]).unwrap();
        let held = ws
            .wait_latest(Duration::from_secs(5))
            .unwrap()
            .expect("version 1");
        assert_eq!(held.version(), 1);
        // Version 2 arrives while version 1 is still borrowed: the limit is taken.
        wp.publish(2, &[2u8; 16]).unwrap();
        assert!(ws.try_latest().unwrap().is_none());
        assert!(ws.try_latest().unwrap().is_none());
        assert_eq!(t.metrics().deferred_count("weights"), 2);
        // Released: the waiting version is handed out, intact.
        drop(held);
        let w = ws.try_latest().unwrap().expect("version 2");
        assert_eq!((w.version(), w.bytes()), (2, &[2u8; 16][..]));
        drop(w);
        // Many versions while one is held: only the newest is ever handed out afterwards.
        wp.publish(3, &[3u8; 16]).unwrap();
        let held = ws.try_latest().unwrap().expect("version 3");
        for v in 4..20u64 {
            wp.publish(v, &[v as u8; 16]).unwrap();
            assert!(ws.try_latest().unwrap().is_none());
        }
        drop(held);
        let w = ws.try_latest().unwrap().expect("the newest");
        assert_eq!(w.version(), 19);
        assert_eq!(t.metrics().deferred_count("weights"), 2 + 16);
    }
    assert!(transport::leftovers(&run).is_empty());
}

#[test]
fn a_peer_of_another_protocol_version_is_refused_both_ways() {
    let run = run_id("ver");
    {
        let t = transport(&run, "v1");
        let _sub = t.subscriber::<Chunk>().unwrap();
        let run_cfg = RunConfig::for_run(run.clone());
        let alien = Transport::with_name_protocol(
            &run_cfg,
            "v999",
            TransportOptions::default(),
            TransportMetrics::unregistered().unwrap(),
            999,
        )
        .unwrap();
        match alien.publisher::<Chunk>() {
            Err(TransportError::ProtocolMismatch {
                ours: 999, theirs, ..
            }) => assert_eq!(theirs, PROTOCOL_VERSION),
            other => panic!("expected a mismatch, got {:?}", other.err()),
        }
        // The other way round: the alien got in first on another service.
        let _alien_sub = alien.subscriber::<PriorityUpdate>().unwrap();
        match t.publisher::<PriorityUpdate>() {
            Err(e @ TransportError::ProtocolMismatch { theirs: 999, .. }) => {
                assert!(e.to_string().contains("protocol version mismatch"), "{e}")
            }
            other => panic!("expected a mismatch, got {:?}", other.err()),
        }
    }
    assert!(transport::leftovers(&run).is_empty());
}

#[test]
fn a_waiter_wakes_for_whichever_receiver_has_data() {
    let run = run_id("wait");
    {
        let t = transport(&run, "wait");
        let mut chunks = t.subscriber::<Chunk>().unwrap();
        let mut reqs = t.subscriber::<SampleRequest>().unwrap();
        let mut req_pub = t.publisher::<SampleRequest>().unwrap();
        let _chunk_pub = t.publisher::<Chunk>().unwrap();
        let mut waiter = transport::Waiter::new(&t);
        // Nothing queued: times out.
        assert!(!waiter.wait(&[&chunks, &reqs], Duration::from_millis(30)));
        let req = SampleRequest {
            protocol: PROTOCOL_VERSION,
            batch: 8,
            request_id: 42,
            learner_version: 0,
            beta_is: 0.5,
            _reserved: 0,
        };
        let sender = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(50));
            req_pub.send_copy(&req).unwrap();
            req_pub
        });
        let mut woke = false;
        for _ in 0..40 {
            if waiter.wait(&[&chunks, &reqs], Duration::from_secs(5)) {
                woke = true;
                break;
            }
        }
        assert!(woke);
        assert!(chunks.try_receive().unwrap().is_none());
        assert_eq!(reqs.try_receive().unwrap().unwrap().request_id, 42);
        assert_eq!(waiter.failures(), 0);
        drop(sender.join().unwrap());
    }
    assert!(transport::leftovers(&run).is_empty());
}

#[test]
fn publishers_are_served_in_turn() {
    // iceoryx2 alone returns the first connection's messages while it has any: a slow consumer
    // (the replay server behind its rate limiter) then starves every publisher but one.
    let run = run_id("fair");
    let t = transport(&run, "fair");
    let mut sub = t.subscriber::<Chunk>().unwrap();
    let mut a = t.publisher::<Chunk>().unwrap();
    let mut b = t.publisher::<Chunk>().unwrap();
    // Each publisher fills its connection (buffer 2); a's sequence numbers are 0, 1, b's 100, 101.
    for seq in 0..2u64 {
        a.send_with(|c| fill_chunk(c, seq)).unwrap();
    }
    for seq in 100..102u64 {
        b.send_with(|c| fill_chunk(c, seq)).unwrap();
    }
    let mut got = Vec::new();
    while let Some(c) = sub.receive(Duration::from_millis(200)).unwrap() {
        got.push(c.header.seq);
    }
    assert_eq!(got.len(), 4, "nothing lost: {got:?}");
    // Publishers alternate, and each one's messages keep their order.
    let from_a: Vec<u64> = got.iter().copied().filter(|s| *s < 100).collect();
    let from_b: Vec<u64> = got.iter().copied().filter(|s| *s >= 100).collect();
    assert_eq!(from_a, [0, 1]);
    assert_eq!(from_b, [100, 101]);
    for pair in got.chunks(2) {
        assert!((pair[0] < 100) != (pair[1] < 100), "not in turn: {got:?}");
    }
}

#[test]
fn live_nodes_of_a_run_are_listed() {
    let run = run_id("live");
    assert_eq!(transport::live_nodes(&run).unwrap(), 0);
    {
        let _a = transport(&run, "a");
        let _b = transport(&run, "b");
        assert_eq!(transport::live_nodes(&run).unwrap(), 2);
        // Another run's nodes are not this run's.
        assert_eq!(transport::live_nodes(&run_id("other")).unwrap(), 0);
    }
    assert_eq!(transport::live_nodes(&run).unwrap(), 0);
}
