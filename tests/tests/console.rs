//! The live console through a real headless browser (Debian's chromium and chromedriver, driven
//! over WebDriver by fantoccini) on a real reduced-mode training run started by `hippo-launch`:
//! the page shows frames that change; a person holds the paper's keys (an arrow, then B + an
//! arrow); the replay server stores exactly those actions as M_t = 1 steps; the policy is back
//! after the release; refused input (bad JSON, out of range, a second controller) is counted and
//! the run goes on. A screenshot of the page is saved under `target/test-artifacts/`.
//!
//! The figures a person sees (frame rate and view latency on the page) and the watched actor's
//! step rate with and without a watcher are printed as one JSON line (`console figures: ...`);
//! they are measurements, never asserted.

use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use fantoccini::actions::{InputSource, KeyAction, KeyActions};
use fantoccini::key::Key;
use fantoccini::{Client, ClientBuilder};
use hippo_proto::{BEND_NONE, StepRecord};
use hippo_testkit::Proc;
use hippo_testkit::metrics::scrape_totals;
use hippo_testkit::{eventually, free_port};
use hippo_tests::run::{LaunchedRun, workspace};
use hippo_tests::unique_run_id;
use serde_json::{Value, json};

const MIN: Duration = Duration::from_secs(60);
/// `console.min_command` of this run: a just-pressed arrow's translation.
const MIN_COMMAND: f32 = 0.3;

fn total(port: u16, name: &str) -> f64 {
    scrape_totals(port)
        .and_then(|t| t.get(name).copied())
        .unwrap_or(0.0)
}

fn labelled(port: u16, name: &str, label: (&str, &str)) -> f64 {
    let text = hippo_testkit::metrics::scrape(&format!("127.0.0.1:{port}")).unwrap_or_default();
    let samples = hippo_testkit::metrics::parse(&text);
    hippo_testkit::metrics::value(&samples, name, &[label]).unwrap_or(0.0)
}

/// Env steps per second of the actor at `port` over `window`.
fn step_rate(port: u16, window: Duration) -> f64 {
    let a = total(port, "hippo_actor_env_steps_total");
    let t = Instant::now();
    std::thread::sleep(window);
    (total(port, "hippo_actor_env_steps_total") - a) / t.elapsed().as_secs_f64()
}

struct Browser {
    rt: tokio::runtime::Runtime,
    client: Client,
    _driver: Proc,
}

impl Browser {
    fn open() -> Browser {
        let port = free_port();
        let driver = Proc::spawn(
            "chromedriver",
            Command::new("chromedriver").arg(format!("--port={port}")),
        );
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("tokio runtime");
        let mut caps = serde_json::Map::new();
        caps.insert(
            "goog:chromeOptions".into(),
            json!({"args": ["--headless=new", "--no-sandbox", "--disable-gpu",
                            "--disable-dev-shm-usage", "--window-size=1400,900"]}),
        );
        let url = format!("http://127.0.0.1:{port}");
        let start = Instant::now();
        let client = loop {
            let connector = hyper_util::client::legacy::connect::HttpConnector::new();
            match rt.block_on(
                ClientBuilder::new(connector)
                    .capabilities(caps.clone())
                    .connect(&url),
            ) {
                Ok(c) => break c,
                Err(e) if start.elapsed() < MIN => {
                    tracing::debug!("chromedriver not ready: {e}");
                    std::thread::sleep(Duration::from_millis(200));
                }
                Err(e) => panic!("chromedriver at {url}: {e}"),
            }
        };
        Browser {
            rt,
            client,
            _driver: driver,
        }
    }

    fn js(&self, script: &str) -> Value {
        self.rt
            .block_on(self.client.execute(script, vec![]))
            .unwrap_or_else(|e| panic!("{script}: {e}"))
    }

    fn stats(&self) -> Value {
        self.js("return window.hippo || null;")
    }

    /// Holds `keys` down for `hold`, then releases them in reverse order.
    fn hold(&self, keys: &[char], hold: Duration) {
        let mut a = KeyActions::new("keyboard".into());
        for &k in keys {
            a = a.then(KeyAction::Down { value: k });
        }
        a = a.then(KeyAction::Pause { duration: hold });
        for &k in keys.iter().rev() {
            a = a.then(KeyAction::Up { value: k });
        }
        self.rt
            .block_on(self.client.perform_actions(a))
            .expect("key actions");
    }
}

