//! `validate()` of every wire type: each kind of bad input is refused with the right typed
//! error (and metrics cause), and good input passes.

use hippo_proto::*;

fn good_step(s: &mut StepRecord) {
    s.rgb.fill(7);
    s.target = [0.5, -0.5, 1.0, -1.0, 0.25, -0.75, 0.0];
    s.policy_translation_raw = [2.5, -3.0, 0.0];
    s.exec_translation = [1.0, -1.0, 0.0];
    s.human_translation = [0.0; 3];
    s.policy_version = 5;
    s.policy_logp = -2.0;
    s.policy_logp_bend = -1.0;
    s.reward = -0.3;
    s.value = 1.2;
    s.value_agent = 0.8;
    s.wall_distance_m = 0.004;
    s.contact_force_n = 0.0;
    s.policy_bend = 0;
    s.exec_bend = BEND_NONE;
    s.human_bend = BEND_NONE;
    s.flags = 0;
}

fn good_chunk(len: u32) -> Box<Chunk> {
    let mut c: Box<Chunk> = boxed_zeroed();
    c.header = ChunkHeader {
        protocol: PROTOCOL_VERSION,
        actor_id: 1,
        env_id: 2,
        len,
        episode_id: 3,
        first_step: 4,
        policy_version: 5,
        seq: 6,
        incarnation: 7,
    };
    for s in &mut c.steps[..len as usize] {
        good_step(s);
    }
    c
}

/// The error of a chunk with step `index` broken by `f`, unwrapped from `WireError::Step`.
fn step_error(index: usize, f: impl FnOnce(&mut StepRecord)) -> WireError {
    let mut c = good_chunk(4);
    f(&mut c.steps[index]);
    match c.validate() {
        Err(WireError::Step { index: i, source }) => {
            assert_eq!(i, index);
            *source
        }
        other => panic!("expected a step error, got {other:?}"),
    }
}

#[test]
fn sizes_are_what_the_shared_memory_budget_assumes() {
    assert_eq!(OBS_BYTES, 49_152);
    // 49,152 image bytes + 8 (version) + 25 f32 (100) + 4 bends/flags + 8 reserved.
    assert_eq!(std::mem::size_of::<StepRecord>(), 49_272);
    assert_eq!(std::mem::size_of::<Chunk>(), 56 + 8 + 16 * 49_272);
    assert_eq!(std::mem::size_of::<SampleRequest>(), 32);
    assert_eq!(std::mem::size_of::<SampledBatch>(), 32 + MAX_BATCH * 49_320);
    assert_eq!(std::mem::size_of::<PriorityUpdate>(), 8 + MAX_BATCH * 24);
}

#[test]
fn step_versions_never_go_below_the_chunk_s_or_the_previous_step_s() {
    // Rising versions inside a chunk are fine (chunks span the learner's publications).
    let mut c = good_chunk(4);
    for (i, s) in c.steps[..4].iter_mut().enumerate() {
        s.policy_version = 5 + i as u64;
    }
    c.validate().unwrap();
    // Below the header's (the oldest) version.
    let e = step_error(0, |s| s.policy_version = 4);
    assert!(matches!(e, WireError::OutOfRange { .. }), "{e:?}");
    // Going down from one step to the next.
    let mut c = good_chunk(4);
    c.steps[1].policy_version = 9;
    c.steps[2].policy_version = 8;
    assert!(matches!(
        c.validate(),
        Err(WireError::Step { index: 2, .. })
    ));
}

#[test]
fn a_positive_bend_log_probability_is_refused() {
    let e = step_error(1, |s| s.policy_logp_bend = 0.5);
    assert!(
        matches!(
            e,
            WireError::OutOfRange {
                field: "policy_logp_bend",
                ..
            }
        ),
        "{e:?}"
    );
    let e = step_error(1, |s| s.value_agent = f32::NAN);
    assert!(matches!(e, WireError::NotFinite { .. }), "{e:?}");
}

