//! The actor's Prometheus series. Names starting `hippo_actor_` are read by `hippo-launch`.

use hippo_proto::metrics::register;
use prometheus::{
    Counter, Gauge, Histogram, HistogramOpts, IntCounter, IntCounterVec, IntGauge, Opts, Registry,
};

/// Every series one actor exports.
pub struct ActorMetrics {
    pub env_steps: IntCounter,
    pub reward: Counter,
    pub mean_progress: Gauge,
    pub episodes: IntCounter,
    pub successes: IntCounter,
    pub intervention_steps: IntCounter,
    /// Steps on which the supervisor would have been in control had it been allowed (counted
    /// also after its budget is spent or its schedule reached zero): the policy's need for help.
    pub would_intervene_steps: IntCounter,
    /// Episodes with no intervened step, and those of them that reached the cecum: the policy's
    /// own successes during training (the others were helped and are training data only).
    pub unassisted_episodes: IntCounter,
    pub unassisted_successes: IntCounter,
    /// Takeover onsets the supervisor was not allowed to execute (flagged `SHADOW_ONSET`).
    pub shadow_onsets: IntCounter,
    /// The schedule's probability that a takeover onset is executed now.
    pub takeover_probability: Gauge,
    /// Reward of the progress term (newly reached arc length), summed.
    pub progress_reward: Counter,
    /// Steps per chunk made (T = 16 is full length; shorter ones end an episode).
    pub chunk_length: Histogram,
    pub takeovers: IntCounter,
    pub chunks_sent: IntCounter,
    pub chunks_made: IntCounter,
    pub send_waits: IntCounter,
    pub outbox_len: IntGauge,
    pub policy_version: IntGauge,
    pub weights_loaded: IntCounter,
    pub weights_rejected: IntCounterVec,
    pub episode_return: Histogram,
    pub episode_progress: Histogram,
    pub last_return: Gauge,
    pub last_ate_mm: Gauge,
    pub last_security: Gauge,
    pub last_jerk_mm_s3: Gauge,
    pub last_collisions: Gauge,
    pub last_progress: Gauge,
    pub inference_seconds: Histogram,
    /// One lock-step of all envs (physics, render, detection, reward).
    pub env_step_seconds: Histogram,
    /// Steps a person at the console controlled (a subset of `intervention_steps`).
    pub person_steps: IntCounter,
    /// Steps a replayed demonstration controlled (a subset of `intervention_steps`).
    pub demo_steps: IntCounter,
    /// The console's commands taken, by kind (`hold`, `release`, `abandon`; `no_env` for an env
    /// this actor does not have).
    pub person_commands: IntCounterVec,
    /// Frames sent to the console, and frames no console took within the frame deadline.
    pub frames_sent: IntCounter,
    pub frames_dropped: IntCounter,
    /// Demonstration file writes that failed (the steps stay queued for the next write).
    pub demo_write_failures: IntCounter,
}

