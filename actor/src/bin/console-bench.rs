//! What a watcher costs an actor: one env stepped as fast as it goes, first with nobody watching,
//! then with a stand-in console (a thread of this process) that asks for the env's frames every
//! 100 ms and takes every frame, as `hippo-console` does (the actor sends at most 30 frames a
//! second per env). The policy is left out: its cost is
//! the same either way, so the difference per step is what watching adds.
//!
//! `console-bench [STEPS]` (default 6,000 per phase). The last stdout line is one JSON object.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result};
use hippo_actor::{ActorConfig, ActorMetrics, ConsoleLink, FrameInfo};
use hippo_proto::config::RunConfig;
use hippo_proto::transport::{Transport, TransportMetrics, TransportOptions};
use hippo_proto::{Frame, WatchRequest, controller};
use hippo_sim::endoscope::Action;
use hippo_sim::env::{Env, EnvConfig};

/// How often the stand-in console renews its watch (the console's own cadence is similar).
const WATCH_EVERY: Duration = Duration::from_millis(100);

struct Phase {
    steps_per_s: f64,
    step_us_mean: f64,
    /// Mean time of one `send_frame` (build the frame in shared memory and send it), us.
    frame_us_mean: f64,
}

fn main() -> Result<()> {
    hippo_config::init_logging("warn");
    let steps: usize = match std::env::args().nth(1) {
        Some(a) => a.parse().context("STEPS must be a whole number")?,
        None => 6_000,
    };
    let run_id = format!("bench-console-{}", std::process::id());
    let t = Transport::new(
        &RunConfig::for_run(&run_id),
        "console-bench",
        TransportOptions::default(),
        TransportMetrics::unregistered()?,
    )?;
    let metrics = ActorMetrics::register(&prometheus::Registry::new())?;
    let mut link = ConsoleLink::open(&t, 0, 1, &ActorConfig::default())?;
    let mut env = Env::new(EnvConfig::default())?;

    let unwatched = phase(&mut env, &mut link, &metrics, steps)?;

    let stop = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (t, stop) = (t.clone(), stop.clone());
        std::thread::spawn(move || watch(&t, &stop))
    };
    // The first watch request must arrive before the watched phase counts.
    let until = Instant::now() + Duration::from_secs(10);
    while !link.watched(0, Instant::now()) && Instant::now() < until {
        link.poll(Instant::now(), &metrics);
        std::thread::sleep(Duration::from_millis(5));
    }
    let watched = phase(&mut env, &mut link, &metrics, steps)?;
    stop.store(true, Ordering::Relaxed);
    let seen = watcher
        .join()
        .map_err(|_| anyhow::anyhow!("the watcher thread panicked"))??;

    let frames_sent = metrics.frames_sent.get();
    let frames_dropped = metrics.frames_dropped.get();
    let json = serde_json::json!({
        "steps_per_phase": steps,
        "unwatched_env_steps_per_s": unwatched.steps_per_s,
        "watched_env_steps_per_s": watched.steps_per_s,
        "unwatched_step_us_mean": unwatched.step_us_mean,
        "watched_step_us_mean": watched.step_us_mean,
        "watch_cost_us_per_step": watched.step_us_mean - unwatched.step_us_mean,
        "watched_over_unwatched": watched.steps_per_s / unwatched.steps_per_s,
        "frames_sent": frames_sent,
        "frames_dropped": frames_dropped,
        "frames_received": seen.frames,
        "frame_latency_ms_mean": seen.latency_ms_mean(),
        "frame_latency_ms_max": seen.latency_ms_max,
        "frame_bytes": std::mem::size_of::<Frame>(),
        "frames_per_s": frames_sent as f64 * watched.steps_per_s / steps as f64,
        "frame_us_mean": watched.frame_us_mean,
        "frame_cost_us_per_s": watched.frame_us_mean * frames_sent as f64 * watched.steps_per_s
            / steps as f64,
    });
    println!("{json}");
    Ok(())
}

/// `steps` env steps with the actor's per-step console work: the poll, and a frame while watched.
fn phase(
    env: &mut Env,
    link: &mut ConsoleLink,
    metrics: &ActorMetrics,
    steps: usize,
) -> Result<Phase> {
    let forward = Action::translate([0.0, 0.0, 0.5]);
    // The same episodes in both phases (the sim is deterministic): only the console work differs.
    env.reset(1);
    let (mut frames, mut frame_s) = (0u64, 0.0);
    let start = Instant::now();
    for k in 0..steps {
        let now = Instant::now();
        link.poll(now, metrics);
        let step = env.step(&forward, false)?.clone();
        if link.frame_due(0, now) {
            let info = FrameInfo {
                episode: 0,
                policy_version: 0,
                controller: controller::POLICY,
                collisions: 0,
                last_security: 0.0,
            };
            let t = Instant::now();
            link.send_frame(0, env, &step, info, metrics);
            frame_s += t.elapsed().as_secs_f64();
            frames += 1;
        }
        if step.terminated || step.truncated {
            env.reset(k as u64 + 2);
        }
    }
    let s = start.elapsed().as_secs_f64();
    Ok(Phase {
        steps_per_s: steps as f64 / s,
        step_us_mean: s * 1e6 / steps as f64,
        frame_us_mean: frame_s * 1e6 / frames.max(1) as f64,
    })
}

#[derive(Default)]
struct Seen {
    frames: u64,
    latency_ms_sum: f64,
    latency_ms_max: f64,
}

impl Seen {
    fn latency_ms_mean(&self) -> f64 {
        if self.frames == 0 {
            0.0
        } else {
            self.latency_ms_sum / self.frames as f64
        }
    }
}

/// The stand-in console: renews the watch of actor 0's env 0 and takes every frame.
fn watch(t: &Transport, stop: &AtomicBool) -> Result<Seen> {
    let mut requests = t.publisher::<WatchRequest>()?;
    let mut frames = t.subscriber::<Frame>()?;
    let mut seen = Seen::default();
    let mut next_watch = Instant::now();
    let mut seq = 0;
    while !stop.load(Ordering::Relaxed) {
        if Instant::now() >= next_watch {
            // Not delivered yet (the actor's subscriber connects on its next poll): try again.
            let _ = requests.send_copy(&WatchRequest::new(0, 0, seq));
            seq += 1;
            next_watch = Instant::now() + WATCH_EVERY;
        }
        if let Some(f) = frames.receive(Duration::from_millis(10))? {
            let now_ns = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map(|d| d.as_nanos() as u64)
                .unwrap_or(0);
            let ms = now_ns.saturating_sub(f.sent_unix_ns) as f64 / 1e6;
            seen.frames += 1;
            seen.latency_ms_sum += ms;
            seen.latency_ms_max = seen.latency_ms_max.max(ms);
        }
    }
    Ok(seen)
}
