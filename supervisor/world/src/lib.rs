//! # lasso-world
//!
//! The world: what happens in one engagement and how it is judged, with no processes and no
//! files. The in-process [`engine`] wires the agent, target and fusion step functions with
//! plain calls, one [`tick`] at a time; the [`referee`] applies the checks that end a run
//! ([`outcome`]) and builds the run [`summary`], the same way for the engine and for the
//! multi-process supervisor; [`diagnostics`] are what the thesis plots; [`seed`] derives
//! the seed of each run of a campaign.
//!
//! Imports run one way: engine → referee → summary → outcome, diagnostics, tick.

pub mod diagnostics;
pub mod engine;
pub mod outcome;
pub mod referee;
pub mod seed;
pub mod summary;
pub mod tick;

pub use engine::Engine;
pub use outcome::Outcome;
pub use summary::{FaultReport, RunSummary, SummaryBuilder};
pub use tick::TickRecord;
