//! iceoryx2 throughput: 4 publisher processes, 1 subscriber process copying into its store.

use std::collections::HashSet;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use hippo_proto::Chunk;
use hippo_proto::transport::TransportError;
use serde_json::json;

use crate::cpu::{Throughput, children_cpu};
use crate::roles::{ChildRole, Store, arg, arg_u64, prebuilt_chunk, transport};
use crate::{CHUNK_BYTES, CHUNKS_PER_PUBLISHER, PUBLISHERS};

/// How a publisher puts its payload into the slot.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Like an actor that renders straight into shared memory: each slot of the publisher's
    /// pool gets the full payload the first time it is used; afterwards only the header is
    /// stamped, because the slot already holds this payload (TCP's sender likewise stamps the
    /// header into its one pre-built buffer). No producer-side copy.
    InPlace,
    /// `send_copy` from the publisher's own buffer: one memcpy of the whole chunk per send.
    CopyIn,
}

pub fn throughput(run_id: &str, mode: Mode) -> Result<Throughput> {
    let cpu0 = children_cpu();
    let total = CHUNKS_PER_PUBLISHER * PUBLISHERS as u64;
    let mut sub = ChildRole::spawn(
        "ice-sub",
        &[
            "--run-id".into(),
            run_id.into(),
            "--expect".into(),
            total.to_string(),
        ],
    )?;
    sub.line()?; // ready
    let in_place = ((mode == Mode::InPlace) as u8).to_string();
    let pubs = ChildRole::spawn_publishers(
        "ice-pub",
        &[
            "--run-id".into(),
            run_id.into(),
            "--in-place".into(),
            in_place,
        ],
    )?;
    let mut timeouts = 0;
    for p in pubs {
        timeouts += p.finish()?["timeouts"].as_u64().unwrap_or(0);
    }
    let r = sub.finish()?;
    Ok(Throughput::of(&r, children_cpu() - cpu0, timeouts))
}

pub fn role_pub(args: &[String]) -> Result<()> {
    let run_id = arg(args, "run-id")?;
    let actor = arg_u64(args, "actor")? as u32;
    let count = arg_u64(args, "count")?;
    let in_place = arg_u64(args, "in-place")? == 1;
    let t = transport(&run_id, "bench-pub")?;
    let mut publ = t.publisher::<Chunk>()?;
    let src = prebuilt_chunk(actor);
    let mut filled: HashSet<usize> = HashSet::new();
    let mut timeouts = 0u64;
    for seq in 0..count {
        loop {
            let r = publ.send_with(|slot| {
                if !in_place || filled.insert(slot as *mut Chunk as usize) {
                    // SAFETY: two valid, aligned, non-overlapping Chunks (slot is our shm loan).
                    unsafe {
                        std::ptr::copy_nonoverlapping(&*src as *const Chunk, slot as *mut Chunk, 1)
                    };
                }
                slot.header.seq = seq;
            });
            match r {
                Ok(_) => break,
                Err(TransportError::SendTimeout { .. }) => timeouts += 1,
                Err(e) => return Err(e.into()),
            }
        }
    }
    println!("{}", json!({"sent": count, "timeouts": timeouts}));
    Ok(())
}

pub fn role_sub(args: &[String]) -> Result<()> {
    let run_id = arg(args, "run-id")?;
    let expect = arg_u64(args, "expect")?;
    let t = transport(&run_id, "bench-sub")?;
    let mut sub = t.subscriber::<Chunk>()?;
    let mut store = Store::new();
    println!("{}", json!({"ready": true}));
    let mut first: Option<Instant> = None;
    let mut got = 0u64;
    let mut sum = 0u64;
    while got < expect {
        match sub.receive(Duration::from_secs(60))? {
            Some(chunk) => {
                first.get_or_insert_with(Instant::now);
                let dst = store.slot_mut(got as usize);
                dst.copy_from_slice(crate::roles::chunk_bytes(&chunk));
                drop(chunk);
                let stored = store.chunk(got as usize);
                sum = sum.wrapping_add(stored.header.seq);
                if got.is_multiple_of(997) {
                    crate::roles::check_payload(stored)?;
                }
                got += 1;
            }
            None => bail!("no chunk for 60 s after {got}"),
        }
    }
    let secs = first.map(|f| f.elapsed().as_secs_f64()).unwrap_or(f64::NAN);
    println!(
        "{}",
        json!({"bytes": got * CHUNK_BYTES as u64, "secs": secs, "seq_sum": sum})
    );
    Ok(())
}
