//! The scenario file (TOML) and its built-in default, the thesis's chapter 4 (SPEC §10).
//!
//! Every key defaults to the thesis scenario's value; a file that lists `[[agents]]`
//! replaces the whole list. Unknown keys are errors, so a typo is never silently ignored.
//! Degrees appear only here, at the edge; [`Scenario`] accessors return radians.

use serde::{Deserialize, Deserializer, Serialize};
use thiserror::Error;

mod load;
mod validate;

/// The most agents a multi-process `lasso run` may have. It sizes fixed arrays on the wire
/// and in shared memory: fusion's checkpoint (published to the supervisor every tick, three
/// arrays of MAX_AGENTS entries plus 2 × MAX_AGENTS rest lengths, about 16 kB), the resume
/// buffers of a replacement, and the iceoryx2 node, subscriber and notifier limits of every
/// service (MAX_AGENTS + 8). Raising it grows every checkpoint sample and every service.
pub const MAX_AGENTS: usize = 64;

/// The most obstacles a scenario may list (every tick tests each against every agent and
/// link).
pub const MAX_OBSTACLES: usize = 256;

/// The most agents for which the guidance avoids obstacles (SPEC §13): the prioritised
/// solve that takes the avoidance rows is dense, O(n³) (`fusion/src/guidance/prioritised.rs`).
pub const MAX_AVOID_AGENTS: usize = 64;

/// The most agents an in-process run (`lasso sim`, `lasso campaign`) may have: nothing
/// there is a fixed-size array, and the structured solve is O(n).
pub const MAX_SIM_AGENTS: usize = 4096;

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
    /// `[[obstacles]]`: discs moving at constant velocity (SPEC §13); none by default.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub obstacles: Vec<ObstacleSpec>,
}

/// One `[[obstacles]]` table (SPEC §13).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    /// Centre at t = 0, m (required).
    #[serde(deserialize_with = "exactly_two")]
    pub position_m: [f64; 2],
    /// Radius R_o, m (required).
    pub radius_m: f64,
    /// Constant velocity, m/s; `[0, 0]` (static) by default.
    #[serde(default, deserialize_with = "exactly_two")]
    pub velocity_mps: [f64; 2],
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
    #[serde(deserialize_with = "exactly_two")]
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
    #[serde(deserialize_with = "exactly_two")]
    pub position_m: [f64; 2],
    /// Initial speed, m/s.
    #[serde(default = "default_agent_speed")]
    pub speed_mps: f64,
    /// Initial heading, degrees.
    #[serde(default = "default_agent_heading")]
    pub heading_deg: f64,
}

