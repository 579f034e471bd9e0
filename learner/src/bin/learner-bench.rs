//! learner-bench: training and inference throughput of the real-size network, in bf16 and f32.
//!
//! Training: the full HI-PPO loss (PPO + value + entropy + BCS + KL, a quarter of the batch
//! human-controlled), forward + backward + gradient clipping + Adam, batch 256, 2 threads,
//! 128x128 RGB. Measured twice at bf16 (mixed precision, `model::precision`): the update alone,
//! and with gathering the batch from 256 `SampledTransition`s (what the learner does per replay
//! answer); then the update alone at f32, for the ratio. Inference: `Policy::act` on 16
//! observations with 1 thread, at both precisions. `bf16_loss_rel_diff` is the largest relative
//! difference of a loss term (total, PPO, value, agent value, entropy, BCS, KL) between bf16 and
//! f32 on one batch with the same parameters, `|b - f| / max(|f|, 0.01)`. The last stdout line
//! is one JSON object.
//!
//! `update_phases_ms` (and `_f32`) split the mean update into forward, loss, backward and
//! optimizer (clipping, Adam, priorities); `gather_ms_b256` times the gather alone.
//!
//! Flags: `--device cpu|cuda` (default cpu; `deploy/cuda-bench.sh` builds against CUDA
//! libtorch and passes `cuda`), `--updates N` (default 12 timed after 3 warm-up), `--infer N` (default 200), `--quick`
//! (4 updates, 50 inference calls: for `deploy/run.sh --bench`).

use std::time::Instant;

use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use hippo_learner::{AdamConfig, Learner, LearnerConfig, LossStats, PriorityParams, TrainBatch};
use hippo_model::{ModelConfig, ObsBatch, Policy, Precision, set_threads};
use hippo_proto::config::AlgoConfig;
use hippo_proto::{OBS_BYTES, SampledTransition, TARGET_DIM, flags};

fn arg(name: &str, default: usize) -> Result<usize> {
    let args: Vec<String> = std::env::args().collect();
    match args.iter().position(|a| a == name) {
        Some(i) => args
            .get(i + 1)
            .with_context(|| format!("{name} needs a value"))?
            .parse()
            .with_context(|| format!("{name}: not a number")),
        None => Ok(default),
    }
}

fn flag_value(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    let i = args.iter().position(|a| a == name)?;
    args.get(i + 1).cloned()
}

/// 256 plausible transitions: random images, a quarter human-controlled.
fn synthetic_items(n: usize, rng: &mut ChaCha8Rng) -> Vec<SampledTransition> {
    let mut items = Vec::with_capacity(n);
    for i in 0..n {
        let mut t: SampledTransition = *hippo_proto::transport::boxed_zeroed::<SampledTransition>();
        t.key.slot = i as u64;
        rng.fill(&mut t.step.rgb[..]);
        for d in 0..TARGET_DIM {
            t.step.target[d] = rng.random_range(-1.0..1.0);
        }
        for d in 0..3 {
            t.step.policy_translation_raw[d] = rng.random_range(-1.5..1.5);
            t.step.human_translation[d] = rng.random_range(-1.0..1.0);
            t.step.exec_translation[d] = t.step.policy_translation_raw[d].tanh();
        }
        t.step.policy_bend = rng.random_range(0..5);
        t.step.human_bend = rng.random_range(0..5);
        // The bend part is at most the joint's share: log pi(bend) in [-1.6, 0].
        t.step.policy_logp_bend = rng.random_range(-1.6..0.0);
        t.step.policy_logp = t.step.policy_logp_bend + rng.random_range(-4.5..-0.5);
        t.step.value = rng.random_range(-1.0..1.0);
        t.step.value_agent = t.step.value + rng.random_range(-0.2..0.2);
        t.reward_rpa = rng.random_range(-0.5..1.0);
        if i % 4 == 0 {
            t.step.flags = flags::INTERVENTION;
            t.adv_h = rng.random_range(-1.0..2.0);
        }
        t.adv_rl = rng.random_range(-1.0..1.0);
        t.ret = t.adv_rl + t.step.value;
        t.v_target = t.ret;
        t.is_weight = rng.random_range(0.2..1.0);
        t.policy_version = 0;
        items.push(t);
    }
    items
}

