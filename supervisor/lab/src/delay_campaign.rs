//! `lasso campaign delay`: how much radio latency does the law survive (issue 13 item 6)?
//! Real-time runs over hosts, every link a radio with one-way delay D (and loss P), for each
//! D of a grid, a few runs each, one after another; per delay the contact rate, the contact
//! time (mean, min, max) and the worst agent's latency p99; a JSON file and a plot of the
//! contact rate and the contact time against D.
//!
//! **Why a campaign kind of its own, and not `--vary link.delay_ms=…`.** `--vary` draws a
//! scenario key per run from a distribution, for in-process runs in parallel. The delay is
//! neither: it is an option of the links (`--link-delay-ms`, `FaultPlan::link_delay_ms`),
//! not a scenario key, the question wants a fixed grid of delays with the same runs
//! repeated at each, and the runs are real-time processes that must never run beside each
//! other on 2 cores (they would measure each other). So: an explicit grid
//! (`--delays-ms 0,10,30,100`), runs in sequence, progress after every run.
//!
//! - **Seeds.** Run i at every delay has the same scenario seed, `run_seed(campaign seed, i)`
//!   (common random numbers: the keyed radio losses and, in lidar mode, the noise are the
//!   same draws at every D, so a difference between delays is the delay's). Each run's seed
//!   and the `lasso run` command that replays it are in the JSON. A real-time run's timing
//!   is not reproducible, so a replay is the same experiment, not the same bits.
//! - **What a run reports.** The outcome, the contact time and agent, the agents' latency
//!   (the worst agent's p99, the median of their fusion → agent hop p50), and how many
//!   ticks the agents held their last command or flew straight (commands that came too
//!   late). A run that fails to start or to finish (a handshake that times out, say) is
//!   recorded with outcome `error` and its message, counted as not a contact, and the
//!   campaign goes on; an interrupted run (Ctrl-C) ends the campaign with what it has.

use crate::report::ReportError;
use crate::report::plot::{self, Figure, Format, INK, PALETTE, Panel, Series};
use lasso_core::messages::{LatencyReport, TARGET_ID};
use lasso_core::scenario::Scenario;
use lasso_processes::launch::{LaunchOptions, run_swarm};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// One run of the campaign.
#[derive(Debug, Clone, Serialize)]
pub struct DelayRun {
    /// The links' one-way delay, ms.
    pub delay_ms: f64,
    /// The run's index at its delay (0-based; the same index has the same seed at every delay).
    pub run: usize,
    /// The scenario seed of the run.
    pub seed: u64,
    /// `contact`, `timeout`, …, or `error` (the run did not complete; see `error`).
    pub outcome: String,
    /// Contact time, s.
    pub t_contact_s: Option<f64>,
    /// The agent that made contact.
    pub contact_agent: Option<u32>,
    /// When the run ended (contact, collision, timeout, …), s of the engagement.
    pub t_end_s: Option<f64>,
    /// The worst agent's latency p99 (newest input → its command), µs.
    pub worst_agent_p99_us: Option<f64>,
    /// The median of the agents' fusion → agent hop p50, µs.
    pub hop_p50_us: Option<f64>,
    /// Ticks the agents held their last command (every agent's, summed).
    pub held_ticks: u64,
    /// Ticks the agents flew straight after holding (summed).
    pub straight_ticks: u64,
    /// Why the run did not complete, if it did not.
    pub error: Option<String>,
    /// The command that replays the run.
    pub replay: String,
}

/// The runs of one delay, summarised.
#[derive(Debug, Clone, Serialize)]
pub struct DelayRow {
    /// The links' one-way delay, ms.
    pub delay_ms: f64,
    /// Runs.
    pub runs: usize,
    /// Runs that made contact.
    pub contacts: usize,
    /// contacts / runs.
    pub contact_rate: f64,
    /// Mean, smallest and largest contact time of the contacts, s.
    pub t_contact_mean_s: Option<f64>,
    /// Smallest contact time, s.
    pub t_contact_min_s: Option<f64>,
    /// Largest contact time, s.
    pub t_contact_max_s: Option<f64>,
    /// The worst agent's p99 over every run of the delay, µs.
    pub worst_agent_p99_us: Option<f64>,
    /// Runs by outcome.
    pub outcomes: std::collections::BTreeMap<String, usize>,
}

