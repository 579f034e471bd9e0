//! The network and the actors' inference API: shapes, sampling statistics, log-probabilities,
//! determinism, and the weights broadcast format.

mod common;

use common::*;
use hippo_model::{
    DecodeError, DriveState, ModelConfig, ObsBatch, Policy, PolicyNet, decode_weights,
    sample_categorical,
};
use hippo_proto::TARGET_DIM;
use tch::{Device, Kind, Tensor};

fn obs(cfg: &ModelConfig, n: usize, seed: u8) -> (Vec<u8>, Vec<[f32; TARGET_DIM]>) {
    let rgb: Vec<u8> = (0..n * cfg.obs_bytes())
        .map(|i| (i as u8).wrapping_mul(31).wrapping_add(seed))
        .collect();
    let target = (0..n)
        .map(|i| [0.1 * i as f32, -0.2, 0.5, 1.0, 0.3, -0.1, -0.5])
        .collect();
    (rgb, target)
}

#[test]
fn default_network_has_the_papers_shape() {
    let cfg = ModelConfig::default();
    assert_eq!(cfg.conv_sides().unwrap(), [31, 14, 6]);
    let net = PolicyNet::new(&cfg, Device::Cpu, 0).unwrap();
    // conv 3*32*64+32, 32*64*16+64, 64*64*9+64; fc 2304*128+128; hidden 135*128+128 (128 features + the
    // 7-entry state vector);
    // heads 128*3+3, 128*5+5, 128+1 (V), 128+1 (V^A), 128*2+2 (axis offset); log_std 3:
    // 389,935 in all.
    let want = (3 * 32 * 64 + 32)
        + (32 * 64 * 16 + 64)
        + (64 * 64 * 9 + 64)
        + (2304 * 128 + 128)
        + (135 * 128 + 128)
        + (128 * 3 + 3)
        + (128 * 5 + 5)
        + (128 + 1)
        + (128 + 1)
        + (128 * 2 + 2)
        + 3;
    assert_eq!(want, 389_935);
    assert_eq!(net.num_params(), want);
    let x = Tensor::zeros([2, 128, 128, 3], (Kind::Uint8, Device::Cpu));
    let t = Tensor::zeros([2, TARGET_DIM as i64], (Kind::Float, Device::Cpu));
    net.check_input(&x, &t).unwrap();
    let o = net.forward(&x, &t);
    assert_eq!(o.mean.size(), [2, 3]);
    assert_eq!(o.log_std.size(), [3]);
    assert_eq!(o.logits.size(), [2, 5]);
    assert_eq!(o.axis_offset.size(), [2, 2]);
    assert_eq!(o.value.size(), [2]);
    assert_eq!(o.value_agent.size(), [2]);
    // Same initialisation law as the value head (gain 1), but its own draws.
    let vars = net.var_store().variables();
    let (wv, wa) = (&vars["value.weight"], &vars["value_agent.weight"]);
    assert_eq!(wv.size(), wa.size());
    assert!(wv.not_equal_tensor(wa).sum(Kind::Int64).int64_value(&[]) > 0);
    let bound = (3.0f64 / 128.0).sqrt();
    assert!(wa.abs().max().double_value(&[]) <= bound);
    assert!(wa.abs().max().double_value(&[]) > 0.5 * bound);
    // Wrong shapes are typed errors, not panics.
    let bad = Tensor::zeros([2, 64, 64, 3], (Kind::Uint8, Device::Cpu));
    assert!(net.check_input(&bad, &t).is_err());
    assert!(
        ModelConfig {
            obs_side: 20,
            ..ModelConfig::tiny()
        }
        .validate()
        .is_err()
    );
}