#[test]
fn good_chunks_pass_at_both_length_bounds() {
    good_chunk(1).validate().unwrap();
    good_chunk(CHUNK_LEN as u32).validate().unwrap();
    // Steps past `len` are not looked at.
    let mut c = good_chunk(2);
    c.steps[5].reward = f32::NAN;
    c.validate().unwrap();
    // A terminal last step, an intervention onset, every valid flag.
    let mut c = good_chunk(3);
    c.steps[1].flags = flags::INTERVENTION
        | flags::RPA_ONSET
        | flags::COLLISION
        | flags::SAFETY_OVERRIDE
        | flags::TARGET_VISIBLE;
    c.steps[2].flags = flags::TERMINATED;
    c.validate().unwrap();
}

#[test]
fn non_finite_values_are_refused() {
    let e = step_error(1, |s| s.target[2] = f32::NAN);
    assert_eq!(e, WireError::NotFinite { field: "target" });
    assert_eq!(e.cause(), "not_finite");
    assert_eq!(
        step_error(0, |s| s.reward = f32::INFINITY),
        WireError::NotFinite { field: "scalars" }
    );
    assert_eq!(
        step_error(3, |s| s.value = f32::NEG_INFINITY),
        WireError::NotFinite { field: "scalars" }
    );
    assert_eq!(
        step_error(2, |s| s.policy_translation_raw[0] = f32::NAN),
        WireError::NotFinite {
            field: "policy_translation_raw"
        }
    );
    assert_eq!(
        step_error(0, |s| s.human_translation[1] = f32::NAN),
        WireError::NotFinite {
            field: "human_translation"
        }
    );
    assert_eq!(
        step_error(1, |s| s.axis_offset[0] = f32::NAN),
        WireError::NotFinite {
            field: "axis_offset"
        }
    );
    let mut c = good_chunk(2);
    c.bootstrap_value = f32::NAN;
    assert_eq!(
        c.validate(),
        Err(WireError::NotFinite {
            field: "bootstrap_value"
        })
    );
}

#[test]
fn out_of_range_actions_and_values_are_refused() {
    assert_eq!(
        step_error(0, |s| s.exec_translation[1] = 1.0001),
        WireError::OutOfRange {
            field: "exec_translation",
            value: 1.0001f32 as f64
        }
    );
    assert!(matches!(
        step_error(0, |s| s.target[0] = -1.5),
        WireError::OutOfRange {
            field: "target",
            ..
        }
    ));
    assert!(matches!(
        step_error(0, |s| s.axis_offset[1] = -2.5),
        WireError::OutOfRange {
            field: "axis_offset",
            ..
        }
    ));
    assert!(matches!(
        step_error(0, |s| s.human_translation[2] = 2.0),
        WireError::OutOfRange {
            field: "human_translation",
            ..
        }
    ));
    for (field, f) in [
        (
            "policy_bend",
            (|s: &mut StepRecord| s.policy_bend = NUM_BENDS) as fn(&mut StepRecord),
        ),
        ("exec_bend", |s| s.exec_bend = 200),
        ("human_bend", |s| s.human_bend = 5),
    ] {
        let e = step_error(1, f);
        assert!(
            matches!(e, WireError::OutOfRange { field: got, .. } if got == field),
            "{field}: {e:?}"
        );
        assert_eq!(e.cause(), "out_of_range");
    }
    assert!(matches!(
        step_error(0, |s| s.contact_force_n = -0.1),
        WireError::OutOfRange {
            field: "contact_force_n",
            ..
        }
    ));
    assert!(matches!(
        step_error(0, |s| s.policy_logp = 2e3),
        WireError::OutOfRange {
            field: "policy_logp",
            ..
        }
    ));
}

