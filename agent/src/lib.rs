//! # lasso-agent
//!
//! One agent's own mathematics, pure: its unicycle kinematics with the controls held over a
//! step and integrated with RK4 (SPEC §1, §10), its local limits (SPEC §11), and its lidar
//! (SPEC §7) with keyed, portable noise. The agent process and the in-process engine both
//! call [`step`] and [`lidar::scan`].

pub mod kinematics;
pub mod lidar;
pub mod noise;

pub use kinematics::{AgentLimits, initial_state, step};
