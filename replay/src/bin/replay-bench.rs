//! replay-bench: sum-tree and server throughput. The last stdout line is one JSON object.
//!
//! Rates are per second of the measuring thread's CPU time (what one core does on this shared
//! machine, whatever else runs); `_per_wall_s` figures are the wall-clock rates.
//!
//! - Tree figures at `--tree-capacity` (default 1,000,000) leaves, one thread: stratified
//!   minibatch sampling (what the server does per request), single random descents, and single
//!   random updates.
//! - Server figures through `ReplayServer` itself, with 49 KB observations: inserts of full
//!   16-step chunks (validation, targets, copy, tree) and 256-transition prioritized minibatches
//!   (sampling plus gathering every observation into the batch).

use std::time::{Duration, Instant};

use anyhow::Result;
use clap::Parser;
use hippo_proto::config::AlgoConfig;
use hippo_proto::transport::boxed_zeroed;
use hippo_proto::{CHUNK_LEN, Chunk, MAX_BATCH, PROTOCOL_VERSION, SampleRequest, SampledBatch};
use hippo_replay::SumTree;
use hippo_replay::{ReplayConfig, ReplayServer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(Parser, Debug)]
#[command(about = "Benchmarks the replay sum tree and server")]
struct Args {
    /// Leaves of the tree for the tree figures.
    #[arg(long, default_value_t = 1_000_000)]
    tree_capacity: usize,
    /// Seconds per tree measurement.
    #[arg(long, default_value_t = 2.0)]
    tree_seconds: f64,
    /// Store capacity (transitions of ~49 KB) for the server figures.
    #[arg(long, default_value_t = 32_768)]
    store_capacity: usize,
    /// Chunks inserted for the insert figure (after one warm-up pass over the capacity).
    #[arg(long, default_value_t = 8192)]
    insert_chunks: usize,
    /// Minibatches of 256 drawn for the sampling figure.
    #[arg(long, default_value_t = 300)]
    batches: usize,
}

/// Work done, and the wall and thread CPU seconds it took.
struct Rate {
    ops: u64,
    wall_s: f64,
    cpu_s: f64,
}

impl Rate {
    fn per_cpu_s(&self) -> f64 {
        self.ops as f64 / self.cpu_s.max(1e-9)
    }
    fn per_wall_s(&self) -> f64 {
        self.ops as f64 / self.wall_s.max(1e-9)
    }
}

/// Runs `step` (which returns the operations it did) until `budget` of wall time has passed.
fn measure(budget: Duration, mut step: impl FnMut() -> u64) -> Rate {
    let (wall, cpu) = (Instant::now(), thread_cpu_s());
    let mut ops = 0;
    while wall.elapsed() < budget {
        for _ in 0..16 {
            ops += step();
        }
    }
    Rate {
        ops,
        wall_s: wall.elapsed().as_secs_f64(),
        cpu_s: thread_cpu_s() - cpu,
    }
}

