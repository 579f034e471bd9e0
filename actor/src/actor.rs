//! The actor loop: E envs in lock-step, one batched forward pass per step, takeovers, chunks out,
//! weights in.

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use hippo_model::{ObsBatch, Policy};
use hippo_proto::config::{AlgoConfig, RunConfig};
use hippo_proto::transport::{
    PortOptions, Publisher, Transport, TransportError, TransportOptions, spec,
};
use hippo_proto::{Chunk, StepRecord};
use hippo_sim::endoscope::Action;
use hippo_sim::env::EnvConfig;
use hippo_sim::supervisor::{
    InterventionSchedule, ScriptedSupervisor, Supervisor, SupervisorConfig, SupervisorView,
    takeover_probability,
};
use hippo_sim::vecenv::VecEnv;

use crate::chunker::{Chunker, Origin, boxed_chunk};
use crate::config::ActorConfig;
use crate::error::ActorError;
use crate::files::{open_append, unix_now_s};
use crate::intervention::InterventionTrack;
use crate::metrics::ActorMetrics;
use crate::outbox::{ChunkSink, Outbox};
use crate::record::{PolicyChoice, fill_after, fill_before};
use crate::seeds::episode_seed;

/// The weights service's errors are logged at most this often (they are all counted).
const WARN_EVERY: Duration = Duration::from_secs(10);

/// Everything one actor process is configured with.
#[derive(Debug, Clone)]
pub struct ActorSetup {
    pub actor_id: u32,
    pub run: RunConfig,
    pub algo: AlgoConfig,
    pub actor: ActorConfig,
    pub env: EnvConfig,
    pub supervisor: SupervisorConfig,
    pub transport: TransportOptions,
    /// JSON lines, one per finished episode.
    pub episode_log: Option<PathBuf>,
    /// Stop after this many env steps per env (tests); `None` runs until SIGTERM.
    pub max_steps_per_env: Option<u64>,
    /// When the run started (Unix time, s) and how long it is planned to last (s): the clock of
    /// the intervention schedule. `None`: the actor's own start and no planned end (the schedule
    /// then never decays).
    pub run_started_unix_s: Option<f64>,
    pub run_duration_s: Option<f64>,
    /// Training actors in the run: the run-wide intervention budget
    /// (`supervisor.run_budget_steps`) is split evenly over all their envs. `None`: 1.
    pub run_actors: Option<u32>,
}

/// Counts at exit.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ActorSummary {
    pub env_steps: u64,
    pub episodes: u64,
    pub chunks_made: u64,
    pub chunks_sent: u64,
    pub chunks_unsent: u64,
    pub last_version: u64,
}

struct PublisherSink<'a> {
    publ: &'a mut Publisher<Chunk>,
    metrics: &'a ActorMetrics,
}

impl ChunkSink for PublisherSink<'_> {
    fn send(&mut self, chunk: &Chunk) -> Result<bool, TransportError> {
        match self.publ.send_copy(chunk) {
            Ok(_) => {
                self.metrics.chunks_sent.inc();
                Ok(true)
            }
            Err(e) if !e.is_fatal() => {
                self.metrics.send_waits.inc();
                Ok(false)
            }
            Err(e) => Err(e),
        }
    }
}

/// Per-env state beside the simulator.
struct Lane {
    chunker: Chunker,
    track: InterventionTrack,
    record: Box<StepRecord>,
    /// The chunk is full and waits for V(s_{t+1}) from the next forward pass.
    awaiting_bootstrap: bool,
    has_last: bool,
    episode: u64,
    episode_return: f64,
    episode_interventions: u64,
    episode_would_intervene: u64,
    /// The supervisor would have been in control on the previous step (for shadow onsets).
    would_prev: bool,
    /// This step starts a shadow takeover the supervisor was not allowed to execute.
    shadow_onset: bool,
    /// Always present: with EEM off it never acts (takeover probability 0) but still says when it
    /// would have (the policy's need for help, for plain PPO too).
    supervisor: ScriptedSupervisor,
}

