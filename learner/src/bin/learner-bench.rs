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
//! `train_cpu_ms_per_update_b256` (and `_f32`) is the process's CPU time per update: on a
//! machine other work shares, wall time swings (OpenMP threads wait for a preempted peer at every
//! barrier) far more than CPU time does. `page_faults_per_update` counts minor page faults.
//! `train_gflop_s` is `train_mflop_per_sample` (the encoder's forward, weight-gradient and
//! input-gradient FLOP, analytic) times the rate; `matmul_gflop_s_bf16` / `_f32`, a 2048-square
//! matrix product on the same two threads measured in the same call, is the ceiling to read it
//! against.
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

/// This process's (minor page faults, CPU seconds: user + system) so far
/// (`getrusage(RUSAGE_SELF)`). A minor fault is a page the allocator gave back to the kernel
/// and touched again.
fn usage() -> (i64, f64) {
    // SAFETY: getrusage writes into the zeroed struct we pass; no other memory is touched.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    if rc != 0 {
        return (-1, f64::NAN);
    }
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    (ru.ru_minflt, secs(ru.ru_utime) + secs(ru.ru_stime))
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
    // (wall seconds, mean phases in ms, page faults per update, CPU ms per update)
    let time_updates = |learner: &mut Learner| -> Result<(f64, [f64; 4], f64, f64)> {
        for _ in 0..warmup {
            learner.update(&batch, &info, prio)?;
        }
        let mut phases = [0.0; 4];
        let (faults0, cpu0) = usage();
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
        let wall = t0.elapsed().as_secs_f64();
        let (faults1, cpu1) = usage();
        let n = updates as f64;
        Ok((
            wall,
            phases,
            (faults1 - faults0) as f64 / n,
            (cpu1 - cpu0) * 1e3 / n,
        ))
    };
    let phase_json = |p: [f64; 4]| {
        serde_json::json!({
            "forward_ms": p[0], "loss_ms": p[1], "backward_ms": p[2], "optimizer_ms": p[3],
        })
    };
    let (train_s, phases_bf16, faults_bf16, cpu_bf16) = time_updates(&mut learner)?;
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

    let flop = train_flop_per_sample(&model)?;
    let ceiling_bf16 = matmul_gflop_s(tch::Kind::BFloat16, 2048);
    let ceiling_f32 = matmul_gflop_s(tch::Kind::Float, 2048);

    let mut learner_f32 = new_learner()?;
    let (train_f32_s, phases_f32, faults_f32, cpu_f32) = time_updates(&mut learner_f32)?;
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
        "train_gflop_s": train_sps * flop / 1e9,
        "train_gflop_s_f32": train_f32_sps * flop / 1e9,
        "matmul_gflop_s_bf16": ceiling_bf16,
        "matmul_gflop_s_f32": ceiling_f32,
        "train_mflop_per_sample": flop / 1e6,
        "page_faults_per_update": faults_bf16,
        "train_cpu_ms_per_update_b256": cpu_bf16,
        "train_cpu_ms_per_update_b256_f32": cpu_f32,
        "page_faults_per_update_f32": faults_f32,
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

/// Multiply-adds of the encoder (three convolutions and the feature layer) for one sample,
/// first layer apart: (conv1, the rest). The heads add under 0.5 %.
fn encoder_macs(m: &ModelConfig) -> Result<(f64, f64)> {
    let sides = m.conv_sides()?;
    let mut in_ch = hippo_proto::OBS_CHANNELS as f64;
    let mut per_layer = Vec::new();
    for (((k, _), out), side) in hippo_model::CONV_LAYERS
        .iter()
        .zip(m.conv_channels)
        .zip(sides)
    {
        per_layer.push((side * side) as f64 * out as f64 * in_ch * (k * k) as f64);
        in_ch = out as f64;
    }
    let fc = in_ch * (sides[2] * sides[2]) as f64 * m.feature_dim as f64;
    Ok((per_layer[0], per_layer[1..].iter().sum::<f64>() + fc))
}

/// FLOP of one training sample in the encoder: forward, weight gradient, input gradient (none
/// for conv1, whose input is the image): 2 x (3 x MACs - conv1's).
fn train_flop_per_sample(m: &ModelConfig) -> Result<f64> {
    let (first, rest) = encoder_macs(m)?;
    Ok(2.0 * (2.0 * first + 3.0 * rest))
}

/// GFLOP/s of libtorch's best case on this machine now: a square matrix product of `n` in
/// `kind` on the current thread count, repeated for about half a second. The ceiling the
/// training's GFLOP/s is read against (the machine's speed drifts; this drifts with it).
fn matmul_gflop_s(kind: tch::Kind, n: i64) -> f64 {
    let opts = (kind, tch::Device::Cpu);
    let a = tch::Tensor::randn([n, n], opts);
    let b = tch::Tensor::randn([n, n], opts);
    let _ = a.matmul(&b);
    let t0 = Instant::now();
    let mut reps = 0;
    while reps < 3 || t0.elapsed().as_secs_f64() < 0.5 {
        let _ = std::hint::black_box(a.matmul(&b));
        reps += 1;
    }
    2.0 * (n * n * n) as f64 * reps as f64 / t0.elapsed().as_secs_f64() / 1e9
}

/// The largest relative difference of the loss terms, `|b - f| / max(|f|, 0.01)`.
fn max_rel_diff(f: &LossStats, b: &LossStats) -> f64 {
    f.terms()
        .iter()
        .zip(b.terms())
        .map(|(f, b)| (b - f).abs() / f.abs().max(0.01))
        .fold(0.0, f64::max)
}
