//! `hippo-launch`: the whole training on one machine (what `deploy/run.sh` calls).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;

use hippo_launch::VARIANTS;
use hippo_launch::{LaunchRequest, install_signal_handlers};

/// Start, supervise and stop one hippo training run, then evaluate it.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    /// The run's TOML config. Repeatable: later files override earlier ones key by key.
    /// Default: deploy/configs/default.toml (with --ci: deploy/configs/ci.toml).
    #[arg(long = "config", value_name = "FILE")]
    config: Vec<PathBuf>,
    /// Reduced mode for 2 cores and a few minutes: deploy/configs/ci.toml under any --config.
    #[arg(long)]
    ci: bool,
    /// One of the paper's variants (Table 3), as its preset deploy/configs/variants/NAME.toml
    /// over the other files: ppo, eem, rpa, bcs, eem-rpa, eem-bcs, rpa-bcs, hi-ppo.
    #[arg(long, value_name = "NAME")]
    variant: Option<String>,
    /// Run for the configured time and print throughput figures as one JSON line at the end.
    #[arg(long)]
    bench: bool,
    /// Train as configured (default: HI-PPO on colon 1, launch.duration_s), then evaluate the
    /// final checkpoint with the policy alone (no supervisor) on colons 1 and 3, deterministic
    /// and sampled; the last stdout line is one JSON object (also runs/<id>/learning_bench.json).
    #[arg(long, conflicts_with = "bench")]
    learning_bench: bool,
    /// Episodes per colon and mode of the learning bench's evaluation.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    bench_episodes: u32,
    /// Override a config value: section.key=value (repeatable).
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    set: Vec<String>,
    /// Run id (also the run folder's name); default: derived from the clock.
    #[arg(long)]
    run_id: Option<String>,
    /// Actor processes (0: one per core).
    #[arg(long)]
    actors: Option<u32>,
    /// Training time in seconds (0: until Ctrl-C).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Continue training from this learner checkpoint.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Train on this colon: 1, 2, 3 (presets) or a bundled real colon (`hippo-sim colons`);
    /// sets `[sim.colon]`.
    #[arg(long)]
    colon: Option<String>,
    /// Colon of the final evaluation (sets `launch.eval_colon`).
    #[arg(long)]
    eval_colon: Option<String>,
    /// Skip the final evaluation on the test colon.
    #[arg(long)]
    no_eval: bool,
    /// Folder holding the other hippo binaries (default: next to this one).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Only sweep: free what runs with no live process left in shared memory (every hippo run
    /// on the machine; runs with a live process are left alone), print what was freed (one line,
    /// then one JSON object) and exit. Every launch also does this first.
    #[arg(long)]
    cleanup: bool,
}

/// The run files in layering order: the base (ci.toml with --ci, else default.toml unless files
/// are given), the given files, then the variant's preset.
fn config_files(ci: bool, given: Vec<PathBuf>, variant: Option<&str>) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    if ci {
        files.push(PathBuf::from("deploy/configs/ci.toml"));
    } else if given.is_empty() {
        files.push(PathBuf::from("deploy/configs/default.toml"));
    }
    files.extend(given);
    if let Some(v) = variant {
        if !VARIANTS.contains(&v) {
            anyhow::bail!(
                "unknown --variant {v:?} (the variants are {})",
                VARIANTS.join(", ")
            );
        }
        files.push(PathBuf::from(format!("deploy/configs/variants/{v}.toml")));
    }
    Ok(files)
}

