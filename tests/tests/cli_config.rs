//! Every binary reads the run file the same way: `--config FILE` (layered) and `--set`, and
//! refuses an unknown section, an unknown key and an out-of-range value with a message naming
//! it, before it starts anything.

use std::process::Command;

use hippo_tests::run::{bin_dir, workspace};

/// Runs `bin` with the CI config, `sets` and `tail`; returns (success, stdout + stderr).
fn run(bin: &str, sets: &[&str], tail: &[&str]) -> (bool, String) {
    let mut cmd = Command::new(bin_dir().join(bin));
    cmd.current_dir(workspace())
        .arg("--config")
        .arg(workspace().join("deploy/configs/ci.toml"));
    for s in sets {
        cmd.arg("--set").arg(s);
    }
    let out = cmd
        .args(tail)
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap_or_else(|e| panic!("{bin}: {e}"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// (binary, the arguments of a check that starts nothing, a key of its own section, an
/// out-of-range value of its own section).
const BINARIES: &[(&str, &[&str], &str, &str)] = &[
    (
        "hippo-sim",
        &["colons"],
        "sim.camera.fovrad=1.0",
        "sim.camera.fov_rad=0.0",
    ),
    (
        "hippo-actor",
        &["--check"],
        "actor.envz=2",
        "supervisor.max_takeover_steps=1",
    ),
    (
        "hippo-replay",
        &["--check"],
        "replay.capacity=10",
        "replay.max_memory_fraction=1.5",
    ),
    (
        "hippo-learner",
        &["--check"],
        "learner.learning_rate=0.1",
        "learner.clip_eps=1.5",
    ),
];

#[test]
fn every_binary_accepts_the_run_file_and_refuses_what_is_wrong_by_name() {
    for &(bin, check, unknown_key, out_of_range) in BINARIES {
        let (ok, text) = run(bin, &["run.run_id=cli-cfg"], check);
        assert!(ok, "{bin} refused the CI config: {text}");
        let (ok, text) = run(bin, &["learnr.threads=2"], check);
        assert!(
            !ok && text.contains("unknown config section [learnr]"),
            "{bin}: {text}"
        );
        let (ok, text) = run(bin, &[unknown_key], check);
        let key = unknown_key.split(['.', '=']).nth(1).unwrap_or_default();
        let key = if bin == "hippo-sim" { "fovrad" } else { key };
        assert!(!ok && text.contains(key), "{bin} {unknown_key}: {text}");
        let (ok, text) = run(bin, &[out_of_range], check);
        let key = out_of_range.split('=').next().unwrap_or_default();
        assert!(!ok && text.contains(key), "{bin} {out_of_range}: {text}");
        // A shared value is checked by every process that reads it.
        let (ok, text) = run(bin, &["run.metrics_host=0.0.0.0"], check);
        if bin != "hippo-sim" {
            assert!(!ok && text.contains("run.metrics_host"), "{bin}: {text}");
        } else {
            assert!(ok, "hippo-sim reads no [run]: {text}");
        }
        // NaN is refused in any section, by every binary.
        let (ok, text) = run(bin, &["sim.reward.goal_reward=nan"], check);
        assert!(
            !ok && text.contains("sim.reward.goal_reward"),
            "{bin}: {text}"
        );
    }
}

#[test]
fn the_launcher_refuses_a_bad_file_before_it_starts_anything() {
    let folder = hippo_testkit::tempdir("cli-cfg");
    let runs = folder.path().join("runs");
    let runs_set = format!("launch.runs_dir={:?}", runs.display().to_string());
    for (set, named) in [
        ("learnr.threads=2", "unknown config section [learnr]"),
        ("launch.durations=5.0", "durations"),
        ("launch.duration_s=-1.0", "launch.duration_s"),
        // Owned by another process: the launcher's `--check` of every binary finds it.
        ("sim.camera.fov_rad=0.0", "sim.camera.fov_rad"),
        ("learner.clip_eps=1.5", "clip_eps"),
    ] {
        let (ok, text) = run(
            "hippo-launch",
            &[&runs_set, "launch.duration_s=5.0", set],
            &["--run-id", "cli-cfg-launch", "--no-eval"],
        );
        assert!(!ok && text.contains(named), "{set}: {text}");
        let started = runs.join("cli-cfg-launch").join("replay.log");
        assert!(!started.exists(), "{set}: a process was started");
        let _ = std::fs::remove_dir_all(&runs);
    }
    let (ok, text) = run("hippo-launch", &[&runs_set], &["--variant", "hippo"]);
    assert!(!ok && text.contains("unknown --variant"), "{text}");
}
