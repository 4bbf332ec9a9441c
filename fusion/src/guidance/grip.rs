//! The gripping law of an end agent (SPEC §6), one function for agent 1 and agent n.
//!
//! The end agent k with its chain neighbour m solves a 2 × 2 system for its own
//! (u_α,k, u_V,k): graze the target (the cone of agent k with w = 0, ẏ_k = −k_g y_k), and
//! keep r_km (the rigid-link row with the neighbour's caging controls moved to the right
//! side). This is what the thesis's eqs. 2.3.3–2.3.14 solve in closed form; the direct solve
//! detects the singular case (heading straight at the centre) instead of dividing by zero.

use super::rows::{cone_coef, cone_target_term, link_row};
use super::{AgentKin, GuidanceError, TargetView};
use lasso_core::cone::Cone;
use lasso_core::kinematics::RelativeState;

/// The grip law's gain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripParams {
    /// k_g, 1/s.
    pub k_grip: f64,
}

/// |det| of the 2 × 2 system below this fraction of the product of its row norms is singular.
pub const GRIP_SINGULAR_RATIO: f64 = 1e-9;

/// Controls (u_α, u_V) of end agent `k` (0-based) whose chain neighbour is `m`, given the
/// neighbour's caging controls `u_m`.
pub fn grip_end_agent(
    agents: &[AgentKin],
    target: &TargetView,
    k: usize,
    m: usize,
    u_m: [f64; 2],
    params: &GripParams,
) -> Result<[f64; 2], GuidanceError> {
    let ag = &agents[k];
    let rel = RelativeState::between(ag.position, ag.velocity(), target.position, target.velocity);
    let cone = Cone::evaluate(&rel, target.radius_m)?;
    // Heading straight at the centre (V_θ → 0) makes the graze row vanish like V_θ while its
    // right side stays near −k_g R²: the controls would grow like 1/V_θ.
    let v_rel = rel.v_r_mps.hypot(rel.v_theta_mps);
    if rel.v_theta_mps.abs() <= GRIP_SINGULAR_RATIO * v_rel {
        return Err(GuidanceError::GripSingular { agent: k + 1, ratio: rel.v_theta_mps.abs() / v_rel });
    }
    // Row 1: graze, w = 0.
    let c1 = cone_coef(&cone, ag, rel.theta_rad, 1.0);
    let y1 = params.k_grip * cone.y_m2 + cone_target_term(&cone, target, rel.theta_rad);
    // Row 2: keep r_km, no stabiliser in the gripping phase.
    let link = link_row(agents, k, m, None);
    let c2 = link.coef_i;
    let y2 = link.rhs - (link.coef_j[0] * u_m[0] + link.coef_j[1] * u_m[1]);
    let det = c1[0] * c2[1] - c1[1] * c2[0];
    let scale = (c1[0].hypot(c1[1])) * (c2[0].hypot(c2[1]));
    let ratio = if scale > 0.0 { det.abs() / scale } else { 0.0 };
    if ratio.is_nan() || ratio <= GRIP_SINGULAR_RATIO {
        return Err(GuidanceError::GripSingular { agent: k + 1, ratio });
    }
    let u = [(y1 * c2[1] - c1[1] * y2) / det, (c1[0] * y2 - c2[0] * y1) / det];
    if u.iter().all(|v| v.is_finite()) {
        Ok(u)
    } else {
        Err(GuidanceError::NonFinite { what: "grip solution" })
    }
}
