//! What the thesis plots, computed from the true state of the world at one tick.

use lasso_core::Vec2;
use lasso_core::cone::Cone;
use lasso_core::kinematics::{RelativeState, weighted_sum};
use lasso_core::messages::{AgentState, TargetTruth};

/// The formation and the virtual point's view of the target, from the truth.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnostics {
    /// The virtual point X, m.
    pub x: Vec2,
    /// The target seen from X.
    pub rel_x: RelativeState,
    /// y_X, m² (`None` where the cone is undefined).
    pub y_x_m2: Option<f64>,
    /// Chain link lengths r_12 … r_(n−1)n, m.
    pub chain_m: Vec<f64>,
    /// Open-end length r_1n, m.
    pub r_1n_m: f64,
    /// Open-end bearing θ_1n (from agent 1 to agent n), rad.
    pub theta_1n_rad: f64,
}

impl Diagnostics {
    /// Computes the diagnostics of `states` (id order) around `truth` with weights `lambda`.
    pub fn of(states: &[AgentState], truth: &TargetTruth, lambda: &[f64]) -> Diagnostics {
        let x = weighted_sum(lambda, states.iter().map(|s| s.position()));
        let v_x = weighted_sum(lambda, states.iter().map(|s| s.velocity()));
        let rel_x = RelativeState::between(x, v_x, truth.position(), truth.velocity());
        let y_x_m2 = Cone::evaluate(&rel_x, truth.radius_m).ok().map(|c| c.y_m2);
        let chain_m = states.windows(2).map(|w| (w[1].position() - w[0].position()).norm()).collect();
        let (first, last) = (states[0].position(), states[states.len() - 1].position());
        let open = last - first;
        Diagnostics { x, rel_x, y_x_m2, chain_m, r_1n_m: open.norm(), theta_1n_rad: open.angle() }
    }
}