/// Runs the actor until SIGTERM / Ctrl-C (or `max_steps_per_env`).
pub fn run(
    setup: &ActorSetup,
    transport: &Transport,
    metrics: &ActorMetrics,
) -> Result<ActorSummary, ActorError> {
    let cfg = &setup.actor;
    let n = cfg.envs as usize;
    let incarnation = incarnation_id();
    let mut publ = transport.publisher_with::<Chunk>(
        &spec::TRANSITIONS,
        &PortOptions {
            send_deadline: Some(Duration::from_millis(cfg.send_deadline_ms)),
            receive_spin: None,
        },
    )?;
    let mut weights = transport.weights_subscriber()?;
    tracing::info!(
        actor = setup.actor_id,
        "waiting for the learner's first weights"
    );
    let first = weights
        .wait_latest(Duration::from_secs_f64(cfg.first_weights_timeout_s))?
        .ok_or(ActorError::NoWeights(cfg.first_weights_timeout_s))?;
    let rng_seed = episode_seed(cfg.seed, setup.actor_id, u32::MAX, incarnation);
    let mut policy = Policy::from_weights(first.bytes(), tch::Device::Cpu, rng_seed)?;
    policy.set_precision(cfg.inference_precision());
    let mut version = first.version();
    let mut last_weights_warning: Option<Instant> = None;
    drop(first);
    metrics.policy_version.set(version as i64);
    metrics.weights_loaded.inc();
    tracing::info!(
        actor = setup.actor_id,
        version,
        "weights loaded; stepping {n} envs"
    );

    let mut venv = VecEnv::new(setup.env.clone(), n)?;
    if let Some(env) = venv.envs().first() {
        tracing::info!(
            actor = setup.actor_id,
            colon = env.colon().name(),
            length_mm = (env.colon().length_m() * 1e3).round(),
            "colon built"
        );
    }
    let sup_cfg = env_supervisor_config(setup);
    let schedule = Schedule::new(setup);
    let mut lanes: Vec<Lane> = (0..n)
        .map(|i| {
            let salt = ((setup.actor_id as u64) << 32) | i as u64;
            let supervisor = ScriptedSupervisor::with_salt(sup_cfg.clone(), salt);
            Lane {
                chunker: Chunker::new(Origin {
                    actor_id: setup.actor_id,
                    env_id: i as u32,
                    incarnation,
                }),
                track: InterventionTrack::default(),
                record: Box::new(boxed_chunk().steps[0]),
                awaiting_bootstrap: false,
                has_last: false,
                episode: 0,
                episode_return: 0.0,
                episode_interventions: 0,
                episode_would_intervene: 0,
                would_prev: false,
                shadow_onset: false,
                supervisor,
            }
        })
        .collect();
    let seeds: Vec<u64> = (0..n)
        .map(|i| episode_seed(cfg.seed, setup.actor_id, i as u32, 0))
        .collect();
    venv.reset(&seeds)?;
    for l in &mut lanes {
        l.supervisor.on_reset();
    }

    let mut log = setup.episode_log.as_deref().map(open_append).transpose()?;
    let mut outbox = Outbox::new(cfg.send_buffer_chunks as usize);
    let mut summary = ActorSummary::default();
    let mut seq: u64 = 0;
    let mut rgb = Vec::with_capacity(n * hippo_proto::OBS_BYTES);
    let mut targets = Vec::with_capacity(n);
    let mut actions = vec![
        Action {
            translation: [0.0; 3],
            bend: hippo_proto::BEND_NONE
        };
        n
    ];
    let mut human: Vec<Option<Action>> = vec![None; n];
    let mut human_flags = vec![false; n];
    let mut steps_per_env: u64 = 0;

    while !transport.termination_requested()
        && setup.max_steps_per_env.is_none_or(|m| steps_per_env < m)
    {
        // New weights between steps, never blocking.
        match weights.try_latest() {
            Ok(Some(w)) if w.version() != version => match policy.load_weights(w.bytes()) {
                Ok(()) => {
                    version = w.version();
                    metrics.policy_version.set(version as i64);
                    metrics.weights_loaded.inc();
                }
                Err(e) => {
                    metrics
                        .weights_rejected
                        .with_label_values(&["decode"])
                        .inc();
                    tracing::warn!(error = %e, "refused weights version {}", w.version());
                }
            },
            Ok(_) => {}
            Err(TransportError::TerminationRequested) => break,
            // Whatever the weights service reports, the actor keeps acting with the weights it
            // has: counted, logged at most every few seconds, tried again at the next step.
            Err(e) => {
                let cause = if e.is_fatal() { "receive" } else { "transport" };
                metrics.weights_rejected.with_label_values(&[cause]).inc();
                if last_weights_warning.is_none_or(|t: Instant| t.elapsed() >= WARN_EVERY) {
                    tracing::warn!(error = %e, version, "weights not received; acting on");
                    last_weights_warning = Some(Instant::now());
                }
            }
        }

        rgb.clear();
        targets.clear();
        for e in venv.envs() {
            rgb.extend_from_slice(&e.observation().rgb);
            targets.push(e.observation().target);
        }
        let p_takeover = if setup.algo.eem {
            schedule.probability()
        } else {
            0.0
        };
        metrics.takeover_probability.set(p_takeover);
        let t_inf = Instant::now();
        let out = policy.act(&ObsBatch {
            rgb: &rgb,
            target: &targets,
        })?;
        metrics
            .inference_seconds
            .observe(t_inf.elapsed().as_secs_f64());

        for (i, lane) in lanes.iter_mut().enumerate() {
            // A full chunk gets V(s_{t+1}) now. Chunks span rising versions (each step records
            // its own); only a version that went down (a resumed learner) closes one early.
            if lane.awaiting_bootstrap
                || lane.chunker.version_went_down(version)
                || (cfg.cut_chunks_at_version_change && lane.chunker.version_differs(version))
            {
                lane.awaiting_bootstrap = false;
                close_chunk(
                    lane,
                    out.value[i],
                    &mut seq,
                    &mut outbox,
                    metrics,
                    &mut summary,
                );
            }
            let choice = PolicyChoice {
                raw: out.raw[i],
                translation: out.action[i],
                bend: out.bend[i],
                logp: out.logp[i],
                logp_bend: out.logp_bend[i],
                value: out.value[i],
                value_agent: out.value_agent[i],
            };
            let env = &venv.envs()[i];
            let obs = env.observation();
            let privileged = env.privileged();
            fill_before(
                &mut lane.record,
                &obs.rgb,
                obs.target,
                privileged.axis_offset_rel(),
                &choice,
            );
            let last = if lane.has_last {
                Some(&env.last_step().info)
            } else {
                None
            };
            let view = SupervisorView {
                privileged,
                last,
                target: env.target().vector,
            };
            lane.supervisor.set_takeover_probability(p_takeover);
            human[i] = lane.supervisor.intervene(&view);
            let would = lane.supervisor.would_intervene_now();
            if would {
                metrics.would_intervene_steps.inc();
                lane.episode_would_intervene += 1;
            }
            lane.shadow_onset = would && !lane.would_prev && human[i].is_none();
            lane.would_prev = would;
            human_flags[i] = human[i].is_some();
            actions[i] = human[i].unwrap_or_else(|| choice.action());
        }

        let t_env = Instant::now();
        venv.step(&actions, &human_flags)?;
        metrics
            .env_step_seconds
            .observe(t_env.elapsed().as_secs_f64());
        steps_per_env += 1;

        let mut truncated = Vec::new();
        for (i, lane) in lanes.iter_mut().enumerate() {
            let Some(step) = venv.last_step(i) else {
                continue;
            };
            lane.has_last = true;
            let onset = lane.track.step(human_flags[i]);
            fill_after(
                &mut lane.record,
                human[i].as_ref(),
                onset,
                lane.shadow_onset,
                step,
            );
            if lane.shadow_onset {
                metrics.shadow_onsets.inc();
            }
            metrics.env_steps.inc();
            summary.env_steps += 1;
            lane.episode_return += step.reward as f64;
            metrics.reward.inc_by(step.reward as f64);
            metrics
                .progress_reward
                .inc_by(step.info.progress_reward.max(0.0) as f64);
            if human_flags[i] {
                metrics.intervention_steps.inc();
                lane.episode_interventions += 1;
                if onset {
                    metrics.takeovers.inc();
                }
            }
            let full = lane.chunker.push(&lane.record, version);
            if step.terminated {
                close_chunk(lane, 0.0, &mut seq, &mut outbox, metrics, &mut summary);
            } else if step.truncated {
                truncated.push(i);
            } else if full {
                lane.awaiting_bootstrap = true;
            }
        }
        // Truncated episodes bootstrap from V of their final observation: one extra forward pass
        // over just those envs, before they reset.
        if !truncated.is_empty() {
            rgb.clear();
            targets.clear();
            for &i in &truncated {
                let o = venv.envs()[i].observation();
                rgb.extend_from_slice(&o.rgb);
                targets.push(o.target);
            }
            let v = policy.act_greedy(&ObsBatch {
                rgb: &rgb,
                target: &targets,
            })?;
            for (k, &i) in truncated.iter().enumerate() {
                close_chunk(
                    &mut lanes[i],
                    v.value[k],
                    &mut seq,
                    &mut outbox,
                    metrics,
                    &mut summary,
                );
            }
        }
        let progress: f64 = (0..n)
            .filter_map(|i| venv.last_step(i))
            .map(|s| s.info.progress)
            .sum();
        metrics.mean_progress.set(progress / n as f64);
        // Episode ends: statistics, reset.
        for (i, lane) in lanes.iter_mut().enumerate() {
            let ended = venv
                .last_step(i)
                .is_some_and(|s| s.terminated || s.truncated);
            if !ended {
                continue;
            }
            if let Some(step) = venv.last_step(i) {
                record_episode(setup, i, lane, step, version, metrics, log.as_mut());
            }
            summary.episodes += 1;
            lane.episode += 1;
            lane.episode_return = 0.0;
            lane.episode_interventions = 0;
            lane.episode_would_intervene = 0;
            lane.would_prev = false;
            lane.has_last = false;
            lane.track.reset();
            lane.supervisor.on_reset();
            let seed = episode_seed(cfg.seed, setup.actor_id, i as u32, lane.episode);
            if let Some(env) = venv.env_mut(i) {
                env.reset(seed);
            }
        }

        // Send; a full outbox stops the envs until the replay server takes chunks again.
        let mut sink = PublisherSink {
            publ: &mut publ,
            metrics,
        };
        match drain(&mut outbox, &mut sink, transport) {
            Err(TransportError::TerminationRequested) => break,
            other => other?,
        }
        metrics.outbox_len.set(outbox.len() as i64);
    }

    // Last chance for what is queued; what cannot go within a few deadlines is reported.
    let mut sink = PublisherSink {
        publ: &mut publ,
        metrics,
    };
    for _ in 0..5 {
        if outbox.is_empty() {
            break;
        }
        if outbox.flush(&mut sink).is_err() {
            break;
        }
    }
    summary.chunks_sent = metrics.chunks_sent.get();
    summary.chunks_unsent =
        outbox.len() as u64 + lanes.iter().filter(|l| !l.chunker.is_empty()).count() as u64;
    summary.last_version = version;
    Ok(summary)
}

