//! `hippo-sim`: a thin shell over the library (render frames, run the expert, benchmark).

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use hippo_config::RunFileArgs;
use hippo_sim::colon::{Colon, FamilyComplexity, TEXTURE_VARIANTS, colon_names, texture_variant};
use hippo_sim::endoscope::Action;
use hippo_sim::env::{ColonSpec, Env, EnvConfig, Step};
use hippo_sim::expert::{Expert, ExpertConfig, run_episode};
use hippo_sim::metrics::EpisodeMetrics;
use hippo_sim::percentile::percentile;
use hippo_sim::physics::{Physics, Wall};
use hippo_sim::render::{Frame, Renderer};
use hippo_sim::segment_table::segment_table;
use hippo_sim::supervisor::SupervisorConfig;
use hippo_sim::vecenv::VecEnv;
use nalgebra::{Isometry3, Point3};

#[derive(Parser, Debug)]
#[command(name = "hippo-sim", about = "HI-PPO colon simulator")]
struct Cli {
    /// The run file: `[sim]` and `[supervisor.expert]` are read (defaults otherwise; `--colon`
    /// overrides `sim.colon`).
    #[command(flatten)]
    file: RunFileArgs,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Writes PNG frames (RGB and depth, target marked) along the expert's path.
    Render {
        /// Colon name: 1, 2, 3 or a bundled real colon (`hippo-sim colons`; default: the
        /// config's, preset 1 without a config).
        #[arg(long)]
        colon: Option<String>,
        /// Output folder.
        #[arg(long, default_value = "frames")]
        out: PathBuf,
        /// Number of frames.
        #[arg(long, default_value_t = 8)]
        frames: usize,
        /// Expert steps between frames.
        #[arg(long, default_value_t = 150)]
        every: usize,
        /// Reset seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Runs the scripted expert and prints a per-segment table.
    Expert {
        /// Colon name: 1, 2, 3 or a bundled real colon (`hippo-sim colons`; default: the
        /// config's, preset 1 without a config).
        #[arg(long)]
        colon: Option<String>,
        /// Reset seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Write the trajectory (one row per step) as CSV here.
        #[arg(long)]
        csv: Option<PathBuf>,
    },
    /// Measures env steps per second; the last stdout line is one JSON object.
    Bench {
        /// Colon name: 1, 2, 3 or a bundled real colon (`hippo-sim colons`; default: the
        /// config's, preset 1 without a config).
        #[arg(long)]
        colon: Option<String>,
        /// Single-thread env steps to time.
        #[arg(long, default_value_t = 3000)]
        steps: usize,
        /// Steps per env in the VecEnv run.
        #[arg(long, default_value_t = 1000)]
        vec_steps: usize,
        /// Envs in the VecEnv run (default: 2 per rayon thread).
        #[arg(long)]
        envs: Option<usize>,
        /// Also time this many resets of a `Family` env (a new colon, wall and rapier world per
        /// reset; texture variants generated beforehand). 0: skip.
        #[arg(long, default_value_t = 0)]
        family_resets: usize,
    },
    /// Lists every colon name `--colon` takes, one per line, the name first.
    Colons {
        /// Also build each real colon and print its insufflation report (slower).
        #[arg(long)]
        report: bool,
    },
}

fn colon_spec(name: &str) -> Result<ColonSpec> {
    ColonSpec::from_name(name).with_context(|| format!("--colon {name}"))
}

/// What the subcommands read from the run file.
struct Loaded {
    env: EnvConfig,
    expert: ExpertConfig,
}

fn load_config(file: &RunFileArgs, colon: &Option<String>) -> Result<Loaded> {
    let file = file.load()?;
    let mut env: EnvConfig = file.section("sim")?;
    let supervisor: SupervisorConfig = file.section("supervisor")?;
    if let Some(c) = colon {
        env.colon = colon_spec(c)?;
    }
    env.validate()?;
    supervisor.validate()?;
    Ok(Loaded {
        env,
        expert: supervisor.expert,
    })
}

fn main() -> Result<()> {
    hippo_config::init_logging("warn");
    let cli = Cli::parse();
    match &cli.cmd {
        Cmd::Render {
            colon,
            out,
            frames,
            every,
            seed,
        } => render(&load_config(&cli.file, colon)?, out, *frames, *every, *seed),
        Cmd::Expert { colon, seed, csv } => expert(&load_config(&cli.file, colon)?, *seed, csv),
        Cmd::Colons { report } => colons(*report, &load_config(&cli.file, &None)?.env),
        Cmd::Bench {
            colon,
            steps,
            vec_steps,
            envs,
            family_resets,
        } => {
            let cfg = load_config(&cli.file, colon)?;
            let family = family_bench(&cfg.env, *family_resets)?;
            bench(cfg, *steps, *vec_steps, *envs, family)
        }
    }
}

fn render(cfg: &Loaded, out: &PathBuf, frames: usize, every: usize, seed: u64) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut env = Env::new(cfg.env.clone())?;
    let expert = Expert::new(cfg.expert.clone());
    env.reset(seed);
    let mut written = 0;
    let mut step = 0usize;
    while written < frames {
        if step.is_multiple_of(every.max(1)) {
            let obs = env.observation();
            let frame = Frame {
                rgb: obs.rgb.clone(),
                depth_m: obs.depth_m.clone(),
            };
            let target = *env.target();
            let base = out.join(format!("frame{written:03}"));
            hippo_sim::render::png::write_frame_pngs(&frame, &target, &base)
                .with_context(|| format!("writing {}", base.display()))?;
            println!(
                "{}: s = {:.0} mm, L = {}, p = ({:.1}, {:.1}) px",
                base.display(),
                env.privileged().s_m * 1e3,
                u8::from(target.visible),
                target.p_px[0],
                target.p_px[1]
            );
            written += 1;
        }
        let a = expert.act(&env.privileged());
        let s = env.step(&a, false)?;
        step += 1;
        if s.episode.is_some() {
            break;
        }
    }
    Ok(())
}

