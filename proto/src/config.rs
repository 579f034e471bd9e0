//! The parts of the one-per-run TOML config that more than one process reads.
//!
//! A run has one config file (`deploy/configs/*.toml`) with a section per concern: `[run]` and
//! `[algo]` are defined here because the replay server and the learner must agree on them; every
//! binary's own section (`[replay]`, `[learner]`, `[actor]`, `[sim]`) is defined in its crate. Each
//! binary reads the sections it needs from the run file ([`RunFile`], from `hippo-config`);
//! unknown sections and unknown keys inside a section are errors (a typo must not silently fall
//! back to a default). Each default is written once, in its section's `Default`;
//! `deploy/configs/default.toml` is generated from those and the fields' doc comments (a test
//! checks it is up to date).

use serde::{Deserialize, Serialize};

pub use crate::console_config::ConsoleConfig;
pub use hippo_config::{ConfigError, RunFile, RunFileArgs, check, off, parse_table};

/// `[run]`: identity and plumbing shared by every process of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Prefixes every shared-memory resource of the run, so concurrent runs never meet. Letters,
    /// digits, '-' and '_' only, at most 32 characters.
    pub run_id: String,
    /// Address the metrics servers bind to.
    pub metrics_host: String,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            run_id: "hippo".into(),
            metrics_host: "127.0.0.1".into(),
        }
    }
}

impl RunConfig {
    /// The defaults with run id `run_id` (tools and tests that join one run).
    pub fn for_run(run_id: impl Into<String>) -> RunConfig {
        RunConfig {
            run_id: run_id.into(),
            ..Default::default()
        }
    }

    /// Checks the run id is usable as a resource-name prefix.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let ok = !self.run_id.is_empty()
            && self.run_id.len() <= 32
            && self
                .run_id
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !ok {
            return Err(ConfigError::invalid(
                "run.run_id",
                &self.run_id,
                "use 1-32 of [A-Za-z0-9_-]",
            ));
        }
        check::connectable_ip("run.metrics_host", &self.metrics_host)
    }
}

/// How the RPA penalty is charged (paper eq. 3 vs. Algorithm 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RpaMode {
    /// Only on the intervention onset M_t = 1, M_{t-1} = 0 (eq. 3).
    Onset,
    /// On every intervened step (Algorithm 1's r' = r - 2.5 delta(M_t = 1)).
    EveryStep,
}

/// What A^H is measured against (see `AlgoConfig::human_advantage_baseline`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum HumanAdvantageBaseline {
    /// V^A, the agent-only value head.
    AgentValue,
    /// V, the critic of all steps (the paper's formula).
    Value,
}

/// `[algo]`: HI-PPO switches and the return / priority constants the replay server (targets at
/// insert) and the learner (loss, priorities) must share.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct AlgoConfig {
    /// EEM: let the supervisor take over (M_t = 1). Off: no interventions at all.
    pub eem: bool,
    /// RPA: add `rpa_lambda` to the reward on interventions.
    pub rpa: bool,
    /// BCS: behaviour-cloning similarity term on human steps.
    pub bcs: bool,
    /// PER: prioritized sampling (off: uniform, importance weights 1).
    pub per: bool,
    /// KL imitation towards the human policy on human steps.
    pub kl: bool,
    /// RPA penalty lambda (paper: -2.5).
    pub rpa_lambda: f32,
    /// Where the RPA penalty is charged.
    pub rpa_mode: RpaMode,
    /// Also charge the RPA penalty where the supervisor *would* have started a takeover but was not
    /// allowed to (the `SHADOW_ONSET` step flag): once the schedule has stopped the human, the
    /// paper's only safety signal would otherwise stop with it. Needs `rpa`.
    pub rpa_shadow: bool,
    /// Discount gamma.
    pub gamma: f32,
    /// GAE lambda.
    pub gae_lambda: f32,
    /// n of the n-step V_target (paper sec. 3.3).
    pub n_step: u32,
    /// Priority exponent alpha in P(i) = rho_i^alpha / sum rho^alpha.
    pub per_alpha: f32,
    /// beta in rho_i: weight of the human-RL advantage gap.
    pub per_gap_beta: f32,
    /// epsilon in rho_i, > 0.
    pub per_epsilon: f32,
    /// Data acted by a policy more than this many versions behind the newest weights the learner
    /// has published is evicted (with `learner.broadcast_every = 1`, behind the learner).
    pub max_policy_lag: u64,
    /// Baseline of the human advantage A^H on human steps: "agent_value" (the agent-only value head
    /// V^A: how much better the human did than the agent would have done) or "value" (the paper's
    /// formula, the shared critic V; kept for ablations).
    pub human_advantage_baseline: HumanAdvantageBaseline,
    /// Return normalisation: the replay server divides rewards by a running standard deviation of
    /// the discounted return before computing targets, so values stay of order 1 (see
    /// `hippo_replay::normalize`).
    pub normalize_returns: bool,
}

impl Default for AlgoConfig {
    fn default() -> Self {
        AlgoConfig {
            eem: true,
            rpa: true,
            bcs: true,
            per: true,
            kl: true,
            rpa_lambda: -2.5,
            rpa_mode: RpaMode::Onset,
            rpa_shadow: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            n_step: 5,
            per_alpha: 0.6,
            per_gap_beta: 1.0,
            per_epsilon: 0.01,
            max_policy_lag: 8,
            human_advantage_baseline: HumanAdvantageBaseline::AgentValue,
            normalize_returns: true,
        }
    }
}

impl AlgoConfig {
    /// Plain PPO: every HI-PPO component off.
    pub fn plain_ppo() -> Self {
        AlgoConfig {
            eem: false,
            rpa: false,
            bcs: false,
            per: false,
            kl: false,
            ..Default::default()
        }
    }

    /// Range checks that serde cannot express.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |key, value: f32, why| Err(ConfigError::invalid(key, value, why));
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("algo.gamma", self.gamma, "must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.gae_lambda) {
            return bad("algo.gae_lambda", self.gae_lambda, "must be in [0, 1]");
        }
        if !(self.per_epsilon > 0.0 && self.per_epsilon.is_finite()) {
            return bad("algo.per_epsilon", self.per_epsilon, "must be > 0");
        }
        if !(0.0..=2.0).contains(&self.per_alpha) {
            return bad("algo.per_alpha", self.per_alpha, "must be in [0, 2]");
        }
        if !self.rpa_lambda.is_finite() || !self.per_gap_beta.is_finite() || self.per_gap_beta < 0.0
        {
            return bad(
                "algo.rpa_lambda/per_gap_beta",
                self.per_gap_beta,
                "must be finite, beta >= 0",
            );
        }
        if self.n_step == 0 {
            return Err(ConfigError::invalid("algo.n_step", 0, "must be >= 1"));
        }
        Ok(())
    }
}
