//! `BENCHMARKS.md`'s generated section is what `bench-report render` makes of
//! `benchmarks/results.jsonl`: a figure in the tables is a bench's own JSON line, with its commit
//! and date, never a hand edit.

use hippo_tests::bench_report::{parse, render, section_of};
use hippo_tests::run::workspace;

#[test]
fn the_benchmarks_tables_are_the_record() {
    let record = std::fs::read_to_string(workspace().join("benchmarks/results.jsonl")).unwrap();
    let records = parse(&record).unwrap();
    assert!(!records.is_empty(), "no bench run on record");
    let doc = std::fs::read_to_string(workspace().join("BENCHMARKS.md")).unwrap();
    let section = section_of(&doc).expect("BENCHMARKS.md has no generated section");
    assert_eq!(
        section,
        render(&records).trim_end(),
        "BENCHMARKS.md differs from the record: run `bench-report render` (deploy/bench.sh does)"
    );
}
