//! # lasso-fusion
//!
//! The fusion process's mathematics, pure (no transport, no clock):
//!
//! - [`guidance`]: the caging law A U = Y solved with the pseudoinverse (SPEC §5) and the
//!   gripping law of the end agents (SPEC §6);
//! - [`step`]: the fusion step, which turns the agents' states (and the target's truth, or
//!   later its estimate) into every agent's [`lasso_core::messages::Command`].

pub mod guidance;
pub mod step;

pub use step::{Fusion, FusionConfig};