#[test]
fn same_seed_same_parameters_and_samples() {
    let cfg = ModelConfig::tiny();
    let (rgb, target) = obs(&cfg, 4, 3);
    let o = ObsBatch {
        rgb: &rgb,
        target: &target,
    };
    let mut a = Policy::new(&cfg, Device::Cpu, 5, 9).unwrap();
    let mut b = Policy::new(&cfg, Device::Cpu, 5, 9).unwrap();
    assert_eq!(a.weights_bytes().unwrap(), b.weights_bytes().unwrap());
    assert_eq!(a.act(&o).unwrap(), b.act(&o).unwrap());
    let mut c = Policy::new(&cfg, Device::Cpu, 5, 10).unwrap();
    assert_ne!(a.act(&o).unwrap().raw, c.act(&o).unwrap().raw);
    let d = Policy::new(&cfg, Device::Cpu, 6, 9).unwrap();
    assert_ne!(a.weights_bytes().unwrap(), d.weights_bytes().unwrap());
    // Saving and restoring the RNG continues the same stream.
    let s = a.rng_state();
    let x = a.act(&o).unwrap();
    a.set_rng_state(&s).unwrap();
    assert_eq!(a.act(&o).unwrap(), x);
}

#[test]
fn act_reports_the_exact_joint_log_probability() {
    let cfg = ModelConfig::tiny();
    let (rgb, target) = obs(&cfg, 6, 1);
    let mut p = Policy::new(&cfg, Device::Cpu, 2, 3).unwrap();
    let out = p
        .act(&ObsBatch {
            rgb: &rgb,
            target: &target,
        })
        .unwrap();
    let x = Tensor::from_slice(&rgb).view([6, 36, 36, 3]);
    let flat: Vec<f32> = target.iter().flatten().copied().collect();
    let t = Tensor::from_slice(&flat).view([6, TARGET_DIM as i64]);
    let f = tch::no_grad(|| p.net().forward(&x, &t));
    let (mean, ls, logits, v, va) = (
        vals(&f.mean),
        vals(&f.log_std),
        vals(&f.logits),
        vals(&f.value),
        vals(&f.value_agent),
    );
    for i in 0..6 {
        let u = out.raw[i].map(|x| x as f64);
        let m = [mean[3 * i], mean[3 * i + 1], mean[3 * i + 2]];
        let lg: [f64; 5] = std::array::from_fn(|j| logits[5 * i + j]);
        let want = joint_logp(u, m, [ls[0], ls[1], ls[2]], &lg, out.bend[i] as usize);
        assert!(
            (out.logp[i] as f64 - want).abs() < 1e-4,
            "row {i}: {} vs {want}",
            out.logp[i]
        );
        // The bend part on its own: log softmax(logits)[bend].
        let want_bend = log_softmax(&lg)[out.bend[i] as usize];
        assert!(
            (out.logp_bend[i] as f64 - want_bend).abs() < 1e-5,
            "row {i}: {} vs {want_bend}",
            out.logp_bend[i]
        );
        assert!(out.logp_bend[i] <= 0.0);
        assert!((out.value[i] as f64 - v[i]).abs() < 1e-6);
        assert!((out.value_agent[i] as f64 - va[i]).abs() < 1e-6);
        for d in 0..3 {
            assert_eq!(out.action[i][d], out.raw[i][d].tanh());
            assert!(out.action[i][d].abs() <= 1.0);
        }
        assert!(out.bend[i] < 5);
    }
    // Greedy: tanh(mean) and the arg-max bend.
    let g = p
        .act_greedy(&ObsBatch {
            rgb: &rgb,
            target: &target,
        })
        .unwrap();
    for i in 0..6 {
        assert!((g.raw[i][0] as f64 - mean[3 * i]).abs() < 1e-6);
        let lg = &logits[5 * i..5 * i + 5];
        let best = (0..5).max_by(|a, b| lg[*a].total_cmp(&lg[*b])).unwrap();
        assert_eq!(g.bend[i] as usize, best);
        let lg5: [f64; 5] = std::array::from_fn(|j| lg[j]);
        assert!((g.logp_bend[i] as f64 - log_softmax(&lg5)[best]).abs() < 1e-5);
        assert!((g.value_agent[i] as f64 - va[i]).abs() < 1e-6);
    }
    // The deterministic driver fills the same fields for the code it chose.
    let mut st = vec![DriveState::default(); 6];
    let d = p
        .act_deterministic(
            &ObsBatch {
                rgb: &rgb,
                target: &target,
            },
            &mut st,
        )
        .unwrap();
    for i in 0..6 {
        let lg: [f64; 5] = std::array::from_fn(|j| logits[5 * i + j]);
        let want = log_softmax(&lg)[d.bend[i] as usize];
        assert!((d.logp_bend[i] as f64 - want).abs() < 1e-5, "row {i}");
        assert!((d.value_agent[i] as f64 - va[i]).abs() < 1e-6);
    }
}

