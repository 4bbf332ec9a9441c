//! The subcommands of `lasso`, one module each (main.rs only dispatches).

pub mod bench_guidance;
pub mod bench_ipc;
pub mod random_formation;
pub mod roles;
pub mod run;
pub mod scenario;
