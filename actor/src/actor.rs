//! The actor loop: E envs in lock-step, one batched forward pass per step, takeovers, chunks out,
//! weights in.

use std::io::Write;
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use hippo_model::{ActOutput, ObsBatch, Policy};
use hippo_proto::config::{AlgoConfig, RunConfig};
use hippo_proto::transport::{
    PortOptions, Publisher, Transport, TransportError, TransportOptions, WeightsSubscriber, spec,
};
use hippo_proto::{Chunk, StepRecord, TARGET_DIM, controller};
use hippo_sim::endoscope::Action;
use hippo_sim::env::EnvConfig;
use hippo_sim::supervisor::{
    InterventionSchedule, ScriptedSupervisor, Supervisor, SupervisorConfig, SupervisorView,
    takeover_probability,
};
use hippo_sim::vecenv::VecEnv;

use crate::chunker::{Chunker, Origin, boxed_chunk};
use crate::config::ActorConfig;
use crate::console::{ConsoleLink, FrameInfo};
use crate::demo::{DemoRecorder, DemoSource, DemoStep};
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
    /// Where a person's takeovers are saved (with `actor.record_demos`); `None`: not saved.
    pub demo_out: Option<PathBuf>,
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
    /// This process's stream id (the chunks' `incarnation`), so its counts can be matched to
    /// the replay server's stream.
    pub incarnation: u64,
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
    /// A replayed demonstration (`actor.demo_source`), ahead of the scripted supervisor.
    demo: Option<DemoSource>,
    /// Who acts on this step ([`controller`]).
    controller: u8,
    /// The episode's step index of the step about to be taken.
    step_index: u32,
    collisions: u32,
    last_security: f32,
}

