//! A connection iceoryx2 failed to make is made once the cause is gone.
//!
//! iceoryx2 0.10 runs a port's connection cycle only when the service's peers change, so a
//! connection that failed once (here: this process is out of file descriptors when its peer
//! appears) was never tried again. Each scenario starves this process of descriptors, lets a
//! peer in a child process (this binary again, `HIPPO_RECONNECT_CHILD` set) join, shows the
//! failure (counted), gives the descriptors back and checks the message gets through.
//!
//! The harness is our own (`harness = false`): the child role must run before any test
//! framework does, and the scenarios change process-wide limits, so they run one after the
//! other.

use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use hippo_proto::config::RunConfig;
use hippo_proto::transport::{
    PortOptions, Publisher, Subscriber, Transport, TransportError, TransportMetrics,
    TransportOptions, spec,
};
use hippo_proto::{PROTOCOL_VERSION, SampleRequest};

const CHILD: &str = "HIPPO_RECONNECT_CHILD";

fn main() {
    if let Ok(role) = std::env::var(CHILD) {
        child(&role);
        return;
    }
    // `cargo test --test reconnect -- NAME` runs the scenarios whose name holds NAME.
    let filter = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let scenarios: [(&str, fn()); 2] = [
        (
            "a_publisher_reaches_a_subscriber_it_failed_to_connect_to",
            a_publisher_reaches_a_subscriber_it_failed_to_connect_to,
        ),
        (
            "a_subscriber_hears_a_publisher_it_failed_to_connect_to",
            a_subscriber_hears_a_publisher_it_failed_to_connect_to,
        ),
    ];
    for (name, run) in scenarios {
        if filter.as_deref().is_none_or(|f| name.contains(f)) {
            run();
            println!("test {name} ... ok");
        }
    }
}

fn transport(run_id: &str, name: &str) -> Transport {
    Transport::new(
        &RunConfig::for_run(run_id),
        name,
        TransportOptions::default(),
        TransportMetrics::unregistered().expect("metrics"),
    )
    .expect("transport")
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

fn deadline(ms: u64) -> PortOptions {
    PortOptions {
        send_deadline: Some(Duration::from_millis(ms)),
        ..PortOptions::default()
    }
}

/// The peer: waits for "go" on stdin, opens its port, says "ready", then receives (or sends)
/// request 42 and says what happened.
fn child(role: &str) {
    let (role, run_id) = role.split_once(':').expect("role:run_id");
    let t = transport(run_id, "child");
    let mut line = String::new();
    std::io::stdin().read_line(&mut line).expect("go");
    match role {
        "subscriber" => {
            let mut sub: Subscriber<SampleRequest> = t.subscriber().expect("subscriber");
            println!("ready");
            match sub.receive(Duration::from_secs(20)) {
                Ok(Some(r)) => println!("received {}", r.request_id),
                other => println!("nothing: {other:?}", other = other.map(|o| o.is_some())),
            }
        }
        "publisher" => {
            let mut publ: Publisher<SampleRequest> = t
                .port(&spec::SAMPLE_REQUESTS, &deadline(20_000))
                .expect("publisher");
            println!("ready");
            match publ.send_copy(&request(42)) {
                Ok(n) => println!("sent to {n}"),
                Err(e) => println!("not sent: {e}"),
            }
            // Stay until the parent is done: a publisher that leaves is a change of peers,
            // which would retry the connection without the fix under test.
            let mut rest = String::new();
            let _ = std::io::stdin().read_line(&mut rest);
        }
        other => panic!("unknown child role {other}"),
    }
}

struct Peer {
    child: Child,
    stdin: ChildStdin,
    lines: std::io::Lines<BufReader<ChildStdout>>,
}

impl Peer {
    fn spawn(role: &str, run_id: &str) -> Peer {
        let exe = std::env::current_exe().expect("current exe");
        let mut child = Command::new(exe)
            .env(CHILD, format!("{role}:{run_id}"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("spawn the peer");
        let stdin = child.stdin.take().expect("stdin");
        let lines = BufReader::new(child.stdout.take().expect("stdout")).lines();
        Peer {
            child,
            stdin,
            lines,
        }
    }

    fn say(&mut self, what: &str) {
        writeln!(self.stdin, "{what}").expect("write to the peer");
    }

    fn line(&mut self) -> String {
        self.lines
            .next()
            .expect("the peer ended early")
            .expect("read from the peer")
    }

    fn finish(mut self) {
        drop(self.stdin);
        let status = self.child.wait().expect("wait for the peer");
        assert!(status.success(), "peer exited with {status}");
    }
}

/// Holds every free descriptor of this process (under a lowered soft limit) until dropped.
struct Starved {
    held: Vec<File>,
    old: libc::rlimit,
}

impl Starved {
    fn now() -> Starved {
        let mut old = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit writes into `old`.
        assert_eq!(unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut old) }, 0);
        let open = std::fs::read_dir("/proc/self/fd").expect("fds").count() as u64;
        let low = libc::rlimit {
            rlim_cur: (open + 64).min(old.rlim_cur),
            rlim_max: old.rlim_max,
        };
        // SAFETY: lowering our own soft limit needs no privilege.
        assert_eq!(unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &low) }, 0);
        let mut held = Vec::new();
        while let Ok(f) = File::open("/dev/null") {
            held.push(f);
            assert!(held.len() < 100_000, "the soft limit did not take");
        }
        Starved { held, old }
    }
}

