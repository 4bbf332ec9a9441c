//! What one tick of the world was: the record that every observer of a run sees (the
//! referee and the summary, the recorder, the CSV writer), from the engine or the swarm.

use crate::diagnostics::Diagnostics;
use lasso_core::messages::{AgentState, Command, Estimate, Phase, TargetTruth};

/// One tick as it happened: the world at tick k, the commands fusion issued for it, and
/// the agents' states at k + 1 (which carry the controls actually applied).
#[derive(Debug, Clone)]
pub struct TickRecord<'a> {
    /// k.
    pub tick: u64,
    /// k · dt, s.
    pub t_s: f64,
    /// The guidance phase.
    pub phase: Phase,
    /// Agent states at k, id order.
    pub states: &'a [AgentState],
    /// Target truth at k.
    pub truth: &'a TargetTruth,
    /// Commands for the step k → k + 1, id order.
    pub commands: &'a [Command],
    /// Agent states at k + 1.
    pub next_states: &'a [AgentState],
    /// Fusion's estimate after tick k (lidar mode).
    pub estimate: Option<&'a Estimate>,
    /// Fusion's obstacle tracks after tick k, every one, confirmed or not (lidar mode with
    /// clustering, in-process engine only; empty otherwise).
    pub tracks: &'a [lasso_core::obstacle::TrackSnapshot],
    /// Diagnostics of the world at k.
    pub diag: Diagnostics,
    /// The NEES of a valid estimate against the truth seen from X (SPEC §9), computed once
    /// for every observer ([`nees_of`]); `None` without one or where P is not positive
    /// definite.
    pub nees: Option<f64>,
}

/// The NEES of `estimate`, when it is valid, against the truth of `diag` (SPEC §9).
pub fn nees_of(estimate: Option<&Estimate>, diag: &Diagnostics) -> Option<f64> {
    estimate
        .filter(|e| e.valid == 1)
        .and_then(|e| lasso_core::nees::nees(&e.mean, &e.covariance, &diag.rel_x))
}