impl Lane {
    fn new(
        setup: &ActorSetup,
        env: usize,
        incarnation: u64,
        sup_cfg: &SupervisorConfig,
        demo: Option<DemoSource>,
    ) -> Lane {
        let salt = ((setup.actor_id as u64) << 32) | env as u64;
        Lane {
            chunker: Chunker::new(Origin {
                actor_id: setup.actor_id,
                env_id: env as u32,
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
            supervisor: ScriptedSupervisor::with_salt(sup_cfg.clone(), salt),
            demo,
            controller: controller::POLICY,
            step_index: 0,
            collisions: 0,
            last_security: 0.0,
        }
    }

    /// Starts the lane's next episode (its env is reset by the caller).
    fn next_episode(&mut self) {
        self.episode += 1;
        self.episode_return = 0.0;
        self.episode_interventions = 0;
        self.episode_would_intervene = 0;
        self.would_prev = false;
        self.has_last = false;
        self.track.reset();
        self.supervisor.on_reset();
        self.collisions = 0;
        if let Some(d) = self.demo.as_mut() {
            d.on_reset();
        }
    }
}

/// Runs the actor until SIGTERM / Ctrl-C (or `max_steps_per_env`). One turn of the loop is the
/// steps below, in this order: weights, act, close the chunks that waited for a bootstrap value,
/// intervene, step, record, close the truncated episodes' chunks, reset the ended ones, send.
pub fn run(
    setup: &ActorSetup,
    transport: &Transport,
    metrics: &ActorMetrics,
) -> Result<ActorSummary, ActorError> {
    let mut publ = transport.port::<Publisher<Chunk>>(
        &spec::TRANSITIONS,
        &PortOptions {
            send_deadline: Some(Duration::from_millis(setup.actor.send_deadline_ms)),
            receive_spin: None,
        },
    )?;
    let mut weights = transport.weights_subscriber()?;
    let console = ConsoleLink::open(
        transport,
        setup.actor_id,
        setup.actor.envs as usize,
        &setup.actor,
    )?;
    let incarnation = incarnation_id();
    let policy = first_weights(setup, &mut weights, metrics, incarnation)?;
    let mut a = ActorLoop::new(setup, metrics, policy, incarnation, console)?;
    while !transport.termination_requested()
        && setup.max_steps_per_env.is_none_or(|m| a.steps_per_env < m)
    {
        if a.take_weights(&mut weights).is_break() {
            break;
        }
        let out = a.act()?;
        a.close_bootstrapped(&out.value);
        a.intervene(&out);
        a.step()?;
        let truncated = a.record();
        a.close_truncated(&truncated)?;
        a.reset_ended();
        match a.send(&mut publ, transport) {
            Err(TransportError::TerminationRequested) => break,
            other => other?,
        }
    }
    Ok(a.finish(&mut publ))
}

/// Waits for the learner's first weights and builds the policy on them.
fn first_weights(
    setup: &ActorSetup,
    weights: &mut WeightsSubscriber,
    metrics: &ActorMetrics,
    incarnation: u64,
) -> Result<(Policy, u64), ActorError> {
    let cfg = &setup.actor;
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
    let version = first.version();
    metrics.policy_version.set(version as i64);
    metrics.weights_loaded.inc();
    tracing::info!(
        actor = setup.actor_id,
        version,
        "weights loaded; stepping {} envs",
        cfg.envs
    );
    Ok((policy, version))
}

/// The actor's state between two turns of its loop.
struct ActorLoop<'a> {
    setup: &'a ActorSetup,
    metrics: &'a ActorMetrics,
    policy: Policy,
    /// The policy's weights version.
    version: u64,
    last_weights_warning: Option<Instant>,
    venv: VecEnv,
    lanes: Vec<Lane>,
    schedule: Schedule,
    log: Option<std::fs::File>,
    outbox: Outbox,
    summary: ActorSummary,
    /// The next chunk's sequence number.
    seq: u64,
    steps_per_env: u64,
    /// This turn's takeover probability (the schedule's, 0 with EEM off).
    p_takeover: f64,
    // Buffers reused every turn.
    rgb: Vec<u8>,
    targets: Vec<[f32; TARGET_DIM]>,
    actions: Vec<Action>,
    human: Vec<Option<Action>>,
    human_flags: Vec<bool>,
    console: ConsoleLink,
    recorder: Option<DemoRecorder>,
}

impl<'a> ActorLoop<'a> {
    fn new(
        setup: &'a ActorSetup,
        metrics: &'a ActorMetrics,
        (policy, version): (Policy, u64),
        incarnation: u64,
        console: ConsoleLink,
    ) -> Result<Self, ActorError> {
        let cfg = &setup.actor;
        let n = cfg.envs as usize;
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
        let demo = match &cfg.demo_source {
            Some(path) => {
                let steps = crate::demo::read(path)?;
                tracing::info!(
                    path = %path.display(),
                    steps = steps.len(),
                    "replaying a demonstration as the intervention source"
                );
                Some(DemoSource::new(&steps))
            }
            None => None,
        };
        let mut lanes: Vec<Lane> = (0..n)
            .map(|i| Lane::new(setup, i, incarnation, &sup_cfg, demo.clone()))
            .collect();
        let seeds: Vec<u64> = (0..n)
            .map(|i| episode_seed(cfg.seed, setup.actor_id, i as u32, 0))
            .collect();
        venv.reset(&seeds)?;
        for l in &mut lanes {
            l.supervisor.on_reset();
        }
        Ok(ActorLoop {
            setup,
            metrics,
            policy,
            version,
            last_weights_warning: None,
            venv,
            lanes,
            schedule: Schedule::new(setup),
            log: setup.episode_log.as_deref().map(open_append).transpose()?,
            outbox: Outbox::new(cfg.send_buffer_chunks as usize),
            summary: ActorSummary {
                incarnation,
                ..ActorSummary::default()
            },
            seq: 0,
            steps_per_env: 0,
            p_takeover: 0.0,
            rgb: Vec::with_capacity(n * hippo_proto::OBS_BYTES),
            targets: Vec::with_capacity(n),
            actions: vec![
                Action {
                    translation: [0.0; 3],
                    bend: hippo_proto::BEND_NONE
                };
                n
            ],
            human: vec![None; n],
            human_flags: vec![false; n],
            console,
            recorder: setup
                .demo_out
                .clone()
                .filter(|_| cfg.record_demos)
                .map(DemoRecorder::new),
        })
    }

