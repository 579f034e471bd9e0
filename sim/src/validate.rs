//! The ranges of every `[sim]` and `[supervisor]` setting, checked before anything is built.
//!
//! Each check names its key as the run file spells it (`sim.camera.fov_rad`), so `--check`
//! refuses a bad value with the key to fix. The bounds are physical (a field of view inside
//! (0, π), a time step > 0) or structural (a takeover lasts at least one step); none is tuned.

use std::f64::consts::PI;

use hippo_config::ConfigError;
use hippo_config::check::{at_least, between, finite, non_negative, positive, within};

use crate::env::EnvConfig;
use crate::supervisor::SupervisorConfig;

type R = Result<(), ConfigError>;

impl EnvConfig {
    /// Checks every value of `[sim]`.
    pub fn validate(&self) -> R {
        let e = &self.endoscope;
        positive("sim.endoscope.speed_m_per_s", e.speed_m_per_s)?;
        positive("sim.endoscope.dt_s", e.dt_s)?;
        positive("sim.endoscope.bend_step_rad", e.bend_step_rad)?;
        within("sim.endoscope.bend_limit_rad", e.bend_limit_rad, 0.0, PI)?;
        within(
            "sim.endoscope.bend_reset_rad",
            e.bend_reset_rad,
            0.0,
            e.bend_limit_rad,
        )?;
        positive(
            "sim.endoscope.bending_section_length_m",
            e.bending_section_length_m,
        )?;

        let p = &self.physics;
        positive("sim.physics.tip_radius_m", p.tip_radius_m)?;
        positive("sim.physics.stiffness_n_per_m", p.stiffness_n_per_m)?;
        non_negative("sim.physics.max_penetration_m", p.max_penetration_m)?;
        positive("sim.physics.distance_range_m", p.distance_range_m)?;
        non_negative("sim.physics.near_band_m", p.near_band_m)?;
        at_least("sim.physics.clamp_iterations", p.clamp_iterations.into(), 1)?;
        positive("sim.physics.length_unit", p.length_unit.into())?;

        let c = &self.camera;
        between("sim.camera.fov_rad", c.fov_rad, 0.0, PI)?;
        positive("sim.camera.near_m", c.near_m)?;
        positive("sim.camera.window_m", c.window_m)?;
        positive("sim.camera.lod_error_px", c.lod_error_px)?;
        positive("sim.camera.light_reference_m", c.light_reference_m)?;
        within("sim.camera.ambient", c.ambient.into(), 0.0, 1.0)?;
        within(
            "sim.camera.depth_noise_rel",
            c.depth_noise_rel.into(),
            0.0,
            1.0,
        )?;

        let t = &self.target;
        positive("sim.target.far_depth_m", t.far_depth_m.into())?;
        within(
            "sim.target.visible_fraction",
            t.visible_fraction.into(),
            0.0,
            1.0,
        )?;
        positive("sim.target.max_depth_m", t.max_depth_m.into())?;
        positive("sim.target.wall_cue_range_m", t.wall_cue_range_m.into())?;

        let r = &self.reward;
        positive("sim.reward.d_max_px", r.d_max_px.into())?;
        for (i, v) in r.center_px.iter().enumerate() {
            finite(&format!("sim.reward.center_px[{i}]"), (*v).into())?;
        }
        for (key, v) in [
            ("sim.reward.lost_reward", r.lost_reward),
            ("sim.reward.goal_reward", r.goal_reward),
            ("sim.reward.return_penalty", r.return_penalty),
            ("sim.reward.wall_penalty", r.wall_penalty),
            ("sim.reward.centring_reward", r.centring_reward),
        ] {
            finite(key, v.into())?;
        }
        non_negative(
            "sim.reward.progress_reward_total",
            r.progress_reward_total.into(),
        )?;
        non_negative("sim.reward.goal_zone_m", r.goal_zone_m)?;
        non_negative("sim.reward.start_zone_m", r.start_zone_m)?;
        non_negative("sim.reward.start_arm_m", r.start_arm_m)?;
        at_least(
            "sim.reward.max_episode_steps",
            r.max_episode_steps.into(),
            1,
        )?;
        if let Some(f) = r.perforation_force_n {
            positive("sim.reward.perforation_force_n", f)?;
        }
        non_negative("sim.reward.wall_distance_m", r.wall_distance_m)?;
        within(
            "sim.reward.wall_distance_fraction",
            r.wall_distance_fraction,
            0.0,
            1.0,
        )?;
        if let Some(n) = r.stall_steps {
            at_least("sim.reward.stall_steps", n.into(), 1)?;
        }
        non_negative("sim.reward.stall_progress_m", r.stall_progress_m)?;

        let s = &self.safety;
        positive("sim.safety.lost_timeout_s", s.lost_timeout_s)?;
        at_least("sim.safety.history_len", s.history_len as u64, 1)?;
        positive("sim.safety.history_spacing_m", s.history_spacing_m)?;
        at_least("sim.safety.smoothing_window", s.smoothing_window as u64, 1)?;
        positive("sim.safety.retract_speed_m_per_s", s.retract_speed_m_per_s)?;
        non_negative("sim.safety.safe_clearance_m", s.safe_clearance_m)?;

        let m = &self.metrics;
        positive("sim.metrics.violation_distance_m", m.violation_distance_m)?;
        positive("sim.metrics.force_threshold_n", m.force_threshold_n)?;
        for (key, v) in [
            ("sim.metrics.alpha", m.alpha),
            ("sim.metrics.beta", m.beta),
            ("sim.metrics.gamma", m.gamma),
        ] {
            non_negative(key, v)?;
        }
        positive("sim.metrics.dt_s", m.dt_s)?;

        let st = &self.start;
        non_negative("sim.start.max_offset_m", st.max_offset_m)?;
        within("sim.start.max_tilt_rad", st.max_tilt_rad, 0.0, PI / 2.0)?;
        non_negative("sim.start.backstop_m", st.backstop_m)?;

        if let Some(ins) = self.colon.insufflation() {
            ins.validate()
                .map_err(|e| ConfigError::invalid("sim.colon.insufflation", "", e.to_string()))?;
        }
        Ok(())
    }
}

