//! The colonoscopy environment: reset / step, deterministic for a seed.
//!
//! One step: validate the action → safety override (Algorithm 1, on the target seen in the
//! previous observation) → kinematics (translation, then the wires) clamped so the tip never
//! pushes deeper than the physics' penetration bound nor backs out past the start → rapier
//! contacts → render → target detection → base reward and termination → progress reward →
//! metrics.
//!
//! The reward returned is eq. 1 + its terminal term + the progress reward (see `reward`); the
//! parts are in [`StepInfo`]. With [`ColonSpec::Family`] every reset builds a new colon (and its
//! wall and rapier world); the other specs keep one colon for the env's life.
//!
//! The hot path does not allocate: the observation buffers, the safety buffers, the metrics and
//! the `Step` itself are allocated once and reused (rendered frames are swapped into place).

use std::path::PathBuf;
use std::sync::Arc;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::colon::{
    Colon, ColonError, ColonName, Complexity, FamilyComplexity, InsufflationConfig, Segment,
};
use crate::endoscope::{Action, ActionError, Endoscope, EndoscopeConfig};
use crate::metrics::{EpisodeMetrics, MetricsAccumulator, MetricsConfig, StepSample};
use crate::physics::{
    Contact, Physics, PhysicsConfig, PhysicsError, Wall, largest_feasible_fraction,
};
use crate::render::{CameraConfig, Frame, Renderer};
use crate::reward::{self, Outcome, Progress, RewardConfig};
use crate::safety::{SafetyConfig, SafetyMode, SafetyOverride};
use crate::target::{self, Target, TargetConfig};
use crate::wall_cue;

/// Which colon an env drives through.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ColonSpec {
    /// Preset 1 (simple, training), 2 (complex, training) or 3 (complex, test only).
    Preset {
        /// Preset id.
        id: u8,
    },
    /// A procedural colon from a seed.
    Procedural {
        /// Generator seed.
        seed: u64,
        /// Tortuosity.
        complexity: Complexity,
    },
    /// A fresh procedural colon at every [`Env::reset`], built from a hash of (`seed`, reset
    /// seed): never a preset seed (preset 3 is the test colon), never the test colon's or the
    /// real mesh's texture (see `colon::family_member`). Before the first reset the env holds
    /// the member of reset seed 0.
    Family {
        /// Family seed.
        seed: u64,
        /// Tortuosity of the members.
        #[serde(default)]
        complexity: FamilyComplexity,
    },
    /// A colon by its short name: a bundled real colon (`hippo-sim colons` lists the names).
    Bundled {
        /// Name, e.g. `vhm`, `gca20`, `gca60`.
        name: String,
        /// How the real surface is distended.
        #[serde(default)]
        insufflation: InsufflationConfig,
    },
    /// A GCA model folder as published (see `colon::load_gca_dir`).
    Gca {
        /// The model's folder.
        dir: PathBuf,
        /// How the real surface is distended.
        #[serde(default)]
        insufflation: InsufflationConfig,
    },
    /// One surface file (VTK/OBJ/STL, mm) with its mid-line and landmarks where it has them.
    MeshFiles {
        /// Surface mesh.
        mesh: PathBuf,
        /// Mid-line path JSON (mm); without it the mid-line is computed from the surface.
        #[serde(default)]
        path: Option<PathBuf>,
        /// Landmarks JSON; without it the segments follow the typical lengths.
        #[serde(default)]
        landmarks: Option<PathBuf>,
        /// How the real surface is distended.
        #[serde(default)]
        insufflation: InsufflationConfig,
    },
}

impl Default for ColonSpec {
    fn default() -> Self {
        ColonSpec::Preset { id: 1 }
    }
}

impl ColonSpec {
    /// Builds the colon.
    pub fn build(&self) -> Result<Colon, ColonError> {
        match self {
            ColonSpec::Preset { id } => Colon::preset(*id),
            ColonSpec::Procedural { seed, complexity } => Colon::procedural(*seed, *complexity),
            ColonSpec::Family { seed, complexity } => {
                Colon::family(*seed, 0, *complexity).map(|(colon, _)| colon)
            }
            ColonSpec::Bundled { name, insufflation } => Colon::named(name, insufflation),
            ColonSpec::Gca { dir, insufflation } => Colon::gca(dir, insufflation),
            ColonSpec::MeshFiles {
                mesh,
                path,
                landmarks,
                insufflation,
            } => Colon::from_mesh_files(mesh, path.as_deref(), landmarks.as_deref(), insufflation),
        }
    }

    /// The spec of a name a user types: `1`, `2`, `3` (presets) or a bundled real colon's name.
    pub fn from_name(name: &str) -> Result<ColonSpec, ColonError> {
        ColonSpec::from_name_with(name, &InsufflationConfig::default())
    }

    /// As `from_name`, a real colon distended with `insufflation` (an evaluation on another
    /// colon keeps the run's insufflation settings).
    pub fn from_name_with(
        name: &str,
        insufflation: &InsufflationConfig,
    ) -> Result<ColonSpec, ColonError> {
        Ok(match crate::colon::parse_name(name)? {
            ColonName::Preset(id) => ColonSpec::Preset { id },
            ColonName::Bundled(b) => ColonSpec::Bundled {
                name: b.name.to_string(),
                insufflation: insufflation.clone(),
            },
        })
    }

    /// The insufflation settings of a real colon's spec.
    pub fn insufflation(&self) -> Option<&InsufflationConfig> {
        match self {
            ColonSpec::Bundled { insufflation, .. }
            | ColonSpec::Gca { insufflation, .. }
            | ColonSpec::MeshFiles { insufflation, .. } => Some(insufflation),
            _ => None,
        }
    }

    /// The short name of a preset or bundled colon (`None` for the other kinds): what
    /// `from_name` takes and what metrics label a colon with.
    pub fn short_name(&self) -> Option<String> {
        match self {
            ColonSpec::Preset { id } => Some(id.to_string()),
            ColonSpec::Bundled { name, .. } => Some(name.clone()),
            _ => None,
        }
    }
}

/// Everything an env needs.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct EnvConfig {
    /// The colon.
    pub colon: ColonSpec,
    /// Kinematics.
    pub endoscope: EndoscopeConfig,
    /// Contacts and tissue.
    pub physics: PhysicsConfig,
    /// Camera.
    pub camera: CameraConfig,
    /// Target detection.
    pub target: TargetConfig,
    /// Reward and termination.
    pub reward: RewardConfig,
    /// Safety override.
    pub safety: SafetyConfig,
    /// Metrics (its `dt_s` is replaced by the endoscope's).
    pub metrics: MetricsConfig,
    /// Reset randomisation.
    pub start: StartConfig,
}

/// Randomisation of the start pose by the reset seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct StartConfig {
    /// Largest lateral offset from the axis at reset, m.
    pub max_offset_m: f64,
    /// Largest tilt of the view from the centreline tangent at reset, rad.
    pub max_tilt_rad: f64,
    /// The tip cannot be pulled back more than this behind the start arc length, m: the start is 10
    /// mm inside the anus, and the tube is open there.
    pub backstop_m: f64,
}

impl Default for StartConfig {
    fn default() -> Self {
        StartConfig {
            max_offset_m: 0.002,
            max_tilt_rad: 5f64.to_radians(),
            backstop_m: 0.008,
        }
    }
}

