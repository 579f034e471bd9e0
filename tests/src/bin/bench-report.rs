//! `bench-report append|render`: keeps the benches' record (`benchmarks/results.jsonl`) and the
//! section of `BENCHMARKS.md` written from it (see `hippo_tests::bench_report`).
//! `deploy/bench.sh` runs it; nothing else needs to.

use std::io::Read;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use hippo_tests::bench_report;

#[derive(Parser)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Appends one record to FILE; the bench's last stdout line comes on stdin.
    Append {
        #[arg(long)]
        file: PathBuf,
        #[arg(long)]
        bench: String,
        #[arg(long)]
        commit: String,
        /// UTC, YYYY-MM-DDTHH:MM:SSZ.
        #[arg(long)]
        date: String,
        #[arg(long)]
        machine: String,
        #[arg(long)]
        command: String,
    },
    /// Rewrites DOC's generated section from FILE.
    Render {
        #[arg(long)]
        file: PathBuf,
        #[arg(long)]
        doc: PathBuf,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().cmd {
        Cmd::Append {
            file,
            bench,
            commit,
            date,
            machine,
            command,
        } => {
            let mut line = String::new();
            std::io::stdin().read_to_string(&mut line)?;
            let r = bench_report::record(&bench, &commit, &date, &machine, &command, &line)
                .with_context(|| format!("bench {bench}"))?;
            let mut text = std::fs::read_to_string(&file).unwrap_or_default();
            bench_report::parse(&text).with_context(|| file.display().to_string())?;
            if !text.is_empty() && !text.ends_with('\n') {
                text.push('\n');
            }
            text.push_str(&serde_json::to_string(&r)?);
            text.push('\n');
            if let Some(dir) = file.parent() {
                std::fs::create_dir_all(dir)?;
            }
            std::fs::write(&file, text).with_context(|| file.display().to_string())?;
        }
        Cmd::Render { file, doc } => {
            let text =
                std::fs::read_to_string(&file).with_context(|| file.display().to_string())?;
            let records = bench_report::parse(&text).with_context(|| file.display().to_string())?;
            let old = std::fs::read_to_string(&doc).with_context(|| doc.display().to_string())?;
            let new = bench_report::splice(&old, &bench_report::render(&records))?;
            std::fs::write(&doc, new).with_context(|| doc.display().to_string())?;
        }
    }
    Ok(())
}
