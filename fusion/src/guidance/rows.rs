//! The individual rows of the guidance systems (SPEC §5, §6).
//!
//! Each row is linear in the controls of the agents it involves. An agent's contribution
//! to a component of its acceleration along a direction at angle θ is, with φ = α − θ
//! (SPEC §2 identity):
//! a·e_r = u_V cos φ − V u_α sin φ and a·e_θ = u_V sin φ + V u_α cos φ.
//! Coefficient pairs below are always ordered (u_α, u_V).

use super::{AgentKin, TargetView};
use lasso_core::cone::Cone;
use lasso_core::geometry::wrap_angle;
use lasso_core::kinematics::RelativeState;

/// Coefficients (u_α, u_V) of a·e_r for an agent at angle φ = α − θ.
pub fn radial_coef(a: &AgentKin, theta_rad: f64) -> [f64; 2] {
    let (s, c) = (a.heading_rad - theta_rad).sin_cos();
    [-a.speed_mps * s, c]
}

/// Coefficients (u_α, u_V) of a·e_θ for an agent at angle φ = α − θ.
pub fn tangential_coef(a: &AgentKin, theta_rad: f64) -> [f64; 2] {
    let (s, c) = (a.heading_rad - theta_rad).sin_cos();
    [a.speed_mps * c, s]
}

/// Coefficients (u_α, u_V) of one agent's acceleration in ẏ of a cone seen from an observer
/// it belongs to with weight `weight` (SPEC §5 cone row; SPEC §6 with weight 1):
/// weight · (∂y/∂V_θ a·e_θ + ∂y/∂V_r a·e_r). ẏ = target term − this · u.
pub fn cone_coef(cone: &Cone, a: &AgentKin, theta_rad: f64, weight: f64) -> [f64; 2] {
    let phi = a.heading_rad - theta_rad;
    [weight * a.speed_mps * cone.lateral_gain(phi), weight * cone.longitudinal_gain(phi)]
}

/// The target's known lateral acceleration in ẏ: a_B [∂y/∂V_θ cos(β−θ) − ∂y/∂V_r sin(β−θ)].
pub fn cone_target_term(cone: &Cone, target: &TargetView, theta_rad: f64) -> f64 {
    if target.lateral_accel_mps2 == 0.0 {
        return 0.0;
    }
    target.lateral_accel_mps2 * cone.lateral_gain(target.heading_rad() - theta_rad)
}

/// A row over the controls of two agents i and j.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PairRow {
    /// 0-based index of the first agent.
    pub i: usize,
    /// 0-based index of the second agent.
    pub j: usize,
    /// Coefficients (u_α, u_V) of agent i.
    pub coef_i: [f64; 2],
    /// Coefficients (u_α, u_V) of agent j.
    pub coef_j: [f64; 2],
    /// Right side.
    pub rhs: f64,
}

/// The pair's relative state (agent j seen from agent i).
pub fn pair_state(agents: &[AgentKin], i: usize, j: usize) -> RelativeState {
    let (a, b) = (&agents[i], &agents[j]);
    RelativeState::between(a.position, a.velocity(), b.position, b.velocity())
}

/// The optional link stabiliser −k_d V_r − k_p (r − r₀) of SPEC §5 (caging only).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkStabiliser {
    /// k_p, 1/s².
    pub kp: f64,
    /// k_d, 1/s.
    pub kd: f64,
    /// Rest length r₀, m.
    pub rest_length_m: f64,
}

/// Rigid-link row (SPEC §5.2): (a_j − a_i)·e_r = −V_θ,ij² / r_ij (+ stabiliser), which holds
/// V̇_r,ij at zero (or at the stabiliser's value). Symmetric in i and j.
pub fn link_row(agents: &[AgentKin], i: usize, j: usize, stab: Option<LinkStabiliser>) -> PairRow {
    let rel = pair_state(agents, i, j);
    let theta = rel.theta_rad;
    let ri = radial_coef(&agents[i], theta);
    let rj = radial_coef(&agents[j], theta);
    let mut rhs = -rel.v_theta_mps * rel.v_theta_mps / rel.r_m;
    if let Some(s) = stab {
        rhs += -s.kd * rel.v_r_mps - s.kp * (rel.r_m - s.rest_length_m);
    }
    PairRow { i, j, coef_i: [-ri[0], -ri[1]], coef_j: rj, rhs }
}

/// Gains of the open-end row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpenEndGains {
    /// K₁, 1/s.
    pub k1: f64,
    /// K₂, 1/s².
    pub k2: f64,
    /// θ_1n,d, rad.
    pub desired_rad: f64,
    /// θ̇_1n,d, rad/s (0 for a fixed desired bearing).
    pub desired_rate_radps: f64,
}

/// Open-end row (SPEC §5.3):
/// (a_n − a_1)·e_θ = V_θ (2 V_r / r − K₁) − r K₂ wrap(θ − θ_d) + r K₁ θ̇_d,
/// which gives θ̈ = −K₁ θ̇ − K₂ (θ − θ_d) + K₁ θ̇_d for the bearing from the first agent to
/// the last.
pub fn open_end_row(agents: &[AgentKin], gains: &OpenEndGains) -> PairRow {
    let (i, j) = (0, agents.len() - 1);
    let rel = pair_state(agents, i, j);
    let theta = rel.theta_rad;
    let ti = tangential_coef(&agents[i], theta);
    let tj = tangential_coef(&agents[j], theta);
    let (r, vr, vt) = (rel.r_m, rel.v_r_mps, rel.v_theta_mps);
    let rhs = vt * (2.0 * vr / r - gains.k1) - r * gains.k2 * wrap_angle(theta - gains.desired_rad)
        + r * gains.k1 * gains.desired_rate_radps;
    PairRow { i, j, coef_i: [-ti[0], -ti[1]], coef_j: tj, rhs }
}