/// CPU seconds this thread has used. The machine is shared: rates per CPU-second are what one
/// core does, whatever else runs beside the bench (wall-clock rates are reported too).
fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the valid, exclusively borrowed `ts`.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn load_average() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|x| x.parse().ok()))
        .unwrap_or(f64::NAN)
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut rng = ChaCha8Rng::seed_from_u64(1);

    // --- Tree at 1M leaves -------------------------------------------------------------------
    let n = args.tree_capacity;
    let mut tree = SumTree::new(n);
    for i in 0..n {
        // rho in [0.01, 10), alpha = 0.6: a spread of masses like a trained buffer's.
        let rho: f64 = rng.random_range(0.01..10.0);
        tree.set(i, rho.powf(0.6));
    }
    let budget = Duration::from_secs_f64(args.tree_seconds);

    // Stratified minibatches of 256 (the server's sampling), including drawing the 256 uniforms.
    let mut us = vec![0.0f64; MAX_BATCH];
    let mut out = vec![0usize; MAX_BATCH];
    let mut checksum = 0usize;
    let sample = measure(budget, || {
        let stratum = tree.total() / MAX_BATCH as f64;
        for (k, u) in us.iter_mut().enumerate() {
            *u = (k as f64 + rng.random::<f64>()) * stratum;
        }
        tree.find_many(&mut us, &mut out);
        checksum = checksum.wrapping_add(out[17]);
        MAX_BATCH as u64
    });

    // Independent single descents at uniformly random points.
    let single = measure(budget, || {
        for _ in 0..256 {
            let u = rng.random::<f64>() * tree.total();
            checksum = checksum.wrapping_add(tree.find(u).unwrap_or(0));
        }
        256
    });

    // Single updates at random leaves.
    let update = measure(budget, || {
        for _ in 0..256 {
            let i = rng.random_range(0..n);
            let v: f64 = rng.random_range(0.05..4.0);
            tree.set(i, v);
        }
        256
    });

    // --- Server with 49 KB observations -------------------------------------------------------
    let cfg = ReplayConfig {
        capacity_transitions: args.store_capacity,
        min_size_to_sample: MAX_BATCH,
        samples_per_insert: 0.0, // throughput of the paths themselves, not of the pacing
        metrics_port: 0,
        ..ReplayConfig::default()
    };
    let server = ReplayServer::new(cfg, AlgoConfig::default())?;
    let mut chunk = boxed_zeroed::<Chunk>();
    chunk.header.protocol = PROTOCOL_VERSION;
    chunk.header.len = CHUNK_LEN as u32;
    chunk.header.actor_id = 1;
    chunk.header.incarnation = 42;
    for (i, s) in chunk.steps.iter_mut().enumerate() {
        for (j, b) in s.rgb.iter_mut().enumerate() {
            *b = (i * 31 + j) as u8;
        }
        s.reward = 0.1 * i as f32;
        s.value = 0.5;
    }
    // Warm-up: fill the store once (touches every slot; later inserts evict FIFO).
    let warm = args.store_capacity.div_ceil(CHUNK_LEN);
    for seq in 0..warm as u64 {
        chunk.header.seq = seq;
        server.insert(&chunk)?;
    }
    let (wall, cpu) = (Instant::now(), thread_cpu_s());
    for seq in 0..args.insert_chunks as u64 {
        chunk.header.seq = warm as u64 + seq;
        chunk.header.episode_id = seq;
        server.insert(&chunk)?;
    }
    let insert = Rate {
        ops: (args.insert_chunks * CHUNK_LEN) as u64,
        wall_s: wall.elapsed().as_secs_f64(),
        cpu_s: thread_cpu_s() - cpu,
    };

    let mut batch = boxed_zeroed::<SampledBatch>();
    let req = SampleRequest {
        protocol: PROTOCOL_VERSION,
        batch: MAX_BATCH as u32,
        request_id: 0,
        learner_version: 0,
        beta_is: 0.4,
        _reserved: 0,
    };
    let mut times_ms = Vec::with_capacity(args.batches.max(1));
    for _ in 0..args.batches.max(1) {
        let t = Instant::now();
        let status = server.sample(&req, &mut batch);
        if status != hippo_proto::BatchStatus::Ok {
            anyhow::bail!("sampling failed: {status:?}");
        }
        times_ms.push(t.elapsed().as_secs_f64() * 1e3);
        checksum = checksum.wrapping_add(batch.items[3].key.slot as usize);
    }
    times_ms.sort_by(f64::total_cmp);
    let pct = |p: f64| times_ms[((times_ms.len() - 1) as f64 * p).round() as usize];

    let (checkpoint_ms, checkpoint_locked_ms, checkpoint_bytes) =
        checkpoint_time(&mut chunk, CHECKPOINT_TRANSITIONS)?;
    eprintln!("(checksum {checksum})");
    let step_bytes = std::mem::size_of::<hippo_proto::StepRecord>() as f64;
    let json = serde_json::json!({
        "capacity": n,
        "tree_sample_per_s": sample.per_cpu_s().round(),
        "tree_sample_single_per_s": single.per_cpu_s().round(),
        "tree_update_per_s": update.per_cpu_s().round(),
        "tree_sample_per_wall_s": sample.per_wall_s().round(),
        "tree_sample_single_per_wall_s": single.per_wall_s().round(),
        "tree_update_per_wall_s": update.per_wall_s().round(),
        "store_capacity": args.store_capacity,
        "insert_transitions_per_s": insert.per_cpu_s().round(),
        "insert_transitions_per_wall_s": insert.per_wall_s().round(),
        "insert_gb_per_s": insert.per_cpu_s() * step_bytes / 1e9,
        "batch256_sample_ms_p50": pct(0.5),
        "batch256_sample_ms_p99": pct(0.99),
        "checkpoint_transitions": CHECKPOINT_TRANSITIONS,
        "checkpoint_ms": checkpoint_ms,
        "checkpoint_locked_ms": checkpoint_locked_ms,
        "checkpoint_mb": checkpoint_bytes as f64 / 1e6,
        "threads": 1,
        "rates_per": "second of the measuring thread's CPU time (_per_wall_s: wall clock)",
        "load_avg_1min": load_average(),
    });
    println!("{json}");
    Ok(())
}

/// A periodic checkpoint's store: the size lag eviction keeps a default run's store near (a
/// few thousand transitions), not the capacity.
const CHECKPOINT_TRANSITIONS: usize = 2048;

/// Wall time, the part of it the store was locked (ms) and the size of one checkpoint of
/// `transitions`, in the temporary folder.
fn checkpoint_time(chunk: &mut Chunk, transitions: usize) -> Result<(f64, f64, u64)> {
    let cfg = ReplayConfig {
        capacity_transitions: transitions,
        samples_per_insert: 0.0,
        metrics_port: 0,
        ..ReplayConfig::default()
    };
    let server = ReplayServer::with_store(cfg, AlgoConfig::default())?;
    for seq in 0..transitions.div_ceil(CHUNK_LEN) as u64 {
        chunk.header.seq = seq;
        server.insert(chunk)?;
    }
    let path = std::env::temp_dir().join(format!("hippo-replay-bench-{}.snap", std::process::id()));
    let t = Instant::now();
    let bytes = server.checkpoint(&path);
    let ms = t.elapsed().as_secs_f64() * 1e3;
    let _ = std::fs::remove_file(&path);
    let locked_ms = server.metrics().checkpoint_locked_seconds.get() * 1e3;
    Ok((ms, locked_ms, bytes?))
}
