//! Command line of the `hippo-replay` binary and how it combines with the config file.

use std::path::PathBuf;

use clap::Parser;
use hippo_proto::config::{AlgoConfig, ConfigError, RunConfig, load_table, section};
use hippo_proto::transport::TransportOptions;

use crate::config::ReplayConfig;

/// Flags override the config file, which overrides the defaults.
#[derive(Parser, Debug, Clone, Default)]
#[command(name = "hippo-replay", about = "hippo's prioritized replay server")]
pub struct Args {
    /// Run config (TOML with [run], [algo], [replay], [transport]); defaults when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override run.run_id.
    #[arg(long)]
    pub run_id: Option<String>,
    /// Snapshot file: loaded at start when present, written on shutdown (replay.snapshot_path).
    #[arg(long)]
    pub snapshot: Option<PathBuf>,
    /// Override replay.capacity_transitions.
    #[arg(long)]
    pub capacity: Option<usize>,
    /// Override replay.min_size_to_sample.
    #[arg(long)]
    pub min_size: Option<usize>,
    /// Override replay.samples_per_insert (0 disables the ratio).
    #[arg(long)]
    pub samples_per_insert: Option<f64>,
    /// Override replay.rate_tolerance_samples.
    #[arg(long)]
    pub rate_tolerance: Option<f64>,
    /// Override replay.sample_timeout_s.
    #[arg(long)]
    pub sample_timeout_s: Option<f64>,
    /// Override replay.insert_timeout_s.
    #[arg(long)]
    pub insert_timeout_s: Option<f64>,
    /// Override replay.metrics_port (0 disables the endpoint).
    #[arg(long)]
    pub metrics_port: Option<u16>,
    /// Override replay.seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override algo.max_policy_lag.
    #[arg(long)]
    pub max_policy_lag: Option<u64>,
    /// Override algo.per (prioritized sampling on / off).
    #[arg(long)]
    pub per: Option<bool>,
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
    /// Reads the config file (if any) and applies the flags on top.
    pub fn resolve(&self) -> Result<Resolved, ConfigError> {
        let table = match &self.config {
            Some(p) => load_table(p)?,
            None => toml::Table::new(),
        };
        self.resolve_table(&table)
    }

    /// [`resolve`](Self::resolve) from an already parsed table.
    pub fn resolve_table(&self, table: &toml::Table) -> Result<Resolved, ConfigError> {
        let mut run: RunConfig = section(table, "run")?;
        let mut algo: AlgoConfig = section(table, "algo")?;
        let mut replay: ReplayConfig = section(table, "replay")?;
        let transport: TransportOptions = section(table, "transport")?;
        if let Some(v) = &self.run_id {
            run.run_id = v.clone();
        }
        if let Some(v) = &self.snapshot {
            replay.snapshot_path = Some(v.clone());
        }
        let set = |slot: &mut usize, v: Option<usize>| {
            if let Some(v) = v {
                *slot = v;
            }
        };
        set(&mut replay.capacity_transitions, self.capacity);
        set(&mut replay.min_size_to_sample, self.min_size);
        let setf = |slot: &mut f64, v: Option<f64>| {
            if let Some(v) = v {
                *slot = v;
            }
        };
        setf(&mut replay.samples_per_insert, self.samples_per_insert);
        setf(&mut replay.rate_tolerance_samples, self.rate_tolerance);
        setf(&mut replay.sample_timeout_s, self.sample_timeout_s);
        setf(&mut replay.insert_timeout_s, self.insert_timeout_s);
        if let Some(v) = self.metrics_port {
            replay.metrics_port = v;
        }
        if let Some(v) = self.seed {
            replay.seed = v;
        }
        if let Some(v) = self.max_policy_lag {
            algo.max_policy_lag = v;
        }
        if let Some(v) = self.per {
            algo.per = v;
        }
        run.validate()?;
        algo.validate()?;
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
        let table = hippo_proto::config::parse_table(
            "[run]\nrun_id = \"t1\"\n[replay]\ncapacity_transitions = 100\nseed = 5\n[algo]\nper = false\n",
        )
        .unwrap();
        let args = Args {
            capacity: Some(200),
            snapshot: Some("/x/s.bin".into()),
            ..Args::default()
        };
        let r = args.resolve_table(&table).unwrap();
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
        let table = hippo_proto::config::parse_table("[replay]\ncapacity = 100\n").unwrap();
        let e = Args::default().resolve_table(&table).unwrap_err();
        assert!(e.to_string().contains("replay"), "{e}");
    }
}
