//! What the thesis plots, computed from the true state of the world at one tick.
//!
//! The referee computes these every tick, but a campaign reads only the virtual point's
//! view (`rel_x`, for the NEES and the errors) and the chain (the link drift); y_X and the
//! open end are read at the run's first and last tick, and by the CSV, the recorder and the
//! report. So those are methods, computed from what is kept (the open-end vector, the
//! target radius) when asked, with the very operations `of` once did on the same values:
//! the same bits, one `atan2` and one cone evaluation a tick fewer.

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
    /// Chain link lengths r_12 … r_(n−1)n, m.
    pub chain_m: Vec<f64>,
    /// The open end, agent n's position minus agent 1's, m.
    pub open_end_m: Vec2,
    /// The target's radius R, m (for y_X).
    pub target_radius_m: f64,
}

impl Diagnostics {
    /// Computes the diagnostics of `states` (id order) around `truth` with weights `lambda`.
    pub fn of(states: &[AgentState], truth: &TargetTruth, lambda: &[f64]) -> Diagnostics {
        Diagnostics::of_reusing(states, truth, lambda, Vec::new())
    }

    /// [`Diagnostics::of`] with the chain lengths written into `chain` (cleared first), so
    /// that a caller that hands back the previous tick's vector allocates nothing.
    pub fn of_reusing(
        states: &[AgentState],
        truth: &TargetTruth,
        lambda: &[f64],
        mut chain: Vec<f64>,
    ) -> Diagnostics {
        let x = weighted_sum(lambda, states.iter().map(|s| s.position()));
        let v_x = weighted_sum(lambda, states.iter().map(|s| s.velocity()));
        let rel_x = RelativeState::between(x, v_x, truth.position(), truth.velocity());
        chain.clear();
        chain.extend(states.windows(2).map(|w| (w[1].position() - w[0].position()).norm()));
        let (first, last) = (states[0].position(), states[states.len() - 1].position());
        Diagnostics { x, rel_x, chain_m: chain, open_end_m: last - first, target_radius_m: truth.radius_m }
    }

    /// y_X, m² (`None` where the cone is undefined).
    pub fn y_x_m2(&self) -> Option<f64> {
        Cone::evaluate(&self.rel_x, self.target_radius_m).ok().map(|c| c.y_m2)
    }

    /// Open-end length r_1n, m.
    pub fn r_1n_m(&self) -> f64 {
        self.open_end_m.norm()
    }

    /// Open-end bearing θ_1n (from agent 1 to agent n), rad.
    pub fn theta_1n_rad(&self) -> f64 {
        self.open_end_m.angle()
    }
}