#[test]
fn bad_flags_are_refused() {
    // A shadow onset is one the supervisor did not execute: never on an intervened step.
    let both = flags::SHADOW_ONSET | flags::INTERVENTION;
    assert_eq!(step_error(0, |s| s.flags = both), WireError::BadFlags(both));
    let mut c = good_chunk(4);
    c.steps[0].flags = flags::SHADOW_ONSET;
    c.validate().unwrap();
    assert_eq!(
        step_error(3, |s| s.flags = flags::TERMINATED | flags::TRUNCATED),
        WireError::BadFlags(flags::TERMINATED | flags::TRUNCATED)
    );
    // The onset flag without the intervention it is the onset of.
    let e = step_error(0, |s| s.flags = flags::RPA_ONSET);
    assert_eq!(e, WireError::BadFlags(flags::RPA_ONSET));
    assert_eq!(e.cause(), "bad_flags");
    // An episode end before the chunk's last step: the chunk would span two episodes.
    let mut c = good_chunk(4);
    c.steps[1].flags = flags::TRUNCATED;
    assert_eq!(
        c.validate(),
        Err(WireError::EpisodeEndInsideChunk { index: 1 })
    );
}

#[test]
fn bad_lengths_are_refused() {
    for len in [0u32, CHUNK_LEN as u32 + 1, u32::MAX] {
        let mut c = good_chunk(1);
        c.header.len = len;
        let e = c.validate().unwrap_err();
        assert_eq!(
            e,
            WireError::BadLength {
                field: "chunk.len",
                len: len as usize,
                max: CHUNK_LEN
            }
        );
        assert_eq!(e.cause(), "bad_length");
    }
}

#[test]
fn a_wrong_protocol_version_is_refused_with_a_clear_message() {
    let mut c = good_chunk(1);
    c.header.protocol = 999;
    let e = c.validate().unwrap_err();
    assert_eq!(
        e,
        WireError::ProtocolMismatch {
            expected: PROTOCOL_VERSION,
            found: 999
        }
    );
    assert_eq!(e.cause(), "protocol");
    let msg = e.to_string();
    assert!(
        msg.contains("protocol version mismatch")
            && msg.contains("v999")
            && msg.contains(&format!("v{PROTOCOL_VERSION}")),
        "{msg}"
    );
    // The protocol is checked first: a chunk broken in other ways still reports the version.
    c.header.len = 0;
    assert!(matches!(
        c.validate(),
        Err(WireError::ProtocolMismatch { found: 999, .. })
    ));
}

#[test]
fn weights_headers() {
    let payload = b"some weights".to_vec();
    let h = WeightsHeader::for_payload(3, &payload);
    assert_eq!(h.checksum, crc32fast::hash(&payload));
    h.validate(&payload).unwrap();
    assert!(matches!(
        h.validate(&payload[1..]),
        Err(WireError::BadLength {
            field: "weights.len",
            ..
        })
    ));
    let mut flipped = payload.clone();
    flipped[0] ^= 1;
    assert!(matches!(
        h.validate(&flipped),
        Err(WireError::Checksum { .. })
    ));
    assert_eq!(h.validate(&flipped).unwrap_err().cause(), "checksum");
    let mut v = h;
    v.protocol = 0;
    assert_eq!(
        v.validate(&payload),
        Err(WireError::ProtocolMismatch {
            expected: PROTOCOL_VERSION,
            found: 0
        })
    );
}

fn good_request() -> SampleRequest {
    SampleRequest {
        protocol: PROTOCOL_VERSION,
        batch: 64,
        request_id: 1,
        learner_version: 2,
        beta_is: 0.4,
        _reserved: 0,
    }
}

#[test]
fn sample_requests() {
    good_request().validate().unwrap();
    for batch in [0u32, MAX_BATCH as u32 + 1] {
        let r = SampleRequest {
            batch,
            ..good_request()
        };
        assert!(
            matches!(
                r.validate(),
                Err(WireError::BadLength {
                    field: "sample.batch",
                    ..
                })
            ),
            "{batch}"
        );
    }
    for beta in [f32::NAN, -0.1, 1.1, f32::INFINITY] {
        let r = SampleRequest {
            beta_is: beta,
            ..good_request()
        };
        assert!(
            matches!(
                r.validate(),
                Err(WireError::OutOfRange {
                    field: "beta_is",
                    ..
                })
            ),
            "{beta}"
        );
    }
    let r = SampleRequest {
        protocol: 1,
        ..good_request()
    };
    assert!(matches!(
        r.validate(),
        Err(WireError::ProtocolMismatch { found: 1, .. })
    ));
}

