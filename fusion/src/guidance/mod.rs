//! Collision-cone guidance: caging (SPEC §5), gripping (SPEC §6) and the obstacle
//! avoidance rows (SPEC §13), which enter a prioritised solve (`prioritised.rs`) at the
//! ticks where an obstacle threatens.
//!
//! Unknowns are ordered U = (u_α,1, u_V,1, …, u_α,n, u_V,n); agents are indexed 0..n here
//! and 1..=n everywhere a person reads them.

pub mod avoid;
pub mod caging;
pub mod graph;
pub mod grip;
pub mod prioritised;
pub mod rows;
pub mod small;
pub mod solver;
pub mod structured;

use lasso_core::Vec2;
use lasso_core::cone::ConeError;
use lasso_core::kinematics::unicycle_velocity;
use thiserror::Error;

pub use caging::{CagingParams, CagingSystem, CagingWorkspace};
pub use graph::RigidGraph;
pub use grip::{GripParams, grip_end_agent, grip_end_agent_framed};
pub use lasso_core::scenario::SolverKind;
pub use solver::{SolveError, solve_min_norm};
pub use structured::{BLOCKS_FROM, BorderedSystem, StructuredWorkspace, solve_structured};

/// What the guidance knows of one agent: its exact state (every agent knows its own pose).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentKin {
    /// Position, m.
    pub position: Vec2,
    /// Speed V, m/s.
    pub speed_mps: f64,
    /// Heading α, rad.
    pub heading_rad: f64,
}

impl AgentKin {
    /// Velocity, m/s.
    pub fn velocity(&self) -> Vec2 {
        unicycle_velocity(self.speed_mps, self.heading_rad)
    }
}

/// What the guidance knows of the target: the truth in perfect mode, the estimate otherwise
/// (SPEC §9: p̂_B, v̂_B, and a_B only when it is known).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetView {
    /// Centre, m.
    pub position: Vec2,
    /// Velocity, m/s.
    pub velocity: Vec2,
    /// Lateral acceleration a_B used in the right sides, m/s² (0 when unknown).
    pub lateral_accel_mps2: f64,
    /// Radius R, m.
    pub radius_m: f64,
}

impl TargetView {
    /// Heading β of the velocity, rad.
    pub fn heading_rad(&self) -> f64 {
        self.velocity.angle()
    }
}

/// Why the guidance could not produce a command.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GuidanceError {
    /// The cone of X (or of a gripping agent) is undefined.
    #[error("collision cone undefined: {0}")]
    Cone(#[from] ConeError),
    /// The caging system could not be solved.
    #[error("caging system: {0}")]
    Solve(#[from] SolveError),
    /// An end agent's 2 × 2 grip system is singular (heading straight at the centre).
    #[error("grip system of agent {agent} is singular (|det| / scale = {ratio:e})")]
    GripSingular {
        /// 1-based agent id.
        agent: usize,
        /// |det| over the product of the row norms.
        ratio: f64,
    },
    /// A non-finite input reached the guidance.
    #[error("non-finite input to the guidance: {what}")]
    NonFinite {
        /// What was not finite.
        what: &'static str,
    },
}

#[cfg(test)]
mod fd_tests;
