//! replay-standin: stand-in actor and learner processes for the replay server's process tests.
//!
//! `--role actor` sends synthetic chunks (stamped with their identity, see `testkit`) and prints
//! `sent <seq>` after each delivered chunk, then a JSON summary. A send that times out is retried
//! with the same chunk: nothing is dropped. `--malformed-every K` makes every K-th chunk invalid
//! (a NaN reward) to exercise refusal; it still uses up its seq.
//!
//! `--role learner` requests minibatches, checks them, sends back the paper's priority for each
//! transition and prints a JSON summary.

use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use clap::{Parser, ValueEnum};
use hippo_proto::config::RunConfig;
use hippo_proto::transport::{Transport, TransportError, TransportMetrics, TransportOptions};
use hippo_proto::{Chunk, MAX_BATCH};
use hippo_replay::testkit::{ChunkId, chunk};
use hippo_replay_client::{Draw, ReplayClient, priority};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Role {
    Actor,
    Learner,
}

#[derive(Parser, Debug)]
struct Args {
    #[arg(long, value_enum)]
    role: Role,
    #[arg(long)]
    run_id: String,
    /// Actor: its id.
    #[arg(long, default_value_t = 1)]
    actor_id: u32,
    /// Actor: chunks to send.
    #[arg(long, default_value_t = 100)]
    chunks: u64,
    /// Actor: steps per chunk.
    #[arg(long, default_value_t = 16)]
    len: usize,
    /// Actor: chunks per second (0 = as fast as possible).
    #[arg(long, default_value_t = 0.0)]
    rate_hz: f64,
    /// Actor: policy version written into every chunk.
    #[arg(long, default_value_t = 0)]
    policy_version: u64,
    /// Actor: every K-th chunk is made invalid (0 = never).
    #[arg(long, default_value_t = 0)]
    malformed_every: u64,
    /// Learner: minibatches to draw.
    #[arg(long, default_value_t = 20)]
    batches: u64,
    /// Learner: transitions per minibatch.
    #[arg(long, default_value_t = 256)]
    batch: u32,
    /// Learner: policy version sent with each request.
    #[arg(long, default_value_t = 0)]
    learner_version: u64,
    /// Learner: give up after this many seconds.
    #[arg(long, default_value_t = 60.0)]
    max_seconds: f64,
    /// Transport send deadline, ms.
    #[arg(long, default_value_t = 2000)]
    send_deadline_ms: u64,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let run = RunConfig {
        run_id: args.run_id.clone(),
        ..RunConfig::default()
    };
    let options = TransportOptions {
        send_deadline_ms: args.send_deadline_ms,
        ..TransportOptions::default()
    };
    let t = Transport::new(&run, "standin", options, TransportMetrics::unregistered()?)?;
    match args.role {
        Role::Actor => actor(&args, &t),
        Role::Learner => learner(&args, &t),
    }
}

fn incarnation() -> u64 {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    (nanos ^ ((std::process::id() as u64) << 40)) | 1
}

fn actor(args: &Args, t: &Transport) -> Result<()> {
    let mut publ = t.publisher::<Chunk>()?;
    let incarnation = incarnation();
    let start = Instant::now();
    let mut timeouts = 0u64;
    let mut malformed = 0u64;
    let stdout = std::io::stdout();
    for seq in 0..args.chunks {
        if args.rate_hz > 0.0 {
            let due = start + Duration::from_secs_f64(seq as f64 / args.rate_hz);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        let mut c = chunk(
            ChunkId {
                actor_id: args.actor_id,
                incarnation,
                seq,
            },
            args.len,
            args.policy_version,
        );
        if args.malformed_every > 0 && seq % args.malformed_every == args.malformed_every - 1 {
            c.steps[0].reward = f32::NAN;
            malformed += 1;
        }
        loop {
            match publ.send_copy(&c) {
                Ok(_) => break,
                Err(TransportError::SendTimeout { .. }) => timeouts += 1,
                Err(e) => return Err(e.into()),
            }
        }
        let mut out = stdout.lock();
        writeln!(out, "sent {seq}")?;
        out.flush()?;
    }
    let summary = serde_json::json!({
        "actor_id": args.actor_id, "incarnation": incarnation, "sent": args.chunks,
        "malformed": malformed, "send_timeouts": timeouts,
    });
    println!("{summary}");
    Ok(())
}

fn learner(args: &Args, t: &Transport) -> Result<()> {
    let mut client = ReplayClient::new(t)?;
    let deadline = Instant::now() + Duration::from_secs_f64(args.max_seconds);
    let (mut ok, mut rate_limited, mut no_answer, mut sampled, mut messages, mut human) =
        (0u64, 0, 0, 0, 0, 0);
    let mut prios = Vec::with_capacity(MAX_BATCH);
    while ok < args.batches {
        if Instant::now() > deadline {
            bail!(
                "learner stand-in: only {ok} of {} batches before the deadline",
                args.batches
            );
        }
        let b = match client.sample(
            args.batch,
            args.learner_version,
            0.4,
            Duration::from_secs(5),
        )? {
            Draw::Batch(b) => b,
            Draw::RateLimited { .. } => {
                rate_limited += 1;
                continue;
            }
            Draw::NoAnswer => {
                no_answer += 1;
                continue;
            }
        };
        ok += 1;
        prios.clear();
        for it in b.valid_items() {
            human += it.step.intervened() as u64;
            // The behaviour value stands in for the learner's current value head.
            let rho = priority(
                it.step.value,
                it.v_target,
                it.adv_h,
                it.adv_rl,
                it.step.intervened(),
                1.0,
                0.01,
            );
            prios.push((it.key, rho));
        }
        sampled += prios.len() as u64;
        drop(b);
        messages += client.send_priorities(prios.iter().copied(), Duration::from_secs(10))?;
    }
    let summary = serde_json::json!({
        "batches_ok": ok, "rate_limited": rate_limited, "no_answer": no_answer, "sampled": sampled,
        "priority_messages": messages, "human_samples": human,
    });
    println!("{summary}");
    Ok(())
}