/// What a delay campaign found (`DIR/delay.json`).
#[derive(Debug, Clone, Serialize)]
pub struct DelayCampaign {
    /// Scenario name.
    pub scenario: String,
    /// The scenario file, if not the built-in thesis.
    pub scenario_file: Option<String>,
    /// The `--set` overrides, in order.
    pub set: Vec<String>,
    /// The placement (`per-agent`).
    pub placement: String,
    /// Hosts.
    pub hosts: u32,
    /// The links' loss probability, every delay.
    pub link_loss: f64,
    /// The campaign seed.
    pub campaign_seed: u64,
    /// Runs per delay.
    pub runs_per_delay: usize,
    /// The delays, ms, in the order run.
    pub delays_ms: Vec<f64>,
    /// The in-process run of the same scenario (`lasso sim`, no radio): its outcome.
    pub sim_outcome: String,
    /// Its contact time, s.
    pub sim_t_contact_s: Option<f64>,
    /// One row per delay.
    pub rows: Vec<DelayRow>,
    /// Every run, in the order run.
    pub results: Vec<DelayRun>,
    /// The campaign ended early (interrupted).
    pub interrupted: bool,
}

/// What the campaign is, besides the scenario and the launch options.
#[derive(Debug, Clone)]
pub struct DelayPlan {
    /// The delays, ms (each finite, ≥ 0).
    pub delays_ms: Vec<f64>,
    /// Runs per delay.
    pub runs_per_delay: usize,
    /// The links' loss probability, in [0, 1).
    pub link_loss: f64,
    /// The campaign seed.
    pub seed: u64,
    /// `--hosts` as given (for the replay command and the report).
    pub placement: String,
    /// The scenario file and `--set` overrides as given (for the replay command).
    pub scenario_file: Option<String>,
    /// `--set` overrides.
    pub set: Vec<String>,
    /// `--hold-ms` of the runs.
    pub hold_ms: u64,
}

fn agents(reports: &[LatencyReport]) -> Vec<&LatencyReport> {
    reports.iter().filter(|r| r.header.sender_id < TARGET_ID).collect()
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

/// `lasso run` replaying one run: its delay, loss, hosts, scenario and seed.
fn replay(plan: &DelayPlan, delay_ms: f64, seed: u64) -> String {
    let mut c = format!("lasso run --mode realtime --hosts {:?} --hold-ms {}", plan.placement, plan.hold_ms);
    if let Some(f) = &plan.scenario_file {
        c.push_str(&format!(" --scenario {f}"));
    }
    for s in &plan.set {
        c.push_str(&format!(" --set {s:?}"));
    }
    c.push_str(&format!(" --set scenario.seed={seed} --link-delay-ms {delay_ms}"));
    if plan.link_loss > 0.0 {
        c.push_str(&format!(" --link-loss {}", plan.link_loss));
    }
    c
}

/// Runs the campaign: for each delay, `runs_per_delay` real-time runs of `scenario` with
/// `opts` (real time, over hosts; its faults are replaced by the radio's), in sequence.
/// `progress(done, total, run)` sees each finished run.
pub fn run_delay_campaign(
    scenario: &Scenario,
    opts: &LaunchOptions,
    plan: &DelayPlan,
    progress: &mut dyn FnMut(usize, usize, &DelayRun),
) -> DelayCampaign {
    let sim = lasso_world::Engine::new(scenario, 0).run(|_| {});
    let total = plan.delays_ms.len() * plan.runs_per_delay;
    let mut results = Vec::with_capacity(total);
    let mut interrupted = false;
    'delays: for &delay_ms in &plan.delays_ms {
        for i in 0..plan.runs_per_delay {
            let seed = lasso_world::seed::run_seed(plan.seed, i as u64);
            let mut s = scenario.clone();
            s.scenario.seed = seed;
            let mut o = opts.clone();
            o.faults.link_delay_ms = delay_ms;
            o.faults.link_loss = plan.link_loss;
            let run = match run_swarm(&s, &o, &mut |_| {}) {
                Ok(rep) => {
                    let a = agents(&rep.latency);
                    DelayRun {
                        delay_ms,
                        run: i,
                        seed,
                        outcome: rep.summary.outcome.clone(),
                        t_contact_s: rep.summary.t_contact_s,
                        contact_agent: rep.summary.contact_agent,
                        t_end_s: Some(rep.summary.t_end_s),
                        worst_agent_p99_us: a.iter().map(|r| r.p99_us).reduce(f64::max),
                        hop_p50_us: median(a.iter().map(|r| r.hop_p50_us).collect()),
                        held_ticks: a.iter().map(|r| r.held_ticks).sum(),
                        straight_ticks: a.iter().map(|r| r.straight_ticks).sum(),
                        error: None,
                        replay: replay(plan, delay_ms, seed),
                    }
                }
                Err(e) => DelayRun {
                    delay_ms,
                    run: i,
                    seed,
                    outcome: "error".into(),
                    t_contact_s: None,
                    contact_agent: None,
                    t_end_s: None,
                    worst_agent_p99_us: None,
                    hop_p50_us: None,
                    held_ticks: 0,
                    straight_ticks: 0,
                    error: Some(e.to_string()),
                    replay: replay(plan, delay_ms, seed),
                },
            };
            progress(results.len() + 1, total, &run);
            let stop = run.outcome == "interrupted";
            results.push(run);
            if stop {
                interrupted = true;
                break 'delays;
            }
        }
    }
    let rows = plan
        .delays_ms
        .iter()
        .map(|&d| row(d, &results.iter().filter(|r| r.delay_ms == d).collect::<Vec<_>>()))
        .filter(|r| r.runs > 0)
        .collect();
    DelayCampaign {
        scenario: scenario.scenario.name.clone(),
        scenario_file: plan.scenario_file.clone(),
        set: plan.set.clone(),
        placement: plan.placement.clone(),
        hosts: opts.hosts.as_ref().map_or(1, |p| p.hosts),
        link_loss: plan.link_loss,
        campaign_seed: plan.seed,
        runs_per_delay: plan.runs_per_delay,
        delays_ms: plan.delays_ms.clone(),
        sim_outcome: sim.outcome.clone(),
        sim_t_contact_s: sim.t_contact_s,
        rows,
        results,
        interrupted,
    }
}

