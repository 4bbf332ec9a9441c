//! Monte Carlo campaigns: one scenario, many seeds, in-process runs in parallel.
//!
//! Seeds derive from one campaign seed (SplitMix64 of seed and run index), so a campaign
//! is reproducible and its runs independent. Results are gathered by run index, never by
//! completion order.

use lasso_core::scenario::Scenario;
use lasso_world::Engine;
use lasso_world::seed::run_seed;
use lasso_world::summary::{ESTIMATION_SETTLE_S, RunSummary};
use serde::Serialize;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// One run's result and its NEES time series (one entry per tick; `None` before the filter
/// exists or where NEES is undefined).
#[derive(Debug, Clone)]
pub struct RunResult {
    /// The run's summary.
    pub summary: RunSummary,
    /// NEES at every tick.
    pub nees: Vec<Option<f64>>,
    /// Tick of the filter's first estimate.
    pub first_estimate_tick: Option<u64>,
}

/// Runs `runs` seeds of `scenario` on `jobs` threads; `progress` is called after each run
/// with the number done.
pub fn run_campaign(
    scenario: &Scenario,
    campaign_seed: u64,
    runs: usize,
    jobs: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> Vec<RunResult> {
    run_campaign_varied(scenario, &[], campaign_seed, runs, jobs, progress)
}

/// As [`run_campaign`], each run with the `vars` drawn for it (`--vary`). A draw that
/// makes the scenario invalid is a run with outcome `invalid` (its reason in the detail),
/// not an abort of the campaign.
pub fn run_campaign_varied(
    scenario: &Scenario,
    vars: &[crate::vary::Variation],
    campaign_seed: u64,
    runs: usize,
    jobs: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> Vec<RunResult> {
    run_campaign_with(scenario, campaign_seed, runs, jobs, progress, &|s| {
        crate::vary::apply(s, vars, s.scenario.seed)
    })
}

/// As [`run_campaign`], each run's scenario made by `make` from `scenario` with the run's
/// seed set (`--vary`, `--formation … --agents-range`). A scenario `make` rejects is a run
/// with outcome `invalid` (its reason in the detail), not an abort of the campaign.
pub fn run_campaign_with(
    scenario: &Scenario,
    campaign_seed: u64,
    runs: usize,
    jobs: usize,
    progress: &(dyn Fn(usize) + Sync),
    make: &(dyn Fn(&Scenario) -> Result<Scenario, lasso_core::scenario::ScenarioError> + Sync),
) -> Vec<RunResult> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<RunResult>>> = Mutex::new(vec![None; runs]);
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= runs {
                        break;
                    }
                    let mut s = scenario.clone();
                    s.scenario.seed = run_seed(campaign_seed, i as u64);
                    let r = match make(&s) {
                        Ok(made) => run_one(&made),
                        Err(e) => invalid_run(&s, &e.to_string()),
                    };
                    if let Ok(mut v) = results.lock() {
                        v[i] = Some(r);
                    }
                    progress(done.fetch_add(1, Ordering::Relaxed) + 1);
                }
            });
        }
    });
    results.into_inner().unwrap_or_default().into_iter().flatten().collect()
}

fn invalid_run(s: &Scenario, reason: &str) -> RunResult {
    let summary = Engine::new(s, 0)
        .summary_without_running(&lasso_world::outcome::Outcome::Invalid { reason: reason.to_string() });
    RunResult { summary, nees: Vec::new(), first_estimate_tick: None }
}

/// One run with its NEES series.
pub fn run_one(s: &Scenario) -> RunResult {
    let mut nees = Vec::new();
    let mut first = None;
    let summary = Engine::new(s, 0).run(|r| {
        if r.estimate.is_some_and(|e| e.valid == 1) {
            first.get_or_insert(r.tick);
        }
        nees.push(r.nees);
    });
    RunResult { summary, nees, first_estimate_tick: first }
}

/// The two-sided 95 % band of χ²(4N)/N, the average NEES of N consistent runs (SPEC §9),
/// by the Wilson–Hilferty approximation (N = 50: [3.25, 4.82]).
pub fn nees_band(n_runs: usize) -> (f64, f64) {
    let k = 4.0 * n_runs as f64;
    let q = |z: f64| k * (1.0 - 2.0 / (9.0 * k) + z * (2.0 / (9.0 * k)).sqrt()).powi(3) / n_runs as f64;
    (q(-1.959_964), q(1.959_964))
}

/// What a campaign found.
#[derive(Debug, Clone, Serialize)]
pub struct CampaignReport {
    /// Scenario name.
    pub scenario: String,
    /// Runs.
    pub runs: usize,
    /// The campaign seed.
    pub campaign_seed: u64,
    /// Runs ending in contact.
    pub contacts: usize,
    /// contacts / runs.
    pub contact_rate: f64,
    /// Contacts by an end agent.
    pub contacts_by_end_agent: usize,
    /// Mean contact time, s.
    pub t_contact_mean_s: Option<f64>,
    /// Standard deviation of the contact time, s.
    pub t_contact_std_s: Option<f64>,
    /// 5th, 50th and 95th percentiles of the contact time, s.
    pub t_contact_p5_p50_p95_s: Option<[f64; 3]>,
    /// Runs per outcome name.
    pub outcomes: std::collections::BTreeMap<String, usize>,
    /// Runs that ended in `obstacle_collision` (SPEC §13), counted on their own.
    pub obstacle_collisions: usize,
    /// With obstacles: the smallest and the median over the runs of each run's
    /// `min_obstacle_clearance_m`, m; `null` without obstacles.
    pub min_obstacle_clearance_m: Option<[f64; 2]>,
    /// Lidar mode: fraction of ticks (after the filter's first second, where every run has
    /// an estimate) whose across-run average NEES lies in the 95 % band.
    pub nees_in_band_fraction: Option<f64>,
    /// The band used.
    pub nees_band: Option<[f64; 2]>,
    /// Ticks the fraction is over.
    pub nees_ticks: Option<usize>,
    /// Mean of the across-run average NEES over those ticks.
    pub nees_average: Option<f64>,
}

