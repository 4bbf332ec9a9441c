//! # lasso-core
//!
//! The contracts every lasso process shares, and the pure geometry they all need:
//!
//! - [`messages`]: the fixed-size `#[repr(C)]` wire messages, one file per direction;
//! - [`scenario`]: the scenario file (TOML), its built-in thesis default, overrides and
//!   validation;
//! - [`geometry`], [`kinematics`], [`cone`]: 2-D vectors, relative kinematics of a pair
//!   (SPEC §2), the collision-cone function and its partials (SPEC §3) and the virtual
//!   point X (SPEC §4);
//! - [`hash`]: the documented 64-bit trajectory hash (SPEC §12).
//!
//! The math modules know nothing of clocks, files, threads or transports; the system-facing
//! ones are named for it: [`transport`] (iceoryx2 ports and the wait), [`rt`] (scheduling),
//! [`latency`] (the timing meter), [`alloc_count`] and [`machine`] (steal time, load).

pub mod alloc_count;
pub mod cone;
pub mod formation;
pub mod geometry;
pub mod hash;
pub mod integrate;
pub mod kinematics;
pub mod latency;
pub mod machine;
pub mod messages;
pub mod nees;
pub mod obstacle;
pub mod obstacle_field;
pub mod rt;
pub mod scenario;
pub mod transport;

pub use geometry::Vec2;

/// A commanded acceleration beyond this is divergence, m/s² (SPEC §11).
pub const DIVERGENCE_ACCEL_MPS2: f64 = 1e3;
