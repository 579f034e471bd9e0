//! Stand-in replay server for transport tests: receives chunks, checks every byte against
//! `hippo_tests::content`, tracks order per (actor, incarnation), counts refusals by cause, and
//! serves `/metrics`. Stdout, one JSON object per line: `ready` (with the metrics address),
//! `progress` (every `--progress-every` chunks), `summary` (at the end). It ends after
//! `--expect-total` valid chunks, or on SIGTERM after draining what is queued.

use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use hippo_proto::Chunk;
use hippo_proto::config::RunConfig;
use hippo_proto::metrics::MetricsServer;
use hippo_proto::transport::{Transport, TransportError, TransportMetrics, TransportOptions};
use hippo_tests::content;
use serde_json::json;

#[derive(Parser)]
struct Args {
    #[arg(long)]
    run_id: String,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Stop after this many valid chunks (0: run until SIGTERM).
    #[arg(long, default_value_t = 0)]
    expect_total: u64,
    #[arg(long, default_value_t = 0)]
    progress_every: u64,
}

#[derive(Default)]
struct Stream {
    first_seq: u64,
    last_seq: u64,
    count: u64,
    gaps: u64,
    dups_or_reorders: u64,
}

#[derive(Default)]
struct Tally {
    streams: BTreeMap<(u32, u64), Stream>,
    per_actor: BTreeMap<u32, u64>,
    bad_content: u64,
    rejected: BTreeMap<String, u64>,
    total: u64,
    first_error: Option<String>,
}

impl Tally {
    fn take(&mut self, c: &Chunk, seed: u64) {
        if let Err(e) = content::check(c, seed) {
            self.bad_content += 1;
            self.first_error.get_or_insert(e);
            return;
        }
        let h = &c.header;
        let s = self
            .streams
            .entry((h.actor_id, h.incarnation))
            .or_insert_with(|| Stream {
                first_seq: h.seq,
                last_seq: h.seq.wrapping_sub(1),
                ..Default::default()
            });
        if h.seq == s.last_seq.wrapping_add(1) {
        } else if h.seq > s.last_seq.wrapping_add(1) {
            s.gaps += 1;
        } else {
            s.dups_or_reorders += 1;
        }
        s.last_seq = h.seq;
        s.count += 1;
        *self.per_actor.entry(h.actor_id).or_default() += 1;
        self.total += 1;
    }

    fn json(&self, event: &str) -> serde_json::Value {
        let streams: Vec<_> = self
            .streams
            .iter()
            .map(|((actor, inc), s)| {
                json!({"actor": actor, "incarnation": inc.to_string(), "first_seq": s.first_seq,
                       "last_seq": s.last_seq, "count": s.count, "gaps": s.gaps, "dups": s.dups_or_reorders})
            })
            .collect();
        let per_actor: BTreeMap<String, u64> = self
            .per_actor
            .iter()
            .map(|(a, n)| (a.to_string(), *n))
            .collect();
        json!({"event": event, "total": self.total, "streams": streams, "per_actor": per_actor,
               "bad_content": self.bad_content, "rejected": self.rejected, "first_error": self.first_error})
    }
}

fn main() -> Result<()> {
    hippo_config::init_logging("warn");
    let args = Args::parse();
    let run = RunConfig::for_run(args.run_id.clone());
    let registry = prometheus::Registry::new();
    let t = Transport::new(
        &run,
        "tp-subscriber",
        TransportOptions::default(),
        TransportMetrics::register(&registry)?,
    )?;
    let server = MetricsServer::start(registry, &run.metrics_host, 0)?;
    let mut sub = t.subscriber::<Chunk>()?;
    println!(
        "{}",
        json!({"event": "ready", "metrics": server.local_addr().to_string(), "pid": std::process::id()})
    );
    let mut tally = Tally::default();
    let mut draining = false;
    loop {
        if args.expect_total > 0 && tally.total >= args.expect_total {
            break;
        }
        let got = if draining {
            sub.try_receive()
        } else {
            sub.receive(Duration::from_secs(1))
        };
        match got {
            Ok(Some(chunk)) => {
                tally.take(&chunk, args.seed);
                if args.progress_every > 0 && tally.total % args.progress_every == 0 {
                    println!("{}", tally.json("progress"));
                }
            }
            Ok(None) if draining => break,
            Ok(None) => {}
            Err(TransportError::Rejected { cause, .. }) => {
                *tally.rejected.entry(cause.cause().to_string()).or_default() += 1;
                tracing::warn!("refused: {cause}");
            }
            Err(TransportError::TerminationRequested) => draining = true,
            Err(e) => return Err(e.into()),
        }
    }
    println!("{}", tally.json("summary"));
    Ok(())
}
