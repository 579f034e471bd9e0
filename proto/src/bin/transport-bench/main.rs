//! `cargo run --release -p hippo-proto --bin transport-bench`
//!
//! Measures the transport against TCP loopback on this machine; the last stdout line is one
//! JSON object. The process spawns copies of itself in roles (first argument) so that every
//! figure is across real processes:
//!
//! * throughput: 4 publisher processes -> 1 subscriber process; each message is a full
//!   [`Chunk`] (16 steps, 788 KB) and the subscriber validates it and copies every byte into
//!   its own 64-slot store. Publishers stamp a sequence number into a pre-built chunk; with
//!   iceoryx2 twice: written in place (the zero-copy use: the payload is produced in the
//!   slot, see `ice::Mode::InPlace`) and copied in from the publisher's own buffer
//!   (`send_copy`). Every 997th chunk's payload is checked byte for byte on receipt. TCP: the
//!   same messages, 4 connections, 4 receiver threads reading straight into the same kind of
//!   store. CPU is user + system time of all processes of the phase
//!   (`getrusage(RUSAGE_CHILDREN)`).
//! * latency: ping-pong of a 32-byte [`SampleRequest`] between two processes; one-way = RTT / 2.
//!   Ours polls (5 us hard, then yielding) for up to 200 us before sleeping (`receive_spin`);
//!   also reported with pure blocking receive. TCP: blocking reads with `TCP_NODELAY`.
//! * weights: 4 MiB published to 4 subscriber processes, each verifying the CRC and copying it
//!   out, then acking; time from publish to the 4th ack, median of 20.

mod cpu;
mod ice;
mod latency;
mod roles;
mod tcp;
mod weights;

use std::time::Instant;

use anyhow::Result;
use hippo_proto::Chunk;
use serde_json::json;

/// Publisher processes of the throughput phases.
pub const PUBLISHERS: usize = 4;
/// Chunks each publisher sends per throughput phase (4 x 10,000 x 788 KB = 31.5 GB).
pub const CHUNKS_PER_PUBLISHER: u64 = 10_000;
/// Slots of the subscriber's store (64 x 788 KB = 50 MB: larger than any cache).
pub const STORE_SLOTS: usize = 64;
/// Round trips measured per latency run (after 2,000 warm-up ones).
pub const ROUND_TRIPS: usize = 20_000;
pub const WARMUP_ROUND_TRIPS: usize = 2_000;
/// Weights broadcasts measured.
pub const WEIGHTS_ROUNDS: u64 = 20;
pub const WEIGHTS_BYTES: usize = 4 << 20;

pub const CHUNK_BYTES: usize = std::mem::size_of::<Chunk>();