impl Drop for Starved {
    fn drop(&mut self) {
        self.held.clear();
        // SAFETY: restores the limits read before (the hard limit was never changed).
        unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &self.old) };
    }
}

fn run_id(tag: &str) -> String {
    format!("ut-reconnect-{tag}-{}", std::process::id())
}

/// How long the recovered port gets: far more than a connection takes, far less than "never".
const RECOVERY: Duration = Duration::from_secs(10);

fn a_publisher_reaches_a_subscriber_it_failed_to_connect_to() {
    let run = run_id("pub");
    let t = transport(&run, "parent");
    let mut publ: Publisher<SampleRequest> = t
        .port(&spec::SAMPLE_REQUESTS, &deadline(300))
        .expect("publisher");
    let mut peer = Peer::spawn("subscriber", &run);
    {
        let _starved = Starved::now();
        peer.say("go");
        assert_eq!(peer.line(), "ready");
        // The subscriber is there, but this process cannot map the connection to it.
        match publ.send_copy(&request(7)) {
            Err(TransportError::SendTimeout { .. }) => {}
            other => panic!("a starved publisher delivered: {other:?}"),
        }
    }
    assert!(
        t.metrics().exhausted_count("connect") >= 1,
        "the starved connection was not reported as failed"
    );
    // Descriptors are back; the peers are the same as when the connection failed.
    let started = Instant::now();
    let delivered = loop {
        match publ.send_copy(&request(42)) {
            Ok(n) => break n,
            Err(TransportError::SendTimeout { .. }) if started.elapsed() < RECOVERY => {}
            Err(e) => {
                panic!("the publisher never reached the subscriber it failed to connect to: {e}")
            }
        }
    };
    assert_eq!(delivered, 1);
    assert_eq!(peer.line(), "received 42");
    assert!(t.metrics().reconnect_count(spec::SAMPLE_REQUESTS.base) >= 1);
    peer.finish();
}

fn a_subscriber_hears_a_publisher_it_failed_to_connect_to() {
    let run = run_id("sub");
    let t = transport(&run, "parent");
    let mut sub: Subscriber<SampleRequest> = t.subscriber().expect("subscriber");
    let mut peer = Peer::spawn("publisher", &run);
    {
        let _starved = Starved::now();
        peer.say("go");
        assert_eq!(peer.line(), "ready");
        // The peer's side of the connection is made (it is not starved), ours is not.
        assert_eq!(peer.line(), "sent to 1");
        let got = sub
            .receive(Duration::from_millis(300))
            .expect("receive while starved");
        assert!(got.is_none(), "a starved subscriber received");
    }
    assert!(
        t.metrics().exhausted_count("connect") >= 1,
        "the starved connection was not reported as failed"
    );
    let got = sub.receive(RECOVERY).expect("receive");
    let id = got.map(|r| r.request_id);
    assert_eq!(
        id,
        Some(42),
        "the subscriber never heard the publisher it failed to connect to"
    );
    assert!(t.metrics().reconnect_count(spec::SAMPLE_REQUESTS.base) >= 1);
    peer.finish();
}
