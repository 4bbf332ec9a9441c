//! Domain checks of a loaded scenario (every value, and the thesis's geometric
//! assumptions); each error names the first offending key.

use super::{Lambda, MAX_AVOID_AGENTS, MAX_OBSTACLES, MAX_SIM_AGENTS, Scenario, ScenarioError, invalid};
use crate::geometry::Vec2;

impl Scenario {
    /// Checks every value's domain and the thesis's geometric assumptions. The error names
    /// the first offending key.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        self.check_finite()?;
        let m = &self.scenario;
        positive("scenario.dt_s", m.dt_s)?;
        positive("scenario.t_max_s", m.t_max_s)?;
        if m.t_max_s / m.dt_s > 1e8 {
            return Err(invalid("scenario.t_max_s", "more than 1e8 steps of dt_s"));
        }
        let t = &self.target;
        positive("target.radius_m", t.radius_m)?;
        if t.speed_mps < 0.0 {
            return Err(invalid("target.speed_mps", "must be ≥ 0"));
        }
        if t.speed_mps == 0.0 && t.lateral_accel_mps2 != 0.0 {
            return Err(invalid("target.lateral_accel_mps2", "a target at rest cannot turn (β̇ = a_B / V_B)"));
        }
        let n = self.agents.len();
        if n < 3 {
            return Err(invalid("agents", format!("need at least 3 agents, got {n}")));
        }
        if n > MAX_SIM_AGENTS {
            return Err(invalid(
                "agents",
                format!("at most {MAX_SIM_AGENTS} agents (MAX_SIM_AGENTS), got {n}"),
            ));
        }
        let centre = Vec2::from(t.position_m);
        for (i, a) in self.agents.iter().enumerate() {
            let id = i + 1;
            positive(&format!("agents.{id}.speed_mps"), a.speed_mps)?;
            let d = (Vec2::from(a.position_m) - centre).norm();
            if d <= t.radius_m {
                return Err(invalid(
                    format!("agents.{id}.position_m"),
                    format!("inside the target ({d:.3} m from its centre, radius {} m)", t.radius_m),
                ));
            }
        }
        let l = &self.limits;
        if l.min_speed_mps < 0.0 {
            return Err(invalid("limits.min_speed_mps", "must be ≥ 0"));
        }
        if l.max_speed_mps <= l.min_speed_mps {
            return Err(invalid("limits.max_speed_mps", "must exceed limits.min_speed_mps"));
        }
        positive("limits.max_accel_mps2", l.max_accel_mps2)?;
        if l.min_separation_m < 0.0 {
            return Err(invalid("limits.min_separation_m", "must be ≥ 0"));
        }
        for i in 0..n {
            for j in i + 1..n {
                let d =
                    (Vec2::from(self.agents[i].position_m) - Vec2::from(self.agents[j].position_m)).norm();
                if d < l.min_separation_m.max(1e-9) {
                    return Err(invalid(
                        format!("agents.{}.position_m", j + 1),
                        format!(
                            "{d:.3} m from agent {} (closer than limits.min_separation_m = {})",
                            i + 1,
                            l.min_separation_m
                        ),
                    ));
                }
            }
        }
        let g = &self.guidance;
        let r2 = t.radius_m * t.radius_m;
        if !(g.w > -r2 && g.w < 0.0) {
            return Err(invalid("guidance.w", format!("must lie in (−R², 0) = ({}, 0), got {}", -r2, g.w)));
        }
        for (k, v) in [
            ("guidance.k_cone", g.k_cone),
            ("guidance.k1_open", g.k1_open),
            ("guidance.k2_open", g.k2_open),
            ("guidance.k_grip", g.k_grip),
            ("guidance.grip_max_graze_accel_mps2", g.grip_max_graze_accel_mps2),
            ("guidance.grip_damping_above_mps2", g.grip_damping_above_mps2),
            ("guidance.grip_brace_release_mps2", g.grip_brace_release_mps2),
            ("guidance.obstacle_horizon_s", g.obstacle_horizon_s),
            ("guidance.obstacle_k", g.obstacle_k),
            ("guidance.obstacle_link_k", g.obstacle_link_k),
            ("guidance.obstacle_max_accel_mps2", g.obstacle_max_accel_mps2),
            ("guidance.obstacle_formation_k", g.obstacle_formation_k),
            ("guidance.obstacle_closing_k", g.obstacle_closing_k),
            ("guidance.grip_range_m", g.grip_range_m),
            ("guidance.grip_cone_gate_m2", g.grip_cone_gate_m2),
        ] {
            positive(k, v)?;
        }
        for (k, v) in [
            ("guidance.t_grip_s", g.t_grip_s),
            ("guidance.reach_m", g.reach_m),
            ("guidance.link_kp", g.link_kp),
            ("guidance.link_kd", g.link_kd),
            ("guidance.grip_damping", g.grip_damping),
            ("guidance.obstacle_margin_m", g.obstacle_margin_m),
            ("guidance.obstacle_formation_horizon_s", g.obstacle_formation_horizon_s),
            ("guidance.obstacle_closing_speed_mps", g.obstacle_closing_speed_mps),
            ("guidance.grip_mouth_min_m", g.grip_mouth_min_m),
            ("guidance.obstacle_distance_k", g.obstacle_distance_k),
            ("guidance.obstacle_link_stop", g.obstacle_link_stop),
        ] {
            if v < 0.0 {
                return Err(invalid(k, format!("must be ≥ 0, got {v}")));
            }
        }
        let e = &self.estimation;
        if e.estimate_target_accel && e.known_target_accel {
            return Err(invalid(
                "estimation.estimate_target_accel",
                "cannot be combined with estimation.known_target_accel (a_B is either known or estimated)",
            ));
        }
        if e.target_accel_noise_mps3 < 0.0 {
            return Err(invalid(
                "estimation.target_accel_noise_mps3",
                format!("must be ≥ 0, got {}", e.target_accel_noise_mps3),
            ));
        }
        positive("estimation.init_sigma_target_accel_mps2", e.init_sigma_target_accel_mps2)?;
        self.check_obstacles()?;
        if !(g.grip_damping_below > 0.0 && g.grip_damping_below <= 1.0) {
            return Err(invalid(
                "guidance.grip_damping_below",
                format!("must lie in (0, 1], got {}", g.grip_damping_below),
            ));
        }
        if g.grip_damping_above_mps2 > g.grip_max_graze_accel_mps2 {
            // The graze cap acts only once the bare law has failed; above the cap the damped
            // command would jump where the damping starts.
            return Err(invalid(
                "guidance.grip_damping_above_mps2",
                format!(
                    "must not exceed guidance.grip_max_graze_accel_mps2 = {}, got {}",
                    g.grip_max_graze_accel_mps2, g.grip_damping_above_mps2
                ),
            ));
        }
        match &g.lambda {
            Lambda::Named(name) if name != "centroid" => {
                return Err(invalid(
                    "guidance.lambda",
                    format!("\"{name}\" is not known: use \"centroid\" or a list of weights"),
                ));
            }
            Lambda::Named(_) => {}
            Lambda::Weights(w) => {
                if w.len() != n {
                    return Err(invalid("guidance.lambda", format!("{} weights for {n} agents", w.len())));
                }
                if let Some(i) = w.iter().position(|&x| x <= 0.0) {
                    return Err(invalid("guidance.lambda", format!("weight {} is not positive", i + 1)));
                }
                let sum: f64 = w.iter().sum();
                if (sum - 1.0).abs() > 1e-9 {
                    return Err(invalid("guidance.lambda", format!("weights sum to {sum}, not 1")));
                }
            }
        }
        // The thesis's two assumptions (its §2.1): the open edge must let the target through,
        // and the closed polygon must be able to go round it.
        let p = |i: usize| Vec2::from(self.agents[i].position_m);
        let open = (p(n - 1) - p(0)).norm();
        if open <= 2.0 * t.radius_m {
            return Err(invalid(
                "agents",
                format!(
                    "the open edge from agent 1 to agent {n} is {open:.3} m, not longer than the target's diameter {} m",
                    2.0 * t.radius_m
                ),
            ));
        }
        let perimeter: f64 = (0..n).map(|i| (p((i + 1) % n) - p(i)).norm()).sum();
        let circumference = std::f64::consts::TAU * t.radius_m;
        if perimeter <= circumference {
            return Err(invalid(
                "agents",
                format!(
                    "the closed polygon's perimeter {perimeter:.3} m is not longer than the target's circumference {circumference:.3} m"
                ),
            ));
        }
        let s = &self.sensing;
        positive("sensing.rate_hz", s.rate_hz)?;
        let period = 1.0 / (s.rate_hz * m.dt_s);
        if period < 1.0 - 1e-9 || (period - period.round()).abs() > 1e-6 * period {
            return Err(invalid(
                "sensing.rate_hz",
                format!(
                    "{} Hz is not a whole number of steps of dt_s = {} s (1 / (rate · dt) = {period})",
                    s.rate_hz, m.dt_s
                ),
            ));
        }
        positive("sensing.azimuth_step_deg", s.azimuth_step_deg)?;
        if 360.0 / s.azimuth_step_deg > crate::messages::MAX_SCAN_POINTS as f64 + 1.0 {
            return Err(invalid(
                "sensing.azimuth_step_deg",
                format!("more than {} beams per revolution", crate::messages::MAX_SCAN_POINTS),
            ));
        }
        positive("sensing.max_range_m", s.max_range_m)?;
        if s.range_noise_m < 0.0 {
            return Err(invalid("sensing.range_noise_m", "must be ≥ 0"));
        }
        if s.clutter_per_scan as usize > crate::messages::MAX_SCAN_POINTS {
            return Err(invalid(
                "sensing.clutter_per_scan",
                format!(
                    "at most {} (a scan message's points), got {}",
                    crate::messages::MAX_SCAN_POINTS,
                    s.clutter_per_scan
                ),
            ));
        }
        let e = &self.estimation;
        if e.feedback_from_s < 0.0 {
            return Err(invalid("estimation.feedback_from_s", "must be ≥ 0"));
        }
        for (k, v) in [
            ("estimation.process_noise_mps2", e.process_noise_mps2),
            ("estimation.meas_noise_range_m", e.meas_noise_range_m),
            ("estimation.meas_noise_bearing_deg", e.meas_noise_bearing_deg),
            ("estimation.init_sigma_velocity_mps", e.init_sigma_velocity_mps),
        ] {
            positive(k, v)?;
        }
        Ok(())
    }

    /// SPEC §13: each obstacle has a positive radius, and at t = 0 it overlaps no agent, no
    /// chain link (i, i + 1) and not the target.
    fn check_obstacles(&self) -> Result<(), ScenarioError> {
        if self.obstacles.len() > MAX_OBSTACLES {
            return Err(invalid(
                "obstacles",
                format!("at most {MAX_OBSTACLES} obstacles (MAX_OBSTACLES), got {}", self.obstacles.len()),
            ));
        }
        let n = self.agents.len();
        if self.guidance.avoid_obstacles && !self.obstacles.is_empty() && n > MAX_AVOID_AGENTS {
            return Err(invalid(
                "guidance.avoid_obstacles",
                format!(
                    "the guidance avoids obstacles for at most {MAX_AVOID_AGENTS} agents (MAX_AVOID_AGENTS: \
                     its prioritised solve is dense), got {n}; set it to false to run without avoidance"
                ),
            ));
        }
        let agents: Vec<Vec2> = self.agents.iter().map(|a| Vec2::from(a.position_m)).collect();
        let target = Vec2::from(self.target.position_m);
        for (k, o) in self.obstacles().iter().enumerate() {
            let key = |f: &str| format!("obstacles.{}.{f}", k + 1);
            positive(&key("radius_m"), o.radius_m)?;
            let to_target = (o.position_m - target).norm() - o.radius_m - self.target.radius_m;
            if to_target <= 0.0 {
                return Err(invalid(
                    key("position_m"),
                    format!("overlaps the target at t = 0 (discs {:.3} m into each other)", -to_target),
                ));
            }
            if let Some((c, what, _)) = crate::obstacle::nearest(&agents, std::slice::from_ref(o), 0.0)
                && c <= 0.0
            {
                let what = match what {
                    crate::obstacle::Near::Agent(i) => format!("agent {i}"),
                    crate::obstacle::Near::Link(i) => format!("the chain link ({i}, {})", i + 1),
                };
                return Err(invalid(
                    key("position_m"),
                    format!("overlaps {what} at t = 0 ({:.3} m inside the disc)", -c),
                ));
            }
        }
        Ok(())
    }

    fn check_finite(&self) -> Result<(), ScenarioError> {
        let m = &self.scenario;
        let t = &self.target;
        let g = &self.guidance;
        let l = &self.limits;
        let s = &self.sensing;
        let e = &self.estimation;
        let mut named: Vec<(String, f64)> = vec![
            ("scenario.dt_s".into(), m.dt_s),
            ("scenario.t_max_s".into(), m.t_max_s),
            ("target.position_m".into(), t.position_m[0]),
            ("target.position_m".into(), t.position_m[1]),
            ("target.speed_mps".into(), t.speed_mps),
            ("target.heading_deg".into(), t.heading_deg),
            ("target.lateral_accel_mps2".into(), t.lateral_accel_mps2),
            ("target.radius_m".into(), t.radius_m),
            ("guidance.w".into(), g.w),
            ("guidance.k_cone".into(), g.k_cone),
            ("guidance.k1_open".into(), g.k1_open),
            ("guidance.k2_open".into(), g.k2_open),
            ("guidance.open_end_deg".into(), g.open_end_deg),
            ("guidance.k_grip".into(), g.k_grip),
            ("guidance.t_grip_s".into(), g.t_grip_s),
            ("guidance.reach_m".into(), g.reach_m),
            ("guidance.link_kp".into(), g.link_kp),
            ("guidance.link_kd".into(), g.link_kd),
            ("guidance.grip_damping".into(), g.grip_damping),
            ("guidance.grip_damping_below".into(), g.grip_damping_below),
            ("guidance.grip_damping_above_mps2".into(), g.grip_damping_above_mps2),
            ("guidance.grip_max_graze_accel_mps2".into(), g.grip_max_graze_accel_mps2),
            ("guidance.grip_brace_release_mps2".into(), g.grip_brace_release_mps2),
            ("guidance.obstacle_margin_m".into(), g.obstacle_margin_m),
            ("guidance.obstacle_horizon_s".into(), g.obstacle_horizon_s),
            ("guidance.obstacle_k".into(), g.obstacle_k),
            ("guidance.obstacle_link_k".into(), g.obstacle_link_k),
            ("guidance.obstacle_max_accel_mps2".into(), g.obstacle_max_accel_mps2),
            ("guidance.obstacle_formation_horizon_s".into(), g.obstacle_formation_horizon_s),
            ("guidance.obstacle_formation_k".into(), g.obstacle_formation_k),
            ("guidance.obstacle_closing_speed_mps".into(), g.obstacle_closing_speed_mps),
            ("guidance.obstacle_closing_k".into(), g.obstacle_closing_k),
            ("guidance.grip_mouth_min_m".into(), g.grip_mouth_min_m),
            ("guidance.obstacle_distance_k".into(), g.obstacle_distance_k),
            ("guidance.obstacle_link_stop".into(), g.obstacle_link_stop),
            ("limits.min_speed_mps".into(), l.min_speed_mps),
            ("limits.max_speed_mps".into(), l.max_speed_mps),
            ("limits.max_accel_mps2".into(), l.max_accel_mps2),
            ("limits.min_separation_m".into(), l.min_separation_m),
            ("sensing.rate_hz".into(), s.rate_hz),
            ("sensing.azimuth_step_deg".into(), s.azimuth_step_deg),
            ("sensing.max_range_m".into(), s.max_range_m),
            ("sensing.range_noise_m".into(), s.range_noise_m),
            ("estimation.feedback_from_s".into(), e.feedback_from_s),
            ("estimation.process_noise_mps2".into(), e.process_noise_mps2),
            ("estimation.meas_noise_range_m".into(), e.meas_noise_range_m),
            ("estimation.meas_noise_bearing_deg".into(), e.meas_noise_bearing_deg),
            ("estimation.init_sigma_velocity_mps".into(), e.init_sigma_velocity_mps),
            ("estimation.target_accel_noise_mps3".into(), e.target_accel_noise_mps3),
            ("estimation.init_sigma_target_accel_mps2".into(), e.init_sigma_target_accel_mps2),
        ];
        for (i, a) in self.agents.iter().enumerate() {
            let id = i + 1;
            named.push((format!("agents.{id}.position_m"), a.position_m[0]));
            named.push((format!("agents.{id}.position_m"), a.position_m[1]));
            named.push((format!("agents.{id}.speed_mps"), a.speed_mps));
            named.push((format!("agents.{id}.heading_deg"), a.heading_deg));
        }
        for (k, o) in self.obstacles.iter().enumerate() {
            let key = |f: &str| format!("obstacles.{}.{f}", k + 1);
            named.extend(o.position_m.iter().map(|&x| (key("position_m"), x)));
            named.extend(o.velocity_mps.iter().map(|&x| (key("velocity_mps"), x)));
            named.push((key("radius_m"), o.radius_m));
        }
        if let Lambda::Weights(w) = &g.lambda {
            named.extend(w.iter().map(|&x| ("guidance.lambda".to_string(), x)));
        }
        match named.into_iter().find(|(_, v)| !v.is_finite()) {
            Some((k, v)) => Err(invalid(k, format!("must be finite, got {v}"))),
            None => Ok(()),
        }
    }
}

fn positive(key: &str, v: f64) -> Result<(), ScenarioError> {
    if v > 0.0 { Ok(()) } else { Err(invalid(key, format!("must be > 0, got {v}"))) }
}