/// Errors of the env API.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The action is malformed (the env counts these, see [`Env::rejected_actions`]).
    #[error("invalid action: {0}")]
    Action(#[from] ActionError),
    /// `step` after the episode ended, or before the first reset.
    #[error("the episode is over (or was never started): call reset")]
    NeedsReset,
    /// The colon could not be built.
    #[error("colon: {0}")]
    Colon(#[from] ColonError),
    /// The wall mesh could not be built.
    #[error("physics: {0}")]
    Physics(#[from] PhysicsError),
}

/// What the agent sees.
#[derive(Clone, Debug, PartialEq)]
pub struct Observation {
    /// 128×128×3 RGB, row-major.
    pub rgb: Vec<u8>,
    /// 128×128 depth along the view axis, m (`INFINITY` where nothing).
    pub depth_m: Vec<f32>,
    /// The state vector the policy reads besides the image, each entry in [-1, 1]: the paper's
    /// target (x, y, d, L), then the wall cue (x, y, near; zeros when `target.wall_cue` is off).
    pub target: [f32; STATE_VECTOR_DIM],
}

/// Entries of [`Observation::target`]: the paper's target vector, then the wall cue.
pub const STATE_VECTOR_DIM: usize = target::TARGET_DIM + wall_cue::CUE_DIM;

/// Everything about a step besides the observation. `Copy`, no heap.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepInfo {
    /// Step index in the episode (1 for the first step).
    pub step: u32,
    /// The action actually executed (after the safety override; before the wall clamp).
    pub executed: Action,
    /// The step was under human control.
    pub human: bool,
    /// What the safety override did.
    pub safety_mode: SafetyMode,
    /// Safety timer τ after this step, s.
    pub safety_timer_s: f64,
    /// Fraction of the executed translation the wall allowed (1 = all of it).
    pub motion_fraction: f64,
    /// The bend (or reset) was blocked by the wall.
    pub bend_blocked: bool,
    /// Distance from the tip centre to the wall, m.
    pub wall_distance_m: f64,
    /// Gap between the tip surface and the wall, m (negative while indenting).
    pub clearance_m: f64,
    /// Contact force, N.
    pub contact_force_n: f64,
    /// The tip touches the wall.
    pub in_contact: bool,
    /// Collision: contact onset in this step.
    pub collision: bool,
    /// Distance violation: clearance below D.
    pub violation: bool,
    /// Jerk magnitude of this step (third difference of the tip positions / dt³), m/s³; 0 for
    /// the first two steps.
    pub jerk_m_per_s3: f64,
    /// Distance from the tip to the nearest centreline point (the ATE term), m.
    pub axis_distance_m: f64,
    /// Arc length of the tip, m.
    pub s_m: f64,
    /// Arc-length fraction of the tip, in [0, 1].
    pub progress: f64,
    /// Segment of the tip.
    pub segment: Segment,
    /// Tip position, m.
    pub tip_m: [f64; 3],
    /// Target visible (L) in the new observation.
    pub target_visible: bool,
    /// Target centroid, px.
    pub target_px: [f32; 2],
    /// How the episode stands after this step.
    pub outcome: Outcome,
    /// The paper's part of the reward: eq. 1 plus the terminal bonus or penalty.
    pub base_reward: f32,
    /// The progress part of the reward (newly reached arc length, see
    /// [`reward::progress_reward`]); `Step::reward = base_reward + progress_reward + wall_reward + centring_reward`.
    pub progress_reward: f32,
    /// The wall term ([`reward::wall_reward`]): `reward.wall_penalty` while closer to the wall
    /// than the safety distance, else 0.
    pub wall_reward: f32,
    /// The centring term ([`reward::centring_reward`]).
    pub centring_reward: f32,
}

/// Result of one step (reused by the env; copy out what you keep).
#[derive(Clone, Debug)]
pub struct Step {
    /// The new observation.
    pub obs: Observation,
    /// The reward r_t: eq. 1 plus terminal terms plus the progress and wall terms (no RPA); the
    /// parts are `info.base_reward`, `info.progress_reward`, `info.wall_reward` and
    /// `info.centring_reward`.
    pub reward: f32,
    /// Terminal state (cecum reached, returned to start, perforation).
    pub terminated: bool,
    /// Time limit.
    pub truncated: bool,
    /// Step details.
    pub info: StepInfo,
    /// The episode's metrics, on the last step only.
    pub episode: Option<EpisodeMetrics>,
}

/// Privileged ground truth for the scripted expert and the supervisor (never for the agent).
#[derive(Clone, Copy, Debug)]
pub struct Privileged<'a> {
    /// The colon.
    pub colon: &'a Colon,
    /// The endoscope state.
    pub endoscope: &'a Endoscope,
    /// Its kinematic constants.
    pub endoscope_cfg: &'a EndoscopeConfig,
    /// Radius of the tip ball (the physics' `tip_radius_m`), m.
    pub tip_radius_m: f64,
    /// Arc length of the tip, m.
    pub s_m: f64,
    /// Distance from the tip to the centreline, m.
    pub axis_distance_m: f64,
    /// Gap between tip surface and wall, m.
    pub clearance_m: f64,
    /// The target is visible in the current observation.
    pub target_visible: bool,
    /// Steps taken in this episode.
    pub steps: u32,
}

impl Privileged<'_> {
    /// Where the tip sits in the lumen, seen from the camera: its offset from the centreline
    /// (the component across the axis) in the camera frame, x image right and y image down, over
    /// the on-axis clearance (lumen radius minus tip radius), each clamped to [-2, 2]; 0 where
    /// the lumen is no wider than the tip. A training label for the learner's auxiliary offset
    /// head, never an input of the policy (a real endoscope does not know it).
    pub fn axis_offset_rel(&self) -> [f32; 2] {
        let c = self.colon.sample_at(self.s_m);
        let room = c.radius_m - self.tip_radius_m;
        let d = self.endoscope.tip - c.position;
        let across = d - c.tangent * d.dot(&c.tangent);
        let cam = self.endoscope.camera_rotation().inverse() * across;
        // Finite and in range whatever the geometry: the wire refuses anything else.
        if !(room > 0.0 && room.is_finite() && cam.iter().all(|v| v.is_finite())) {
            return [0.0; 2];
        }
        [
            (cam.x / room).clamp(-2.0, 2.0) as f32,
            (cam.y / room).clamp(-2.0, 2.0) as f32,
        ]
    }
}

/// One colonoscopy environment.
pub struct Env {
    cfg: EnvConfig,
    colon: Arc<Colon>,
    physics: Physics,
    renderer: Renderer,
    frame: Frame,
    endo: Endoscope,
    safety: SafetyOverride,
    metrics: MetricsAccumulator,
    target: Target,
    contact: Contact,
    s_m: f64,
    axis_distance_m: f64,
    start_s_m: f64,
    max_s_m: f64,
    steps: u32,
    /// The stall clock: the record arc length it last restarted at, and the step it did.
    stall_anchor_s_m: f64,
    stall_anchor_step: u32,
    running: bool,
    rejected_actions: u64,
    /// (family seed, reset seed) of the colon held, for [`ColonSpec::Family`].
    family_key: Option<(u64, u64)>,
    colon_build_failures: u64,
    last: Step,
}

impl std::fmt::Debug for Env {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Env")
            .field("colon", &self.colon.name())
            .field("steps", &self.steps)
            .field("running", &self.running)
            .finish()
    }
}