impl ActorMetrics {
    pub fn register(r: &Registry) -> Result<Self, prometheus::Error> {
        fn c(r: &Registry, n: &str, h: &str) -> Result<IntCounter, prometheus::Error> {
            register(r, IntCounter::new(n, h)?)
        }
        fn g(r: &Registry, n: &str, h: &str) -> Result<Gauge, prometheus::Error> {
            register(r, Gauge::new(n, h)?)
        }
        fn hist(
            r: &Registry,
            n: &str,
            h: &str,
            b: Vec<f64>,
        ) -> Result<Histogram, prometheus::Error> {
            register(
                r,
                Histogram::with_opts(HistogramOpts::new(n, h).buckets(b))?,
            )
        }
        let outbox_len = register(
            r,
            IntGauge::new(
                "hippo_actor_outbox_chunks",
                "Chunks waiting for the replay server",
            )?,
        )?;
        let policy_version = register(
            r,
            IntGauge::new("hippo_actor_policy_version", "Weights version acting now")?,
        )?;
        let weights_rejected = register(
            r,
            IntCounterVec::new(
                Opts::new(
                    "hippo_actor_weights_rejected_total",
                    "Weights broadcasts refused, by cause",
                ),
                &["cause"],
            )?,
        )?;
        let person_commands = register(
            r,
            IntCounterVec::new(
                Opts::new(
                    "hippo_actor_person_commands_total",
                    "Console commands taken, by kind",
                ),
                &["kind"],
            )?,
        )?;
        Ok(ActorMetrics {
            person_commands,
            person_steps: c(
                r,
                "hippo_actor_person_steps_total",
                "Steps a person at the console controlled",
            )?,
            demo_steps: c(
                r,
                "hippo_actor_demo_steps_total",
                "Steps a replayed demonstration controlled",
            )?,
            frames_sent: c(
                r,
                "hippo_actor_frames_sent_total",
                "Frames sent to the console",
            )?,
            frames_dropped: c(
                r,
                "hippo_actor_frames_dropped_total",
                "Frames no console took within the frame deadline",
            )?,
            demo_write_failures: c(
                r,
                "hippo_actor_demo_write_failures_total",
                "Demonstration file writes that failed",
            )?,
            env_steps: c(r, "hippo_actor_env_steps_total", "Env steps taken")?,
            reward: register(
                r,
                Counter::new(
                    "hippo_actor_reward_total",
                    "Sum of base rewards r_t (eq. 1) over all steps",
                )?,
            )?,
            mean_progress: g(
                r,
                "hippo_actor_mean_progress",
                "Mean arc-length progress of the running episodes",
            )?,
            episodes: c(r, "hippo_actor_episodes_total", "Episodes finished")?,
            successes: c(
                r,
                "hippo_actor_successes_total",
                "Episodes that reached the cecum",
            )?,
            intervention_steps: c(
                r,
                "hippo_actor_intervention_steps_total",
                "Steps under a takeover (M_t = 1)",
            )?,
            would_intervene_steps: c(
                r,
                "hippo_actor_would_intervene_steps_total",
                "Steps the supervisor would have controlled, allowed or not",
            )?,
            unassisted_episodes: c(
                r,
                "hippo_actor_unassisted_episodes_total",
                "Episodes with no intervened step",
            )?,
            unassisted_successes: c(
                r,
                "hippo_actor_unassisted_successes_total",
                "Episodes with no intervened step that reached the cecum",
            )?,
            shadow_onsets: c(
                r,
                "hippo_actor_shadow_onsets_total",
                "Takeover onsets the supervisor was not allowed to execute",
            )?,
            takeover_probability: g(
                r,
                "hippo_actor_takeover_probability",
                "Probability the schedule executes a takeover onset now",
            )?,
            progress_reward: register(
                r,
                Counter::new(
                    "hippo_actor_progress_reward_total",
                    "Reward of the progress term, summed",
                )?,
            )?,
            chunk_length: hist(
                r,
                "hippo_actor_chunk_length",
                "Steps per chunk made",
                vec![1.0, 2.0, 4.0, 8.0, 12.0, 15.0, 16.0],
            )?,
            takeovers: c(r, "hippo_actor_takeovers_total", "Takeover onsets")?,
            chunks_sent: c(
                r,
                "hippo_actor_chunks_sent_total",
                "Chunks delivered to the replay server",
            )?,
            chunks_made: c(r, "hippo_actor_chunks_made_total", "Chunks completed")?,
            send_waits: c(
                r,
                "hippo_actor_send_waits_total",
                "Sends that hit the deadline (replay slow or away)",
            )?,
            outbox_len,
            policy_version,
            weights_loaded: c(
                r,
                "hippo_actor_weights_loaded_total",
                "Weights versions loaded",
            )?,
            weights_rejected,
            episode_return: hist(
                r,
                "hippo_actor_episode_return",
                "Undiscounted episode return (base reward)",
                vec![
                    -100.0, -50.0, -20.0, -10.0, 0.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0,
                ],
            )?,
            episode_progress: hist(
                r,
                "hippo_actor_episode_progress",
                "Arc-length fraction reached",
                vec![0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0],
            )?,
            last_return: g(
                r,
                "hippo_actor_last_episode_return",
                "Return of the last finished episode",
            )?,
            last_ate_mm: g(
                r,
                "hippo_actor_last_episode_ate_mm",
                "ATE of the last finished episode, mm",
            )?,
            last_security: g(
                r,
                "hippo_actor_last_episode_security",
                "Security coefficient S of the last episode",
            )?,
            last_jerk_mm_s3: g(
                r,
                "hippo_actor_last_episode_jerk_mm_s3",
                "Jerk index of the last episode, mm/s^3",
            )?,
            last_collisions: g(
                r,
                "hippo_actor_last_episode_collisions",
                "Collisions in the last episode",
            )?,
            last_progress: g(
                r,
                "hippo_actor_last_episode_progress",
                "Progress of the last episode",
            )?,
            inference_seconds: hist(
                r,
                "hippo_actor_inference_seconds",
                "Batched policy forward pass",
                vec![0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1],
            )?,
            env_step_seconds: hist(
                r,
                "hippo_actor_env_step_seconds",
                "One lock-step of all the actor's envs",
                vec![0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1],
            )?,
        })
    }
}
