//! The subcommands of `lasso`, one module each (main.rs only dispatches), and what several
//! of them share ([`common`]).

pub mod bench;
pub mod bench_guidance;
pub mod bench_ipc;
pub mod campaign;
pub mod clean;
pub mod common;
pub mod export;
pub mod random_formation;
pub mod report;
pub mod roles;
pub mod run;
pub mod scenario;
pub mod sim;
