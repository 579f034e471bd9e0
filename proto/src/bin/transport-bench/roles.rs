//! The child roles of the bench, the plumbing to spawn them, and what they share.

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdout, Command, Stdio};

use anyhow::{Context, Result, anyhow, bail};
use hippo_proto::config::RunConfig;
use hippo_proto::transport::{Transport, TransportMetrics, TransportOptions};
use hippo_proto::*;

use crate::{CHUNK_BYTES, STORE_SLOTS};

/// Runs child role `role` with its arguments.
pub fn run(role: &str, args: &[String]) -> Result<()> {
    match role {
        "ice-pub" => crate::ice::role_pub(args),
        "ice-sub" => crate::ice::role_sub(args),
        "tcp-pub" => crate::tcp::role_pub(args),
        "tcp-sub" => crate::tcp::role_sub(args),
        "lat-pong" => crate::latency::role_pong(args),
        "tcp-pong" => crate::latency::role_tcp_pong(args),
        "w-sub" => crate::weights::role_sub(args),
        other => bail!("unknown role {other:?} (run without arguments for the bench)"),
    }
}

/// The value after `--name` in `args`.
pub fn arg(args: &[String], name: &str) -> Result<String> {
    let flag = format!("--{name}");
    args.iter()
        .position(|a| *a == flag)
        .and_then(|i| args.get(i + 1))
        .cloned()
        .ok_or_else(|| anyhow!("missing {flag}"))
}

pub fn arg_u64(args: &[String], name: &str) -> Result<u64> {
    arg(args, name)?
        .parse()
        .with_context(|| format!("--{name}"))
}

/// A child role process whose stdout carries JSON lines.
pub struct ChildRole {
    pub child: Child,
    pub out: BufReader<ChildStdout>,
}

impl ChildRole {
    pub fn spawn(role: &str, args: &[String]) -> Result<ChildRole> {
        let exe = std::env::current_exe()?;
        let mut child = Command::new(exe)
            .arg(role)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("spawn role {role}"))?;
        let out = BufReader::new(child.stdout.take().ok_or_else(|| anyhow!("no stdout"))?);
        Ok(ChildRole { child, out })
    }

    /// The throughput phase's publishers: [`PUBLISHERS`](crate::PUBLISHERS) children of `role`,
    /// each told its actor id, [`CHUNKS_PER_PUBLISHER`](crate::CHUNKS_PER_PUBLISHER) and `args`.
    pub fn spawn_publishers(role: &str, args: &[String]) -> Result<Vec<ChildRole>> {
        (0..crate::PUBLISHERS)
            .map(|i| {
                let mut all = vec![
                    "--actor".to_string(),
                    i.to_string(),
                    "--count".to_string(),
                    crate::CHUNKS_PER_PUBLISHER.to_string(),
                ];
                all.extend_from_slice(args);
                ChildRole::spawn(role, &all)
            })
            .collect()
    }

    /// The next JSON line the child prints.
    pub fn line(&mut self) -> Result<serde_json::Value> {
        let mut s = String::new();
        if self.out.read_line(&mut s)? == 0 {
            bail!("child exited without a result line");
        }
        Ok(serde_json::from_str(&s)?)
    }

    /// The child's last JSON line (its result), once it has exited successfully.
    pub fn finish(mut self) -> Result<serde_json::Value> {
        let result = self.line()?;
        self.wait()?;
        Ok(result)
    }

    pub fn wait(mut self) -> Result<()> {
        let status = self.child.wait()?;
        if !status.success() {
            bail!("child failed: {status}");
        }
        Ok(())
    }
}

pub fn transport(run_id: &str, name: &str) -> Result<Transport> {
    let run = RunConfig::for_run(run_id);
    Ok(Transport::new(
        &run,
        name,
        TransportOptions::default(),
        TransportMetrics::unregistered()?,
    )?)
}

/// A zero-initialized chunk on the heap.
pub fn zeroed_chunk() -> Box<Chunk> {
    hippo_proto::boxed_zeroed()
}

/// The message every throughput publisher sends (16 valid steps with a byte pattern).
pub fn prebuilt_chunk(actor: u32) -> Box<Chunk> {
    let mut c = zeroed_chunk();
    c.header = ChunkHeader {
        protocol: PROTOCOL_VERSION,
        actor_id: actor,
        env_id: 0,
        len: CHUNK_LEN as u32,
        episode_id: 0,
        first_step: 0,
        policy_version: 0,
        seq: 0,
        incarnation: std::process::id() as u64,
    };
    for (k, s) in c.steps.iter_mut().enumerate() {
        for (i, b) in s.rgb.iter_mut().enumerate() {
            *b = (i as u8).wrapping_mul(31) ^ (k as u8);
        }
        s.policy_bend = BEND_NONE;
        s.exec_bend = BEND_NONE;
        s.human_bend = BEND_NONE;
        s.policy_logp = -1.0;
        s.wall_distance_m = 0.01;
    }
    c
}

/// Checks a received chunk against [`prebuilt_chunk`] (image bytes of every step): proves that
/// the in-place mode delivers the same payload as the others.
pub fn check_payload(c: &Chunk) -> Result<()> {
    for (k, s) in c.steps.iter().enumerate() {
        let bad = s.rgb.iter().enumerate().fold(0u8, |acc, (i, b)| {
            acc | (b ^ ((i as u8).wrapping_mul(31) ^ (k as u8)))
        });
        if bad != 0 {
            bail!(
                "payload of seq {} step {k} differs from what was sent",
                c.header.seq
            );
        }
    }
    Ok(())
}

/// The bytes of a chunk (`Pod`: no padding, so every byte is initialized).
pub fn chunk_bytes(c: &Chunk) -> &[u8] {
    bytemuck::bytes_of(c)
}

/// The subscriber's own store: `STORE_SLOTS` chunk-sized, chunk-aligned slots.
pub struct Store {
    words: Vec<u64>,
}

impl Store {
    pub fn new() -> Store {
        assert_eq!(CHUNK_BYTES % 8, 0);
        Store {
            words: vec![0u64; STORE_SLOTS * CHUNK_BYTES / 8],
        }
    }

    pub fn slot_mut(&mut self, i: usize) -> &mut [u8] {
        let w = CHUNK_BYTES / 8;
        bytemuck::cast_slice_mut(&mut self.words[(i % STORE_SLOTS) * w..][..w])
    }

    pub fn chunk(&self, i: usize) -> &Chunk {
        let w = CHUNK_BYTES / 8;
        // The slot is 8-aligned and chunk-sized; `from_bytes` checks both.
        bytemuck::from_bytes(bytemuck::cast_slice(
            &self.words[(i % STORE_SLOTS) * w..][..w],
        ))
    }
}