fn main() -> Result<()> {
    let quick = std::env::args().any(|a| a == "--quick");
    let updates = arg("--updates", if quick { 4 } else { 12 })?;
    let infer_iters = arg("--infer", if quick { 50 } else { 200 })?;
    let warmup = 3;
    let model = ModelConfig::default();
    let lcfg = LearnerConfig::default();
    let algo = AlgoConfig::default();
    let device = match flag_value("--device").as_deref() {
        None | Some("cpu") => tch::Device::Cpu,
        Some("cuda") => {
            if !tch::Cuda::is_available() {
                anyhow::bail!(
                    "--device cuda: libtorch sees no CUDA device (a CPU libtorch, or no driver)"
                );
            }
            tch::Device::Cuda(0)
        }
        Some(other) => anyhow::bail!("--device {other}: expected cpu or cuda"),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);

    // --- training, 2 threads ------------------------------------------------------------------
    set_threads(2);
    let new_learner = || {
        Learner::new(
            &model,
            device,
            0,
            AdamConfig::default(),
            lcfg.loss_config(&algo),
            lcfg.max_grad_norm,
        )
    };
    let mut learner = new_learner()?;
    let params = learner.net().num_params();
    let prio = PriorityParams {
        gap_beta: algo.per_gap_beta,
        epsilon: algo.per_epsilon,
    };
    let items = synthetic_items(256, &mut rng);
    let (batch, info) = TrainBatch::from_sampled(&items, model.obs_side, 0, device)?;

    // The loss terms of one batch at both precisions, same parameters.
    let f32_terms = learner.evaluate_loss(&batch)?;
    learner.set_precision(Precision::Bf16);
    let bf16_terms = learner.evaluate_loss(&batch)?;
    let loss_rel_diff = max_rel_diff(&f32_terms, &bf16_terms);

    // Seconds for the timed updates, and the mean of their phases (ms).
    let time_updates = |learner: &mut Learner| -> Result<(f64, [f64; 4])> {
        for _ in 0..warmup {
            learner.update(&batch, &info, prio)?;
        }
        let mut phases = [0.0; 4];
        let t0 = Instant::now();
        for _ in 0..updates {
            let p = learner.update(&batch, &info, prio)?.phases;
            for (sum, x) in
                phases
                    .iter_mut()
                    .zip([p.forward_ms, p.loss_ms, p.backward_ms, p.optimizer_ms])
            {
                *sum += x / updates as f64;
            }
        }
        Ok((t0.elapsed().as_secs_f64(), phases))
    };
    let phase_json = |p: [f64; 4]| {
        serde_json::json!({
            "forward_ms": p[0], "loss_ms": p[1], "backward_ms": p[2], "optimizer_ms": p[3],
        })
    };
    let (train_s, phases_bf16) = time_updates(&mut learner)?;
    let train_sps = (updates * 256) as f64 / train_s;

    let t0 = Instant::now();
    for _ in 0..updates {
        let (b, i) = TrainBatch::from_sampled(&items, model.obs_side, 0, device)?;
        learner.update(&b, &i, prio)?;
    }
    let gather_sps = (updates * 256) as f64 / t0.elapsed().as_secs_f64();
    // The gather alone: 256 `SampledTransition`s into tensors.
    let t0 = Instant::now();
    for _ in 0..updates {
        std::hint::black_box(TrainBatch::from_sampled(&items, model.obs_side, 0, device)?);
    }
    let gather_ms = t0.elapsed().as_secs_f64() * 1e3 / updates as f64;
    let t0 = Instant::now();
    let mut wbytes = 0;
    for _ in 0..5 {
        wbytes = learner.weights_bytes()?.len();
    }
    let weights_ms = t0.elapsed().as_secs_f64() * 1e3 / 5.0;

    let mut learner_f32 = new_learner()?;
    let (train_f32_s, phases_f32) = time_updates(&mut learner_f32)?;
    let train_f32_sps = (updates * 256) as f64 / train_f32_s;
    drop(learner_f32);

    // --- inference, 1 thread --------------------------------------------------------------------
    set_threads(1);
    let mut policy = Policy::new(&model, device, 0, 1)?;
    let rgb: Vec<u8> = (0..16 * OBS_BYTES).map(|_| rng.random()).collect();
    let target: Vec<[f32; TARGET_DIM]> = (0..16)
        .map(|_| [0.1, -0.2, 0.5, 1.0, 0.3, -0.1, -0.5])
        .collect();
    let obs = ObsBatch {
        rgb: &rgb,
        target: &target,
    };
    let infer_sps = |policy: &mut Policy, p: Precision| -> Result<f64> {
        policy.set_precision(p);
        for _ in 0..10 {
            policy.act(&obs)?;
        }
        let t0 = Instant::now();
        for _ in 0..infer_iters {
            policy.act(&obs)?;
        }
        Ok((infer_iters * 16) as f64 / t0.elapsed().as_secs_f64())
    };
    let infer_bf16_sps = infer_sps(&mut policy, Precision::Bf16)?;
    let infer_f32_sps = infer_sps(&mut policy, Precision::F32)?;

    println!(
        "train bf16: {train_sps:.0} samples/s ({:.1} ms/update of 256), with gather {gather_sps:.0}/s; \
         train f32: {train_f32_sps:.0} samples/s; bf16 loss rel diff {loss_rel_diff:.4}; \
         infer b16 1 thread: bf16 {infer_bf16_sps:.0}, f32 {infer_f32_sps:.0} samples/s; \
         params {params}; weights {wbytes} B in {weights_ms:.2} ms; native bf16: {}",
        train_s * 1e3 / updates as f64,
        hippo_model::cpu_has_native_bf16(),
    );
    let json = serde_json::json!({
        "train_samples_per_s": train_sps,
        "train_ms_per_update_b256": train_s * 1e3 / updates as f64,
        "train_with_gather_samples_per_s": gather_sps,
        "train_samples_per_s_f32": train_f32_sps,
        "update_phases_ms": phase_json(phases_bf16),
        "update_phases_ms_f32": phase_json(phases_f32),
        "gather_ms_b256": gather_ms,
        "train_ms_per_update_b256_f32": train_f32_s * 1e3 / updates as f64,
        "bf16_loss_rel_diff": loss_rel_diff,
        "infer_samples_per_s_batch16_1thread": infer_bf16_sps,
        "infer_samples_per_s_batch16_1thread_f32": infer_f32_sps,
        "precision": "bf16",
        // What `precision = "auto"` resolves to here: the precision real runs train at.
        "auto_precision": hippo_model::PrecisionPref::Auto.resolve(device).name(),
        "cpu_native_bf16": hippo_model::cpu_has_native_bf16(),
        "params": params,
        "weights_bytes": wbytes,
        "weights_encode_ms": weights_ms,
        "threads_train": 2,
        "device": format!("{device:?}"),
        "batch": 256,
        "obs_side": model.obs_side,
        "timed_updates": updates,
    });
    println!("{json}");
    Ok(())
}

/// The largest relative difference of the loss terms, `|b - f| / max(|f|, 0.01)`.
fn max_rel_diff(f: &LossStats, b: &LossStats) -> f64 {
    f.terms()
        .iter()
        .zip(b.terms())
        .map(|(f, b)| (b - f).abs() / f.abs().max(0.01))
        .fold(0.0, f64::max)
}
