//! # lasso-lab
//!
//! The lab: what is measured and kept of runs, on top of the world and the processes. The
//! flight [`record`]er and what reads it back, the thesis's figures ([`report`]), the
//! [`export`]s and the time histories' one [`csv`] schema, the Monte Carlo [`campaign`]s
//! with their perturbations ([`vary`]), the [`fault_campaign`]s, and [`bench_ipc`].

pub mod bench_ipc;
pub mod campaign;
pub mod csv;
pub mod delay_campaign;
pub mod export;
pub mod fault_campaign;
pub mod record;
pub mod report;
pub mod vary;
