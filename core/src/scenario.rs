//! The scenario file (TOML) and its built-in default, the thesis's chapter 4 (SPEC §10).
//!
//! Every key defaults to the thesis scenario's value; a file that lists `[[agents]]`
//! replaces the whole list. Unknown keys are errors, so a typo is never silently ignored.
//! Degrees appear only here, at the edge; [`Scenario`] accessors return radians.

use crate::geometry::Vec2;
use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

/// The most agents a run may have (sizes fixed arrays on the wire).
pub const MAX_AGENTS: usize = 64;

/// What went wrong loading or checking a scenario. Every variant names the key or file.
#[derive(Debug, Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read scenario file {path}: {source}")]
    Io {
        /// The path given.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not valid TOML or does not match the schema (unknown key, wrong type).
    #[error("scenario {origin}: {message}")]
    Parse {
        /// The file name, or "built-in".
        origin: String,
        /// The parser's message, with line, column and the offending key.
        message: String,
    },
    /// A `--set key=value` could not be applied.
    #[error("--set {key}: {reason}")]
    Override {
        /// The key as given.
        key: String,
        /// Why it failed.
        reason: String,
    },
    /// A value is out of its domain.
    #[error("scenario key {key}: {reason}")]
    Invalid {
        /// Dotted key, agents 1-based: `agents.2.speed_mps`.
        key: String,
        /// Why it is rejected.
        reason: String,
    },
}

fn invalid(key: impl Into<String>, reason: impl Into<String>) -> ScenarioError {
    ScenarioError::Invalid { key: key.into(), reason: reason.into() }
}

/// A whole scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// `[scenario]`: name, step, duration, seed.
    pub scenario: Meta,
    /// `[target]`: the target circle.
    pub target: TargetSpec,
    /// `[[agents]]`: one table per agent in chain order; first and last are the open end.
    pub agents: Vec<AgentSpec>,
    /// `[guidance]`: the caging and gripping laws' references and gains.
    pub guidance: GuidanceSpec,
    /// `[limits]`: the agents' speed and acceleration limits and the collision distance.
    pub limits: LimitsSpec,
    /// `[sensing]`: perfect state or lidar.
    pub sensing: SensingSpec,
    /// `[estimation]`: the EKF and whether its estimate drives the guidance.
    pub estimation: EstimationSpec,
}

/// `[scenario]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Meta {
    /// A name for reports.
    pub name: String,
    /// Integration step, s.
    pub dt_s: f64,
    /// The run ends in `timeout` after this, s.
    pub t_max_s: f64,
    /// Seed of every random draw (lidar noise), keyed per agent, tick and beam.
    pub seed: u64,
}

/// `[target]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TargetSpec {
    /// Initial centre, m.
    pub position_m: [f64; 2],
    /// Speed V_B, m/s (constant).
    pub speed_mps: f64,
    /// Initial heading β, degrees.
    pub heading_deg: f64,
    /// Lateral acceleration a_B, m/s²; positive turns left.
    pub lateral_accel_mps2: f64,
    /// Radius R, m.
    pub radius_m: f64,
}

/// One `[[agents]]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentSpec {
    /// Initial position, m (required).
    pub position_m: [f64; 2],
    /// Initial speed, m/s.
    #[serde(default = "default_agent_speed")]
    pub speed_mps: f64,
    /// Initial heading, degrees.
    #[serde(default = "default_agent_heading")]
    pub heading_deg: f64,
}

fn default_agent_speed() -> f64 {
    10.0
}
fn default_agent_heading() -> f64 {
    65.0
}

/// The weights λ_i of the virtual point X (SPEC §4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Lambda {
    /// `"centroid"`: λ_i = 1/n.
    Named(String),
    /// Explicit weights, one per agent, positive, summing to 1.
    Weights(Vec<f64>),
}

