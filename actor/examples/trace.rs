//! Prints one deterministic (or sampled) evaluation episode step by step: where a policy gets
//! stuck, and what it does there. `cargo run --release -p hippo-actor --example trace --
//! CHECKPOINT COLON [sampled]`.

use anyhow::{Context, Result};
use hippo_learner::model::drive::DriveState;
use hippo_learner::model::policy::{ObsBatch, Policy};
use hippo_sim::endoscope::Action;
use hippo_sim::env::{ColonSpec, Env, EnvConfig};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let ckpt = args.get(1).context("checkpoint path")?;
    let colon: u8 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let sampled = args.get(3).is_some_and(|s| s == "sampled");
    let bytes = hippo_actor::files::checkpoint_weights(std::path::Path::new(ckpt))?;
    let mut policy = Policy::from_weights(&bytes, tch::Device::Cpu, 7)?;
    let cfg = EnvConfig {
        colon: ColonSpec::Preset { id: colon },
        ..EnvConfig::default()
    };
    let mut env = Env::new(cfg)?;
    env.reset(12345);
    let mut drive = [DriveState::default()];
    for t in 0..6000 {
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
        if t % 20 == 0 || step.terminated || step.truncated {
            println!(
                "t {t:5} s {:6.1} mm clear {:5.1} mm frac {:.2} bend {} tr [{:5.2} {:5.2} {:5.2}] exec [{:5.2} {:5.2} {:5.2}] safety {:?} vis {} target [{:5.2} {:5.2} {:5.2}] r {:6.2} theta [{:5.1} {:5.1}] deg",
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
                step.reward,
                theta[0].to_degrees(),
                theta[1].to_degrees(),
            );
        }
        if step.terminated || step.truncated {
            println!("outcome {:?}", step.info.outcome);
            break;
        }
    }
    Ok(())
}