fn expert(cfg: &Loaded, seed: u64, csv: &Option<PathBuf>) -> Result<()> {
    let mut env = Env::new(cfg.env.clone())?;
    let name = env.colon().name();
    let length = env.colon().length_m();
    let mut writer = match csv {
        Some(p) => {
            let f =
                std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?;
            let mut w = std::io::BufWriter::new(f);
            writeln!(w, "{}", CSV_HEADER)?;
            Some(w)
        }
        None => None,
    };
    let mut rows = Ok(());
    let expert = Expert::new(cfg.expert.clone());
    let t0 = Instant::now();
    let m = run_episode(&mut env, &expert, seed, |s| {
        if let Some(w) = writer.as_mut()
            && rows.is_ok()
        {
            rows = write_row(w, s);
        }
    })?;
    rows?;
    if let Some(mut w) = writer {
        w.flush()?;
    }
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "colon {name}: length {:.0} mm, outcome {:?}, {} steps ({:.1} s simulated, {:.2} s wall)",
        length * 1e3,
        env.last_step().info.outcome,
        m.length_steps,
        f64::from(m.length_steps) * env.config().endoscope.dt_s,
        secs
    );
    print_table(&m);
    if let Some(r) = env.colon().insufflation() {
        print_insufflation(r, env.config().physics.tip_radius_m);
    }
    Ok(())
}

fn print_insufflation(r: &hippo_sim::colon::InsufflationReport, tip_radius_m: f64) {
    println!("{}", r.describe(tip_radius_m));
}

fn colons(report: bool, cfg: &EnvConfig) -> Result<()> {
    for (name, about) in colon_names() {
        println!("{name}\t{about}");
        if report
            && ColonSpec::from_name(&name).is_ok_and(|s| !matches!(s, ColonSpec::Preset { .. }))
        {
            let c = Colon::named(&name, &Default::default())
                .with_context(|| format!("colon {name}"))?;
            if let Some(r) = c.insufflation() {
                print_insufflation(r, cfg.physics.tip_radius_m);
                println!(
                    "length {:.0} mm, built in {:.2} s",
                    c.length_m() * 1e3,
                    r.build_s
                );
            }
        }
    }
    Ok(())
}

const CSV_HEADER: &str = "step,x_m,y_m,z_m,s_m,segment,axis_distance_m,clearance_m,contact_force_n,in_contact,collision,violation,target_visible,target_x_px,target_y_px,reward,safety_mode,vx,vy,vz,bend,motion_fraction,jerk_m_per_s3";

