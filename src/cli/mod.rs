//! The subcommands that have a module of their own (main.rs keeps the dispatch).

pub mod bench_guidance;
pub mod scenario;
