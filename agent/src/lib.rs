//! # lasso-agent
//!
//! One agent's own mathematics, pure: its unicycle kinematics with the controls held over a
//! step and integrated with RK4 (SPEC §1, §10), and its local limits (SPEC §11). The agent
//! process and the in-process engine both call [`step`].

pub mod kinematics;

pub use kinematics::{AgentLimits, initial_state, step};
