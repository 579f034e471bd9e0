//! Stand-in actor for transport tests: publishes `--count` deterministic chunks (see
//! `hippo_tests::content`) on the transitions service and reports on stdout, one JSON object
//! per line: `ready`, `timeout` (a send hit its deadline; the same chunk is retried), `done`.
//! `--corrupt` breaks every chunk on purpose; `--name-protocol` plays a peer of another
//! protocol version (exits with status 3 and the error on stderr when refused).

use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use hippo_proto::Chunk;
use hippo_proto::config::RunConfig;
use hippo_proto::transport::{
    PortOptions, Publisher, Transport, TransportError, TransportMetrics, TransportOptions, spec,
};
use hippo_tests::content::{self, Corruption};
use serde_json::json;

#[derive(Parser)]
struct Args {
    #[arg(long)]
    run_id: String,
    #[arg(long)]
    actor_id: u32,
    /// Chunks to send; 0 sends until SIGTERM.
    #[arg(long, default_value_t = 0)]
    count: u64,
    /// Content seed (the subscriber must use the same).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Send deadline, milliseconds.
    #[arg(long, default_value_t = 5000)]
    deadline_ms: u64,
    #[arg(long, value_enum, default_value_t = Corruption::None)]
    corrupt: Corruption,
    /// Protocol version written into service names (tests of a mismatched peer).
    #[arg(long, default_value_t = hippo_proto::PROTOCOL_VERSION)]
    name_protocol: u32,
    /// Print a `progress` line every this many chunks (0: never).
    #[arg(long, default_value_t = 0)]
    progress_every: u64,
}

fn main() -> Result<()> {
    hippo_config::init_logging("warn");
    let args = Args::parse();
    let run = RunConfig::for_run(args.run_id.clone());
    let t = Transport::with_name_protocol(
        &run,
        &format!("tp-publisher-{}", args.actor_id),
        TransportOptions::default(),
        TransportMetrics::unregistered()?,
        args.name_protocol,
    )?;
    let opts = PortOptions {
        send_deadline: Some(Duration::from_millis(args.deadline_ms)),
        ..Default::default()
    };
    let mut publ = match t.port::<Publisher<Chunk>>(&spec::TRANSITIONS, &opts) {
        Ok(p) => p,
        Err(e @ TransportError::ProtocolMismatch { .. }) => {
            eprintln!("tp-publisher: refused: {e}");
            std::process::exit(3);
        }
        Err(e) => return Err(e.into()),
    };
    let incarnation: u64 = rand::random();
    println!(
        "{}",
        json!({"event": "ready", "incarnation": incarnation.to_string(), "pid": std::process::id()})
    );
    let (mut sent, mut timeouts) = (0u64, 0u64);
    let mut seq = 0u64;
    'outer: while args.count == 0 || seq < args.count {
        loop {
            let r = publ.send_with(|c| {
                content::fill(c, args.seed, args.actor_id, incarnation, seq);
                args.corrupt.apply(c);
            });
            match r {
                Ok(_) => break,
                Err(TransportError::SendTimeout { .. }) => {
                    timeouts += 1;
                    println!(
                        "{}",
                        json!({"event": "timeout", "seq": seq, "timeouts": timeouts})
                    );
                }
                Err(TransportError::TerminationRequested) => break 'outer,
                Err(e) => return Err(e.into()),
            }
        }
        sent += 1;
        seq += 1;
        if args.progress_every > 0 && sent % args.progress_every == 0 {
            println!("{}", json!({"event": "progress", "sent": sent}));
        }
    }
    println!(
        "{}",
        json!({"event": "done", "sent": sent, "timeouts": timeouts, "incarnation": incarnation.to_string()})
    );
    Ok(())
}
