//! # lasso-supervisor
//!
//! The supervisor's side of a run: the in-process [`engine`] that wires the agent, target and
//! fusion step functions with plain calls; the world checks that end a run ([`outcome`]);
//! the diagnostics the thesis plots ([`diagnostics`]); the run [`summary`] and its [`csv`]
//! time histories.

pub mod bench_ipc;
pub mod campaign;
pub mod csv;
pub mod diagnostics;
pub mod engine;
pub mod export;
pub mod fault_campaign;
pub mod faults;
pub mod launch;
pub mod outcome;
pub mod record;
pub mod referee;
pub mod report;
pub mod rogue;
pub mod summary;
mod supervise;
pub mod vary;

pub use engine::{Engine, TickRecord};
pub use outcome::Outcome;
pub use summary::{RunSummary, SummaryBuilder};
