//! Sampling statistics and importance weights through the server, on hand-computed examples.

use hippo_proto::config::AlgoConfig;
use hippo_proto::transport::boxed_zeroed;
use hippo_proto::{
    MAX_BATCH, PROTOCOL_VERSION, PriorityItem, PriorityUpdate, SampleRequest, SampledBatch,
};
use hippo_replay::testkit::{ChunkId, chunk};
use hippo_replay::{ReplayConfig, ReplayServer};

fn server(capacity: usize, algo: AlgoConfig) -> ReplayServer {
    let cfg = ReplayConfig {
        capacity_transitions: capacity,
        min_size_to_sample: 1,
        samples_per_insert: 0.0,
        sample_timeout_s: 0.0,
        metrics_port: 0,
        seed: 12345,
        ..ReplayConfig::default()
    };
    ReplayServer::with_store(cfg, algo).unwrap()
}

/// Inserts one chunk of `rhos.len()` steps and gives step i priority rhos[i].
fn fill(s: &ReplayServer, rhos: &[f32]) {
    s.insert(&chunk(
        ChunkId {
            actor_id: 1,
            incarnation: 1,
            seq: 0,
        },
        rhos.len(),
        0,
    ))
    .unwrap();
    let mut upd = boxed_zeroed::<PriorityUpdate>();
    upd.protocol = PROTOCOL_VERSION;
    let mut keys = Vec::new();
    s.for_each_live(|m, _| {
        keys.push(hippo_proto::TransitionKey {
            slot: m.generation % rhos.len() as u64,
            generation: m.generation,
        })
    });
    assert_eq!(keys.len(), rhos.len());
    for (i, (k, r)) in keys.iter().zip(rhos).enumerate() {
        upd.items[i] = PriorityItem {
            key: *k,
            priority: *r,
            _reserved: 0,
        };
    }
    upd.len = rhos.len() as u32;
    let rep = s.update_priorities(&upd).unwrap();
    assert_eq!(rep.applied, rhos.len());
}

fn request(beta: f32) -> SampleRequest {
    SampleRequest {
        protocol: PROTOCOL_VERSION,
        batch: MAX_BATCH as u32,
        request_id: 7,
        learner_version: 0,
        beta_is: beta,
        _reserved: 0,
    }
}

/// Sample counts per slot over `batches` minibatches of 256.
fn frequencies(s: &ReplayServer, n: usize, batches: usize) -> Vec<u64> {
    let mut counts = vec![0u64; n];
    let mut b = boxed_zeroed::<SampledBatch>();
    for _ in 0..batches {
        assert_eq!(
            s.sample(&request(0.5), &mut b),
            hippo_proto::BatchStatus::Ok
        );
        for t in b.valid_items() {
            counts[t.key.slot as usize] += 1;
        }
    }
    counts
}

fn chi_square(counts: &[u64], probs: &[f64]) -> f64 {
    let n: u64 = counts.iter().sum();
    counts
        .iter()
        .zip(probs)
        .map(|(&c, &p)| {
            let e = p * n as f64;
            (c as f64 - e).powi(2) / e
        })
        .sum()
}

/// Chi-square critical value, 7 degrees of freedom, p = 0.001.
const CHI2_7DF_P001: f64 = 24.322;

#[test]
fn frequencies_follow_rho_to_the_alpha() {
    let alpha = 0.6f64;
    let s = server(
        8,
        AlgoConfig {
            per_alpha: alpha as f32,
            ..AlgoConfig::default()
        },
    );
    let rhos = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0];
    fill(&s, &rhos);
    let counts = frequencies(&s, 8, 200);
    let mass: Vec<f64> = rhos.iter().map(|r| (*r as f64).powf(alpha)).collect();
    let total: f64 = mass.iter().sum();
    let p: Vec<f64> = mass.iter().map(|m| m / total).collect();
    let chi2 = chi_square(&counts, &p);
    assert!(chi2 < CHI2_7DF_P001, "chi2 {chi2} counts {counts:?}");
    // The test has power: the same counts are far from alpha = 1 and from uniform.
    let lin: Vec<f64> = rhos.iter().map(|r| *r as f64 / 36.0).collect();
    assert!(chi_square(&counts, &lin) > 10.0 * CHI2_7DF_P001);
    assert!(chi_square(&counts, &[0.125; 8]) > 10.0 * CHI2_7DF_P001);
}