fn good_batch(len: u32) -> Box<SampledBatch> {
    let mut b: Box<SampledBatch> = boxed_zeroed();
    b.header = BatchHeader {
        protocol: PROTOCOL_VERSION,
        len,
        request_id: 1,
        status: 0,
        limited_by: 0,
        replay_size: 100,
    };
    for t in &mut b.items[..len as usize] {
        good_step(&mut t.step);
        t.is_weight = 1.0;
        t.adv_rl = 0.5;
    }
    b
}

#[test]
fn sampled_batches() {
    good_batch(0).validate().unwrap();
    good_batch(MAX_BATCH as u32).validate().unwrap();
    let mut b = good_batch(3);
    b.header.len = MAX_BATCH as u32 + 1;
    assert!(matches!(
        b.validate(),
        Err(WireError::BadLength {
            field: "batch.len",
            ..
        })
    ));
    let mut b = good_batch(3);
    b.header.status = 9;
    assert!(matches!(
        b.validate(),
        Err(WireError::OutOfRange {
            field: "batch.status",
            ..
        })
    ));
    let mut b = good_batch(3);
    b.items[2].v_target = f32::NAN;
    assert_eq!(b.validate(), Err(WireError::NotFinite { field: "targets" }));
    for w in [0.0f32, -1.0, 1.5, f32::NAN] {
        let mut b = good_batch(3);
        b.items[1].is_weight = w;
        assert!(
            matches!(
                b.validate(),
                Err(WireError::OutOfRange {
                    field: "is_weight",
                    ..
                })
            ),
            "{w}"
        );
    }
    let mut b = good_batch(3);
    b.items[1].step.exec_bend = 9;
    assert!(matches!(
        b.validate(),
        Err(WireError::Step { index: 1, .. })
    ));
    let mut b = good_batch(3);
    b.header.protocol = 5;
    assert!(matches!(
        b.validate(),
        Err(WireError::ProtocolMismatch { found: 5, .. })
    ));
    assert_eq!(BatchStatus::from_u32(1), Some(BatchStatus::RateLimited));
    assert_eq!(BatchStatus::from_u32(3), None);
}

#[test]
fn priority_updates() {
    let mut u: Box<PriorityUpdate> = boxed_zeroed();
    u.protocol = PROTOCOL_VERSION;
    u.len = 2;
    u.items[0].priority = 0.5;
    u.items[1].priority = 1e-3;
    u.validate().unwrap();
    for p in [0.0f32, -1.0, f32::NAN, f32::INFINITY] {
        u.items[1].priority = p;
        assert!(
            matches!(
                u.validate(),
                Err(WireError::OutOfRange {
                    field: "priority",
                    ..
                })
            ),
            "{p}"
        );
    }
    u.items[1].priority = 1.0;
    u.len = MAX_BATCH as u32 + 1;
    assert!(matches!(
        u.validate(),
        Err(WireError::BadLength {
            field: "priority.len",
            ..
        })
    ));
    u.len = 2;
    u.protocol = 0;
    assert!(matches!(
        u.validate(),
        Err(WireError::ProtocolMismatch { .. })
    ));
}

