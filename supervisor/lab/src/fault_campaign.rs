//! `lasso campaign faults`: many multi-process runs, each with one random kill, against the
//! same run without it (issue 5).
//!
//! - With `restart` (lockstep), every run must end with the unkilled run's trajectory hash:
//!   the campaign counts how many do.
//! - With `degrade`, the victims are agents killed before t_grip, and the campaign reports
//!   how often the survivors still make contact.

use lasso_core::scenario::Scenario;
use lasso_processes::faults::{FaultPlan, FaultReport, Kill, KillPhase, OnDeath, random_kills};
use lasso_processes::launch::{LaunchError, LaunchOptions, run_swarm};
use lasso_world::Engine;
use lasso_world::summary::RunSummary;
use serde::Serialize;

/// One run of a fault campaign.
#[derive(Debug, Clone, Serialize)]
pub struct FaultRun {
    /// Run index.
    pub run: usize,
    /// `agent:3@5.21`.
    pub kill: String,
    /// `boundary` or `mid`.
    pub phase: String,
    /// The outcome.
    pub outcome: String,
    /// Contact time, s.
    pub t_contact_s: Option<f64>,
    /// The run's trajectory hash.
    pub trajectory_hash: String,
    /// Same hash as the run without the kill.
    pub identical: bool,
    /// The fault as the run reported it.
    pub fault: Option<FaultReport>,
}

/// What a fault campaign found.
#[derive(Debug, Clone, Serialize)]
pub struct FaultCampaign {
    /// Scenario name.
    pub scenario: String,
    /// `restart` or `degrade`.
    pub policy: String,
    /// Runs.
    pub runs: usize,
    /// The unkilled run (in-process engine; lockstep reproduces it bit for bit).
    pub reference_hash: String,
    /// The unkilled run's contact time, s.
    pub reference_t_contact_s: Option<f64>,
    /// Runs whose hash equals the reference.
    pub identical: usize,
    /// Runs that made contact.
    pub contacts: usize,
    /// Runs by outcome.
    pub outcomes: std::collections::BTreeMap<String, usize>,
    /// Median and largest detection time over the runs, ms.
    pub detected_ms_p50_max: [f64; 2],
    /// Median and largest recovery time, ms.
    pub recovered_ms_p50_max: [f64; 2],
    /// Every run.
    pub results: Vec<FaultRun>,
}

fn p50_max(mut v: Vec<f64>) -> [f64; 2] {
    if v.is_empty() {
        return [f64::NAN; 2];
    }
    v.sort_by(f64::total_cmp);
    [v[v.len() / 2], v[v.len() - 1]]
}

/// Runs `runs` multi-process lockstep runs of `scenario`, each with one kill drawn from
/// `seed`: any process at a time before the reference contact (restart), or an agent before
/// t_grip (degrade); the kill phase alternates. `progress` sees each finished run.
pub fn run_fault_campaign(
    scenario: &Scenario,
    opts: &LaunchOptions,
    policy: OnDeath,
    runs: usize,
    seed: u64,
    progress: &mut dyn FnMut(usize, &FaultRun),
) -> Result<FaultCampaign, LaunchError> {
    let reference = Engine::new(scenario, 0).run(|_| {});
    let dt = scenario.scenario.dt_s;
    let end = reference.t_contact_s.unwrap_or(reference.t_end_s);
    let (agents_only, to_s) = match policy {
        OnDeath::Degrade => (true, scenario.guidance.t_grip_s.min(end)),
        _ => (false, end),
    };
    let kills = random_kills(runs, seed, scenario.n_agents(), agents_only, dt, (to_s - dt).max(2.0 * dt));
    let mut results = Vec::with_capacity(runs);
    for (i, kill) in kills.into_iter().enumerate() {
        let phase = if i % 2 == 0 { KillPhase::Boundary } else { KillPhase::Mid };
        let plan = FaultPlan { kills: vec![kill], phase, on_death: policy, ..FaultPlan::default() };
        let report = run_swarm(scenario, &LaunchOptions { faults: plan, ..opts.clone() }, &mut |_| {})?;
        let r = fault_run(i, &kill, phase, &report.summary, &reference);
        progress(i, &r);
        results.push(r);
    }
    let mut outcomes = std::collections::BTreeMap::new();
    for r in &results {
        *outcomes.entry(r.outcome.clone()).or_insert(0) += 1;
    }
    let faults: Vec<&FaultReport> = results.iter().filter_map(|r| r.fault.as_ref()).collect();
    Ok(FaultCampaign {
        scenario: scenario.scenario.name.clone(),
        policy: policy.name().into(),
        runs,
        reference_hash: reference.trajectory_hash.clone(),
        reference_t_contact_s: reference.t_contact_s,
        identical: results.iter().filter(|r| r.identical).count(),
        contacts: results.iter().filter(|r| r.outcome == "contact").count(),
        outcomes,
        detected_ms_p50_max: p50_max(faults.iter().map(|f| f.detected_after_ms).collect()),
        recovered_ms_p50_max: p50_max(faults.iter().filter_map(|f| f.recovered_after_ms).collect()),
        results,
    })
}

fn fault_run(i: usize, kill: &Kill, phase: KillPhase, s: &RunSummary, reference: &RunSummary) -> FaultRun {
    FaultRun {
        run: i,
        kill: format!("{}@{:.2}", kill.victim, kill.at_s),
        phase: match phase {
            KillPhase::Boundary => "boundary".into(),
            KillPhase::Mid => "mid".into(),
        },
        outcome: s.outcome.clone(),
        t_contact_s: s.t_contact_s,
        trajectory_hash: s.trajectory_hash.clone(),
        identical: s.trajectory_hash == reference.trajectory_hash,
        fault: s.faults.iter().find(|f| f.cause == "scheduled" && f.pid != 0).cloned(),
    }
}