#[test]
fn alpha_zero_is_uniform() {
    let s = server(
        8,
        AlgoConfig {
            per_alpha: 0.0,
            ..AlgoConfig::default()
        },
    );
    fill(&s, &[1.0, 2.0, 3.0, 4.0, 50.0, 60.0, 70.0, 80.0]);
    let counts = frequencies(&s, 8, 200);
    let chi2 = chi_square(&counts, &[0.125; 8]);
    assert!(chi2 < CHI2_7DF_P001, "chi2 {chi2} counts {counts:?}");
}

#[test]
fn per_off_is_uniform_with_unit_weights() {
    let s = server(
        8,
        AlgoConfig {
            per: false,
            ..AlgoConfig::default()
        },
    );
    fill(&s, &[1.0, 2.0, 3.0, 4.0, 50.0, 60.0, 70.0, 80.0]);
    let counts = frequencies(&s, 8, 200);
    assert!(
        chi_square(&counts, &[0.125; 8]) < CHI2_7DF_P001,
        "{counts:?}"
    );
    let mut b = boxed_zeroed::<SampledBatch>();
    s.sample(&request(1.0), &mut b);
    assert!(b.valid_items().iter().all(|t| t.is_weight == 1.0));
}

#[test]
fn importance_weights_by_hand() {
    // rho = [1, 4, 9, 16], alpha = 0.5: masses [1, 2, 3, 4], total 10, N = 4, P = [.1, .2, .3, .4].
    // beta = 1: (N P)^-1 = [2.5, 1.25, 0.8333, 0.625]; / max 2.5 = [1, 0.5, 1/3, 0.25].
    // beta = 0.5: (N P)^-0.5 = [1.5811, 1.1180, 0.9129, 0.7906]; / 1.5811 = [1, 0.7071, 0.5774, 0.5].
    let s = server(
        4,
        AlgoConfig {
            per_alpha: 0.5,
            ..AlgoConfig::default()
        },
    );
    fill(&s, &[1.0, 4.0, 9.0, 16.0]);
    let want = [
        (1.0f32, [1.0f32, 0.5, 1.0 / 3.0, 0.25]),
        (
            0.5,
            [1.0, std::f32::consts::FRAC_1_SQRT_2, 0.577_350_3, 0.5],
        ),
        (0.0, [1.0; 4]),
    ];
    let mut b = boxed_zeroed::<SampledBatch>();
    for (beta, w) in want {
        assert_eq!(
            s.sample(&request(beta), &mut b),
            hippo_proto::BatchStatus::Ok
        );
        let mut seen = [false; 4];
        for t in b.valid_items() {
            let slot = t.key.slot as usize;
            seen[slot] = true;
            assert!(
                (t.is_weight - w[slot]).abs() < 1e-6,
                "beta {beta} slot {slot}: {} vs {}",
                t.is_weight,
                w[slot]
            );
        }
        assert_eq!(
            seen, [true; 4],
            "256 stratified draws over 4 slots hit every slot"
        );
        b.validate().unwrap();
    }
}

#[test]
fn new_data_enters_at_the_current_maximum() {
    let s = server(
        16,
        AlgoConfig {
            per_alpha: 0.5,
            ..AlgoConfig::default()
        },
    );
    fill(&s, &[1.0, 4.0, 9.0, 16.0]);
    // A second chunk: its 4 steps enter at rho = 16 (mass 4, the current max).
    s.insert(&chunk(
        ChunkId {
            actor_id: 1,
            incarnation: 1,
            seq: 1,
        },
        4,
        0,
    ))
    .unwrap();
    let mut rhos = Vec::new();
    s.for_each_live(|m, _| rhos.push(m.priority));
    assert_eq!(rhos, vec![1.0, 4.0, 9.0, 16.0, 16.0, 16.0, 16.0, 16.0]);
}
