//! The shipped run configs agree with the code: `default.toml` states exactly the code's
//! defaults, and every section of `ci.toml` is accepted by its strict (deny_unknown_fields) type.

use hippo_proto::config::RunFile;
use hippo_tests::defaults::{FullConfig, default_toml, documented_default_toml};
use hippo_tests::run::workspace;

fn read(name: &str) -> toml::Table {
    let p = workspace().join("deploy/configs").join(name);
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    text.parse()
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn default_toml_matches_the_code() {
    let p = workspace().join("deploy/configs/default.toml");
    let file = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let code = documented_default_toml().unwrap();
    if file != code {
        let line = file
            .lines()
            .zip(code.lines())
            .position(|(a, b)| a != b)
            .map_or(file.lines().count().min(code.lines().count()), |i| i)
            + 1;
        panic!(
            "deploy/configs/default.toml differs from the code's defaults and doc comments from \
             line {line}; regenerate it: cargo run --release -p hippo-tests --bin default-config \
             > deploy/configs/default.toml"
        );
    }
    // And the values read back as exactly the defaults.
    let values: toml::Table = default_toml().unwrap().parse().unwrap();
    assert_eq!(read("default.toml"), values);
}

fn load(names: &[&str]) -> RunFile {
    let paths: Vec<_> = names
        .iter()
        .map(|n| workspace().join("deploy/configs").join(n))
        .collect();
    RunFile::load(&paths, &[]).unwrap_or_else(|e| panic!("{names:?}: {e}"))
}

#[test]
fn ci_toml_sections_are_accepted_by_their_types() {
    let full = FullConfig::read(&load(&["ci.toml"])).unwrap();
    assert_eq!(full.launch.actors, 2);
    // A typo is an error, not a silent default.
    let mut bad = load(&["ci.toml"]);
    bad.set_spec("actor.envz=3").unwrap();
    let e = FullConfig::read(&bad).unwrap_err().to_string();
    assert!(e.contains("[actor]") && e.contains("envz"), "{e}");
}

#[test]
fn every_variant_preset_sets_its_switches_over_any_base() {
    // (name, eem, rpa, bcs, kl, per): Table 3's columns, BCS with the KL imitation, PER only in
    // the full method.
    let table = [
        ("ppo", false, false, false, false, false),
        ("eem", true, false, false, false, false),
        ("rpa", false, true, false, false, false),
        ("bcs", false, false, true, true, false),
        ("eem-rpa", true, true, false, false, false),
        ("eem-bcs", true, false, true, true, false),
        ("rpa-bcs", false, true, true, true, false),
        ("hi-ppo", true, true, true, true, true),
    ];
    let names: Vec<&str> = table.iter().map(|t| t.0).collect();
    assert_eq!(
        names,
        hippo_launch::VARIANTS,
        "one preset per variant, in order"
    );
    for (name, eem, rpa, bcs, kl, per) in table {
        let preset = format!("variants/{name}.toml");
        for base in ["default.toml", "ci.toml"] {
            let c = FullConfig::read(&load(&[base, &preset])).unwrap();
            let a = &c.algo;
            assert_eq!(
                (a.eem, a.rpa, a.bcs, a.kl, a.per),
                (eem, rpa, bcs, kl, per),
                "{base} + {preset}"
            );
            // Only the switches: everything else is the base's.
            let base_only = FullConfig::read(&load(&[base])).unwrap();
            assert_eq!(c.launch, base_only.launch, "{preset}");
            assert_eq!(c.replay, base_only.replay, "{preset}");
            assert_eq!(a.rpa_lambda, base_only.algo.rpa_lambda, "{preset}");
        }
    }
}

#[test]
fn bad_values_anywhere_are_refused_with_their_key() {
    for (set, key) in [
        ("sim.camera.fov_rad=0.0", "sim.camera.fov_rad"),
        ("sim.reward.goal_reward=nan", "sim.reward.goal_reward"),
        ("launch.duration_s=inf", "launch.duration_s"),
        ("run.metrics_host=0.0.0.0", "run.metrics_host"),
        ("supervisor.lost_steps=0", "supervisor.lost_steps"),
        ("transport.send_deadline_ms=0", "transport.send_deadline_ms"),
        ("learnr.threads=2", "[learnr]"),
        ("sim.physics.tip_radius=0.01", "tip_radius"),
        ("supervisor.stuck_step=3", "stuck_step"),
    ] {
        let e = RunFile::load(
            &[workspace().join("deploy/configs/default.toml")],
            &[set.into()],
        )
        .and_then(|f| FullConfig::read(&f).map(|_| ()))
        .expect_err(set)
        .to_string();
        assert!(e.contains(key), "{set}: {e}");
    }
    // The optional triggers have an explicit off.
    let f = RunFile::load::<&str>(
        &[],
        &[
            "supervisor.lost_steps=off".into(),
            "supervisor.violation_distance_m=off".into(),
            "supervisor.run_budget_steps=off".into(),
            "sim.reward.stall_steps=off".into(),
        ],
    )
    .unwrap();
    let c = FullConfig::read(&f).unwrap();
    assert_eq!(
        (
            c.supervisor.lost_steps,
            c.supervisor.violation_distance_m,
            c.supervisor.run_budget_steps,
            c.sim.reward.stall_steps
        ),
        (None, None, None, None)
    );
}
