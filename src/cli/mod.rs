//! The subcommands of `lasso`, one module each (main.rs only dispatches).
pub mod bench_ipc;
pub mod roles;
pub mod run;