fn write_row(w: &mut impl Write, s: &Step) -> Result<()> {
    let i = &s.info;
    let a = i.executed;
    writeln!(
        w,
        "{},{:.6},{:.6},{:.6},{:.6},{},{:.6},{:.6},{:.4},{},{},{},{},{:.2},{:.2},{:.4},{:?},{:.4},{:.4},{:.4},{},{:.4},{:.4}",
        i.step,
        i.tip_m[0],
        i.tip_m[1],
        i.tip_m[2],
        i.s_m,
        i.segment.name(),
        i.axis_distance_m,
        i.clearance_m,
        i.contact_force_n,
        u8::from(i.in_contact),
        u8::from(i.collision),
        u8::from(i.violation),
        u8::from(i.target_visible),
        i.target_px[0],
        i.target_px[1],
        s.reward,
        i.safety_mode,
        a.translation[0],
        a.translation[1],
        a.translation[2],
        a.bend,
        i.motion_fraction,
        i.jerk_m_per_s3
    )?;
    Ok(())
}

fn print_table(m: &EpisodeMetrics) {
    print!("{}", segment_table(&[m]));
    println!(
        "success {}, progress {:.3}, episode length {} steps",
        m.success, m.progress, m.length_steps
    );
}

/// Times `resets` family resets and their parts (colon, wall); `None` when `resets` is 0.
fn family_bench(cfg: &EnvConfig, resets: usize) -> Result<Option<serde_json::Value>> {
    if resets == 0 {
        return Ok(None);
    }
    for k in 0..TEXTURE_VARIANTS {
        std::hint::black_box(texture_variant(k));
    }
    let mut fam = cfg.clone();
    fam.colon = ColonSpec::Family {
        seed: 1,
        complexity: FamilyComplexity::Mixed,
    };
    let mut env = Env::new(fam)?;
    let (mut reset_ms, mut colon_ms, mut wall_ms) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 1..=resets as u64 {
        let t = Instant::now();
        env.reset(seed);
        reset_ms.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        let (colon, _) = Colon::family(1, seed, FamilyComplexity::Mixed)?;
        colon_ms.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        std::hint::black_box(Wall::from_colon(&colon)?);
        wall_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    println!(
        "family reset: {:.1} ms p50 (colon {:.1} ms, wall {:.1} ms)",
        percentile(&mut reset_ms.clone(), 0.5),
        percentile(&mut colon_ms.clone(), 0.5),
        percentile(&mut wall_ms.clone(), 0.5)
    );
    Ok(Some(serde_json::json!({
        "family_resets": resets,
        "family_reset_ms_p50": percentile(&mut reset_ms, 0.5),
        "family_reset_ms_max": percentile(&mut reset_ms, 1.0),
        "family_colon_ms_p50": percentile(&mut colon_ms, 0.5),
        "family_wall_ms_p50": percentile(&mut wall_ms, 0.5),
    })))
}

fn bench(
    Loaded { env: cfg, expert }: Loaded,
    steps: usize,
    vec_steps: usize,
    envs: Option<usize>,
    family: Option<serde_json::Value>,
) -> Result<()> {
    if steps == 0 {
        bail!("--steps must be positive");
    }
    let expert = Expert::new(expert);
    // Single thread: the expert drives, only `env.step` is timed.
    let mut env = Env::new(cfg.clone())?;
    let colon_name = env.colon().name();
    let mut seed = 0;
    env.reset(seed);
    let mut step_us = Vec::with_capacity(steps);
    let mut poses: Vec<Isometry3<f64>> = Vec::with_capacity(steps);
    let mut total = 0.0;
    for _ in 0..steps {
        let a = expert.act(&env.privileged());
        poses.push(env.endoscope().camera_pose());
        let t = Instant::now();
        let done = env.step(&a, false)?.episode.is_some();
        let dt = t.elapsed().as_secs_f64();
        total += dt;
        step_us.push(dt * 1e6);
        if done {
            seed += 1;
            env.reset(seed);
        }
    }
    let single = steps as f64 / total;
    // Rendering alone, on the same poses.
    let mut renderer = Renderer::new(&cfg.camera);
    let mut frame = Frame::new();
    // Each frame's time (ms), and the rasterizer's work summed over the frames: says whether
    // triangles or pixels cost the time.
    let mut time_renders = |renderer: &mut Renderer| {
        let mut ms = Vec::with_capacity(poses.len());
        let mut work = [0u64; 4];
        for pose in &poses {
            let t = Instant::now();
            renderer.render(env.colon(), pose, &mut frame);
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            let st = renderer.last_stats();
            for (w, x) in work
                .iter_mut()
                .zip([st.triangles, st.rasterized, st.pixels, st.rows])
            {
                *w += x as u64;
            }
        }
        (ms, work)
    };
    let (mut render_ms, work) = time_renders(&mut renderer);
    let kernel = renderer.kernel_name();
    // The same frames with the portable kernels, for the vector kernels' gain.
    renderer.set_vector_kernels(false);
    let (mut render_scalar_ms, _) = time_renders(&mut renderer);
    let per_frame = |w: u64| w as f64 / poses.len().max(1) as f64;
    // Physics alone (clamp query + placement with rapier contacts), on the same tips; the far
    // wall distance without a hint here, so this is an upper bound.
    let mut physics = Physics::new(Wall::from_colon(env.colon())?, cfg.physics.clone());
    let mut physics_us = Vec::with_capacity(poses.len());
    for pose in &poses {
        let p = Point3::from(pose.translation.vector);
        let t = Instant::now();
        let pen = physics.penetration_m(&p);
        let colon = env.colon();
        let c = physics.place(&p, || colon.wall_distance_m(&p, None));
        physics_us.push(t.elapsed().as_secs_f64() * 1e6);
        std::hint::black_box((pen, c));
    }
    // The same with the tip pressed 2 mm into the wall beside each of those tips (rapier runs).
    let tip_r = cfg.physics.tip_radius_m;
    let mut contact_us = Vec::with_capacity(poses.len());
    let mut touching = 0usize;
    for pose in &poses {
        let p = Point3::from(pose.translation.vector);
        let colon = env.colon();
        let c = colon.sample_at(colon.project(&p, None).s_m);
        let radial = p - c.position;
        let u = if radial.norm() > 1e-6 {
            radial.normalize()
        } else {
            c.normal
        };
        let q = c.position + u * (c.radius_m - tip_r + 0.002);
        let t = Instant::now();
        let pen = physics.penetration_m(&q);
        let hit = physics.place(&q, || colon.wall_distance_m(&q, None));
        contact_us.push(t.elapsed().as_secs_f64() * 1e6);
        touching += usize::from(hit.in_contact);
        std::hint::black_box(pen);
    }
    // VecEnv over all rayon threads.
    let threads = rayon::current_num_threads();
    let n = envs.unwrap_or(2 * threads).max(1);
    let mut vec = VecEnv::new(cfg, n)?;
    let seeds: Vec<u64> = (0..n as u64).collect();
    vec.reset(&seeds)?;
    let mut actions = vec![Action::IDLE; n];
    let human = vec![false; n];
    let mut vec_time = 0.0;
    let mut next_seed = n as u64;
    for _ in 0..vec_steps {
        for (i, a) in actions.iter_mut().enumerate() {
            *a = expert.act(&vec.envs()[i].privileged());
        }
        let t = Instant::now();
        vec.step(&actions, &human)?;
        vec_time += t.elapsed().as_secs_f64();
        for i in 0..n {
            if let Some(e) = vec.env_mut(i)
                && !e.is_running()
            {
                e.reset(next_seed);
                next_seed += 1;
            }
        }
    }
    let vec_rate = (n * vec_steps) as f64 / vec_time.max(1e-9);
    let mut json = serde_json::json!({
        "colon": colon_name,
        "env_steps_per_s_per_core": single,
        "step_us_p50": percentile(&mut step_us, 0.5),
        "step_us_p99": percentile(&mut step_us, 0.99),
        "render_ms_p50": percentile(&mut render_ms, 0.5),
        "render_ms_p99": percentile(&mut render_ms, 0.99),
        "render_kernel": kernel,
        "render_scalar_ms_p50": percentile(&mut render_scalar_ms, 0.5),
        "render_triangles_per_frame": per_frame(work[0]),
        "render_rasterized_per_frame": per_frame(work[1]),
        "render_pixels_per_frame": per_frame(work[2]),
        "render_rows_per_frame": per_frame(work[3]),
        "physics_us_p50": percentile(&mut physics_us, 0.5),
        "physics_us_p99": percentile(&mut physics_us, 0.99),
        "physics_contact_us_p50": percentile(&mut contact_us, 0.5),
        "physics_contact_fraction": touching as f64 / poses.len().max(1) as f64,
        "vecenv_steps_per_s": vec_rate,
        "vecenv_envs": n,
        "threads": threads,
        "steps": steps,
    });
    if let (Some(serde_json::Value::Object(f)), Some(obj)) = (family, json.as_object_mut()) {
        obj.extend(f);
    }
    println!(
        "single thread: {single:.0} env steps/s; vecenv ({n} envs, {threads} threads): {vec_rate:.0} steps/s"
    );
    println!("{json}");
    Ok(())
}
