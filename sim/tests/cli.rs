//! The `hippo-sim` binary: colon names a user can type.

use std::process::Command;

fn sim(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_hippo-sim"))
        .args(args)
        .output()
        .expect("run hippo-sim")
}

#[test]
fn colons_lists_every_name_one_per_line_the_name_first() {
    let out = sim(&["colons"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let names: Vec<&str> = text
        .lines()
        .map(|l| l.split('\t').next().unwrap_or(""))
        .collect();
    assert_eq!(names, ["1", "2", "3", "vhm", "gca20", "gca60"]);
    // Every listed name is one `--colon` takes.
    for n in names {
        hippo_sim::env::ColonSpec::from_name(n).unwrap();
    }
}

#[test]
fn a_real_colon_by_name_runs_and_an_unknown_name_is_refused() {
    let out = sim(&[
        "bench",
        "--colon",
        "gca60",
        "--steps",
        "20",
        "--vec-steps",
        "5",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let last: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert_eq!(last["colon"], "gca60");
    let out = sim(&["expert", "--colon", "gca99"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("unknown colon \"gca99\"") && err.contains("hippo-sim colons"),
        "{err}"
    );
}