#[test]
fn samples_follow_the_policy_distribution() {
    // 4,000 copies of one observation: the raw translation's mean and standard deviation match
    // the Gaussian head (4-sigma bounds), and bend frequencies pass a chi-square test against
    // softmax(logits) (4 degrees of freedom, 99.9% critical value 18.47).
    let cfg = ModelConfig::tiny();
    let n = 4000;
    let (one, t1v) = obs(&cfg, 1, 7);
    let rgb: Vec<u8> = one
        .iter()
        .copied()
        .cycle()
        .take(n * cfg.obs_bytes())
        .collect();
    let target = vec![t1v[0]; n];
    let mut p = Policy::new(&cfg, Device::Cpu, 4, 11).unwrap();
    let out = p
        .act(&ObsBatch {
            rgb: &rgb,
            target: &target,
        })
        .unwrap();
    let g = p
        .act_greedy(&ObsBatch {
            rgb: &rgb[..cfg.obs_bytes()],
            target: &target[..1],
        })
        .unwrap();
    let sigma = cfg.log_std_init.exp() as f64;
    for d in 0..3 {
        let xs: Vec<f64> = out.raw.iter().map(|r| r[d] as f64).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!(
            (mean - g.raw[0][d] as f64).abs() < 4.0 * sigma / (n as f64).sqrt(),
            "dim {d}"
        );
        assert!(
            (sd - sigma).abs() < 4.0 * sigma / (2.0 * n as f64).sqrt(),
            "dim {d}: sd {sd}"
        );
    }
    let x = Tensor::from_slice(&one).view([1, 36, 36, 3]);
    let t = Tensor::from_slice(&t1v[0]).view([1, TARGET_DIM as i64]);
    let probs = vals(
        &tch::no_grad(|| p.net().forward(&x, &t))
            .logits
            .softmax(-1, Kind::Double),
    );
    let mut counts = [0f64; 5];
    for b in &out.bend {
        counts[*b as usize] += 1.0;
    }
    let chi2: f64 = (0..5)
        .map(|j| (counts[j] - n as f64 * probs[j]).powi(2) / (n as f64 * probs[j]))
        .sum();
    assert!(chi2 < 18.47, "chi2 {chi2}, counts {counts:?}, p {probs:?}");
}

#[test]
fn inverse_cdf_sampling_covers_each_class_by_its_mass() {
    let logits = [0f32, 2f32.ln(), 0.0, 0.0, -f32::INFINITY];
    // masses 1/5, 2/5, 1/5, 1/5, 0 -> CDF 0.2, 0.6, 0.8, 1.0
    assert_eq!(sample_categorical(&logits, 0.0), 0);
    assert_eq!(sample_categorical(&logits, 0.19), 0);
    assert_eq!(sample_categorical(&logits, 0.21), 1);
    assert_eq!(sample_categorical(&logits, 0.59), 1);
    assert_eq!(sample_categorical(&logits, 0.61), 2);
    assert_eq!(sample_categorical(&logits, 0.99), 3);
}