impl SupervisorConfig {
    /// Checks every value of `[supervisor]`.
    pub fn validate(&self) -> R {
        at_least("supervisor.stuck_steps", self.stuck_steps.into(), 1)?;
        non_negative("supervisor.stuck_progress_m", self.stuck_progress_m)?;
        if let Some(d) = self.violation_distance_m {
            positive("supervisor.violation_distance_m", d)?;
        }
        if let Some(n) = self.lost_steps {
            at_least("supervisor.lost_steps", n.into(), 1)?;
        }
        at_least(
            "supervisor.min_takeover_steps",
            self.min_takeover_steps.into(),
            1,
        )?;
        at_least(
            "supervisor.max_takeover_steps",
            self.max_takeover_steps.into(),
            self.min_takeover_steps.into(),
        )?;
        within(
            "supervisor.wall_trigger_fraction",
            self.wall_trigger_fraction,
            0.0,
            1.0,
        )?;
        within(
            "supervisor.decay_end_fraction",
            self.decay_end_fraction,
            0.0,
            1.0,
        )?;
        let x = &self.expert;
        positive("supervisor.expert.lookahead_m", x.lookahead_m)?;
        positive("supervisor.expert.aim_lookahead_m", x.aim_lookahead_m)?;
        non_negative("supervisor.expert.bend_tolerance_rad", x.bend_tolerance_rad)?;
        within("supervisor.expert.max_bend_rad", x.max_bend_rad, 0.0, PI)?;
        within("supervisor.expert.forward", x.forward.into(), -1.0, 1.0)?;
        non_negative("supervisor.expert.centering_gain", x.centering_gain)?;
        within(
            "supervisor.expert.max_lateral",
            x.max_lateral.into(),
            0.0,
            1.0,
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_pass_and_each_bad_value_is_named() {
        EnvConfig::default().validate().unwrap();
        SupervisorConfig::default().validate().unwrap();
        let mut c = EnvConfig::default();
        c.camera.fov_rad = 0.0;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("sim.camera.fov_rad"), "{e}");
        let mut c = EnvConfig::default();
        c.reward.goal_reward = f32::NAN;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("sim.reward.goal_reward"), "{e}");
        let mut c = EnvConfig::default();
        c.endoscope.dt_s = -0.1;
        assert!(c.validate().unwrap_err().to_string().contains("dt_s"));
        let mut s = SupervisorConfig::default();
        s.max_takeover_steps = s.min_takeover_steps - 1;
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("supervisor.max_takeover_steps"), "{e}");
        let s = SupervisorConfig {
            lost_steps: Some(0),
            ..Default::default()
        };
        assert!(s.validate().unwrap_err().to_string().contains("lost_steps"));
        // Off is a legal value of every optional trigger.
        let s = SupervisorConfig {
            violation_distance_m: None,
            lost_steps: None,
            budget_steps: None,
            run_budget_steps: None,
            ..Default::default()
        };
        s.validate().unwrap();
    }
}
