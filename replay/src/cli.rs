//! Command line of the `hippo-replay` binary and how it combines with the config file.

use std::path::PathBuf;

use clap::Parser;
use hippo_proto::config::{AlgoConfig, ConfigError, RunConfig, RunFile, RunFileArgs};
use hippo_proto::transport::TransportOptions;

use crate::config::ReplayConfig;

/// The run file (`--config`, `--set`), then these shorthands, which set the same keys.
#[derive(Parser, Debug, Clone, Default)]
#[command(name = "hippo-replay", about = "hippo's prioritized replay server")]
pub struct Args {
    #[command(flatten)]
    pub file: RunFileArgs,
    /// Sets run.run_id.
    #[arg(long)]
    pub run_id: Option<String>,
    /// Snapshot file: loaded (and consumed) at start when present, written at a stop after a
    /// failure, or at every stop with replay.snapshot_on_stop (replay.snapshot_path).
    #[arg(long)]
    pub snapshot: Option<PathBuf>,
    /// Sets replay.capacity_transitions.
    #[arg(long)]
    pub capacity: Option<usize>,
    /// Sets replay.min_size_to_sample.
    #[arg(long)]
    pub min_size: Option<usize>,
    /// Sets replay.samples_per_insert (0 disables the ratio).
    #[arg(long)]
    pub samples_per_insert: Option<f64>,
    /// Sets replay.metrics_port (0 disables the endpoint).
    #[arg(long)]
    pub metrics_port: Option<u16>,
    /// Check the config, the memory budget and the snapshot file, then exit (starts nothing).
    #[arg(long)]
    pub check: bool,
}

/// Every section the server reads, after the flags.
#[derive(Debug, Clone, PartialEq)]
pub struct Resolved {
    pub run: RunConfig,
    pub algo: AlgoConfig,
    pub replay: ReplayConfig,
    pub transport: TransportOptions,
}

impl Args {
    /// Reads the run file and applies the flags on top.
    pub fn resolve(&self) -> Result<Resolved, ConfigError> {
        self.resolve_file(self.file.load()?)
    }

    /// [`resolve`](Self::resolve) from an already loaded run file.
    pub fn resolve_file(&self, mut file: RunFile) -> Result<Resolved, ConfigError> {
        let int = |v: usize| toml::Value::Integer(v as i64);
        let sets = [
            ("run.run_id", self.run_id.clone().map(toml::Value::String)),
            (
                "replay.snapshot_path",
                self.snapshot
                    .as_ref()
                    .map(|p| toml::Value::String(p.display().to_string())),
            ),
            ("replay.capacity_transitions", self.capacity.map(int)),
            ("replay.min_size_to_sample", self.min_size.map(int)),
            (
                "replay.samples_per_insert",
                self.samples_per_insert.map(toml::Value::Float),
            ),
            (
                "replay.metrics_port",
                self.metrics_port.map(|p| toml::Value::Integer(p.into())),
            ),
        ];
        for (key, v) in sets {
            if let Some(v) = v {
                file.set_path(key, v)?;
            }
        }
        file.check()?;
        let run: RunConfig = file.section("run")?;
        let algo: AlgoConfig = file.section("algo")?;
        let replay: ReplayConfig = file.section("replay")?;
        let transport: TransportOptions = file.section("transport")?;
        run.validate()?;
        algo.validate()?;
        replay
            .validate()
            .map_err(|e| ConfigError::invalid(format!("replay.{}", e.key), e.value, e.why))?;
        transport.validate()?;
        Ok(Resolved {
            run,
            algo,
            replay,
            transport,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_override_file_which_overrides_defaults() {
        let file = RunFile::from_text(
            "[run]\nrun_id = \"t1\"\n[replay]\ncapacity_transitions = 100\nseed = 5\n[algo]\nper = false\n",
        )
        .unwrap();
        let args = Args {
            capacity: Some(200),
            snapshot: Some("/x/s.bin".into()),
            ..Args::default()
        };
        let r = args.resolve_file(file).unwrap();
        assert_eq!(r.run.run_id, "t1");
        assert_eq!(r.replay.capacity_transitions, 200);
        assert_eq!(r.replay.seed, 5);
        assert_eq!(r.replay.snapshot_path, Some(PathBuf::from("/x/s.bin")));
        assert!(!r.algo.per);
        assert_eq!(
            r.replay.min_size_to_sample,
            ReplayConfig::default().min_size_to_sample
        );
    }

    #[test]
    fn a_typo_in_the_replay_section_is_an_error() {
        let file = RunFile::from_text("[replay]\ncapacity = 100\n").unwrap();
        let e = Args::default().resolve_file(file).unwrap_err();
        assert!(e.to_string().contains("replay"), "{e}");
    }
}
