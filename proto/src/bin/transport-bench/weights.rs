//! 4 MiB of weights to 4 subscriber processes: publish -> each verifies the CRC, copies the
//! bytes out, acks; the time until the 4th ack.

use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use hippo_proto::transport::{PortOptions, Publisher, ServiceSpec, Subscriber};
use hippo_proto::{PROTOCOL_VERSION, SampleRequest};
use serde_json::json;

use crate::roles::{ChildRole, arg, transport};
use crate::{WEIGHTS_BYTES, WEIGHTS_ROUNDS};

static ACKS: ServiceSpec = ServiceSpec {
    base: "bench_acks",
    max_publishers: 6,
    max_subscribers: 2,
    subscriber_buffer: 8,
    subscriber_max_borrowed: 2,
    publisher_max_loaned: 2,
    history: 0,
    safe_overflow: false,
};
const SUBSCRIBERS: usize = 4;
const STOP: u64 = u64::MAX;

pub struct Broadcast {
    pub median_ms: f64,
    pub max_ms: f64,
}

fn ack(version: u64) -> SampleRequest {
    SampleRequest {
        protocol: PROTOCOL_VERSION,
        batch: 1,
        request_id: version,
        learner_version: 0,
        beta_is: 0.0,
        _reserved: 0,
    }
}

pub fn broadcast(run_id: &str) -> Result<Broadcast> {
    let t = transport(run_id, "bench-learner")?;
    let mut acks = t.port::<Subscriber<SampleRequest>>(&ACKS, &PortOptions::default())?;
    let mut wp = t.weights_publisher(WEIGHTS_BYTES)?;
    let mut children = Vec::new();
    for _ in 0..SUBSCRIBERS {
        let mut c = ChildRole::spawn("w-sub", &["--run-id".into(), run_id.into()])?;
        c.line()?;
        children.push(c);
    }
    let payload: Vec<u8> = (0..WEIGHTS_BYTES)
        .map(|i| (i as u32).wrapping_mul(2654435761) as u8)
        .collect();
    let mut wait_acks = |version: u64| -> Result<()> {
        let mut n = 0;
        while n < SUBSCRIBERS {
            let a = acks
                .receive(Duration::from_secs(30))?
                .ok_or_else(|| anyhow!("missing ack for {version}"))?;
            if a.request_id == version {
                n += 1;
            }
        }
        Ok(())
    };
    // Warm-up: every subscriber connected and has seen one broadcast.
    wp.publish(0, &payload)?;
    wait_acks(0)?;
    let mut ms = Vec::new();
    for v in 1..=WEIGHTS_ROUNDS {
        let t0 = Instant::now();
        wp.publish(v, &payload)?;
        wait_acks(v)?;
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    wp.publish(STOP, &[0u8; 8])?;
    for c in children {
        c.wait()?;
    }
    ms.sort_by(f64::total_cmp);
    Ok(Broadcast {
        median_ms: ms[ms.len() / 2],
        max_ms: ms[ms.len() - 1],
    })
}

pub fn role_sub(args: &[String]) -> Result<()> {
    let run_id = arg(args, "run-id")?;
    let t = transport(&run_id, "bench-actor")?;
    let mut ws = t.weights_subscriber()?;
    let mut acks = t.port::<Publisher<SampleRequest>>(&ACKS, &PortOptions::default())?;
    let mut mine: Vec<u8> = Vec::with_capacity(WEIGHTS_BYTES);
    println!("{}", json!({"ready": true}));
    loop {
        let Some(w) = ws.wait_latest(Duration::from_secs(60))? else {
            bail!("no weights for 60 s")
        };
        let v = w.version();
        if v == STOP {
            return Ok(());
        }
        mine.clear();
        mine.extend_from_slice(w.bytes());
        drop(w);
        acks.send_copy(&ack(v))?;
    }
}
