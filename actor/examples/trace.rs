//! Prints one deterministic (or sampled) evaluation episode step by step: where a policy gets
//! stuck, and what it does there. `cargo run --release -p hippo-actor --example trace --
//! CHECKPOINT COLON [sampled] [cue]`.
//!
//! A scripted supervisor watches in the shadow (it never acts): the summary at the end says how
//! often, and why, it would have taken over, and where the distance violations of the Security
//! score happened (on-axis clearance = lumen radius minus tip radius: where it is under the
//! violation distance D, no driver could avoid a violation).

use anyhow::{Context, Result};
use hippo_model::DriveState;
use hippo_model::{ObsBatch, Policy};
use hippo_sim::endoscope::Action;
use hippo_sim::env::{ColonSpec, Env, EnvConfig};
use hippo_sim::supervisor::{ScriptedSupervisor, Supervisor, SupervisorConfig, SupervisorView};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let ckpt = args.get(1).context("checkpoint path")?;
    let colon: u8 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1);
    // Flags after the colon: "sampled" (sampled actions), "cue" (the wall cue on, as the run that
    // trained the checkpoint had it).
    let sampled = args.iter().skip(3).any(|s| s == "sampled");
    let cue = args.iter().skip(3).any(|s| s == "cue");
    let bytes = hippo_model::checkpoint_policy_weights(std::path::Path::new(ckpt))?;
    let mut policy = Policy::from_weights(&bytes, tch::Device::Cpu, 7)?;
    let mut cfg = EnvConfig {
        colon: ColonSpec::Preset { id: colon },
        ..EnvConfig::default()
    };
    cfg.target.wall_cue = cue;
    let mut env = Env::new(cfg)?;
    env.reset(12345);
    let mut drive = [DriveState::default()];
    let mut shadow = ScriptedSupervisor::new(SupervisorConfig {
        budget_steps: None,
        ..SupervisorConfig::default()
    });
    shadow.set_takeover_probability(0.0);
    shadow.on_reset();
    let d_m = env.config().metrics.violation_distance_m;
    // Violations where the axis itself is closer than D to the wall, and the others.
    let (mut narrow_steps, mut narrow_violations, mut wide_violations) = (0u32, 0u32, 0u32);
    for t in 0..6000 {
        let _ = shadow.intervene(&SupervisorView::of(&env));
        let obs = env.observation();
        let b = ObsBatch {
            rgb: &obs.rgb,
            target: &[obs.target],
        };
        let a = if sampled {
            policy.act(&b)?
        } else {
            policy.act_deterministic(&b, &mut drive)?
        };
        let target = obs.target;
        let action = Action {
            translation: a.action[0],
            bend: a.bend[0],
        };
        let step = env.step(&action, false)?.clone();
        let theta = env.endoscope().theta_rad;
        let i = &step.info;
        let p = env.privileged();
        let on_axis_m = p.colon.radius_at(i.s_m) - p.tip_radius_m;
        if on_axis_m < d_m {
            narrow_steps += 1;
            narrow_violations += u32::from(i.violation);
        } else {
            wide_violations += u32::from(i.violation);
        }
        if t % 20 == 0 || step.terminated || step.truncated {
            println!(
                "t {t:5} s {:6.1} mm clear {:5.1} mm frac {:.2} bend {} tr [{:5.2} {:5.2} {:5.2}] exec [{:5.2} {:5.2} {:5.2}] safety {:?} vis {} target [{:5.2} {:5.2} {:5.2}] cue [{:5.2} {:5.2} {:5.2}] r {:6.2} theta [{:5.1} {:5.1}] deg",
                i.s_m * 1e3,
                i.clearance_m * 1e3,
                i.motion_fraction,
                a.bend[0],
                a.action[0][0],
                a.action[0][1],
                a.action[0][2],
                i.executed.translation[0],
                i.executed.translation[1],
                i.executed.translation[2],
                i.safety_mode,
                i.target_visible as u8,
                target[0],
                target[1],
                target[3],
                target[4],
                target[5],
                target[6],
                step.reward,
                theta[0].to_degrees(),
                theta[1].to_degrees(),
            );
        }
        if step.terminated || step.truncated {
            println!("outcome {:?}", step.info.outcome);
            if let Some(m) = step.episode {
                let st = shadow.stats();
                println!(
                    "steps {} progress {:.3} ATE {:.2} mm S {:.3} violations {} (narrow axis {} of {} narrow steps, wide {}) collisions {} force sum {:.2} N",
                    m.length_steps,
                    m.progress,
                    m.total.ate_m * 1e3,
                    m.total.security,
                    m.total.violations,
                    narrow_violations,
                    narrow_steps,
                    wide_violations,
                    m.total.collisions,
                    m.total.force_sum_n,
                );
                println!(
                    "would intervene {} steps ({:.3}); onsets stuck {} wall {} lost {} collision {}",
                    st.would_intervene_steps,
                    st.would_intervene_steps as f64 / f64::from(m.length_steps.max(1)),
                    st.would_takeovers[0],
                    st.would_takeovers[1],
                    st.would_takeovers[2],
                    st.would_takeovers[3],
                );
                for (seg, sm) in hippo_sim::colon::Segment::ALL
                    .iter()
                    .zip(m.per_segment.iter())
                {
                    println!(
                        "  {seg:?}: steps {} ATE {:.2} mm violations {} collisions {} S {:.3}",
                        sm.steps,
                        sm.ate_m * 1e3,
                        sm.violations,
                        sm.collisions,
                        sm.security
                    );
                }
            }
            break;
        }
    }
    Ok(())
}