fn row(delay_ms: f64, runs: &[&DelayRun]) -> DelayRow {
    let times: Vec<f64> =
        runs.iter().filter(|r| r.outcome == "contact").filter_map(|r| r.t_contact_s).collect();
    let mut outcomes = std::collections::BTreeMap::new();
    for r in runs {
        *outcomes.entry(r.outcome.clone()).or_insert(0) += 1;
    }
    let contacts = runs.iter().filter(|r| r.outcome == "contact").count();
    DelayRow {
        delay_ms,
        runs: runs.len(),
        contacts,
        contact_rate: contacts as f64 / runs.len().max(1) as f64,
        t_contact_mean_s: (!times.is_empty()).then(|| times.iter().sum::<f64>() / times.len() as f64),
        t_contact_min_s: times.iter().copied().reduce(f64::min),
        t_contact_max_s: times.iter().copied().reduce(f64::max),
        worst_agent_p99_us: runs.iter().filter_map(|r| r.worst_agent_p99_us).reduce(f64::max),
        outcomes,
    }
}

/// The campaign's figure, against the delay: the contact rate; the contact time of every
/// contact (markers), their mean (line) and the in-process run's (dashed); and when every
/// run ended, coloured by outcome (a collision ends early, a timeout at `t_max_s`).
pub fn figure(c: &DelayCampaign) -> Figure {
    let rate: Vec<(f64, f64)> = c.rows.iter().map(|r| (r.delay_ms, 100.0 * r.contact_rate)).collect();
    let rate_panel = Panel {
        title: format!("contact rate ({} runs per delay)", c.runs_per_delay),
        x_label: "links' one-way delay D (ms)".into(),
        y_label: "runs with contact (%)".into(),
        series: vec![
            Series::line("contact rate", PALETTE[0], rate.clone()),
            Series::markers("each delay", PALETTE[0], rate).width(5).unlabeled(),
        ],
        y_from_zero: true,
        ..Panel::default()
    };
    let runs: Vec<(f64, f64)> = c
        .results
        .iter()
        .filter(|r| r.outcome == "contact")
        .filter_map(|r| Some((r.delay_ms, r.t_contact_s?)))
        .collect();
    let mean: Vec<(f64, f64)> =
        c.rows.iter().map(|r| (r.delay_ms, r.t_contact_mean_s.unwrap_or(f64::NAN))).collect();
    let mut series = vec![
        Series::markers("each contact", PALETTE[2], runs).width(4),
        Series::line("mean of the contacts", PALETTE[0], mean),
    ];
    if let (Some(t), Some(lo), Some(hi)) = (
        c.sim_t_contact_s,
        c.delays_ms.iter().copied().reduce(f64::min),
        c.delays_ms.iter().copied().reduce(f64::max),
    ) {
        series.push(Series::dashed(format!("sim, no radio: {t:.2} s"), INK, vec![(lo, t), (hi, t)]));
    }
    let time_panel = Panel {
        title: "contact time of the contacts".into(),
        x_label: "links' one-way delay D (ms)".into(),
        y_label: "contact time (s)".into(),
        series,
        ..Panel::default()
    };
    // Every run's end, by outcome: where the law stops surviving, and how it fails.
    let mut names: Vec<&str> = c.results.iter().map(|r| r.outcome.as_str()).collect();
    names.sort_by_key(|n| (*n != "contact", n.to_string()));
    names.dedup();
    let ends = names
        .iter()
        .map(|name| {
            let pts = c
                .results
                .iter()
                .filter(|r| r.outcome == *name)
                .filter_map(|r| Some((r.delay_ms, r.t_end_s?)))
                .collect();
            Series::markers(*name, crate::report::campaign::outcome_color(name), pts).width(4)
        })
        .collect();
    let end_panel = Panel {
        title: "every run: when it ended, by outcome".into(),
        x_label: "links' one-way delay D (ms)".into(),
        y_label: "end of the run (s)".into(),
        series: ends,
        y_from_zero: true,
        ..Panel::default()
    };
    let loss = if c.link_loss > 0.0 { format!(", loss {}", c.link_loss) } else { String::new() };
    Figure {
        name: "delay".into(),
        title: format!(
            "Radio delay — {} over {} hosts ({}), real time{loss}, campaign seed {}",
            c.scenario, c.hosts, c.placement, c.campaign_seed
        ),
        panels: vec![rate_panel, time_panel, end_panel],
        columns: 3,
        size: (2160, 700),
    }
}

