//! `--set` parsing over arbitrary text and over overrides shaped like real ones
//! (hippo_config::fuzz; the cargo-fuzz target `set` runs the same entry): every override is
//! taken or refused with an error, never a panic.

use hippo_config::SECTIONS;
use hippo_config::fuzz::set_spec;
use hippo_testkit::fuzz::fuzz;
use proptest::prelude::*;

fn value() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("nan".to_string()),
        Just("-inf".to_string()),
        Just("[1, [2.5, nan]]".to_string()),
        Just("{ a = 1, b = { c = inf } }".to_string()),
        Just("\"unterminated".to_string()),
        Just("off".to_string()),
        Just("1979-05-27T07:32:00Z".to_string()),
        any::<i64>().prop_map(|n| n.to_string()),
        any::<f64>().prop_map(|x| x.to_string()),
        "[ -~]{0,24}",
        (1usize..200).prop_map(|d| format!("{}1{}", "[".repeat(d), "]".repeat(d))),
    ]
}

fn spec() -> impl Strategy<Value = String> {
    let section = prop_oneof![
        3 => prop::sample::select(SECTIONS.to_vec()).prop_map(str::to_string),
        1 => "[a-z.]{0,8}",
    ];
    (
        section,
        "[a-z_.]{0,12}",
        prop::sample::select(vec!["=", " = ", "==", ""]),
        value(),
    )
        .prop_map(|(s, k, eq, v)| format!("{s}.{k}{eq}{v}"))
}

#[test]
fn arbitrary_text_never_panics_the_parser() {
    fuzz(
        "set/bytes",
        5_000,
        prop::collection::vec(any::<u8>(), 0..256),
        |b| set_spec(b),
    );
}

#[test]
fn shaped_overrides_are_taken_or_refused_never_panic() {
    let specs = prop::collection::vec(spec(), 1..4).prop_map(|v| v.join("\n"));
    let run = fuzz("set/shaped", 5_000, specs, |s| set_spec(s.as_bytes()));
    assert!(run.accepted > 0 && run.accepted < run.cases, "{run:?}");
}

/// A value nested deeper than any setting: refused or taken, the parser's recursion is bounded
/// (a stack overflow would abort the process, which no error handling can catch).
#[test]
fn a_deeply_nested_value_does_not_overflow_the_stack() {
    for d in [1_000, 100_000] {
        let v = format!("{}1{}", "[".repeat(d), "]".repeat(d));
        set_spec(format!("run.x={v}").as_bytes());
        let t = format!("{}1{}", "{a=".repeat(d), "}".repeat(d));
        set_spec(format!("run.x={t}").as_bytes());
    }
}