#[test]
fn absurd_magnitudes_are_refused_with_their_field() {
    // One actor's reward of 1e30 overflowed every learner batch holding its rows.
    let e = step_error(2, |s| s.reward = 1e30);
    assert_eq!(
        e,
        WireError::OutOfRange {
            field: "reward",
            value: 1e30f32 as f64
        }
    );
    assert_eq!(e.cause(), "out_of_range");
    let mut c = good_chunk(4);
    c.steps[2].reward = 1e30;
    assert_eq!(c.validate().unwrap_err().cause(), "out_of_range");
    for (field, f) in [
        (
            "reward",
            (|s: &mut StepRecord| s.reward = -2.0 * MAX_ABS_REWARD) as fn(&mut StepRecord),
        ),
        ("value", |s| s.value = 2.0 * MAX_ABS_VALUE),
        ("value", |s| s.value_agent = -2.0 * MAX_ABS_VALUE),
        ("policy_translation_raw", |s| {
            s.policy_translation_raw[1] = -2.0 * MAX_ABS_RAW_TRANSLATION
        }),
        ("policy_logp", |s| s.policy_logp = 2.0 * MIN_LOG_PROB),
        ("policy_logp_bend", |s| {
            s.policy_logp_bend = 2.0 * MIN_LOG_PROB
        }),
    ] {
        let e = step_error(1, f);
        assert!(
            matches!(e, WireError::OutOfRange { field: got, .. } if got == field),
            "{field}: {e:?}"
        );
    }
    // The limits themselves are valid values.
    let mut c = good_chunk(2);
    c.steps[0].reward = -MAX_ABS_REWARD;
    c.steps[1].reward = MAX_ABS_REWARD;
    c.steps[0].value = MAX_ABS_VALUE;
    c.steps[1].value_agent = -MAX_ABS_VALUE;
    c.steps[0].policy_translation_raw = [MAX_ABS_RAW_TRANSLATION, -MAX_ABS_RAW_TRANSLATION, 0.0];
    c.steps[1].policy_logp = MIN_LOG_PROB;
    c.steps[0].policy_logp = MAX_LOG_PROB;
    c.steps[1].policy_logp_bend = MIN_LOG_PROB;
    c.bootstrap_value = -MAX_ABS_VALUE;
    c.validate().unwrap();
    c.bootstrap_value = 1e20;
    assert_eq!(
        c.validate(),
        Err(WireError::OutOfRange {
            field: "bootstrap_value",
            value: 1e20f32 as f64
        })
    );
}

#[test]
fn header_fields_receivers_count_and_label_by_are_bounded() {
    let header_error = |f: fn(&mut ChunkHeader)| {
        let mut c = good_chunk(3);
        f(&mut c.header);
        c.validate()
    };
    // Actor ids label metric series: only the run's actor slots exist.
    assert_eq!(
        header_error(|h| h.actor_id = transport::spec::MAX_ACTORS as u32),
        Err(WireError::OutOfRange {
            field: "actor_id",
            value: transport::spec::MAX_ACTORS as f64
        })
    );
    header_error(|h| h.actor_id = transport::spec::MAX_ACTORS as u32 - 1).unwrap();
    // Receivers compute seq + 1 and first_step + i.
    assert_eq!(
        header_error(|h| h.seq = u64::MAX),
        Err(WireError::OutOfRange {
            field: "seq",
            value: u64::MAX as f64
        })
    );
    header_error(|h| h.seq = MAX_SEQ).unwrap();
    assert_eq!(
        header_error(|h| h.first_step = u64::MAX),
        Err(WireError::OutOfRange {
            field: "first_step",
            value: u64::MAX as f64
        })
    );
    header_error(|h| h.first_step = MAX_FIRST_STEP).unwrap();
    assert_eq!(
        header_error(|h| h.first_step = MAX_FIRST_STEP + 1)
            .unwrap_err()
            .cause(),
        "out_of_range"
    );
}

#[test]
fn absurd_targets_and_priorities_are_refused() {
    let mut b = good_batch(3);
    b.items[1].v_target = MAX_ABS_TARGET;
    b.items[2].adv_h = -MAX_ABS_TARGET;
    b.validate().unwrap();
    b.items[0].ret = 1e30;
    assert_eq!(
        b.validate(),
        Err(WireError::OutOfRange {
            field: "targets",
            value: 1e30f32 as f64
        })
    );
    let mut u: Box<PriorityUpdate> = boxed_zeroed();
    u.protocol = PROTOCOL_VERSION;
    u.len = 1;
    u.items[0].priority = MAX_PRIORITY;
    u.validate().unwrap();
    u.items[0].priority = 1e30;
    assert!(matches!(
        u.validate(),
        Err(WireError::OutOfRange {
            field: "priority",
            ..
        })
    ));
}
