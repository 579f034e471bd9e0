//! TCP loopback throughput with the same messages and the same reading: 4 sender processes,
//! one receiver process with a thread per connection reading straight into its store.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::Instant;

use anyhow::{Result, anyhow};
use serde_json::json;

use crate::cpu::{Throughput, children_cpu};
use crate::roles::{ChildRole, Store, arg, arg_u64, chunk_bytes, prebuilt_chunk};
use crate::{CHUNK_BYTES, CHUNKS_PER_PUBLISHER};

pub fn throughput() -> Result<Throughput> {
    let cpu0 = children_cpu();
    let mut sub = ChildRole::spawn(
        "tcp-sub",
        &["--count".into(), CHUNKS_PER_PUBLISHER.to_string()],
    )?;
    let ready = sub.line()?;
    let addr = ready["addr"]
        .as_str()
        .ok_or_else(|| anyhow!("no addr"))?
        .to_string();
    let pubs = ChildRole::spawn_publishers("tcp-pub", &["--addr".into(), addr])?;
    for p in pubs {
        p.finish()?;
    }
    let r = sub.finish()?;
    Ok(Throughput::of(&r, children_cpu() - cpu0, 0))
}

pub fn role_pub(args: &[String]) -> Result<()> {
    let addr = arg(args, "addr")?;
    let actor = arg_u64(args, "actor")? as u32;
    let count = arg_u64(args, "count")?;
    let mut s = TcpStream::connect(&addr)?;
    let mut src = prebuilt_chunk(actor);
    for seq in 0..count {
        src.header.seq = seq;
        s.write_all(chunk_bytes(&src))?;
    }
    s.flush()?;
    println!("{}", json!({"sent": count}));
    Ok(())
}

pub fn role_sub(args: &[String]) -> Result<()> {
    let per_conn = arg_u64(args, "count")?;
    let listener = TcpListener::bind("127.0.0.1:0")?;
    println!("{}", json!({"addr": listener.local_addr()?.to_string()}));
    let mut threads = Vec::new();
    for _ in 0..crate::PUBLISHERS {
        let (mut s, _) = listener.accept()?;
        threads.push(std::thread::spawn(
            move || -> Result<(Instant, Instant, u64)> {
                let mut store = Store::new();
                let mut first = None;
                for i in 0..per_conn as usize {
                    s.read_exact(store.slot_mut(i))?;
                    first.get_or_insert_with(Instant::now);
                    // Same check the transport does on every received chunk.
                    store
                        .chunk(i)
                        .validate()
                        .map_err(|e| anyhow!("invalid chunk: {e}"))?;
                    if (i as u64).is_multiple_of(997) {
                        crate::roles::check_payload(store.chunk(i))?;
                    }
                }
                let first = first.unwrap_or_else(Instant::now);
                Ok((first, Instant::now(), per_conn))
            },
        ));
    }
    let mut first: Option<Instant> = None;
    let mut last: Option<Instant> = None;
    let mut got = 0;
    for t in threads {
        let (f, l, n) = t
            .join()
            .map_err(|_| anyhow!("receiver thread panicked"))??;
        first = Some(first.map_or(f, |x| x.min(f)));
        last = Some(last.map_or(l, |x| x.max(l)));
        got += n;
    }
    let secs = match (first, last) {
        (Some(f), Some(l)) => (l - f).as_secs_f64(),
        _ => f64::NAN,
    };
    println!(
        "{}",
        json!({"bytes": got * CHUNK_BYTES as u64, "secs": secs})
    );
    Ok(())
}