/// An `[x, y]` pair: a list of any other length is an error (serde's fixed-size array
/// would read the first two numbers and drop the rest without a word).
fn exactly_two<'de, D: Deserializer<'de>>(d: D) -> Result<[f64; 2], D::Error> {
    let v = Vec::<f64>::deserialize(d)?;
    match v[..] {
        [x, y] => Ok([x, y]),
        _ => Err(serde::de::Error::invalid_length(v.len(), &"an array of exactly 2 numbers [x, y]")),
    }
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
    /// Desired open-end bearing θ_1n,d, degrees: in the world frame, or from the line of
    /// sight X → B when `open_end_frame = "line_of_sight"`.
    pub open_end_deg: f64,
    /// Extension of SPEC §5.3 (issue 14): the frame of `open_end_deg`. `"world"` (SPEC §5.3 as
    /// written, the thesis: a fixed bearing) or `"line_of_sight"`: θ_1n,d = θ_XB + open_end_deg
    /// with θ̇_1n,d = V_θ,XB / r_XB, so that the open end keeps facing the target when the
    /// formation arrives from another side than planned (after going round obstacles).
    pub open_end_frame: OpenEndFrame,
    /// Grip gain k_g: ẏ_k = −k_g y_k, 1/s.
    pub k_grip: f64,
    /// Time the gripping law starts, s.
    pub t_grip_s: f64,
    /// Extension of SPEC §6 (issue 14): the gripping law starts at the first tick at or after
    /// `t_grip_s` where X is within this range of the target's centre, m (> 0; `inf`, the
    /// default, starts it at `t_grip_s` as the thesis does). Once started it stays on.
    pub grip_range_m: f64,
    /// Extension of SPEC §6 (issue 14): the gripping law waits, in addition, for the cage to
    /// have formed, y_X − w ≤ this, m² (> 0; `inf`, the default: no wait). SPEC §6 takes
    /// over from a converged caging law (y_X at w, the open end facing the target); gripping
    /// before that closes the open end while the target is still outside it. Once started it
    /// stays on.
    pub grip_cone_gate_m2: f64,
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
    /// How the caging system's minimum-norm solution is computed: `"structured"` (the
    /// O(n) banded QR of Aᵀ, the default) or `"svd"` (the dense SVD, the reference).
    pub solver: SolverKind,
    /// The bare grip solution's acceleration above which the grip system is damped, m/s²
    /// (> 0, at most `grip_max_graze_accel_mps2`).
    pub grip_damping_above_mps2: f64,
    /// Extension of SPEC §6/§11 (heading straight at the centre, V_θ,k → 0): once the bare
    /// law has failed, the largest acceleration the graze row alone may demand, m/s² (> 0;
    /// a large value switches it off).
    pub grip_max_graze_accel_mps2: f64,
    /// Keep the braces (1, 3) and (n − 2, n) to the end agents in the caging system while
    /// gripping (true: SPEC §5 as written). false drops them from t_grip on, when the end
    /// agents follow their grip law and no longer hold them (extension, issue 11 item 3).
    pub grip_end_braces: bool,
    /// Extension of SPEC §5/§6 (issue 11 item 3): while gripping, the braces (1, 3) and
    /// (n − 2, n) to the end agents are released (dropped from the caging system) at a tick
    /// where the SPEC system with them fails — it is rank-deficient, or its minimum-norm
    /// solution asks an inner agent (2 … n − 1) for more than this acceleration, m/s² (> 0).
    /// Elsewhere the SPEC system is kept to the bit; a large value never releases them.
    pub grip_brace_release_mps2: f64,
    /// SPEC §13: the guidance avoids the obstacles (false: the rows never enter; the world
    /// still has the obstacles, so the referee still ends a run at one).
    pub avoid_obstacles: bool,
    /// SPEC §13: the clearance m kept beyond an obstacle's radius, R̄_o = R_o + m, m (≥ 0).
    pub obstacle_margin_m: f64,
    /// SPEC §13: the look-ahead horizon T_h: a row enters only when the time to closest
    /// approach (agent) or to the enlarged disc (chain link) is within it, s (> 0).
    pub obstacle_horizon_s: f64,
    /// K_o of the agent-against-obstacle row, ẏ_io = −K_o y_io, 1/s (> 0).
    pub obstacle_k: f64,
    /// K₂ of the chain-link-against-obstacle row, 1/s² (> 0; K₁ = 2 √K₂, critically damped).
    pub obstacle_link_k: f64,
    /// The most acceleration one avoidance row may ask for on its own (the cap near
    /// head-on, where the agent row's coefficients vanish), m/s² (> 0).
    pub obstacle_max_accel_mps2: f64,
    /// The look-ahead of the formation rows (fusion `guidance/avoid.rs` §3: X's miss of an
    /// obstacle widened by the formation's half-width), s (≥ 0; 0 switches them off).
    pub obstacle_formation_horizon_s: f64,
    /// K_f of the formation row, σ ḃ_X ≥ −K_f (σ b_X − b*), 1/s (> 0).
    pub obstacle_formation_k: f64,
    /// V_c of the closing row (fusion `guidance/avoid.rs` §4: while caging among obstacles,
    /// X closes on the target at least this fast, V_r,X ≤ −V_c), m/s (≥ 0; 0 switches it off).
    pub obstacle_closing_speed_mps: f64,
    /// K_c of the closing row, V̇_r,X ≤ −K_c (V_r,X + V_c), 1/s (> 0).
    pub obstacle_closing_k: f64,
    /// r_min of the open-end floor (fusion `guidance/avoid.rs` §5: while gripping among
    /// obstacles the end agents keep the open end at least this wide while the target's
    /// centre is farther than this from its midpoint), m (≥ 0; 0 switches it off).
    pub grip_mouth_min_m: f64,
    /// K₂ of the distance floor (fusion `guidance/avoid.rs` §6: an agent within the enlarged
    /// disc's reach keeps d̈ ≥ −K₁ ḋ − K₂ d on its distance d to the enlarged disc's edge,
    /// K₁ = 2 √K₂, one-sided), 1/s² (≥ 0; 0 switches it off).
    pub obstacle_distance_k: f64,
    /// The link row's stopping gain (fusion `guidance/avoid.rs` §7): c ≥ 0 (1 is the value
    /// its derivation gives, c ≥ 2 crosses d_ref); with c > 0 a
    /// chain link closing on an obstacle's enlarged disc asks the second-order law of §2 with
    /// ω = max(√K₂, c (−ḋ) / (d − d_ref)), the least critically damped gain that does not
    /// carry it past d_ref from its present state, and inside d_ref the distance floor's K₂
    /// when that is larger (0 switches it off).
    pub obstacle_link_stop: f64,
    /// Whether the agent, distance-floor and link rows enter the prioritised solve one-sided
    /// (A·U ≤ y, the most demanding first, as the formation rows do; fusion `step/avoid.rs`)
    /// instead of as equalities (false, the default).
    pub obstacle_rows_one_sided: bool,
    /// Whether the formation rows (fusion `guidance/avoid.rs` §3) of obstacles that the
    /// formation cannot pass between (the gap between their enlarged discs narrower than its
    /// width) all pass on one side, the one whose largest deficit is the least (§3b), instead
    /// of each on the side that asks it the least (false, the default).
    pub obstacle_formation_common_side: bool,
    /// Whether the chain links (i, i+1), which carry the rope, keep the link stabiliser
    /// −k_d V_r − k_p (r − r₀) (`link_kp`, `link_kd`) in the gripping phase too, in the
    /// caging system of the inner agents and in the end agents' grip law (fusion
    /// `guidance/grip.rs`); false (the default): SPEC §5, no stabiliser while gripping, so a
    /// link rate V_r that a tick's solve leaves (a row given up, a saturated command) stays.
    pub grip_chain_stabilise: bool,
    /// Whether the end agents' damped grip solve (`grip_damping` > 0, fusion
    /// `guidance/grip.rs`) meets the link row to the neighbour exactly and damps only the
    /// graze row (false, the default: both rows damped together, in least squares).
    pub grip_link_exact: bool,
    /// Whether the cone row of X holds y_X (ẏ_X = 0: the row with K = 0, fusion
    /// `guidance/caging.rs` `hold_cone`) instead of driving it to w while X is inside the
    /// target's disc, r_X < R (false, the default: SPEC §5.1 throughout). Inside the disc every
    /// relative velocity is a collision course (y_X ≤ r_X² − R² < 0: the cage holds the
    /// target), and as X passes its closest approach (V_r,X → 0) both ∂y/∂V_θ and ∂y/∂V_r
    /// vanish while K (y_X − w) does not, so the row asks for controls ∝ 1/V_r,X (issue 14:
    /// the campaigns' late divergences).
    pub grip_cone_hold_inside: bool,
    /// Whether each end agent's graze row is the signed one of fusion `guidance/grip.rs`
    /// (ḋ_k = −k_g (d_k − s_k R) on its signed miss distance d_k = r V_θ / |v_rel|, the side
    /// s_k set by the chain's winding about the target: agents 1 and n pass it on opposite,
    /// outer sides) instead of SPEC §6's cone row ẏ_k = −k_g y_k (false, the default).
    pub grip_outer_side: bool,
}