/// `[guidance]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuidanceSpec {
    /// Reference w for y_X, m², in (−R², 0).
    pub w: f64,
    /// Cone gain K: ė = −K e, 1/s.
    pub k_cone: f64,
    /// Open-end damping K₁, 1/s.
    pub k1_open: f64,
    /// Open-end stiffness K₂, 1/s².
    pub k2_open: f64,
    /// Desired open-end bearing θ_1n,d, degrees.
    pub open_end_deg: f64,
    /// Grip gain k_g: ẏ_k = −k_g y_k, 1/s.
    pub k_grip: f64,
    /// Time the gripping law starts, s.
    pub t_grip_s: f64,
    /// Gripper reach: contact when an agent is within R + reach of the centre, m.
    pub reach_m: f64,
    /// `"centroid"` or a list of weights.
    pub lambda: Lambda,
    /// Link stabiliser stiffness k_p while caging, 1/s² (0 switches it off).
    pub link_kp: f64,
    /// Link stabiliser damping k_d while caging, 1/s (0 switches it off).
    pub link_kd: f64,
    /// Extension of SPEC §6/§11 (singular grip system): λ₀, the largest damping of the end
    /// agents' damped 2 × 2 solve. The bare solution of SPEC §6 is kept, to the bit, unless
    /// it asks for more than `grip_damping_above_mps2` or the sine s of the angle between
    /// its two rows (in acceleration space) is below `grip_damping_below`; then the system
    /// is solved with damping λ² = λ₀² f, f rising from 0 on that boundary to 1 at s = 0 or
    /// an unbounded demand. 0 switches it off (the bare 2 × 2 everywhere).
    pub grip_damping: f64,
    /// The row-angle sine below which the grip system is damped whatever it asks, in (0, 1].
    pub grip_damping_below: f64,
    /// The bare grip solution's acceleration above which the grip system is damped, m/s²
    /// (> 0, at most `grip_max_graze_accel_mps2`).
    pub grip_damping_above_mps2: f64,
    /// Extension of SPEC §6/§11 (heading straight at the centre, V_θ,k → 0): once the bare
    /// law has failed, the largest acceleration the graze row alone may demand, m/s² (> 0;
    /// a large value switches it off).
    pub grip_max_graze_accel_mps2: f64,
}

/// `[limits]` (SPEC §11). Generous by default so the thesis case is unchanged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsSpec {
    /// Lowest speed an agent will slow to, m/s.
    pub min_speed_mps: f64,
    /// Highest speed, m/s.
    pub max_speed_mps: f64,
    /// Largest applied acceleration magnitude, m/s².
    pub max_accel_mps2: f64,
    /// Two agents closer than this have collided, m.
    pub min_separation_m: f64,
}

/// How the guidance learns where the target is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SensingMode {
    /// Fusion reads the target's true state.
    Perfect,
    /// Every agent scans with its lidar; fusion fits and filters.
    Lidar,
}

/// `[sensing]` (SPEC §7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensingSpec {
    /// `"perfect"` or `"lidar"`.
    pub mode: SensingMode,
    /// Scan rate, Hz.
    pub rate_hz: f64,
    /// Angle between beams, degrees.
    pub azimuth_step_deg: f64,
    /// Maximum range, m.
    pub max_range_m: f64,
    /// Standard deviation of the Gaussian range noise, m.
    pub range_noise_m: f64,
}

/// What drives the guidance before the estimate does (SPEC §9).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BeforeFeedback {
    /// The true state, as the thesis did.
    Truth,
    /// No acceleration until feedback starts.
    Hold,
}

/// `[estimation]` (SPEC §9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimationSpec {
    /// Whether the estimate drives the guidance (closed loop).
    pub feedback: bool,
    /// Time from which the estimate drives the guidance, s.
    pub feedback_from_s: f64,
    /// `"truth"` or `"hold"` before then.
    pub before_feedback: BeforeFeedback,
    /// σ_a: white-noise acceleration of the target, m/s².
    pub process_noise_mps2: f64,
    /// σ of range noise added to each fix's own covariance (the fit's, from the lidar noise
    /// along every beam), m.
    pub meas_noise_range_m: f64,
    /// σ of bearing noise added likewise, degrees.
    pub meas_noise_bearing_deg: f64,
    /// Put the true a_B into the filter and the laws, as the thesis does.
    pub known_target_accel: bool,
    /// Initial σ of each relative-velocity component, m/s (range and bearing start with
    /// the first fix's own covariance).
    pub init_sigma_velocity_mps: f64,
    /// Extension of SPEC §9: estimate a_B as a fifth EKF state (a random walk) and use the
    /// estimate in the cone and grip right sides. Excludes `known_target_accel`.
    pub estimate_target_accel: bool,
    /// σ_j of the a_B random walk: spectral density σ_j² of ȧ_B, m/s³ (·√s).
    pub target_accel_noise_mps3: f64,
    /// Initial σ of the estimated a_B about 0, m/s².
    pub init_sigma_target_accel_mps2: f64,
}