/// The supervisor rules of one env: the run-wide budget split evenly over every env of the run,
/// and never more than the per-supervisor `budget_steps`.
fn env_supervisor_config(setup: &ActorSetup) -> SupervisorConfig {
    let mut cfg = setup.supervisor.clone();
    if let Some(run_budget) = cfg.run_budget_steps {
        let envs =
            u64::from(setup.run_actors.unwrap_or(1).max(1)) * u64::from(setup.actor.envs.max(1));
        let share = run_budget / envs;
        cfg.budget_steps = Some(cfg.budget_steps.map_or(share, |b| b.min(share)));
    }
    cfg
}

/// The run-wide intervention schedule's clock: the fraction of the planned run elapsed.
struct Schedule {
    kind: InterventionSchedule,
    decay_end_fraction: f64,
    started_unix_s: f64,
    duration_s: Option<f64>,
}

impl Schedule {
    fn new(setup: &ActorSetup) -> Schedule {
        Schedule {
            kind: setup.supervisor.schedule,
            decay_end_fraction: setup.supervisor.decay_end_fraction,
            started_unix_s: setup.run_started_unix_s.unwrap_or_else(unix_now_s),
            duration_s: setup.run_duration_s.filter(|d| *d > 0.0),
        }
    }

    /// The probability that a takeover onset is executed now.
    fn probability(&self) -> f64 {
        let elapsed = self
            .duration_s
            .map(|d| ((unix_now_s() - self.started_unix_s) / d).max(0.0));
        takeover_probability(self.kind, self.decay_end_fraction, elapsed)
    }
}