/// The frame of `guidance.open_end_deg`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OpenEndFrame {
    /// A fixed bearing in the world frame (SPEC §5.3, the thesis).
    #[default]
    World,
    /// From the bearing of the line of sight X → B (extension, issue 14).
    LineOfSight,
}

/// The minimum-norm solver of the caging system (SPEC §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SolverKind {
    /// Banded QR of the row-normalised Aᵀ with the two border rows folded in, O(n).
    #[default]
    Structured,
    /// SVD pseudoinverse of the row-normalised A, O(n³): the reference.
    Svd,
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
    /// False returns per agent and scan, uniform over the lidar's field (azimuth) and range,
    /// keyed by (seed, agent, tick, index) like the range noise (issue 14; 0: none).
    pub clutter_per_scan: u32,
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
    /// Obstacle tracks (issue 14 item 3) are shown to the guidance as static until their
    /// velocity is significant: v̂ᵀ P_v⁻¹ v̂ above χ²₂ at 99 % (`lasso_fusion::tracks`).
    /// Off: the filter's v̂ is shown from confirmation on. Off in every shipped file: over
    /// the 3-obstacle lidar campaigns it took obstacle collisions on seeds 1–8 from 6 to 3
    /// (contacts 1559 both) but on the held-out seeds 9–12 from 2 to 4 (contacts 768 → 777).
    pub obstacle_static_until_moving: bool,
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
            open_end_frame: OpenEndFrame::World,
            k_grip: 1.0,
            t_grip_s: 6.0,
            grip_range_m: f64::INFINITY,
            grip_cone_gate_m2: f64::INFINITY,
            reach_m: 0.05,
            lambda: Lambda::Named("centroid".into()),
            link_kp: 1.0,
            link_kd: 2.0,
            grip_damping: 0.3,
            grip_damping_below: 0.02,
            grip_damping_above_mps2: 10.0,
            solver: SolverKind::Structured,
            grip_max_graze_accel_mps2: 50.0,
            grip_end_braces: true,
            grip_brace_release_mps2: 10.0,
            avoid_obstacles: true,
            obstacle_margin_m: 1.0,
            obstacle_horizon_s: 4.0,
            obstacle_k: 1.0,
            obstacle_link_k: 1.0,
            obstacle_max_accel_mps2: 20.0,
            obstacle_formation_horizon_s: 0.0,
            obstacle_formation_k: 4.0,
            obstacle_closing_speed_mps: 0.0,
            obstacle_closing_k: 1.0,
            grip_mouth_min_m: 0.0,
            obstacle_distance_k: 0.0,
            obstacle_link_stop: 0.0,
            obstacle_rows_one_sided: false,
            obstacle_formation_common_side: false,
            grip_chain_stabilise: false,
            grip_link_exact: false,
            grip_cone_hold_inside: false,
            grip_outer_side: false,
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
            clutter_per_scan: 0,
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
            obstacle_static_until_moving: false,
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
            obstacles: Vec::new(),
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

    /// The multi-process limit (on top of [`Scenario::validate`]): at most [`MAX_AGENTS`]
    /// agents, which fusion's checkpoint and the iceoryx2 services are sized for.
    pub fn check_process_limit(&self) -> Result<(), ScenarioError> {
        let n = self.n_agents();
        if n > MAX_AGENTS {
            return Err(invalid(
                "agents",
                format!(
                    "{n} agents: a multi-process run takes at most {MAX_AGENTS} (MAX_AGENTS, the size of fusion's \
                     checkpoint and of the iceoryx2 services); `lasso sim` takes up to {MAX_SIM_AGENTS}"
                ),
            ));
        }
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

    /// The obstacles (SPEC §13), in the file's order.
    pub fn obstacles(&self) -> Vec<crate::obstacle::Obstacle> {
        self.obstacles
            .iter()
            .map(|o| crate::obstacle::Obstacle {
                position_m: o.position_m.into(),
                velocity_mps: o.velocity_mps.into(),
                radius_m: o.radius_m,
            })
            .collect()
    }

    /// The weights λ_i (SPEC §4).
    pub fn lambda_weights(&self) -> Vec<f64> {
        match &self.guidance.lambda {
            Lambda::Named(_) => vec![1.0 / self.agents.len() as f64; self.agents.len()],
            Lambda::Weights(w) => w.clone(),
        }
    }
}

#[cfg(test)]
mod tests;