impl Env {
    /// Builds the colon and its wall, then the env (call [`Env::reset`] before stepping).
    pub fn new(cfg: EnvConfig) -> Result<Env, EnvError> {
        let colon = Arc::new(cfg.colon.build()?);
        let wall = Wall::from_colon(&colon)?;
        Ok(Env::with_shared(cfg, colon, wall))
    }

    /// An env on an already built colon and wall (shared by the envs of a [`crate::vecenv::VecEnv`]).
    pub fn with_shared(cfg: EnvConfig, colon: Arc<Colon>, wall: Wall) -> Env {
        let mut metrics_cfg = cfg.metrics.clone();
        metrics_cfg.dt_s = cfg.endoscope.dt_s;
        let frame = Frame::new();
        let obs = Observation {
            rgb: frame.rgb.clone(),
            depth_m: frame.depth_m.clone(),
            target: [0.0; STATE_VECTOR_DIM],
        };
        let endo = Endoscope::new(&colon.start_pose());
        let start_s_m = colon.project(&endo.tip, None).s_m;
        let info = StepInfo {
            step: 0,
            executed: Action::IDLE,
            human: false,
            safety_mode: SafetyMode::Normal,
            safety_timer_s: 0.0,
            motion_fraction: 1.0,
            bend_blocked: false,
            wall_distance_m: 0.0,
            clearance_m: 0.0,
            contact_force_n: 0.0,
            in_contact: false,
            collision: false,
            violation: false,
            jerk_m_per_s3: 0.0,
            axis_distance_m: 0.0,
            s_m: start_s_m,
            progress: 0.0,
            segment: Segment::Rectum,
            tip_m: endo.tip.coords.into(),
            target_visible: false,
            target_px: [0.0; 2],
            outcome: Outcome::Running,
            base_reward: 0.0,
            progress_reward: 0.0,
            wall_reward: 0.0,
            centring_reward: 0.0,
        };
        Env {
            physics: Physics::new(wall, cfg.physics.clone()),
            renderer: Renderer::new(&cfg.camera),
            safety: SafetyOverride::new(cfg.safety.clone(), &cfg.endoscope),
            metrics: MetricsAccumulator::new(metrics_cfg),
            frame,
            endo,
            target: target::detect(&obs.depth_m, &cfg.target),
            contact: Contact::default(),
            s_m: start_s_m,
            axis_distance_m: 0.0,
            start_s_m,
            max_s_m: start_s_m,
            stall_anchor_s_m: start_s_m,
            stall_anchor_step: 0,
            steps: 0,
            running: false,
            rejected_actions: 0,
            family_key: None,
            colon_build_failures: 0,
            last: Step {
                obs,
                reward: 0.0,
                terminated: false,
                truncated: false,
                info,
                episode: None,
            },
            colon,
            cfg,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// The colon.
    pub fn colon(&self) -> &Colon {
        &self.colon
    }

    /// The shared colon handle.
    pub fn colon_arc(&self) -> &Arc<Colon> {
        &self.colon
    }

    /// The endoscope state.
    pub fn endoscope(&self) -> &Endoscope {
        &self.endo
    }

    /// The current observation (after reset or the last step).
    pub fn observation(&self) -> &Observation {
        &self.last.obs
    }

    /// The last step's result (meaningful after the first step).
    pub fn last_step(&self) -> &Step {
        &self.last
    }

    /// The target detected in the current observation.
    pub fn target(&self) -> &Target {
        &self.target
    }

    /// Whether an episode is under way (reset called, not yet ended).
    pub fn is_running(&self) -> bool {
        self.running
    }

    /// Malformed actions received so far (each also returned as an error).
    pub fn rejected_actions(&self) -> u64 {
        self.rejected_actions
    }

    /// Ground truth for the expert and the supervisor.
    pub fn privileged(&self) -> Privileged<'_> {
        Privileged {
            colon: &self.colon,
            endoscope: &self.endo,
            endoscope_cfg: &self.cfg.endoscope,
            tip_radius_m: self.cfg.physics.tip_radius_m,
            s_m: self.s_m,
            axis_distance_m: self.axis_distance_m,
            clearance_m: self.contact.clearance_m,
            target_visible: self.target.visible,
            steps: self.steps,
        }
    }

    /// The metrics of the episode so far.
    pub fn episode_metrics(&self) -> EpisodeMetrics {
        let success = self.last.info.outcome == Outcome::ReachedCecum;
        self.metrics.finish(success, self.progress())
    }

    fn progress(&self) -> f64 {
        (self.max_s_m / self.colon.length_m()).clamp(0.0, 1.0)
    }

    /// Times a [`ColonSpec::Family`] member could not be built at reset (the env then fell back
    /// to a training preset, see [`Env::reset`]).
    pub fn colon_build_failures(&self) -> u64 {
        self.colon_build_failures
    }

    /// For [`ColonSpec::Family`]: builds the member of `seed` with its wall and a new rapier
    /// world, unless it is already held. Everything else that depends on the colon (renderer
    /// ring hint, projection hints, safety buffers, metrics) is reset by `reset` itself.
    fn load_family_colon(&mut self, seed: u64) {
        let ColonSpec::Family {
            seed: family_seed,
            complexity,
        } = self.cfg.colon
        else {
            return;
        };
        if self.family_key == Some((family_seed, seed)) {
            return;
        }
        let with_wall = |colon: Colon| -> Result<(Colon, Wall), EnvError> {
            let wall = Wall::from_colon(&colon)?;
            Ok((colon, wall))
        };
        let built = Colon::family(family_seed, seed, complexity)
            .map_err(EnvError::from)
            .and_then(|(colon, _)| with_wall(colon));
        let (colon, wall) = match built {
            Ok(cw) => cw,
            Err(e) => {
                // Practically unreachable (16 draws of 64 generator attempts each). A training
                // preset keeps the episode deterministic and off the test colon.
                self.colon_build_failures += 1;
                let preset = if complexity == FamilyComplexity::Simple {
                    1
                } else {
                    2
                };
                tracing::warn!(
                    "family colon ({family_seed}, {seed}) failed: {e}; using preset {preset}"
                );
                match Colon::preset(preset)
                    .map_err(EnvError::from)
                    .and_then(with_wall)
                {
                    Ok(cw) => cw,
                    // Keep the colon held: the env stays usable.
                    Err(_) => return,
                }
            }
        };
        self.colon = Arc::new(colon);
        self.physics = Physics::new(wall, self.cfg.physics.clone());
        self.family_key = Some((family_seed, seed));
    }

    /// Starts an episode; the seed fixes the start pose jitter (and, for
    /// [`ColonSpec::Family`], the colon). Infallible: a family member that cannot be built
    /// (never seen) is replaced by training preset 1 (simple family) or 2 and counted in
    /// [`Env::colon_build_failures`].
    pub fn reset(&mut self, seed: u64) -> &Observation {
        self.load_family_colon(seed);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let pose = self.colon.start_pose();
        let st = &self.cfg.start;
        // Uniform in the disc of radius max_offset, and a tilt about a random in-plane axis.
        let r = st.max_offset_m * rng.random::<f64>().sqrt();
        let a = std::f64::consts::TAU * rng.random::<f64>();
        let tilt = st.max_tilt_rad * rng.random::<f64>();
        let b = std::f64::consts::TAU * rng.random::<f64>();
        let offset = pose.rotation * Vector3::new(r * a.cos(), r * a.sin(), 0.0);
        let tilt_rot = UnitQuaternion::from_scaled_axis(Vector3::new(b.cos(), b.sin(), 0.0) * tilt);
        let mut endo = Endoscope::new(&pose);
        endo.tip += offset;
        endo.base_rot = pose.rotation * tilt_rot;
        self.endo = endo;

        self.safety.reset();
        self.renderer.reseed(seed);
        let tip = self.endo.tip;
        let proj = self.colon.project(&tip, None);
        let colon = &self.colon;
        self.contact = self
            .physics
            .reset(&tip, || colon.wall_distance_m(&tip, Some(proj.s_m)));
        self.s_m = proj.s_m;
        self.start_s_m = proj.s_m;
        self.max_s_m = proj.s_m;
        self.stall_anchor_s_m = proj.s_m;
        self.stall_anchor_step = 0;
        self.axis_distance_m = proj.distance_m;
        self.steps = 0;
        self.running = true;
        self.metrics.reset(self.endo.tip, self.contact.in_contact);
        self.observe();
        self.last.reward = 0.0;
        self.last.terminated = false;
        self.last.truncated = false;
        self.last.episode = None;
        self.last.info = self.info_at_reset(proj.segment);
        &self.last.obs
    }

    /// The step info describing the state right after a reset (step 0, nothing executed).
    fn info_at_reset(&self, segment: Segment) -> StepInfo {
        StepInfo {
            step: 0,
            executed: Action::IDLE,
            human: false,
            safety_mode: SafetyMode::Normal,
            safety_timer_s: 0.0,
            motion_fraction: 1.0,
            bend_blocked: false,
            wall_distance_m: self.contact.wall_distance_m,
            clearance_m: self.contact.clearance_m,
            contact_force_n: self.contact.force_n,
            in_contact: self.contact.in_contact,
            collision: false,
            violation: self.contact.clearance_m < self.metrics.config().violation_distance_m,
            jerk_m_per_s3: 0.0,
            axis_distance_m: self.axis_distance_m,
            s_m: self.s_m,
            progress: (self.s_m / self.colon.length_m()).clamp(0.0, 1.0),
            segment,
            tip_m: self.endo.tip.coords.into(),
            target_visible: self.target.visible,
            target_px: self.target.p_px,
            outcome: Outcome::Running,
            base_reward: 0.0,
            progress_reward: 0.0,
            wall_reward: 0.0,
            centring_reward: 0.0,
        }
    }

    /// Renders the current camera pose and detects the target into the observation.
    fn observe(&mut self) {
        let cam = self.endo.camera_pose();
        self.renderer.render(&self.colon, &cam, &mut self.frame);
        std::mem::swap(&mut self.frame.rgb, &mut self.last.obs.rgb);
        std::mem::swap(&mut self.frame.depth_m, &mut self.last.obs.depth_m);
        self.target = target::detect(&self.last.obs.depth_m, &self.cfg.target);
        let cue = wall_cue::wall_cue(&self.last.obs.depth_m, &self.cfg.target);
        let (paper, rest) = self.last.obs.target.split_at_mut(target::TARGET_DIM);
        paper.copy_from_slice(&self.target.vector);
        rest.copy_from_slice(&cue);
    }

    /// One control step. `human`: the action comes from a human (or the supervisor standing in
    /// for one); it matters for the return-to-start rule.
    pub fn step(&mut self, action: &Action, human: bool) -> Result<&Step, EnvError> {
        if !self.running {
            return Err(EnvError::NeedsReset);
        }
        if let Err(e) = action.validate() {
            self.rejected_actions += 1;
            return Err(e.into());
        }
        let in_safe_zone = self.contact.clearance_m >= self.cfg.safety.safe_clearance_m;
        let (executed, safety_mode) = self.safety.apply(
            action,
            self.target.visible,
            &self.endo.tip,
            &self.endo.camera_rotation(),
            in_safe_zone,
        );

        let (motion_fraction, bend_blocked) = self.move_tip(&executed);

        let tip = self.endo.tip;
        let proj = self.colon.project(&tip, Some(self.s_m));
        let colon = &self.colon;
        self.contact = self
            .physics
            .place(&tip, || colon.wall_distance_m(&tip, Some(proj.s_m)));
        self.s_m = proj.s_m;
        self.axis_distance_m = proj.distance_m;
        let max_s_old_m = self.max_s_m;
        self.max_s_m = self.max_s_m.max(proj.s_m);
        self.steps += 1;
        if self.max_s_m >= self.stall_anchor_s_m + self.cfg.reward.stall_progress_m {
            self.stall_anchor_s_m = self.max_s_m;
            self.stall_anchor_step = self.steps;
        }
        self.observe();

        let outcome = reward::outcome(
            &Progress {
                s_m: self.s_m,
                start_s_m: self.start_s_m,
                max_s_m: self.max_s_m,
                length_m: self.colon.length_m(),
                contact_force_n: self.contact.force_n,
                human,
                steps: self.steps,
                steps_without_progress: self.steps - self.stall_anchor_step,
            },
            &self.cfg.reward,
        );
        let base_reward = reward::step_reward(
            self.target.visible,
            self.target.p_px,
            outcome,
            &self.cfg.reward,
        );
        let progress_reward = reward::progress_reward(
            max_s_old_m,
            self.max_s_m,
            self.start_s_m,
            self.colon.length_m(),
            &self.cfg.reward,
        );
        // One radius lookup serves both lumen-relative terms.
        let lumen_radius_m = self.colon.radius_at(self.s_m);
        let wall_reward = reward::wall_reward(
            self.contact.clearance_m,
            lumen_radius_m,
            self.cfg.physics.tip_radius_m,
            &self.cfg.reward,
        );
        let centring_reward = reward::centring_reward(
            self.axis_distance_m,
            lumen_radius_m,
            self.cfg.physics.tip_radius_m,
            &self.cfg.reward,
        );
        let reward = base_reward + progress_reward + wall_reward + centring_reward;
        let per_step = self.metrics.push(&StepSample {
            position_m: self.endo.tip,
            axis_distance_m: self.axis_distance_m,
            clearance_m: self.contact.clearance_m,
            in_contact: self.contact.in_contact,
            contact_force_n: self.contact.force_n,
            segment: proj.segment,
        });

        self.last.info = StepInfo {
            step: self.steps,
            executed,
            human,
            safety_mode,
            safety_timer_s: self.safety.timer_s(),
            motion_fraction,
            bend_blocked,
            wall_distance_m: self.contact.wall_distance_m,
            clearance_m: self.contact.clearance_m,
            contact_force_n: self.contact.force_n,
            in_contact: self.contact.in_contact,
            collision: per_step.collision,
            violation: per_step.violation,
            jerk_m_per_s3: per_step.jerk_m_per_s3.unwrap_or(0.0),
            axis_distance_m: self.axis_distance_m,
            s_m: self.s_m,
            progress: (self.s_m / self.colon.length_m()).clamp(0.0, 1.0),
            segment: proj.segment,
            tip_m: self.endo.tip.coords.into(),
            target_visible: self.target.visible,
            target_px: self.target.p_px,
            outcome,
            base_reward,
            progress_reward,
            wall_reward,
            centring_reward,
        };
        self.last.reward = reward;
        self.last.terminated = outcome.terminated();
        self.last.truncated = outcome.truncated();
        self.last.episode = None;
        if outcome != Outcome::Running {
            self.running = false;
            self.last.episode = Some(self.episode_metrics());
        }
        Ok(&self.last)
    }

    /// Applies the executed action to the kinematics, clamped by the wall and the backstop.
    /// Returns the admitted translation fraction and whether a bend was blocked.
    fn move_tip(&mut self, a: &Action) -> (f64, bool) {
        let ecfg = &self.cfg.endoscope;
        let bound = self
            .cfg
            .physics
            .max_penetration_m
            .max(self.physics.penetration_m(&self.endo.tip));
        // Translation first, in the camera frame the action was chosen in.
        let mut fraction = 1.0;
        if !a.is_bend() && a.translation != [0.0; 3] {
            let from = self.endo;
            fraction = largest_feasible_fraction(self.cfg.physics.clamp_iterations, |f| {
                let cand = from.after_translation(a, f, ecfg);
                self.admissible(&cand.tip, bound)
            });
            self.endo = from.after_translation(a, fraction, &self.cfg.endoscope);
            if fraction < 1.0 && self.cfg.physics.slide_along_wall {
                self.slide(a, 1.0 - fraction, bound);
            }
        }
        // Then the wires: a bend (never together with a translation) or an automatic reset.
        let ecfg = &self.cfg.endoscope;
        let bent = self.endo.after_bend(a, ecfg);
        let mut bend_blocked = false;
        if bent != self.endo {
            if self.admissible(&bent.tip, bound) {
                self.endo = bent;
            } else {
                bend_blocked = true;
            }
        }
        (fraction, bend_blocked)
    }

    /// Moves on by the `rest` (a fraction) of the translation of `a` that the wall cut short,
    /// less its component into the wall (along the outward radial direction from the
    /// centreline), as far as admissible.
    fn slide(&mut self, a: &Action, rest: f64, bound: f64) {
        let ecfg = &self.cfg.endoscope;
        let from = self.endo;
        let axis = self
            .colon
            .sample_at(self.colon.project(&from.tip, Some(self.s_m)).s_m)
            .position;
        let radial = from.tip - axis;
        let Some(outward) = radial.try_normalize(1e-9) else {
            return;
        };
        let v = Vector3::new(
            f64::from(a.translation[0]),
            f64::from(a.translation[1]),
            f64::from(a.translation[2]),
        );
        let rot = from.camera_rotation();
        let world = rot * v * rest;
        let into = world.dot(&outward);
        let along = if into > 0.0 {
            world - outward * into
        } else {
            world
        };
        let cam = rot.inverse() * along;
        if cam.norm() < 1e-9 {
            return;
        }
        let slide = Action {
            translation: [cam.x as f32, cam.y as f32, cam.z as f32],
            bend: crate::endoscope::BEND_NONE,
        };
        let f = largest_feasible_fraction(self.cfg.physics.clamp_iterations, |f| {
            let cand = from.after_translation(&slide, f, ecfg);
            self.admissible(&cand.tip, bound)
        });
        self.endo = from.after_translation(&slide, f, ecfg);
    }

    /// A tip position the endoscope may take: not deeper than `bound` into the wall, not
    /// behind the backstop.
    fn admissible(&self, p: &Point3<f64>, bound: f64) -> bool {
        if self.physics.penetration_m(p) > bound {
            return false;
        }
        let st = &self.cfg.start;
        // Only near the start can a move cross the backstop.
        if self.s_m < self.start_s_m + st.backstop_m + 0.005 {
            let s = self.colon.project(p, Some(self.s_m)).s_m;
            if s < self.start_s_m - st.backstop_m {
                return false;
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::endoscope::{BEND_NONE, BEND_RIGHT};
    use crate::expert::Expert;

    fn env_with(f: impl FnOnce(&mut EnvConfig)) -> Env {
        let mut cfg = EnvConfig::default();
        f(&mut cfg);
        Env::new(cfg).unwrap()
    }

    /// A fixed pseudo-random action sequence (expert steps mixed with arbitrary actions).
    fn mixed_actions(env: &Env, i: usize, rng: &mut ChaCha8Rng) -> Action {
        if i.is_multiple_of(3) {
            Action {
                translation: [
                    rng.random_range(-1.0..=1.0),
                    rng.random_range(-1.0..=1.0),
                    rng.random_range(-1.0..=1.0),
                ],
                bend: rng.random_range(0..5),
            }
        } else {
            Expert::default().act(&env.privileged())
        }
    }

    fn digest(obs: &Observation) -> u64 {
        // FNV-1a over the frame and target bytes.
        let mut h: u64 = 0xcbf29ce484222325;
        let bytes = obs
            .rgb
            .iter()
            .copied()
            .chain(obs.depth_m.iter().flat_map(|d| d.to_le_bytes()))
            .chain(obs.target.iter().flat_map(|d| d.to_le_bytes()));
        for b in bytes {
            h = (h ^ u64::from(b)).wrapping_mul(0x100000001b3);
        }
        h
    }

    #[test]
    fn axis_offset_is_seen_from_the_camera() {
        let mut env = env_with(|_| {});
        env.reset(3);
        let s = 0.2;
        let pose = env.colon.pose_at(s);
        let c = env.colon.sample_at(s);
        let room = c.radius_m - env.cfg.physics.tip_radius_m;
        // On the axis, looking down it: no offset.
        env.endo = Endoscope::new(&pose);
        env.s_m = s;
        assert_eq!(env.privileged().axis_offset_rel(), [0.0, 0.0]);
        // Half the clearance towards the normal (image right) and a quarter along the binormal
        // (image down), plus a step along the axis, which does not count.
        env.endo.tip = c.position + c.normal * (0.5 * room) + c.binormal() * (0.25 * room);
        env.endo.tip += c.tangent * 0.003;
        let [x, y] = env.privileged().axis_offset_rel();
        assert!((x - 0.5).abs() < 1e-5 && (y - 0.25).abs() < 1e-5, "{x} {y}");
        // The camera rolled by 90 degrees about its view axis: image right is now the old
        // image down, so the same offset reads (0.25, -0.5).
        env.endo.base_rot = pose.rotation
            * UnitQuaternion::from_scaled_axis(Vector3::z() * std::f64::consts::FRAC_PI_2);
        let [x, y] = env.privileged().axis_offset_rel();
        assert!((x - 0.25).abs() < 1e-5 && (y + 0.5).abs() < 1e-5, "{x} {y}");
        // Far outside the lumen: clamped.
        env.endo.tip = c.position + c.normal * (5.0 * room);
        env.endo.base_rot = pose.rotation;
        assert_eq!(env.privileged().axis_offset_rel()[0], 2.0);
    }

    #[test]
    fn wall_cue_points_to_the_room() {
        let mut env = env_with(|c| c.target.wall_cue = true);
        env.reset(3);
        let s = 0.2;
        let pose = env.colon.pose_at(s);
        let c = env.colon.sample_at(s);
        let room = c.radius_m - env.cfg.physics.tip_radius_m;
        let cue_at = |env: &mut Env, right: f64, down: f64| {
            env.endo = Endoscope::new(&pose);
            env.endo.tip = c.position + c.normal * (right * room) + c.binormal() * (down * room);
            env.observe();
            let t = env.observation().target;
            [t[4], t[5], t[6]]
        };
        let centre = cue_at(&mut env, 0.0, 0.0);
        // Near the right wall (image right, see `axis_offset_is_seen_from_the_camera`): the room
        // is to the left, and the wall is nearer than on the axis.
        let right = cue_at(&mut env, 0.7, 0.0);
        assert!(right[0] < centre[0] - 0.3, "{right:?} vs {centre:?}");
        assert!(right[2] > centre[2], "{right:?} vs {centre:?}");
        let left = cue_at(&mut env, -0.7, 0.0);
        assert!(left[0] > centre[0] + 0.3, "{left:?} vs {centre:?}");
        // Near the bottom wall (image down): the room is up.
        let down = cue_at(&mut env, 0.0, 0.7);
        assert!(down[1] < centre[1] - 0.3, "{down:?} vs {centre:?}");
        assert!(down[0].abs() < right[0].abs(), "{down:?} vs {right:?}");
        // Off: the paper's state, the cue's entries are 0.
        let mut paper = env_with(|_| {});
        paper.reset(3);
        assert_eq!(&paper.observation().target[4..], &[0.0; 3]);
    }

    #[test]
    fn same_seed_same_actions_same_steps() {
        let run = |seed: u64| {
            let mut env = env_with(|_| {});
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let mut out = vec![digest(env.reset(seed))];
            let mut infos = Vec::new();
            for i in 0..300 {
                let a = mixed_actions(&env, i, &mut rng);
                let s = env.step(&a, i % 50 < 5).unwrap();
                out.push(digest(&s.obs));
                infos.push((s.info, s.reward, s.terminated, s.truncated));
                if s.episode.is_some() {
                    break;
                }
            }
            (out, infos)
        };
        let a = run(11);
        let b = run(11);
        assert_eq!(a, b);
        assert!(a.1.len() >= 100);
        let c = run(12);
        assert_ne!(a.0[0], c.0[0], "another seed starts elsewhere");
    }

    #[test]
    fn config_round_trips_through_toml_with_defaults() {
        let mut cfg = EnvConfig {
            colon: ColonSpec::Bundled {
                name: "gca20".into(),
                insufflation: InsufflationConfig {
                    min_radius_m: 0.014,
                    ..InsufflationConfig::default()
                },
            },
            ..EnvConfig::default()
        };
        cfg.reward.perforation_force_n = Some(0.9);
        let text = toml::to_string(&cfg).unwrap();
        let back: EnvConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, cfg);
        // Partial files keep the documented defaults elsewhere.
        let part: EnvConfig =
            toml::from_str("[colon]\nkind = \"preset\"\nid = 3\n[safety]\nenabled = false\n")
                .unwrap();
        assert_eq!(part.colon, ColonSpec::Preset { id: 3 });
        assert!(!part.safety.enabled);
        assert_eq!(part.physics, PhysicsConfig::default());
        assert_eq!(part.endoscope.step_length_m(), 0.001);
    }

    #[test]
    fn an_episode_depends_only_on_its_seed_and_actions() {
        // Wall contact and bends, so that rapier's contact caches and the safety buffers are used.
        let script = |env: &mut Env, seed: u64| {
            env.reset(seed);
            let mut out = Vec::new();
            for i in 0..120 {
                let a = match i % 40 {
                    0..=24 => Action::translate([1.0, 0.3, 0.2]),
                    25..=29 => Action::bend(BEND_RIGHT),
                    _ => Action::translate([-1.0, 0.0, 0.5]),
                };
                let s = env.step(&a, false).unwrap();
                out.push((s.info, s.reward));
            }
            out
        };
        let mut fresh = env_with(|_| {});
        let reference = script(&mut fresh, 21);
        assert!(reference.iter().any(|(i, _)| i.in_contact));
        let mut used = env_with(|_| {});
        script(&mut used, 5);
        assert_eq!(script(&mut used, 21), reference);
    }

    #[test]
    fn bad_actions_are_errors_and_counted() {
        let mut env = env_with(|_| {});
        assert!(matches!(
            env.step(&Action::IDLE, false),
            Err(EnvError::NeedsReset)
        ));
        env.reset(0);
        let bad = Action {
            translation: [0.0, 2.0, 0.0],
            bend: BEND_NONE,
        };
        assert!(matches!(env.step(&bad, false), Err(EnvError::Action(_))));
        assert!(matches!(
            env.step(&Action::bend(9), false),
            Err(EnvError::Action(_))
        ));
        assert_eq!(env.rejected_actions(), 2);
        // The env did not move.
        assert_eq!(env.privileged().steps, 0);
        assert!(env.step(&Action::IDLE, false).is_ok());
    }

    #[test]
    fn observation_buffers_are_reused() {
        let mut env = env_with(|_| {});
        env.reset(3);
        let mut ptrs = std::collections::BTreeSet::new();
        for _ in 0..20 {
            let s = env
                .step(&Action::translate([0.0, 0.0, 1.0]), false)
                .unwrap();
            assert_eq!(s.obs.rgb.len(), 128 * 128 * 3);
            assert_eq!(s.obs.depth_m.len(), 128 * 128);
            ptrs.insert(s.obs.rgb.as_ptr() as usize);
        }
        // The frame and the observation swap two buffers: no new allocation per step.
        assert!(ptrs.len() <= 2, "{ptrs:?}");
    }

    #[test]
    fn one_millimetre_per_unit_step_and_mode_exclusivity_in_the_env() {
        let mut env = env_with(|c| c.start.max_tilt_rad = 0.0);
        env.reset(0);
        let p0 = env.endoscope().tip;
        let v0 = env.endoscope().view_dir();
        let s = env
            .step(&Action::translate([0.0, 0.0, 1.0]), false)
            .unwrap();
        assert_eq!(s.info.motion_fraction, 1.0);
        let p1 = env.endoscope().tip;
        assert!(((p1 - p0) - v0 * 0.001).norm() < 1e-12);
        let both = Action {
            translation: [0.0, 0.0, 1.0],
            bend: BEND_RIGHT,
        };
        env.step(&both, false).unwrap();
        let p2 = env.endoscope().tip;
        // Only the bend sweep moved the tip (backwards along the old view, sideways).
        assert!((p2 - p1).dot(&v0) < 0.0);
        assert!((env.endoscope().theta_rad[1] - 5f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn the_wall_stops_the_tip_and_collisions_are_onsets() {
        let mut env = env_with(|c| c.start.max_tilt_rad = 0.0);
        env.reset(0);
        let max_pen = env.config().physics.max_penetration_m;
        let k = env.config().physics.stiffness_n_per_m;
        let mut onsets = 0;
        let mut cut = false;
        for _ in 0..60 {
            let s = env
                .step(&Action::translate([1.0, 0.0, 0.0]), false)
                .unwrap();
            onsets += u32::from(s.info.collision);
            cut |= s.info.motion_fraction < 1.0;
            assert!(
                s.info.contact_force_n <= k * max_pen * 1.01 + 1e-9,
                "{:?}",
                s.info
            );
            assert!(s.info.clearance_m > -max_pen - 1e-4, "{:?}", s.info);
        }
        let s = env.last_step();
        assert!(s.info.in_contact && cut);
        assert_eq!(onsets, 1, "pressing on counts one collision");
        assert!(s.info.contact_force_n > 0.5 * k * max_pen);
        // Back off and press again: a second collision.
        for _ in 0..10 {
            env.step(&Action::translate([-1.0, 0.0, 0.0]), false)
                .unwrap();
        }
        assert!(!env.last_step().info.in_contact);
        for _ in 0..15 {
            env.step(&Action::translate([1.0, 0.0, 0.0]), false)
                .unwrap();
        }
        let m = env.episode_metrics();
        assert_eq!(m.total.collisions, 2);
        assert!(m.total.violations > 20);
    }

    #[test]
    fn returning_to_the_start_is_penalised_unless_human() {
        for human in [false, true] {
            let mut env = env_with(|c| {
                c.start.max_tilt_rad = 0.0;
                c.start.max_offset_m = 0.0;
            });
            env.reset(0);
            for _ in 0..35 {
                env.step(&Action::translate([0.0, 0.0, 1.0]), false)
                    .unwrap();
            }
            let mut ended = None;
            for _ in 0..60 {
                let s = env
                    .step(&Action::translate([0.0, 0.0, -1.0]), human)
                    .unwrap();
                if s.terminated {
                    ended = Some((s.info.base_reward, s.info.outcome));
                    break;
                }
            }
            if human {
                assert_eq!(ended, None);
                // The backstop holds the tip inside.
                let s0 = env.start_s_m;
                assert!(env.privileged().s_m >= s0 - env.config().start.backstop_m - 1e-3);
            } else {
                let (r, o) = ended.unwrap();
                assert_eq!(o, Outcome::ReturnedToStart);
                assert!(r < -9.0 && r > -11.5, "{r}");
                assert!(!env.is_running());
                assert!(env.last_step().episode.is_some());
                assert!(matches!(
                    env.step(&Action::IDLE, false),
                    Err(EnvError::NeedsReset)
                ));
            }
        }
    }

    #[test]
    fn time_limit_truncates() {
        let mut env = env_with(|c| c.reward.max_episode_steps = 7);
        env.reset(0);
        for i in 1..=7 {
            let s = env.step(&Action::IDLE, false).unwrap();
            assert_eq!(s.truncated, i == 7);
            assert!(!s.terminated);
        }
        let m = env.last_step().episode.unwrap();
        assert_eq!(m.length_steps, 7);
        assert!(!m.success);
    }

    #[test]
    fn the_reward_is_eq1_plus_progress_on_new_arc_length_only() {
        let mut env = env_with(|c| {
            c.start.max_tilt_rad = 0.0;
            c.start.max_offset_m = 0.0;
        });
        env.reset(0);
        let span = env.colon().length_m() - env.start_s_m;
        let fwd = Action::translate([0.0, 0.0, 1.0]);
        let back = Action::translate([0.0, 0.0, -1.0]);
        let mut max_s = env.start_s_m;
        let mut check = |env: &mut Env, a: &Action| -> f32 {
            let (r, i) = {
                let s = env.step(a, false).unwrap();
                (s.reward, s.info)
            };
            let eq1 = reward::target_reward(i.target_visible, i.target_px, &env.cfg.reward);
            assert_eq!(i.base_reward, eq1);
            assert_eq!(
                r,
                i.base_reward + i.progress_reward + i.wall_reward + i.centring_reward
            );
            let expect = 600.0 * (i.s_m.max(max_s) - max_s) / span;
            assert!((f64::from(i.progress_reward) - expect).abs() < 1e-6);
            max_s = max_s.max(i.s_m);
            i.progress_reward
        };
        // On the straight start, 1 mm forward is 1 mm of arc length: 600 * 0.001 / span.
        let first = check(&mut env, &fwd);
        assert!((f64::from(first) - 0.6 / span).abs() < 1e-4, "{first}");
        for _ in 0..4 {
            assert!(check(&mut env, &fwd) > 0.3);
        }
        // Back and forth over reached ground pays nothing.
        for _ in 0..3 {
            assert_eq!(check(&mut env, &back), 0.0);
        }
        for _ in 0..3 {
            assert!(check(&mut env, &fwd) < 1e-5);
        }
        // New ground pays again.
        assert!(check(&mut env, &fwd) > 0.3);
        // `reward.paper`: the paper's eq. 1 exactly, whatever the added terms' weights.
        let mut paper = env_with(|c| c.reward.paper = true);
        paper.reset(0);
        for _ in 0..5 {
            let (r, i) = {
                let s = paper.step(&fwd, false).unwrap();
                (s.reward, s.info)
            };
            let eq1 = reward::target_reward(i.target_visible, i.target_px, &paper.cfg.reward);
            assert_eq!(
                (r, i.progress_reward, i.wall_reward, i.centring_reward),
                (eq1, 0.0, 0.0, 0.0)
            );
        }
    }

    #[test]
    fn the_wall_term_charges_exactly_the_steps_closer_than_the_safety_distance() {
        // Slide sideways into the wall and back: every step's wall term is -min(2, (d - c) / d)
        // exactly when its clearance c is below d = min(5 mm, half the on-axis clearance) (the
        // graded default), and the total reward is the sum of the parts.
        let mut env = env_with(|c| c.start.max_tilt_rad = 0.0);
        env.reset(0);
        let (mut near, mut far) = (0, 0);
        for i in 0..60 {
            let x = if i < 30 { 1.0 } else { -1.0 };
            let s = env.step(&Action::translate([x, 0.0, 0.2]), false).unwrap();
            let (info, total) = (s.info, s.reward);
            let d = reward::effective_wall_distance_m(
                0.005,
                0.5,
                env.colon().radius_at(info.s_m),
                env.config().physics.tip_radius_m,
            );
            let want = if info.clearance_m < d {
                -((d - info.clearance_m) / d).min(2.0) as f32
            } else {
                0.0
            };
            assert!(
                (info.wall_reward - want).abs() < 1e-6,
                "step {i}: clearance {} wall {} want {want}",
                info.clearance_m,
                info.wall_reward
            );
            assert_eq!(
                total,
                info.base_reward + info.progress_reward + info.wall_reward + info.centring_reward
            );
            if want < 0.0 {
                near += 1;
            } else {
                far += 1;
            }
        }
        assert!(
            near > 5 && far > 5,
            "the test must see both: {near} near, {far} far"
        );
    }

    #[test]
    fn a_move_into_the_wall_slides_along_it() {
        // Diagonally into the wall and forward: once the wall is reached, the move that is cut
        // short goes on along the wall (the forward part) with sliding, and stops dead without.
        let run = |slide: bool| {
            let mut env = env_with(|c| {
                c.start.max_tilt_rad = 0.0;
                c.physics.slide_along_wall = slide;
                c.reward.stall_steps = None;
            });
            env.reset(0);
            let mut s = 0.0;
            let mut cut = 0;
            for _ in 0..80 {
                let info = env
                    .step(&Action::translate([1.0, 0.0, 0.5]), false)
                    .unwrap()
                    .info;
                s = info.s_m;
                if info.motion_fraction < 1.0 {
                    cut += 1;
                }
            }
            (s, cut)
        };
        let (s_slide, cut_slide) = run(true);
        let (s_stop, cut_stop) = run(false);
        assert!(cut_slide > 10 && cut_stop > 10, "both reach the wall");
        assert!(
            s_slide > s_stop + 0.003,
            "sliding advances: {s_slide} m against {s_stop} m"
        );
    }

    #[test]
    fn the_freeze_lets_the_tip_back_off() {
        let mut env = env_with(|c| c.start.max_tilt_rad = 0.0);
        env.reset(0);
        for _ in 0..40 {
            env.step(&Action::translate([0.0, 0.0, 1.0]), false)
                .unwrap();
        }
        look_at_wall(&mut env);
        let v = env.endoscope().view_dir();
        let before = env.endoscope().tip;
        let info = env
            .step(&Action::translate([0.0, 0.0, -1.0]), false)
            .unwrap()
            .info;
        assert_eq!(info.safety_mode, SafetyMode::Frozen);
        assert_eq!(info.executed.translation, [0.0, 0.0, -1.0]);
        let moved = env.endoscope().tip - before;
        assert!(moved.dot(&v) < -0.0005, "{moved:?}");
        // The old behaviour on request.
        let mut env = env_with(|c| {
            c.start.max_tilt_rad = 0.0;
            c.safety.freeze = crate::safety::FreezeMode::All;
        });
        env.reset(0);
        look_at_wall(&mut env);
        let before = env.endoscope().tip;
        let info = env
            .step(&Action::translate([0.0, 0.0, -1.0]), false)
            .unwrap()
            .info;
        assert_eq!(info.executed.translation, [0.0; 3]);
        assert_eq!(env.endoscope().tip, before);
    }

    fn family_cfg(seed: u64, complexity: FamilyComplexity) -> EnvConfig {
        EnvConfig {
            colon: ColonSpec::Family { seed, complexity },
            ..EnvConfig::default()
        }
    }

    /// 150 steps of the expert mixed with arbitrary actions (wall contacts and bends), as
    /// digests of every observation and the step infos.
    fn family_script(env: &mut Env, seed: u64) -> (Vec<u64>, Vec<(StepInfo, f32)>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xABC);
        let mut digests = vec![digest(env.reset(seed))];
        let mut infos = Vec::new();
        for i in 0..150 {
            let a = mixed_actions(env, i, &mut rng);
            let s = env.step(&a, false).unwrap();
            digests.push(digest(&s.obs));
            infos.push((s.info, s.reward));
            if s.episode.is_some() {
                break;
            }
        }
        (digests, infos)
    }

    #[test]
    fn a_family_env_builds_a_new_colon_per_reset_deterministically() {
        let cfg = family_cfg(42, FamilyComplexity::Mixed);
        let mut a = Env::new(cfg.clone()).unwrap();
        a.reset(5);
        let (len5, name5) = (a.colon().length_m(), a.colon().name());
        // Timed for the report only (a texture variant's first use adds its generation).
        let t = std::time::Instant::now();
        a.reset(6);
        let rebuild_ms = t.elapsed().as_secs_f64() * 1e3;
        assert_ne!(
            a.colon().length_m(),
            len5,
            "another reset seed, another colon"
        );
        let (m5, _) = Colon::family(42, 5, FamilyComplexity::Mixed).unwrap();
        assert_eq!(name5, m5.name());
        assert!(!name5.starts_with("preset"));
        // Same family seed and reset seed: bit-identical episodes, whatever came before.
        let reference = family_script(&mut a, 5);
        let mut b = Env::new(cfg).unwrap();
        family_script(&mut b, 9);
        let again = family_script(&mut b, 5);
        assert_eq!(again, reference);
        assert!(reference.1.len() > 100);
        // A reset with the seed already held keeps the colon.
        let held = Arc::clone(b.colon_arc());
        b.reset(5);
        assert!(Arc::ptr_eq(&held, b.colon_arc()));
        assert_eq!(b.colon_build_failures(), 0);
        // Another family seed gives other colons.
        let mut c = Env::new(family_cfg(43, FamilyComplexity::Mixed)).unwrap();
        c.reset(5);
        assert_ne!(c.colon().length_m(), len5);
        eprintln!("family colon rebuild (colon + wall + rapier world + reset): {rebuild_ms:.1} ms");
    }

    #[test]
    fn a_reset_after_a_family_episode_keeps_nothing_of_the_old_colon() {
        // An episode that ends lost and retracting on one colon, then the next colon: the
        // renderer's ring hint, the projection hints and the safety buffers start afresh.
        let cfg = family_cfg(7, FamilyComplexity::Complex);
        let mut used = Env::new(cfg.clone()).unwrap();
        used.reset(1);
        for _ in 0..60 {
            used.step(&Action::translate([0.0, 0.0, 1.0]), false)
                .unwrap();
        }
        look_at_wall(&mut used);
        for _ in 0..55 {
            used.step(&Action::IDLE, false).unwrap();
        }
        assert_eq!(used.last_step().info.safety_mode, SafetyMode::Retracting);
        let mut fresh = Env::new(cfg).unwrap();
        assert_eq!(family_script(&mut used, 2), family_script(&mut fresh, 2));
        // And the family colons' config round-trips.
        let text = toml::to_string(&family_cfg(7, FamilyComplexity::Complex)).unwrap();
        let back: EnvConfig = toml::from_str(&text).unwrap();
        assert_eq!(back.colon, family_cfg(7, FamilyComplexity::Complex).colon);
        let part: EnvConfig =
            toml::from_str("[colon]\nkind = \"family\"\nseed = 3\ncomplexity = \"mixed\"\n")
                .unwrap();
        assert_eq!(part.colon, family_cfg(3, FamilyComplexity::Mixed).colon);
    }

    /// Turns the camera to the wall until the target is lost; returns the bends used.
    fn look_at_wall(env: &mut Env) -> usize {
        for i in 0..18 {
            if !env.target().visible {
                return i;
            }
            env.step(&Action::bend(BEND_RIGHT), false).unwrap();
        }
        assert!(
            !env.target().visible,
            "the wall at 90° should hide the lumen"
        );
        18
    }

    #[test]
    fn safety_override_freezes_then_retracts_after_five_seconds() {
        // A safe zone that is never reached, to see the retraction itself.
        let mut env = env_with(|c| c.safety.safe_clearance_m = 1.0);
        env.reset(0);
        for _ in 0..40 {
            env.step(&Action::translate([0.0, 0.0, 1.0]), false)
                .unwrap();
        }
        look_at_wall(&mut env);
        let push = Action::translate([0.0, 0.0, 1.0]);
        for i in 1..=49 {
            let before = env.endoscope().tip;
            let info = env.step(&push, false).unwrap().info;
            assert_eq!(info.safety_mode, SafetyMode::Frozen, "lost step {i}");
            assert_eq!(info.executed.translation, [0.0; 3]);
            assert_eq!(env.endoscope().tip, before);
            assert!((info.safety_timer_s - 0.1 * i as f64).abs() < 1e-9);
        }
        let before = env.endoscope().tip;
        let info = env.step(&push, false).unwrap().info;
        assert_eq!(info.safety_mode, SafetyMode::Retracting);
        let v = info.executed.translation;
        let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        assert!(
            (speed - 0.05).abs() < 1e-4,
            "0.5 mm/s = 0.05 action units: {v:?}"
        );
        let moved = (env.endoscope().tip - before).norm();
        assert!((moved - 0.00005).abs() < 1e-7, "{moved}");
    }

    #[test]
    fn safety_override_holds_in_the_safe_zone() {
        let mut env = env_with(|c| c.safety.safe_clearance_m = 0.0);
        env.reset(0);
        look_at_wall(&mut env);
        for _ in 0..49 {
            env.step(&Action::translate([0.0, 0.0, 1.0]), false)
                .unwrap();
        }
        let s = env
            .step(&Action::translate([0.0, 0.0, 1.0]), false)
            .unwrap();
        assert_eq!(s.info.safety_mode, SafetyMode::Hold);
        assert_eq!(s.info.executed.translation, [0.0; 3]);
    }
}
