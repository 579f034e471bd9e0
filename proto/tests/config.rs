//! Parsing of the shared config sections: defaults, overrides, typos and bad values.

use hippo_proto::config::*;
use hippo_proto::transport::TransportOptions;

#[test]
fn absent_sections_are_defaults() {
    let t = RunFile::new();
    assert_eq!(t.section::<RunConfig>("run").unwrap(), RunConfig::default());
    assert_eq!(
        t.section::<AlgoConfig>("algo").unwrap(),
        AlgoConfig::default()
    );
    assert_eq!(
        t.section::<TransportOptions>("transport").unwrap(),
        TransportOptions::default()
    );
    let d = RunConfig::default();
    assert_eq!(
        (d.run_id.as_str(), d.metrics_host.as_str()),
        ("hippo", "127.0.0.1")
    );
    let tr = TransportOptions::default();
    assert_eq!(
        (
            tr.send_deadline_ms,
            tr.maintenance_interval_ms,
            tr.receive_spin_us
        ),
        (5000, 1000, 0)
    );
}

#[test]
fn values_override_defaults_field_by_field() {
    let t = RunFile::from_text(
        "[run]\nrun_id = \"exp-7\"\n[algo]\ngamma = 0.9\nrpa_mode = \"every_step\"\nper = false\n[transport]\nsend_deadline_ms = 250\n",
    )
    .unwrap();
    let run: RunConfig = t.section("run").unwrap();
    assert_eq!(run.run_id, "exp-7");
    assert_eq!(run.metrics_host, "127.0.0.1");
    run.validate().unwrap();
    let algo: AlgoConfig = t.section("algo").unwrap();
    assert_eq!(algo.gamma, 0.9);
    assert_eq!(algo.rpa_mode, RpaMode::EveryStep);
    assert!(!algo.per && algo.eem && algo.kl);
    assert_eq!(algo.n_step, 5);
    algo.validate().unwrap();
    let tr: TransportOptions = t.section("transport").unwrap();
    assert_eq!(tr.send_deadline_ms, 250);
    assert_eq!(tr.send_deadline(), std::time::Duration::from_millis(250));
}

#[test]
fn typos_and_wrong_types_are_errors() {
    let t = RunFile::from_text("[run]\nrun_idd = \"x\"\n").unwrap();
    match t.section::<RunConfig>("run") {
        Err(ConfigError::Section { section, message }) => {
            assert_eq!(section, "run");
            assert!(message.contains("run_idd"), "{message}");
        }
        other => panic!("expected a section error, got {other:?}"),
    }
    let t = RunFile::from_text("[algo]\ngamma = \"high\"\n").unwrap();
    assert!(matches!(
        t.section::<AlgoConfig>("algo"),
        Err(ConfigError::Section { .. })
    ));
    let t = RunFile::from_text("[algo]\nrpa_mode = \"sometimes\"\n").unwrap();
    assert!(matches!(
        t.section::<AlgoConfig>("algo"),
        Err(ConfigError::Section { .. })
    ));
    let t = RunFile::from_text("[transport]\nsend_deadline = 5\n").unwrap();
    assert!(matches!(
        t.section::<TransportOptions>("transport"),
        Err(ConfigError::Section { .. })
    ));
    assert!(matches!(
        parse_table("[run\nrun_id = 1"),
        Err(ConfigError::Parse { .. })
    ));
}

#[test]
fn out_of_range_values_are_refused() {
    let bad = |f: fn(&mut AlgoConfig)| {
        let mut a = AlgoConfig::default();
        f(&mut a);
        a.validate().unwrap_err()
    };
    assert!(matches!(
        bad(|a| a.gamma = 1.5),
        ConfigError::Invalid { key, .. } if key == "algo.gamma"
    ));
    assert!(matches!(
        bad(|a| a.gae_lambda = -0.1),
        ConfigError::Invalid { key, .. } if key == "algo.gae_lambda"
    ));
    assert!(matches!(
        bad(|a| a.per_epsilon = 0.0),
        ConfigError::Invalid { key, .. } if key == "algo.per_epsilon"
    ));
    assert!(matches!(
        bad(|a| a.per_alpha = 3.0),
        ConfigError::Invalid { key, .. } if key == "algo.per_alpha"
    ));
    assert!(matches!(
        bad(|a| a.n_step = 0),
        ConfigError::Invalid { key, .. } if key == "algo.n_step"
    ));
    assert!(matches!(
        bad(|a| a.per_gap_beta = -1.0),
        ConfigError::Invalid { .. }
    ));
    AlgoConfig::plain_ppo().validate().unwrap();
    for id in ["", "a b", "dots.are.bad", &"x".repeat(33)] {
        let r = RunConfig::for_run(id);
        assert!(
            matches!(
                r.validate(),
                Err(ConfigError::Invalid { ref key, .. }) if key == "run.run_id"
            ),
            "{id:?}"
        );
    }
}

#[test]
fn files_are_read_and_missing_ones_reported() {
    let guard = tempfile::tempdir().unwrap();
    let dir = guard.path();
    let path = dir.join("run.toml");
    std::fs::write(&path, "[run]\nrun_id = \"from-file\"\n").unwrap();
    let t = RunFile::load(&[&path], &[]).unwrap();
    assert_eq!(t.section::<RunConfig>("run").unwrap().run_id, "from-file");
    std::fs::write(&path, "not toml = = 1").unwrap();
    match RunFile::load(&[&path], &[]) {
        Err(ConfigError::Parse { path: p, .. }) => assert!(p.ends_with("run.toml")),
        other => panic!("expected a parse error, got {other:?}"),
    }
    assert!(matches!(
        RunFile::load(&[dir.join("absent.toml")], &[]),
        Err(ConfigError::Read { .. })
    ));
}