impl Default for Meta {
    fn default() -> Self {
        Meta { name: "thesis".into(), dt_s: 0.01, t_max_s: 40.0, seed: 1 }
    }
}

impl Default for TargetSpec {
    fn default() -> Self {
        TargetSpec {
            position_m: [150.0, 150.0],
            speed_mps: 5.0,
            heading_deg: 180.0,
            lateral_accel_mps2: 0.5,
            radius_m: 5.0,
        }
    }
}

impl Default for GuidanceSpec {
    fn default() -> Self {
        GuidanceSpec {
            w: -24.0,
            k_cone: 1.0,
            k1_open: 1.0,
            k2_open: 0.25,
            open_end_deg: -10.0,
            k_grip: 1.0,
            t_grip_s: 6.0,
            reach_m: 0.05,
            lambda: Lambda::Named("centroid".into()),
            link_kp: 1.0,
            link_kd: 2.0,
            grip_damping: 0.3,
            grip_damping_below: 0.02,
            grip_damping_above_mps2: 10.0,
            grip_max_graze_accel_mps2: 50.0,
        }
    }
}

impl Default for LimitsSpec {
    fn default() -> Self {
        LimitsSpec { min_speed_mps: 0.1, max_speed_mps: 100.0, max_accel_mps2: 500.0, min_separation_m: 1.0 }
    }
}

impl Default for SensingSpec {
    fn default() -> Self {
        SensingSpec {
            mode: SensingMode::Perfect,
            rate_hz: 20.0,
            azimuth_step_deg: 0.3324099,
            max_range_m: 210.0,
            range_noise_m: 0.05,
        }
    }
}

impl Default for EstimationSpec {
    fn default() -> Self {
        EstimationSpec {
            feedback: false,
            feedback_from_s: 1.0,
            before_feedback: BeforeFeedback::Truth,
            // Tuned once for consistency on thesis-lidar-open-loop (50 runs: average NEES in
            // the 95 % band at 91.5 % of ticks) and used for every other check.
            process_noise_mps2: 0.135,
            meas_noise_range_m: 0.001,
            meas_noise_bearing_deg: 0.001,
            known_target_accel: false,
            init_sigma_velocity_mps: 10.0,
            estimate_target_accel: false,
            target_accel_noise_mps3: 0.02,
            init_sigma_target_accel_mps2: 1.0,
        }
    }
}

/// The thesis's four agents (SPEC §10).
fn thesis_agents() -> Vec<AgentSpec> {
    [[13.6, 13.6], [5.0, 8.6], [5.0, -8.6], [13.6, -13.6]]
        .into_iter()
        .map(|p| AgentSpec { position_m: p, speed_mps: 10.0, heading_deg: 65.0 })
        .collect()
}

impl Default for Scenario {
    /// The thesis's chapter 4.1 (perfect state), SPEC §10.
    fn default() -> Self {
        Scenario {
            scenario: Meta::default(),
            target: TargetSpec::default(),
            agents: thesis_agents(),
            guidance: GuidanceSpec::default(),
            limits: LimitsSpec::default(),
            sensing: SensingSpec::default(),
            estimation: EstimationSpec::default(),
        }
    }
}

impl Scenario {
    /// The thesis scenario with `n` agents on an arc (130° to 230°) round (20, 0) with about
    /// 7 m between neighbours (16 m radius at least): the benchmarks' formation of any size.
    pub fn arc(n: usize) -> Scenario {
        let span = 100f64.to_radians();
        let radius = (7.0 * n.saturating_sub(1) as f64 / span).max(16.0);
        let agents = (0..n)
            .map(|i| {
                let a = 130f64.to_radians() + span * i as f64 / (n.max(2) - 1) as f64;
                AgentSpec {
                    position_m: [20.0 + radius * a.cos(), radius * a.sin()],
                    speed_mps: 10.0,
                    heading_deg: 65.0,
                }
            })
            .collect();
        Scenario {
            scenario: Meta { name: format!("arc-{n}"), ..Meta::default() },
            agents,
            ..Scenario::default()
        }
    }

