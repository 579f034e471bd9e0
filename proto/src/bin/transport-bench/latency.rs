//! Small-message latency: ping-pong of a 32-byte `SampleRequest` between two processes.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use hippo_proto::transport::{PortOptions, Publisher, ServiceSpec, Subscriber};
use hippo_proto::{PROTOCOL_VERSION, SampleRequest};
use serde_json::json;

use crate::roles::{ChildRole, arg, arg_u64, transport};
use crate::{ROUND_TRIPS, WARMUP_ROUND_TRIPS};

const fn bench_spec(base: &'static str) -> ServiceSpec {
    ServiceSpec {
        base,
        max_publishers: 2,
        max_subscribers: 2,
        subscriber_buffer: 4,
        subscriber_max_borrowed: 2,
        publisher_max_loaned: 2,
        history: 0,
        safe_overflow: false,
    }
}
static PING: ServiceSpec = bench_spec("bench_ping");
static PONG: ServiceSpec = bench_spec("bench_pong");
/// Busy-poll budget of the spinning variant: longer than a round trip, so a waiting side
/// never falls asleep between messages.
const SPIN: Duration = Duration::from_micros(200);
const STOP: u64 = u64::MAX;

/// One-way latency percentiles, microseconds.
pub struct Latency {
    pub p50: f64,
    pub p99: f64,
}

fn request(id: u64) -> SampleRequest {
    SampleRequest {
        protocol: PROTOCOL_VERSION,
        batch: 1,
        request_id: id,
        learner_version: 0,
        beta_is: 0.5,
        _reserved: 0,
    }
}

fn percentiles(mut rtts: Vec<Duration>) -> Latency {
    rtts.sort();
    let at = |q: f64| {
        rtts[((rtts.len() as f64 * q) as usize).min(rtts.len() - 1)].as_secs_f64() * 1e6 / 2.0
    };
    Latency {
        p50: at(0.50),
        p99: at(0.99),
    }
}

fn spin_opts(spin: bool) -> PortOptions {
    PortOptions {
        receive_spin: Some(if spin { SPIN } else { Duration::ZERO }),
        ..Default::default()
    }
}

pub fn iceoryx2(run_id: &str, spin: bool) -> Result<Latency> {
    let t = transport(run_id, "bench-ping")?;
    let mut ping = t.port::<Publisher<SampleRequest>>(&PING, &PortOptions::default())?;
    let mut pong = t.port::<Subscriber<SampleRequest>>(&PONG, &spin_opts(spin))?;
    let mut child = ChildRole::spawn(
        "lat-pong",
        &[
            "--run-id".into(),
            run_id.into(),
            "--spin".into(),
            (spin as u8).to_string(),
        ],
    )?;
    child.line()?; // ready
    let mut rtts = Vec::with_capacity(ROUND_TRIPS);
    for i in 0..(WARMUP_ROUND_TRIPS + ROUND_TRIPS) as u64 {
        let t0 = Instant::now();
        ping.send_copy(&request(i))?;
        let back = pong
            .receive(Duration::from_secs(10))?
            .ok_or_else(|| anyhow!("no pong for {i}"))?;
        let rtt = t0.elapsed();
        if back.request_id != i {
            bail!("pong {} for ping {i}", back.request_id);
        }
        if i as usize >= WARMUP_ROUND_TRIPS {
            rtts.push(rtt);
        }
    }
    ping.send_copy(&request(STOP))?;
    child.wait()?;
    Ok(percentiles(rtts))
}

pub fn role_pong(args: &[String]) -> Result<()> {
    let run_id = arg(args, "run-id")?;
    let spin = arg_u64(args, "spin")? == 1;
    let t = transport(&run_id, "bench-pong")?;
    let mut ping = t.port::<Subscriber<SampleRequest>>(&PING, &spin_opts(spin))?;
    let mut pong = t.port::<Publisher<SampleRequest>>(&PONG, &PortOptions::default())?;
    println!("{}", json!({"ready": true}));
    loop {
        let id = ping
            .receive(Duration::from_secs(30))?
            .ok_or_else(|| anyhow!("no ping"))?
            .request_id;
        if id == STOP {
            return Ok(());
        }
        pong.send_copy(&request(id))?;
    }
}

const MSG: usize = std::mem::size_of::<SampleRequest>();

pub fn tcp() -> Result<Latency> {
    let listener = TcpListener::bind("127.0.0.1:0")?;
    let addr = listener.local_addr()?.to_string();
    let child = ChildRole::spawn("tcp-pong", &["--addr".into(), addr])?;
    let (mut s, _) = listener.accept()?;
    s.set_nodelay(true)?;
    let mut buf = [0u8; MSG];
    let mut rtts = Vec::with_capacity(ROUND_TRIPS);
    for i in 0..(WARMUP_ROUND_TRIPS + ROUND_TRIPS) as u64 {
        buf[..8].copy_from_slice(&i.to_le_bytes());
        let t0 = Instant::now();
        s.write_all(&buf)?;
        s.read_exact(&mut buf)?;
        let rtt = t0.elapsed();
        if buf[..8] != i.to_le_bytes() {
            bail!("tcp pong mismatch at {i}");
        }
        if i as usize >= WARMUP_ROUND_TRIPS {
            rtts.push(rtt);
        }
    }
    drop(s);
    child.wait()?;
    Ok(percentiles(rtts))
}

pub fn role_tcp_pong(args: &[String]) -> Result<()> {
    let mut s = TcpStream::connect(arg(args, "addr")?)?;
    s.set_nodelay(true)?;
    let mut buf = [0u8; MSG];
    loop {
        match s.read_exact(&mut buf) {
            Ok(()) => s.write_all(&buf)?,
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(()),
            Err(e) => return Err(e.into()),
        }
    }
}