/// Percentile by nearest rank of a sorted slice.
fn percentile(sorted: &[f64], p: f64) -> f64 {
    let idx = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[idx.min(sorted.len() - 1)]
}

/// Summarises `results`.
pub fn report(scenario: &Scenario, campaign_seed: u64, results: &[RunResult]) -> CampaignReport {
    let mut times: Vec<f64> = results.iter().filter_map(|r| r.summary.t_contact_s).collect();
    times.sort_by(f64::total_cmp);
    let n = results.len();
    let mut outcomes = std::collections::BTreeMap::new();
    for r in results {
        *outcomes.entry(r.summary.outcome.clone()).or_insert(0) += 1;
    }
    let mean = (!times.is_empty()).then(|| times.iter().sum::<f64>() / times.len() as f64);
    let std = mean
        .filter(|_| times.len() > 1)
        .map(|m| (times.iter().map(|t| (t - m) * (t - m)).sum::<f64>() / (times.len() - 1) as f64).sqrt());
    let (band, frac, ticks, avg) = nees_consistency(scenario, results);
    let mut clearances: Vec<f64> =
        results.iter().filter_map(|r| r.summary.min_obstacle_clearance_m).collect();
    clearances.sort_by(f64::total_cmp);
    CampaignReport {
        scenario: scenario.scenario.name.clone(),
        runs: n,
        campaign_seed,
        contacts: times.len(),
        contact_rate: if n > 0 { times.len() as f64 / n as f64 } else { 0.0 },
        contacts_by_end_agent: results
            .iter()
            .filter(|r| r.summary.contact_by_end_agent == Some(true))
            .count(),
        t_contact_mean_s: mean,
        t_contact_std_s: std,
        t_contact_p5_p50_p95_s: (!times.is_empty())
            .then(|| [percentile(&times, 5.0), percentile(&times, 50.0), percentile(&times, 95.0)]),
        obstacle_collisions: outcomes.get("obstacle_collision").copied().unwrap_or(0),
        min_obstacle_clearance_m: (!clearances.is_empty())
            .then(|| [clearances[0], percentile(&clearances, 50.0)]),
        outcomes,
        nees_in_band_fraction: frac,
        nees_band: band,
        nees_ticks: ticks,
        nees_average: avg,
    }
}

type Consistency = (Option<[f64; 2]>, Option<f64>, Option<usize>, Option<f64>);

/// The across-run average NEES at every tick where every run has one: (t_s, average).
pub fn nees_series(scenario: &Scenario, results: &[RunResult]) -> Vec<(f64, f64)> {
    let end = results.iter().map(|r| r.nees.len()).min().unwrap_or(0);
    (0..end)
        .filter_map(|t| {
            let vals: Option<Vec<f64>> = results.iter().map(|r| r.nees[t]).collect();
            vals.map(|v| (t as f64 * scenario.scenario.dt_s, v.iter().sum::<f64>() / v.len() as f64))
        })
        .collect()
}

/// SPEC §9's consistency check over the runs' NEES series.
fn nees_consistency(scenario: &Scenario, results: &[RunResult]) -> Consistency {
    let results: Vec<&RunResult> = results.iter().filter(|r| r.summary.outcome != "invalid").collect();
    let Some(start) = results.iter().filter_map(|r| r.first_estimate_tick).max() else {
        return (None, None, None, None);
    };
    let settle = (ESTIMATION_SETTLE_S / scenario.scenario.dt_s).round() as u64;
    let end = results.iter().map(|r| r.nees.len()).min().unwrap_or(0) as u64;
    let (lo, hi) = nees_band(results.len());
    let mut in_band = 0;
    let mut total = 0;
    let mut sum = 0.0;
    for t in (start + settle)..end {
        let vals: Option<Vec<f64>> = results.iter().map(|r| r.nees[t as usize]).collect();
        let Some(vals) = vals else { continue };
        let avg = vals.iter().sum::<f64>() / vals.len() as f64;
        total += 1;
        sum += avg;
        if (lo..=hi).contains(&avg) {
            in_band += 1;
        }
    }
    if total == 0 {
        return (Some([lo, hi]), None, Some(0), None);
    }
    (Some([lo, hi]), Some(in_band as f64 / total as f64), Some(total), Some(sum / total as f64))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_band_for_fifty_runs_is_the_one_spec_quotes() {
        let (lo, hi) = nees_band(50);
        assert!((lo - 3.25).abs() < 0.01 && (hi - 4.82).abs() < 0.01, "[{lo}, {hi}]");
    }
}