    /// Parses a scenario from TOML text (not yet validated).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scenario, ScenarioError> {
        toml::from_str(text)
            .map_err(|e| ScenarioError::Parse { origin: origin.to_string(), message: e.to_string() })
    }

    /// Loads `path` (or the built-in default when `None`), applies `key=value` overrides in
    /// order, and validates the result.
    pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<Scenario, ScenarioError> {
        let mut s = match path {
            None => Scenario::default(),
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .map_err(|source| ScenarioError::Io { path: p.display().to_string(), source })?;
                Scenario::from_toml_str(&text, &p.display().to_string())?
            }
        };
        s.apply_overrides(overrides)?;
        s.validate()?;
        Ok(s)
    }

    /// Applies `key=value` overrides: `guidance.k_cone=2`, `agents.2.speed_mps=12`
    /// (agents 1-based), `sensing.mode=lidar`. The value is read as a TOML value, or as a
    /// string when it is not one. Unknown keys are errors.
    pub fn apply_overrides(&mut self, overrides: &[String]) -> Result<(), ScenarioError> {
        if overrides.is_empty() {
            return Ok(());
        }
        let mut root = toml::Value::try_from(&*self).map_err(|e| ScenarioError::Override {
            key: String::new(),
            reason: format!("cannot serialise the scenario: {e}"),
        })?;
        for item in overrides {
            let (key, raw) = item.split_once('=').ok_or_else(|| ScenarioError::Override {
                key: item.clone(),
                reason: "expected key=value".into(),
            })?;
            let (key, raw) = (key.trim(), raw.trim());
            let value = parse_override_value(raw);
            let slot = lookup_mut(&mut root, key)
                .map_err(|reason| ScenarioError::Override { key: key.to_string(), reason })?;
            *slot = value;
        }
        *self = root.try_into().map_err(|e: toml::de::Error| ScenarioError::Override {
            key: overrides.join(" "),
            reason: e.to_string(),
        })?;
        Ok(())
    }

    /// Number of agents.
    pub fn n_agents(&self) -> usize {
        self.agents.len()
    }

    /// Ticks between lidar scans: 1 / (rate · dt), validated to be whole.
    pub fn scan_period_ticks(&self) -> u64 {
        (1.0 / (self.sensing.rate_hz * self.scenario.dt_s)).round().max(1.0) as u64
    }

    /// The first tick at or after `t_s`: ⌈t / dt⌉, with a little slack for rounding (the
    /// tick of t_grip, of the first feedback, of a scheduled kill).
    pub fn tick_at(&self, t_s: f64) -> u64 {
        (t_s / self.scenario.dt_s - 1e-9).ceil().max(0.0) as u64
    }

    /// Number of whole steps in `t_max_s`.
    pub fn max_steps(&self) -> u64 {
        (self.scenario.t_max_s / self.scenario.dt_s).round() as u64
    }

    /// The weights λ_i (SPEC §4).
    pub fn lambda_weights(&self) -> Vec<f64> {
        match &self.guidance.lambda {
            Lambda::Named(_) => vec![1.0 / self.agents.len() as f64; self.agents.len()],
            Lambda::Weights(w) => w.clone(),
        }
    }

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
        if n > MAX_AGENTS {
            return Err(invalid("agents", format!("at most {MAX_AGENTS} agents, got {n}")));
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
        ] {
            positive(k, v)?;
        }
        for (k, v) in [
            ("guidance.t_grip_s", g.t_grip_s),
            ("guidance.reach_m", g.reach_m),
            ("guidance.link_kp", g.link_kp),
            ("guidance.link_kd", g.link_kd),
            ("guidance.grip_damping", g.grip_damping),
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

fn parse_override_value(raw: &str) -> toml::Value {
    let doc = format!("v = {raw}");
    match toml::from_str::<toml::Table>(&doc) {
        Ok(mut t) => t.remove("v").unwrap_or_else(|| toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

/// Finds the value at a dotted key; array indices are 1-based (`agents.2.speed_mps`).
fn lookup_mut<'a>(root: &'a mut toml::Value, key: &str) -> Result<&'a mut toml::Value, String> {
    let mut cur = root;
    let mut walked = String::new();
    for part in key.split('.') {
        cur = match cur {
            toml::Value::Table(t) => t.get_mut(part).ok_or_else(|| {
                format!(
                    "unknown key `{part}` in `{}`",
                    if walked.is_empty() { "the scenario" } else { &walked }
                )
            })?,
            toml::Value::Array(a) => {
                let len = a.len();
                let idx: usize = part
                    .parse()
                    .map_err(|_| format!("`{part}` is not an index (1-based) into `{walked}`"))?;
                if idx == 0 || idx > len {
                    return Err(format!("index {idx} out of range: `{walked}` has {len} entries (1-based)"));
                }
                &mut a[idx - 1]
            }
            _ => return Err(format!("`{walked}` is not a table")),
        };
        if !walked.is_empty() {
            walked.push('.');
        }
        walked.push_str(part);
    }
    Ok(cur)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_default_is_the_thesis_scenario_and_valid() {
        let s = Scenario::default();
        s.validate().unwrap();
        assert_eq!(s.n_agents(), 4);
        assert_eq!(s.guidance.w, -24.0);
        assert_eq!(s.max_steps(), 4000);
    }

    #[test]
    fn an_empty_file_is_the_built_in_default() {
        assert_eq!(Scenario::from_toml_str("", "empty").unwrap(), Scenario::default());
    }

    #[test]
    fn overrides_reach_scalars_agents_and_enums() {
        let mut s = Scenario::default();
        s.apply_overrides(&[
            "guidance.k_cone=2".into(),
            "agents.2.speed_mps=12".into(),
            "sensing.mode=lidar".into(),
            "scenario.name=x y".into(),
        ])
        .unwrap();
        assert_eq!(s.guidance.k_cone, 2.0);
        assert_eq!(s.agents[1].speed_mps, 12.0);
        assert_eq!(s.sensing.mode, SensingMode::Lidar);
        assert_eq!(s.scenario.name, "x y");
    }

    #[test]
    fn an_unknown_override_key_is_named_in_the_error() {
        let mut s = Scenario::default();
        let e = s.apply_overrides(&["guidance.k_con=2".into()]).unwrap_err().to_string();
        assert!(e.contains("k_con"), "{e}");
        let e = s.apply_overrides(&["agents.9.speed_mps=2".into()]).unwrap_err().to_string();
        assert!(e.contains("agents"), "{e}");
    }

    #[test]
    fn unknown_keys_in_a_file_are_rejected() {
        let e = Scenario::from_toml_str("[guidance]\nk_con = 1.0\n", "f").unwrap_err().to_string();
        assert!(e.contains("k_con"), "{e}");
    }

    #[test]
    fn the_grip_damping_keys_are_validated_by_name() {
        for (set, key) in [
            ("guidance.grip_damping=-0.1", "guidance.grip_damping"),
            ("guidance.grip_damping_below=0", "guidance.grip_damping_below"),
            ("guidance.grip_damping_below=1.5", "guidance.grip_damping_below"),
            ("guidance.grip_max_graze_accel_mps2=0", "guidance.grip_max_graze_accel_mps2"),
            ("guidance.grip_damping_above_mps2=0", "guidance.grip_damping_above_mps2"),
            ("guidance.grip_damping_above_mps2=60", "guidance.grip_damping_above_mps2"),
        ] {
            let mut s = Scenario::default();
            s.apply_overrides(&[set.into()]).unwrap();
            let e = s.validate().unwrap_err().to_string();
            assert!(e.contains(key), "{set}: {e}");
        }
        let mut s = Scenario::default();
        s.apply_overrides(&["guidance.grip_damping=0".into()]).unwrap();
        s.validate().unwrap();
    }

    #[test]
    fn the_target_accel_estimation_keys_are_validated_by_name() {
        for (sets, key) in [
            (
                vec!["estimation.estimate_target_accel=true", "estimation.known_target_accel=true"],
                "estimation.estimate_target_accel",
            ),
            (vec!["estimation.target_accel_noise_mps3=-1"], "estimation.target_accel_noise_mps3"),
            (vec!["estimation.init_sigma_target_accel_mps2=0"], "estimation.init_sigma_target_accel_mps2"),
        ] {
            let mut s = Scenario::default();
            s.apply_overrides(&sets.iter().map(|x| x.to_string()).collect::<Vec<_>>()).unwrap();
            let e = s.validate().unwrap_err().to_string();
            assert!(e.contains(key), "{sets:?}: {e}");
        }
    }
}
