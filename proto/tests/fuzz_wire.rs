//! Every wire type's `validate()` over arbitrary and over mutated valid bytes: it returns Ok or
//! Err, never panics (hippo_proto::fuzz; the cargo-fuzz target `wire` runs the same entry).

use hippo_proto::fuzz::{WireKind, wire, wire_input};
use hippo_proto::{
    BEND_NONE, Chunk, Frame, HumanCommand, MAX_ABS_REWARD, MAX_BATCH, PROTOCOL_VERSION,
    PriorityUpdate, SampleRequest, SampledBatch, StepRecord, WatchRequest, WeightsHeader,
    boxed_zeroed, command,
};
use hippo_testkit::fuzz::fuzz;
use proptest::prelude::*;

/// Bytes of up to the largest image-free input (a `SampledBatch`'s is 43 KB): short inputs set
/// headers, long ones every step.
fn any_input() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        4 => prop::collection::vec(any::<u8>(), 0..256),
        1 => prop::collection::vec(any::<u8>(), 0..48 * 1024),
    ]
}

#[test]
fn arbitrary_bytes_never_panic_a_validate() {
    fuzz("wire/bytes", 3_000, any_input(), |b| wire(b));
}

/// A valid value of `kind` (sized by `n`), as a fuzz input.
fn valid(kind: WireKind, n: usize, payload: &[u8]) -> Vec<u8> {
    match kind {
        WireKind::StepRecord => wire_input(kind, &*boxed_zeroed::<StepRecord>()),
        WireKind::ChunkHeader => wire_input(kind, &boxed_zeroed::<Chunk>().header),
        WireKind::Chunk => {
            let mut c = boxed_zeroed::<Chunk>();
            c.header.protocol = PROTOCOL_VERSION;
            c.header.len = (n % 16 + 1) as u32;
            wire_input(kind, &*c)
        }
        WireKind::WeightsHeader => {
            let mut v = wire_input(kind, &WeightsHeader::for_payload(n as u64, payload));
            v.extend_from_slice(payload);
            v
        }
        WireKind::SampleRequest => {
            let mut r = boxed_zeroed::<SampleRequest>();
            r.protocol = PROTOCOL_VERSION;
            r.batch = (n % MAX_BATCH + 1) as u32;
            r.beta_is = 0.5;
            wire_input(kind, &*r)
        }
        WireKind::SampledBatch => {
            let mut b = boxed_zeroed::<SampledBatch>();
            b.header.protocol = PROTOCOL_VERSION;
            b.header.len = (n % (MAX_BATCH + 1)) as u32;
            b.items.iter_mut().for_each(|t| t.is_weight = 1.0);
            wire_input(kind, &*b)
        }
        WireKind::PriorityUpdate => {
            let mut u = boxed_zeroed::<PriorityUpdate>();
            u.protocol = PROTOCOL_VERSION;
            u.len = (n % (MAX_BATCH + 1)) as u32;
            u.items.iter_mut().for_each(|t| t.priority = 1.0);
            wire_input(kind, &*u)
        }
        WireKind::WatchRequest => wire_input(kind, &WatchRequest::new(1, (n % 64) as u32, 3)),
        WireKind::HumanCommand => {
            let z = (n % 11) as f32 / 10.0;
            let c = HumanCommand::new(1, 2, command::HOLD, [0.0, 0.0, z], BEND_NONE, 4);
            wire_input(kind, &c)
        }
        WireKind::Frame => {
            let mut f = boxed_zeroed::<Frame>();
            f.protocol = PROTOCOL_VERSION;
            f.envs = (n % 64 + 1) as u32;
            f.max_depth_m = 0.2;
            wire_input(kind, &*f)
        }
    }
}

/// Values at and around the edges the checks draw.
const EDGES: [f32; 10] = [
    f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    1e30,
    -1e30,
    MAX_ABS_REWARD,
    MAX_ABS_REWARD * 1.001,
    -0.0,
    1.000_001,
    f32::MIN_POSITIVE,
];

#[derive(Debug, Clone)]
enum Edit {
    Byte(usize, u8),
    /// An edge value at a 4-byte-aligned position (every f32 and u32 field is aligned in the
    /// image-free input after the selector byte).
    Edge(usize, usize),
    Word(usize, u32),
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    let edit = prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(p, b)| Edit::Byte(p, b)),
        (any::<usize>(), 0..EDGES.len()).prop_map(|(p, e)| Edit::Edge(p, e)),
        (any::<usize>(), any::<u32>()).prop_map(|(p, w)| Edit::Word(p, w)),
    ];
    prop::collection::vec(edit, 0..4)
}

fn apply(mut input: Vec<u8>, edits: &[Edit], near_head: bool) -> Vec<u8> {
    // Most edits land in the first 512 bytes (headers, the first steps), where a single change
    // decides acceptance; the rest anywhere.
    let body = input.len() - 1;
    let span = if near_head { body.min(512) } else { body };
    if span == 0 {
        return input;
    }
    let put = |input: &mut Vec<u8>, p: usize, bytes: &[u8]| {
        let at = 1 + (p % span) / 4 * 4;
        let end = (at + bytes.len()).min(input.len());
        input[at..end].copy_from_slice(&bytes[..end - at]);
    };
    for e in edits {
        match *e {
            Edit::Byte(p, b) => {
                let at = 1 + p % span;
                input[at] = b;
            }
            Edit::Edge(p, i) => put(&mut input, p, &EDGES[i].to_le_bytes()),
            Edit::Word(p, w) => put(&mut input, p, &w.to_le_bytes()),
        }
    }
    input
}

#[test]
fn mutated_valid_values_are_accepted_or_refused_never_panic() {
    let strategy = (
        0..WireKind::ALL.len(),
        any::<usize>(),
        prop::collection::vec(any::<u8>(), 0..64),
        edits(),
        any::<bool>(),
    );
    let run = fuzz(
        "wire/mutated",
        1_500,
        strategy,
        |(k, n, payload, edits, near_head)| {
            let input = apply(valid(WireKind::ALL[*k], *n, payload), edits, *near_head);
            wire(&input)
        },
    );
    // The generator reaches both sides of the checks: unchanged and harmless edits pass.
    assert!(run.accepted > run.cases / 10, "{run:?}");
    assert!(run.accepted < run.cases, "{run:?}");
}

#[test]
fn the_fuzz_input_of_a_valid_value_is_accepted_and_an_edit_refused() {
    for (i, kind) in WireKind::ALL.into_iter().enumerate() {
        let v = valid(kind, 7, b"payload");
        assert!(wire(&v), "{kind:?}");
        assert_eq!(v[0] as usize, i);
    }
    // A reward beyond the wire bound in the first step of a chunk: 4 + 56 header bytes, then
    // `reward` among the step's fields.
    let mut c = boxed_zeroed::<Chunk>();
    c.header.protocol = PROTOCOL_VERSION;
    c.header.len = 1;
    c.steps[0].reward = MAX_ABS_REWARD * 2.0;
    assert!(!wire(&wire_input(WireKind::Chunk, &*c)));
    c.steps[0].reward = MAX_ABS_REWARD;
    assert!(wire(&wire_input(WireKind::Chunk, &*c)));
}
