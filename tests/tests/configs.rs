//! The shipped run configs agree with the code: `default.toml` states exactly the code's
//! defaults, and every section of `ci.toml` is accepted by its strict (deny_unknown_fields) type.

use hippo_tests::defaults::{FullConfig, default_toml};
use hippo_tests::run::workspace;

fn read(name: &str) -> toml::Table {
    let p = workspace().join("deploy/configs").join(name);
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    text.parse()
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn default_toml_matches_the_code() {
    let file = read("default.toml");
    let code: toml::Table = default_toml().unwrap().parse().unwrap();
    for (section, v) in &code {
        assert_eq!(
            file.get(section),
            Some(v),
            "[{section}] of deploy/configs/default.toml differs from the code's defaults; \
             regenerate it with deploy/tools/default-config.py"
        );
    }
    for section in file.keys() {
        assert!(
            code.contains_key(section),
            "default.toml has an unknown section [{section}]"
        );
    }
}

#[test]
fn ci_toml_sections_are_accepted_by_their_types() {
    let t = read("ci.toml");
    let full: FullConfig = {
        use hippo_proto::config::section;
        FullConfig {
            run: section(&t, "run").unwrap(),
            algo: section(&t, "algo").unwrap(),
            transport: section(&t, "transport").unwrap(),
            launch: section(&t, "launch").unwrap(),
            actor: section(&t, "actor").unwrap(),
            supervisor: section(&t, "supervisor").unwrap(),
            sim: section(&t, "sim").unwrap(),
            replay: section(&t, "replay").unwrap(),
            learner: section(&t, "learner").unwrap(),
        }
    };
    assert_eq!(full.launch.actors, 2);
    full.launch.validate().unwrap();
    full.actor.validate().unwrap();
    full.replay.validate().unwrap();
    // A typo is an error, not a silent default.
    let mut bad = t.clone();
    bad.get_mut("actor")
        .and_then(|a| a.as_table_mut())
        .unwrap()
        .insert("envz".into(), 3.into());
    assert!(hippo_proto::config::section::<hippo_actor::ActorConfig>(&bad, "actor").is_err());
}
