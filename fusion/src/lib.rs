//! # lasso-fusion
//!
//! The fusion process's mathematics, pure (no transport, no clock):
//!
//! - [`guidance`]: the caging law A U = Y solved with the pseudoinverse (SPEC §5) and the
//!   gripping law of the end agents (SPEC §6);
//! - [`merge`], [`circle_fit`], [`ekf`]: the translated point-cloud merge (SPEC §7), the
//!   known-radius circle fit by Levenberg–Marquardt (SPEC §8) and the continuous–discrete
//!   EKF of the target relative to X (SPEC §9);
//! - [`cluster`], [`tracks`]: Euclidean clustering of the merged cloud on a k-d tree, the
//!   target's cluster gated against the EKF, and the obstacles' tracks (issue 14);
//! - [`step`]: the fusion step, which turns the agents' states (and the target's truth, or
//!   later its estimate) into every agent's [`lasso_core::messages::Command`].

pub mod circle_fit;
pub mod cluster;
pub mod ekf;
pub mod estimator;
pub mod guidance;
pub mod merge;
pub mod process;
#[cfg(target_arch = "x86_64")]
pub(crate) mod simd;
pub(crate) mod sincos;
pub mod step;
pub mod tracks;

pub use step::{Fusion, FusionConfig, FusionInput, FusionOutput};