    /// Weights: takes newer weights between steps, never blocking. Whatever the weights service
    /// reports, the actor keeps acting with the weights it has: counted, logged at most every
    /// few seconds, tried again at the next turn. Breaks only on a termination request.
    fn take_weights(&mut self, weights: &mut WeightsSubscriber) -> ControlFlow<()> {
        let metrics = self.metrics;
        match weights.try_latest() {
            Ok(Some(w)) if w.version() != self.version => match self.policy.load_weights(w.bytes())
            {
                Ok(()) => {
                    self.version = w.version();
                    metrics.policy_version.set(self.version as i64);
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
            Err(TransportError::TerminationRequested) => return ControlFlow::Break(()),
            Err(e) => {
                let cause = if e.is_fatal() { "receive" } else { "transport" };
                metrics.weights_rejected.with_label_values(&[cause]).inc();
                if self
                    .last_weights_warning
                    .is_none_or(|t: Instant| t.elapsed() >= WARN_EVERY)
                {
                    tracing::warn!(error = %e, version = self.version, "weights not received; acting on");
                    self.last_weights_warning = Some(Instant::now());
                }
            }
        }
        ControlFlow::Continue(())
    }

    /// Act: one batched forward pass over every env's observation.
    fn act(&mut self) -> Result<ActOutput, ActorError> {
        self.rgb.clear();
        self.targets.clear();
        for e in self.venv.envs() {
            self.rgb.extend_from_slice(&e.observation().rgb);
            self.targets.push(e.observation().target);
        }
        self.p_takeover = if self.setup.algo.eem {
            self.schedule.probability()
        } else {
            0.0
        };
        self.metrics.takeover_probability.set(self.p_takeover);
        let t_inf = Instant::now();
        let out = self.policy.act(&ObsBatch {
            rgb: &self.rgb,
            target: &self.targets,
        })?;
        self.metrics
            .inference_seconds
            .observe(t_inf.elapsed().as_secs_f64());
        Ok(out)
    }

    /// Close chunks: a full chunk gets V(s_{t+1}) now, from this turn's `values`. Chunks span
    /// rising versions (each step records its own); only a version that went down (a resumed
    /// learner) closes one early, or any change with `cut_chunks_at_version_change`.
    fn close_bootstrapped(&mut self, values: &[f32]) {
        let version = self.version;
        let cut_at_change = self.setup.actor.cut_chunks_at_version_change;
        for (i, &value) in values.iter().enumerate().take(self.lanes.len()) {
            let lane = &mut self.lanes[i];
            if lane.awaiting_bootstrap
                || lane.chunker.version_went_down(version)
                || (cut_at_change && lane.chunker.version_differs(version))
            {
                lane.awaiting_bootstrap = false;
                self.close_chunk(i, value);
            }
        }
    }

    /// Intervene: records the policy's choice in each lane's step, lets its supervisor take
    /// over or not, and picks the action each env executes.
    fn intervene(&mut self, out: &ActOutput) {
        let metrics = self.metrics;
        let now = Instant::now();
        self.console.poll(now, metrics);
        for (i, lane) in self.lanes.iter_mut().enumerate() {
            let choice = PolicyChoice {
                raw: out.raw[i],
                translation: out.action[i],
                bend: out.bend[i],
                logp: out.logp[i],
                logp_bend: out.logp_bend[i],
                value: out.value[i],
                value_agent: out.value_agent[i],
            };
            let env = &self.venv.envs()[i];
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
            lane.supervisor.set_takeover_probability(self.p_takeover);
            // Every source sees every step (each keeps its own state); the first with an action
            // acts: a person, then a replayed demonstration, then the scripted supervisor. A
            // person's action goes through the same `VecEnv::step` (and so the same safety
            // override) as the policy's.
            let scripted = lane.supervisor.intervene(&view);
            let demo = lane.demo.as_mut().and_then(|d| d.intervene(&view));
            let person = self.console.person_action(i, now);
            (self.human[i], lane.controller) = match (person, demo, scripted) {
                (Some(a), _, _) => (Some(a), controller::PERSON),
                (None, Some(a), _) => (Some(a), controller::DEMO),
                (None, None, Some(a)) => (Some(a), controller::SCRIPTED),
                (None, None, None) => (None, controller::POLICY),
            };
            lane.step_index = view.privileged.steps;
            let would = lane.supervisor.would_intervene_now();
            if would {
                metrics.would_intervene_steps.inc();
                lane.episode_would_intervene += 1;
            }
            lane.shadow_onset = would && !lane.would_prev && self.human[i].is_none();
            lane.would_prev = would;
            self.human_flags[i] = self.human[i].is_some();
            self.actions[i] = self.human[i].unwrap_or_else(|| choice.action());
        }
    }

    /// Step: every env executes its action.
    fn step(&mut self) -> Result<(), ActorError> {
        let t_env = Instant::now();
        self.venv.step(&self.actions, &self.human_flags)?;
        self.metrics
            .env_step_seconds
            .observe(t_env.elapsed().as_secs_f64());
        self.steps_per_env += 1;
        Ok(())
    }

    /// Record: completes each lane's step with the outcome and pushes it into its chunk; a
    /// terminated episode's chunk closes with bootstrap 0, a full one waits for the next turn's
    /// value. Returns the truncated envs, whose chunks need V of their final observation.
    fn record(&mut self) -> Vec<usize> {
        let metrics = self.metrics;
        let mut truncated = Vec::new();
        for i in 0..self.lanes.len() {
            let Some(step) = self.venv.last_step(i) else {
                continue;
            };
            let lane = &mut self.lanes[i];
            lane.has_last = true;
            let onset = lane.track.step(self.human_flags[i]);
            fill_after(
                &mut lane.record,
                self.human[i].as_ref(),
                onset,
                lane.shadow_onset,
                step,
            );
            if lane.shadow_onset {
                metrics.shadow_onsets.inc();
            }
            metrics.env_steps.inc();
            self.summary.env_steps += 1;
            lane.episode_return += step.reward as f64;
            metrics.reward.inc_by(step.reward as f64);
            metrics
                .progress_reward
                .inc_by(step.info.progress_reward.max(0.0) as f64);
            if self.human_flags[i] {
                metrics.intervention_steps.inc();
                lane.episode_interventions += 1;
                if onset {
                    metrics.takeovers.inc();
                }
            }
            if step.info.collision {
                lane.collisions += 1;
            }
            match (lane.controller, self.human[i]) {
                (controller::PERSON, Some(action)) => {
                    metrics.person_steps.inc();
                    if let Some(r) = self.recorder.as_mut() {
                        r.push(DemoStep {
                            actor_id: self.setup.actor_id,
                            env_id: i as u32,
                            episode: lane.episode,
                            step: lane.step_index,
                            action,
                        });
                    }
                }
                (controller::DEMO, Some(_)) => metrics.demo_steps.inc(),
                _ => {}
            }
            if self.console.frame_due(i, Instant::now()) {
                let info = FrameInfo {
                    episode: lane.episode,
                    policy_version: self.version,
                    controller: lane.controller,
                    collisions: lane.collisions,
                    last_security: lane.last_security,
                };
                self.console
                    .send_frame(i, &self.venv.envs()[i], step, info, metrics);
            }
            let full = lane.chunker.push(&lane.record, self.version);
            let (terminated, is_truncated) = (step.terminated, step.truncated);
            if terminated {
                self.close_chunk(i, 0.0);
            } else if is_truncated {
                truncated.push(i);
            } else if full {
                self.lanes[i].awaiting_bootstrap = true;
            }
        }
        self.save_demos(false);
        let n = self.lanes.len();
        let progress: f64 = (0..n)
            .filter_map(|i| self.venv.last_step(i))
            .map(|s| s.info.progress)
            .sum();
        metrics.mean_progress.set(progress / n as f64);
        truncated
    }

    /// Close chunks: truncated episodes bootstrap from V of their final observation, one extra
    /// forward pass over just those envs, before they reset.
    fn close_truncated(&mut self, truncated: &[usize]) -> Result<(), ActorError> {
        if truncated.is_empty() {
            return Ok(());
        }
        self.rgb.clear();
        self.targets.clear();
        for &i in truncated {
            let o = self.venv.envs()[i].observation();
            self.rgb.extend_from_slice(&o.rgb);
            self.targets.push(o.target);
        }
        let v = self.policy.act_greedy(&ObsBatch {
            rgb: &self.rgb,
            target: &self.targets,
        })?;
        for (k, &i) in truncated.iter().enumerate() {
            self.close_chunk(i, v.value[k]);
        }
        Ok(())
    }

    /// Reset: an ended episode's statistics go out, and its env starts the next one.
    fn reset_ended(&mut self) {
        let cfg = &self.setup.actor;
        for i in 0..self.lanes.len() {
            let Some(step) = self
                .venv
                .last_step(i)
                .filter(|s| s.terminated || s.truncated)
            else {
                continue;
            };
            let lane = &mut self.lanes[i];
            if let Some(ep) = step.episode.as_ref() {
                lane.last_security = ep.total.security as f32;
            }
            record_episode(
                self.setup,
                i,
                lane,
                step,
                self.version,
                self.metrics,
                self.log.as_mut(),
            );
            self.summary.episodes += 1;
            lane.next_episode();
            let seed = episode_seed(cfg.seed, self.setup.actor_id, i as u32, lane.episode);
            if let Some(env) = self.venv.env_mut(i) {
                env.reset(seed);
            }
        }
    }

    /// Send: a full outbox stops the envs until the replay server takes chunks again.
    fn send(
        &mut self,
        publ: &mut Publisher<Chunk>,
        transport: &Transport,
    ) -> Result<(), TransportError> {
        let mut sink = PublisherSink {
            publ,
            metrics: self.metrics,
        };
        drain(&mut self.outbox, &mut sink, transport)?;
        self.metrics.outbox_len.set(self.outbox.len() as i64);
        Ok(())
    }

    /// Saves the person's new steps once no person holds an env (or at the end: `always`); a
    /// failed write is counted and tried again later with every step still queued.
    fn save_demos(&mut self, always: bool) {
        if !always && self.console.any_person() {
            return;
        }
        if let Some(r) = self.recorder.as_mut()
            && let Err(e) = r.save()
        {
            self.metrics.demo_write_failures.inc();
            tracing::warn!(error = %e, "demonstration not saved");
        }
    }

    /// The last chance for what is queued: what cannot go within a few deadlines is reported.
    fn finish(mut self, publ: &mut Publisher<Chunk>) -> ActorSummary {
        self.save_demos(true);
        let mut sink = PublisherSink {
            publ,
            metrics: self.metrics,
        };
        for _ in 0..5 {
            if self.outbox.is_empty() {
                break;
            }
            if self.outbox.flush(&mut sink).is_err() {
                break;
            }
        }
        self.summary.chunks_sent = self.metrics.chunks_sent.get();
        self.summary.chunks_unsent = self.outbox.len() as u64
            + self.lanes.iter().filter(|l| !l.chunker.is_empty()).count() as u64;
        self.summary.last_version = self.version;
        self.summary
    }

    /// Closes lane `i`'s chunk with `bootstrap` = V(s_{t+1}) and queues it.
    fn close_chunk(&mut self, i: usize, bootstrap: f32) {
        if let Some(chunk) = self.lanes[i].chunker.finish(bootstrap, self.seq) {
            self.metrics.chunk_length.observe(chunk.header.len as f64);
            self.seq += 1;
            self.metrics.chunks_made.inc();
            self.summary.chunks_made += 1;
            self.outbox.push(chunk);
        }
    }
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
            demo_out: None,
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