/// Sends what the outbox holds; while it is full, keeps trying (the envs wait: back-pressure).
fn drain(
    outbox: &mut Outbox,
    sink: &mut PublisherSink<'_>,
    transport: &Transport,
) -> Result<(), TransportError> {
    outbox.flush(sink)?;
    while outbox.is_full() && !transport.termination_requested() {
        outbox.flush(sink)?;
    }
    Ok(())
}

fn close_chunk(
    lane: &mut Lane,
    bootstrap: f32,
    seq: &mut u64,
    outbox: &mut Outbox,
    metrics: &ActorMetrics,
    summary: &mut ActorSummary,
) {
    if let Some(chunk) = lane.chunker.finish(bootstrap, *seq) {
        metrics.chunk_length.observe(chunk.header.len as f64);
        *seq += 1;
        metrics.chunks_made.inc();
        summary.chunks_made += 1;
        outbox.push(chunk);
    }
}

fn record_episode(
    setup: &ActorSetup,
    env: usize,
    lane: &Lane,
    step: &hippo_sim::env::Step,
    version: u64,
    metrics: &ActorMetrics,
    log: Option<&mut std::fs::File>,
) {
    metrics.episodes.inc();
    metrics.episode_return.observe(lane.episode_return);
    metrics.last_return.set(lane.episode_return);
    let Some(ep) = step.episode.as_ref() else {
        return;
    };
    if ep.success {
        metrics.successes.inc();
    }
    let assisted = lane.episode_interventions > 0;
    if !assisted {
        metrics.unassisted_episodes.inc();
        if ep.success {
            metrics.unassisted_successes.inc();
        }
    }
    metrics.episode_progress.observe(ep.progress);
    metrics.last_progress.set(ep.progress);
    metrics.last_ate_mm.set(ep.total.ate_m * 1e3);
    metrics.last_security.set(ep.total.security);
    metrics.last_jerk_mm_s3.set(ep.total.jerk_m_per_s3 * 1e3);
    metrics.last_collisions.set(ep.total.collisions as f64);
    if let Some(f) = log {
        let line = serde_json::json!({
            "actor": setup.actor_id,
            "env": env,
            "episode": lane.episode,
            "policy_version": version,
            "return": lane.episode_return,
            "length_steps": ep.length_steps,
            "success": ep.success,
            "progress": ep.progress,
            "ate_mm": ep.total.ate_m * 1e3,
            "security": ep.total.security,
            "jerk_mm_s3": ep.total.jerk_m_per_s3 * 1e3,
            "collisions": ep.total.collisions,
            "intervention_steps": lane.episode_interventions,
            "assisted": assisted,
            "would_intervene_steps": lane.episode_would_intervene,
            "terminated": step.terminated,
        });
        if let Err(e) = writeln!(f, "{line}") {
            tracing::warn!(error = %e, "episode log write failed");
        }
    }
}