fn num(v: &Value, path: &str) -> f64 {
    v.pointer(path).and_then(Value::as_f64).unwrap_or(-1.0)
}

/// A step as the replay stores it and as the demonstration file records it.
type Key5 = (u32, u32, u64, [u32; 3], u8);

fn human_steps_in_snapshot(path: &std::path::Path) -> Option<Vec<Key5>> {
    let mut out = Vec::new();
    hippo_replay::read_snapshot(path, |m, s: &StepRecord| {
        if s.intervened() {
            out.push((
                m.actor_id,
                m.env_id,
                m.step_in_episode,
                s.human_translation.map(f32::to_bits),
                s.human_bend,
            ));
        }
    })
    .ok()?;
    out.sort();
    Some(out)
}

#[test]
fn a_person_takes_over_with_the_papers_keys_and_refused_input_is_counted() {
    let which = Command::new("chromedriver").arg("--version").output();
    assert!(
        which.is_ok_and(|o| o.status.success()),
        "chromedriver is not installed: deploy/setup.sh installs chromium and chromium-driver"
    );
    let id = unique_run_id("console");
    let min_command = format!("console.min_command={MIN_COMMAND}");
    let mut run = LaunchedRun::start(
        &id,
        &[
            "--duration-s",
            "300",
            "--no-eval",
            // Only the person takes over (the scripted supervisor never acts), and nothing the
            // person did is evicted for age before the checks read the store.
            "--set",
            "algo.eem=false",
            "--set",
            "algo.max_policy_lag=1000000",
            "--set",
            "replay.checkpoint_every_s=5",
            "--set",
            "launch.eval_interval_s=0",
            "--set",
            &min_command,
        ],
    );
    let line = run.wait_line(MIN, "console address", |l| l.starts_with("console: http"));
    let url = line
        .split_whitespace()
        .nth(1)
        .expect("console url")
        .to_string();
    let actor = run.metrics_port("actor0").expect("actor0 metrics");
    let console = run.metrics_port("console").expect("console metrics");
    eventually(2 * MIN, "actor0 stepping", || {
        (total(actor, "hippo_actor_env_steps_total") > 0.0).then_some(())
    });
    let unwatched_rate = step_rate(actor, Duration::from_secs(5));

    // The page shows actor 0's env 0, and its frames change.
    let b = Browser::open();
    b.rt.block_on(b.client.goto(&format!("{url}?actor=0&env=0")))
        .expect("open the page");
    eventually(MIN, "frames that change", || {
        let s = b.stats();
        (num(&s, "/frames") >= 10.0 && num(&s, "/changes") >= 3.0).then_some(())
    });
    let watched_rate = step_rate(actor, Duration::from_secs(5));
    let seen = b.stats();

    // An arrow, then B + an arrow.
    let person_before = total(actor, "hippo_actor_person_steps_total");
    assert_eq!(person_before, 0.0, "nobody took over yet");
    b.hold(&[Key::Up.into()], Duration::from_millis(800));
    std::thread::sleep(Duration::from_millis(100));
    b.hold(&['b', Key::Left.into()], Duration::from_millis(600));

    // The policy is back after the grace period: the page says so, and the person's steps stop
    // while the env goes on stepping.
    eventually(MIN, "the policy back in control on the page", || {
        let s = b.stats();
        (num(&s, "/last/controller") == 0.0 && s["controls"] == json!(false)).then_some(())
    });
    let person = total(actor, "hippo_actor_person_steps_total");
    let steps = total(actor, "hippo_actor_env_steps_total");
    std::thread::sleep(Duration::from_secs(1));
    assert_eq!(total(actor, "hippo_actor_person_steps_total"), person);
    assert!(total(actor, "hippo_actor_env_steps_total") > steps);
    assert!(person > 0.0);

    // The demonstration file has every person step: forward translations growing from the
    // minimum command, then the left bend, and the grace period's idle steps.
    let demo_path = run.dir().join("demo-actor0.hdemo");
    let demo = eventually(MIN, "the demonstration file", || {
        hippo_actor::read_demo(&demo_path)
            .ok()
            .filter(|d| d.len() as f64 == person)
    });
    let mut forward = Vec::new();
    let mut bends = 0;
    for s in &demo {
        let t = s.action.translation;
        match s.action.bend {
            BEND_NONE if t == [0.0; 3] => {}
            BEND_NONE => {
                assert_eq!([t[0], t[1]], [0.0, 0.0], "{s:?}");
                assert!((MIN_COMMAND..=1.0).contains(&t[2]), "{s:?}");
                assert_eq!(bends, 0, "a translation after the bend: {s:?}");
                forward.push(t[2]);
            }
            2 => {
                assert_eq!(t, [0.0; 3], "a bend excludes translation: {s:?}");
                bends += 1;
            }
            other => panic!("a bend the keys did not ask for: {other} in {s:?}"),
        }
        assert_eq!((s.actor_id, s.env_id), (0, 0));
    }
    assert!(forward.len() >= 2 && bends >= 1, "{forward:?} {bends}");
    assert!(forward.windows(2).all(|w| w[0] <= w[1]), "{forward:?}");
    assert!(
        forward.last() > forward.first(),
        "a longer hold, a larger command: {forward:?}"
    );

    // The replay server stored exactly those steps with M_t = 1, and no other.
    let mut want: Vec<Key5> = demo
        .iter()
        .map(|s| {
            (
                s.actor_id,
                s.env_id,
                u64::from(s.step),
                s.action.translation.map(f32::to_bits),
                s.action.bend,
            )
        })
        .collect();
    want.sort();
    let snapshot = run.dir().join("replay.snapshot");
    let stored = eventually(MIN, "the person's steps in the replay's store", || {
        human_steps_in_snapshot(&snapshot).filter(|got| got.len() >= want.len())
    });
    assert_eq!(stored, want);

    // Screenshot for the record.
    let png = b.rt.block_on(b.client.screenshot()).expect("screenshot");
    let dir: PathBuf = workspace().join("target/test-artifacts");
    std::fs::create_dir_all(&dir).expect("artifacts folder");
    std::fs::write(dir.join("console.png"), &png).expect("screenshot file");

    // Refused input: a second browser (a plain WebSocket from the page) sends bad JSON and an
    // actor out of range, then takes env 0; the page's own key is then refused as a second
    // controller. When the second browser goes away, control is back at once.
    let ws = url.replacen("http://", "ws://", 1).replace("/?", "/ws?");
    let ws = if ws.ends_with('/') {
        format!("{ws}ws")
    } else {
        ws
    };
    b.js(&format!(
        r#"window.second = new WebSocket({ws:?});
           window.second.onopen = () => {{
             window.second.send("{{not json");
             window.second.send(JSON.stringify({{t: "watch", actor: 99, env: 0}}));
             window.second.send(JSON.stringify({{t: "watch", actor: 0, env: 0}}));
             window.second.send(JSON.stringify({{t: "key", key: "ArrowRight", down: true}}));
           }};
           return true;"#
    ));
    eventually(MIN, "the second browser in control", || {
        (total(actor, "hippo_actor_person_steps_total") > person).then_some(())
    });
    b.hold(&[Key::Up.into()], Duration::from_millis(300));
    eventually(MIN, "the page's key refused", || {
        (num(&b.stats(), "/refused/second_controller") == 1.0).then_some(())
    });
    b.js("window.second.close(); return true;");
    eventually(MIN, "control back when the second browser left", || {
        (labelled(
            actor,
            "hippo_actor_person_commands_total",
            ("kind", "abandon"),
        ) >= 1.0)
            .then_some(())
    });
    let after = total(actor, "hippo_actor_person_steps_total");
    std::thread::sleep(Duration::from_secs(1));
    assert_eq!(total(actor, "hippo_actor_person_steps_total"), after);
    for (cause, n) in [
        ("bad_json", 1.0),
        ("out_of_range", 1.0),
        ("second_controller", 1.0),
    ] {
        assert_eq!(
            labelled(console, "hippo_console_refused_total", ("cause", cause)),
            n,
            "{cause}"
        );
    }
    // The run goes on.
    let steps = total(actor, "hippo_actor_env_steps_total");
    eventually(MIN, "the run stepping on", || {
        (total(actor, "hippo_actor_env_steps_total") > steps).then_some(())
    });

    println!(
        "console figures: {}",
        json!({
            "page_frames_per_s": num(&seen, "/fps"),
            "page_view_latency_mean_ms": num(&seen, "/latency_mean_ms"),
            "actor0_env_steps_per_s_unwatched": unwatched_rate,
            "actor0_env_steps_per_s_watched": watched_rate,
        })
    );
    let _ = b.rt.block_on(b.client.clone().close());
    run.signal(libc::SIGINT);
    let status = run.wait_exit(2 * MIN);
    assert!(status.success(), "launcher: {status}\n{}", run.stderr());
}