/// Writes `dir/delay.json` and `dir/delay.<png|svg>`; returns their paths.
pub fn write(dir: &Path, format: Format, c: &DelayCampaign) -> Result<Vec<PathBuf>, ReportError> {
    let io = |source: std::io::Error| ReportError::Io { path: dir.display().to_string(), source };
    std::fs::create_dir_all(dir).map_err(io)?;
    let json_path = dir.join("delay.json");
    let text = serde_json::to_string_pretty(c).map_err(|e| io(std::io::Error::other(e)))?;
    std::fs::write(&json_path, text).map_err(io)?;
    let plot_path = plot::save(&figure(c), dir, format)?;
    Ok(vec![json_path, plot_path])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(delay_ms: f64, outcome: &str, t: Option<f64>, p99: f64) -> DelayRun {
        DelayRun {
            delay_ms,
            run: 0,
            seed: 1,
            outcome: outcome.into(),
            t_contact_s: t,
            contact_agent: t.map(|_| 4),
            t_end_s: t,
            worst_agent_p99_us: Some(p99),
            hop_p50_us: None,
            held_ticks: 0,
            straight_ticks: 0,
            error: None,
            replay: String::new(),
        }
    }

    #[test]
    fn a_row_counts_only_contacts_in_the_rate_and_the_times_and_keeps_the_worst_p99() {
        let runs = [
            run(30.0, "contact", Some(14.0), 100.0),
            run(30.0, "timeout", None, 900.0),
            run(30.0, "contact", Some(15.0), 300.0),
        ];
        let r = row(30.0, &runs.iter().collect::<Vec<_>>());
        assert_eq!((r.runs, r.contacts), (3, 2));
        assert!((r.contact_rate - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(
            (r.t_contact_mean_s, r.t_contact_min_s, r.t_contact_max_s),
            (Some(14.5), Some(14.0), Some(15.0))
        );
        assert_eq!(r.worst_agent_p99_us, Some(900.0));
        assert_eq!(r.outcomes.get("timeout"), Some(&1));
    }

    #[test]
    fn the_replay_command_names_the_seed_the_delay_the_loss_and_the_overrides() {
        let plan = DelayPlan {
            delays_ms: vec![10.0],
            runs_per_delay: 1,
            link_loss: 0.2,
            seed: 1,
            placement: "per-agent".into(),
            scenario_file: Some("scenarios/thesis-lidar.toml".into()),
            set: vec!["scenario.t_max_s=3".into()],
            hold_ms: 500,
        };
        assert_eq!(
            replay(&plan, 10.0, 42),
            "lasso run --mode realtime --hosts \"per-agent\" --hold-ms 500 --scenario scenarios/thesis-lidar.toml \
             --set \"scenario.t_max_s=3\" --set scenario.seed=42 --link-delay-ms 10 --link-loss 0.2"
        );
    }
}