/// A random id for this process's life, so a restarted actor's chunk sequence numbers are not
/// mistaken for duplicates of its previous life.
fn incarnation_id() -> u64 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    episode_seed(t, std::process::id(), 0, 0) | 1
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup(actors: Option<u32>, envs: u32) -> ActorSetup {
        ActorSetup {
            actor_id: 0,
            run: RunConfig::default(),
            algo: AlgoConfig::default(),
            actor: ActorConfig {
                envs,
                ..ActorConfig::default()
            },
            env: EnvConfig::default(),
            supervisor: SupervisorConfig::default(),
            transport: TransportOptions::default(),
            episode_log: None,
            max_steps_per_env: None,
            run_started_unix_s: None,
            run_duration_s: None,
            run_actors: actors,
        }
    }

    #[test]
    fn the_run_budget_is_split_over_every_env_of_the_run() {
        // 200,000 run-wide over 2 actors x 4 envs: 25,000 each, below the per-env 50,000.
        let mut s = setup(Some(2), 4);
        s.supervisor.run_budget_steps = Some(200_000);
        s.supervisor.budget_steps = Some(50_000);
        assert_eq!(env_supervisor_config(&s).budget_steps, Some(25_000));
        // The per-env cap wins when it is the smaller.
        s.supervisor.budget_steps = Some(10_000);
        assert_eq!(env_supervisor_config(&s).budget_steps, Some(10_000));
        // No per-env cap: the share alone.
        s.supervisor.budget_steps = None;
        assert_eq!(env_supervisor_config(&s).budget_steps, Some(25_000));
        // No run-wide budget: the per-env one as configured.
        s.supervisor.run_budget_steps = None;
        s.supervisor.budget_steps = Some(7);
        assert_eq!(env_supervisor_config(&s).budget_steps, Some(7));
        // An unknown actor count counts as one actor.
        let mut s = setup(None, 4);
        s.supervisor.run_budget_steps = Some(1_000);
        s.supervisor.budget_steps = None;
        assert_eq!(env_supervisor_config(&s).budget_steps, Some(250));
    }

    #[test]
    fn the_schedule_follows_the_run_clock() {
        // A quarter of a long run elapsed, linear decay to 0 at half the run: p = 1 - 0.25/0.5.
        let mut s = setup(Some(1), 1);
        let d = 1.0e6;
        s.run_duration_s = Some(d);
        s.run_started_unix_s = Some(unix_now_s() - 0.25 * d);
        let p = Schedule::new(&s).probability();
        assert!((p - 0.5).abs() < 1e-3, "{p}");
        // Past the decay end: no takeovers.
        s.run_started_unix_s = Some(unix_now_s() - 0.75 * d);
        assert_eq!(Schedule::new(&s).probability(), 0.0);
        // No planned length: the schedule never decays.
        s.run_duration_s = None;
        assert_eq!(Schedule::new(&s).probability(), 1.0);
        // Constant schedule.
        s.run_duration_s = Some(d);
        s.supervisor.schedule = InterventionSchedule::Constant;
        assert_eq!(Schedule::new(&s).probability(), 1.0);
    }
}
