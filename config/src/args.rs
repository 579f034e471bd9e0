//! The run-file flags every binary takes.

use std::path::PathBuf;

use clap::Args;

use crate::error::ConfigError;
use crate::file::RunFile;

/// `--config FILE` and `--set section.key=value`, flattened into each binary's command line so
/// that `hippo-sim`, `hippo-actor`, `hippo-replay`, `hippo-learner` and `hippo-launch` read a run
/// file the same way.
#[derive(Debug, Clone, Default, Args)]
pub struct RunFileArgs {
    /// Run config (TOML). Repeatable: later files override earlier ones key by key (a variant
    /// preset over the CI config, say). None: every section at its defaults.
    #[arg(long = "config", value_name = "FILE", global = true)]
    pub config: Vec<PathBuf>,
    /// Override one config value, after the files: section.key=value (a TOML value, or a bare
    /// string). Repeatable.
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE", global = true)]
    pub set: Vec<String>,
}

impl RunFileArgs {
    /// The files, then the overrides, checked (see [`RunFile::load`]).
    pub fn load(&self) -> Result<RunFile, ConfigError> {
        RunFile::load(&self.config, &self.set)
    }
}