fn main() -> Result<()> {
    install_signal_handlers().context("installing signal handlers")?;
    hippo_config::init_logging("warn");
    let cli = Cli::parse();
    if cli.cleanup {
        let report = hippo_launch::sweep().context("the sweep failed")?;
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let config_paths = config_files(cli.ci, cli.config, cli.variant.as_deref())?;
    let mut overrides = cli.set;
    let run_id = cli.run_id.unwrap_or_else(default_run_id);
    overrides.push(format!("run.run_id=\"{run_id}\""));
    if let Some(a) = cli.actors {
        overrides.push(format!("launch.actors={a}"));
    }
    if let Some(c) = &cli.colon {
        let spec =
            hippo_sim::env::ColonSpec::from_name(c).with_context(|| format!("--colon {c}"))?;
        let table = toml::Value::try_from(&spec).context("--colon")?;
        overrides.push(format!("sim.colon={table}"));
    }
    if let Some(c) = &cli.eval_colon {
        hippo_sim::env::ColonSpec::from_name(c).with_context(|| format!("--eval-colon {c}"))?;
        overrides.push(format!("launch.eval_colon=\"{c}\""));
    }
    if let Some(d) = cli.duration_s {
        overrides.push(format!("launch.duration_s={d:?}"));
    }
    let bin_dir = match cli.bin_dir {
        Some(d) => d,
        None => std::env::current_exe()?
            .parent()
            .context("binary has no folder")?
            .to_path_buf(),
    };
    let req = LaunchRequest {
        config_paths,
        overrides,
        bin_dir,
        resume: cli.resume,
        bench: cli.bench,
        eval: !cli.no_eval && !cli.bench,
        learning_bench: cli.learning_bench,
        bench_episodes: cli.bench_episodes,
    };
    let out = hippo_launch::run(&req)?;
    let e = &out.end;
    // Assisted training episodes are never reported as plain "success": the supervisor helped.
    println!(
        "summary: {:.0}s, {} actors, {:.0} env steps, {:.0} updates (policy v{:.0}), training {}, \
         interventions {:.1}% of steps, would-intervene {:.1}% of steps; run folder {}",
        out.wall_s,
        out.actors,
        e.env_steps,
        e.updates,
        e.version,
        e.episodes_text(),
        100.0 * e.intervention_fraction(),
        100.0 * e.would_intervene_fraction(),
        out.run_dir.display()
    );
    if let Some(t) = e.eval_text() {
        println!("evaluation during training (last round): {t}");
    }
    for (name, n) in out.restarts.iter().filter(|(_, n)| *n > 0) {
        println!("restarts: {name} {n}");
    }
    for (name, n) in out.stalls.iter().filter(|(_, n)| *n > 0) {
        println!("stalls: {name} {n} (killed and restarted)");
    }
    if let Some(r) = &out.sweep {
        println!("start-up sweep: {r}");
    }
    if out.shm_leftovers.is_empty() {
        println!("shared memory: nothing of the run left in /dev/shm or the iceoryx2 root");
    } else {
        println!("shared memory: LEFT behind: {:?}", out.shm_leftovers);
    }
    if cli.bench {
        println!("{}", bench_json(&out));
    }
    if let Some(v) = &out.learning_bench {
        println!("{v}");
    }
    Ok(())
}

/// `run-<unix seconds>-<pid>-<4 hex digits>`: launches in the same second (also from one
/// process) get different ids, so never one shared-memory namespace. At most 27 characters.
fn default_run_id() -> String {
    use std::hash::{BuildHasher, Hasher};
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    // The std hasher's per-process random keys, mixed with the clock's nanoseconds.
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(now.as_nanos());
    format!(
        "run-{}-{}-{:04x}",
        now.as_secs(),
        std::process::id(),
        h.finish() & 0xffff
    )
}

fn bench_json(out: &hippo_launch::RunOutcome) -> String {
    let (s, e, w) = (&out.start, &out.end, out.window_s);
    let lag_n = e.lag_count - s.lag_count;
    let v = serde_json::json!({
        "window_s": w,
        "actors": out.actors,
        "env_steps_per_s": (e.inserted - s.inserted) / w,
        "actor_env_steps_per_s": (e.env_steps - s.env_steps) / w,
        "learner_samples_per_s": (e.samples - s.samples) / w,
        "learner_updates_per_s": (e.updates - s.updates) / w,
        "learner_idle_fraction": ((e.learner_wait_s - s.learner_wait_s) / w).clamp(0.0, 1.0),
        "mean_policy_lag": if lag_n > 0.0 { (e.lag_sum - s.lag_sum) / lag_n } else { 0.0 },
    });
    v.to_string()
}

#[cfg(test)]
mod tests {
    #[test]
    fn default_run_ids_are_unique_and_valid() {
        let ids: Vec<String> = (0..50).map(|_| super::default_run_id()).collect();
        let mut uniq = ids.clone();
        uniq.sort();
        uniq.dedup();
        assert_eq!(uniq.len(), ids.len(), "{ids:?}");
        for id in &ids {
            assert!(id.starts_with("run-") && id.len() <= 32, "{id}");
            assert!(
                id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-'),
                "{id}"
            );
        }
    }
}