#[test]
fn weights_round_trip_and_refusals() {
    let cfg = ModelConfig::tiny();
    let (rgb, target) = obs(&cfg, 3, 2);
    let o = ObsBatch {
        rgb: &rgb,
        target: &target,
    };
    let mut src = Policy::new(&cfg, Device::Cpu, 1, 0).unwrap();
    let bytes = src.weights_bytes().unwrap();
    assert_eq!(
        bytes,
        src.weights_bytes().unwrap(),
        "encoding is deterministic"
    );
    let mut dst = Policy::new(&cfg, Device::Cpu, 2, 0).unwrap();
    assert_ne!(dst.weights_bytes().unwrap(), bytes);
    dst.load_weights(&bytes).unwrap();
    assert_eq!(dst.weights_bytes().unwrap(), bytes);
    assert_eq!(dst.act(&o).unwrap(), src.act(&o).unwrap());
    let mut built = Policy::from_weights(&bytes, Device::Cpu, 0).unwrap();
    assert_eq!(built.net().config(), &cfg);
    let mut src2 = Policy::new(&cfg, Device::Cpu, 1, 0).unwrap();
    assert_eq!(built.act(&o).unwrap(), src2.act(&o).unwrap());

    // Another architecture: refused, naming the key; the parameters stay as they were.
    let other = ModelConfig {
        hidden_dim: 16,
        ..cfg.clone()
    };
    let p_other = Policy::new(&other, Device::Cpu, 1, 0).unwrap();
    let before = p_other.weights_bytes().unwrap();
    match p_other.load_weights(&bytes) {
        Err(DecodeError::Architecture(d)) => {
            assert!(
                d.iter()
                    .any(|x| x.starts_with("hidden_dim: here 16, file 32")),
                "{d:?}"
            )
        }
        other => panic!("expected an architecture error, got {other:?}"),
    }
    assert_eq!(p_other.weights_bytes().unwrap(), before);

    // One flipped bit: checksum error. Truncation and a damaged length prefix are refused too
    // (the container's own refusals are in tests/safetensors_files.rs).
    let mut bad = bytes.clone();
    bad[bytes.len() / 2] ^= 0x10;
    assert!(matches!(
        decode_weights(&bad),
        Err(DecodeError::Checksum { .. })
    ));
    assert!(decode_weights(&bytes[..100]).is_err());
    assert!(decode_weights(&[]).is_err());
    let mut length = bytes.clone();
    length[0] = b'X';
    assert!(decode_weights(&length).is_err());
}

#[test]
fn the_initial_policy_mostly_does_not_bend() {
    // bend_none_prior 0.8 sets the bend head's bias to (0, 0, 0, 0, ln 16); the 0.01-gain weights
    // move the logits only slightly, so P(none) is 16 / (4 + 16) = 0.8 within a few hundredths.
    let mut cfg = ModelConfig::tiny();
    cfg.bend_none_prior = 0.8;
    let net = PolicyNet::new(&cfg, Device::Cpu, 3).unwrap();
    let (rgb, target) = obs(&cfg, 4, 9);
    let x = Tensor::from_slice(&rgb).view([4, cfg.obs_side as i64, cfg.obs_side as i64, 3]);
    let t = Tensor::from_slice(&target.concat()).view([4, TARGET_DIM as i64]);
    let out = tch::no_grad(|| net.forward(&x, &t));
    let p = out.logits.softmax(-1, Kind::Float);
    for i in 0..4 {
        let none = p.double_value(&[i, 4]);
        assert!((none - 0.8).abs() < 0.02, "row {i}: P(none) = {none}");
        for k in 0..4 {
            let b = p.double_value(&[i, k]);
            assert!((b - 0.05).abs() < 0.01, "row {i} bend {k}: {b}");
        }
    }
    // The tiny default (0.2) is the uniform start.
    let net = PolicyNet::new(&ModelConfig::tiny(), Device::Cpu, 3).unwrap();
    let out = tch::no_grad(|| net.forward(&x, &t));
    let none = out.logits.softmax(-1, Kind::Float).double_value(&[0, 4]);
    assert!((none - 0.2).abs() < 0.02, "{none}");
    let mut bad = ModelConfig::tiny();
    bad.bend_none_prior = 1.0;
    assert!(bad.validate().is_err());
}