fn main() -> Result<()> {
    hippo_config::init_logging("warn");
    let args: Vec<String> = std::env::args().skip(1).collect();
    if let Some(role) = args.first() {
        return roles::run(role, &args[1..]);
    }
    let started = Instant::now();
    let load_before = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    let run_id = format!("bench-{}", std::process::id());

    eprintln!(
        "throughput: iceoryx2, {PUBLISHERS} publishers x {CHUNKS_PER_PUBLISHER} chunks of {CHUNK_BYTES} bytes ..."
    );
    let ice = ice::throughput(&format!("{run_id}-t"), ice::Mode::InPlace)?;
    eprintln!(
        "  in place: {:.2} GB/s, {:.3} CPU s/GB",
        ice.gb_per_s(),
        ice.cpu_s_per_gb()
    );
    let ice_copy = ice::throughput(&format!("{run_id}-c"), ice::Mode::CopyIn)?;
    eprintln!(
        "  copy in:  {:.2} GB/s, {:.3} CPU s/GB",
        ice_copy.gb_per_s(),
        ice_copy.cpu_s_per_gb()
    );
    eprintln!("throughput: TCP loopback ...");
    let tcp = tcp::throughput()?;
    eprintln!(
        "  {:.2} GB/s, {:.3} CPU s/GB",
        tcp.gb_per_s(),
        tcp.cpu_s_per_gb()
    );

    eprintln!("latency: iceoryx2 (spin, then blocking), TCP ...");
    let ice_lat = latency::iceoryx2(&format!("{run_id}-l"), true)?;
    let ice_block = latency::iceoryx2(&format!("{run_id}-b"), false)?;
    let tcp_lat = latency::tcp()?;
    eprintln!(
        "  one-way p50/p99 us: iceoryx2 {:.2}/{:.2}, blocking {:.2}/{:.2}, TCP {:.2}/{:.2}",
        ice_lat.p50, ice_lat.p99, ice_block.p50, ice_block.p99, tcp_lat.p50, tcp_lat.p99
    );

    eprintln!("weights: 4 MiB to 4 subscribers ...");
    let w = weights::broadcast(&format!("{run_id}-w"))?;
    eprintln!("  median {:.3} ms, max {:.3} ms", w.median_ms, w.max_ms);

    let leftovers: Vec<String> = ["t", "c", "l", "b", "w"]
        .iter()
        .flat_map(|s| hippo_proto::transport::leftovers(&format!("{run_id}-{s}")))
        .map(|p| p.display().to_string())
        .collect();
    let report = json!({
        "chunk_bytes": CHUNK_BYTES,
        "publishers": PUBLISHERS,
        "chunks_per_publisher": CHUNKS_PER_PUBLISHER,
        "iceoryx2_gb_per_s": round(ice.gb_per_s()),
        "tcp_loopback_gb_per_s": round(tcp.gb_per_s()),
        "iceoryx2_cpu_s_per_gb": round(ice.cpu_s_per_gb()),
        "tcp_cpu_s_per_gb": round(tcp.cpu_s_per_gb()),
        "cpu_ratio_vs_tcp": round(tcp.cpu_s_per_gb() / ice.cpu_s_per_gb()),
        "iceoryx2_send_timeouts": ice.timeouts + ice_copy.timeouts,
        "iceoryx2_copy_in_gb_per_s": round(ice_copy.gb_per_s()),
        "iceoryx2_copy_in_cpu_s_per_gb": round(ice_copy.cpu_s_per_gb()),
        "cpu_ratio_vs_tcp_copy_in": round(tcp.cpu_s_per_gb() / ice_copy.cpu_s_per_gb()),
        "latency_us_p50": round(ice_lat.p50),
        "latency_us_p99": round(ice_lat.p99),
        "iceoryx2_latency_us_p50": round(ice_lat.p50),
        "iceoryx2_latency_us_p99": round(ice_lat.p99),
        "iceoryx2_blocking_latency_us_p50": round(ice_block.p50),
        "iceoryx2_blocking_latency_us_p99": round(ice_block.p99),
        "tcp_latency_us_p50": round(tcp_lat.p50),
        "tcp_latency_us_p99": round(tcp_lat.p99),
        "latency_ratio_vs_tcp_p50": round(tcp_lat.p50 / ice_lat.p50),
        "blocking_latency_ratio_vs_tcp_p50": round(tcp_lat.p50 / ice_block.p50),
        "latency_message_bytes": std::mem::size_of::<hippo_proto::SampleRequest>(),
        "weights_4mib_to_4_subscribers_ms": round(w.median_ms),
        "weights_4mib_to_4_subscribers_max_ms": round(w.max_ms),
        "leftovers": leftovers,
        "bench_wall_s": round(started.elapsed().as_secs_f64()),
        "cpus": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0),
        "loadavg_before": load_before.split_whitespace().take(3).collect::<Vec<_>>().join(" "),
        "loadavg_after": std::fs::read_to_string("/proc/loadavg").unwrap_or_default().split_whitespace().take(3).collect::<Vec<_>>().join(" "),
    });
    println!("{report}");
    Ok(())
}

fn round(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}
