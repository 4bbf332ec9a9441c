//! A campaign's files: `campaign.json` (the report and every run) and its plot (contact
//! rate and failures by outcome, the contact-time histogram with p5/p50/p95, and the
//! outcome against the first varied key).

use super::ReportError;
use super::plot::{self, Bar, Bars, Figure, Format, INK, Note, PALETTE, Panel, Series};
use crate::campaign::{CampaignReport, RunResult};
use crate::vary::Variation;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One run of a campaign, as the JSON file lists it.
#[derive(Debug, Clone, Serialize)]
pub struct RunRow {
    /// Run index.
    pub index: usize,
    /// The run's seed.
    pub seed: u64,
    /// Outcome name.
    pub outcome: String,
    /// Why it diverged, collided, was invalid.
    pub outcome_detail: Option<String>,
    /// Contact time, s.
    pub t_contact_s: Option<f64>,
    /// The agent that touched.
    pub contact_agent: Option<u32>,
    /// Contact by agent 1 or n.
    pub contact_by_end_agent: Option<bool>,
    /// End of the run, s.
    pub t_end_s: f64,
    /// The value drawn for each `--vary` key.
    pub values: BTreeMap<String, f64>,
}

/// The JSON file: the report's fields, the variations and every run.
#[derive(Debug, Clone, Serialize)]
pub struct CampaignFile<'a> {
    /// The summary table's numbers.
    #[serde(flatten)]
    pub report: &'a CampaignReport,
    /// The `--vary` arguments, as given.
    pub varied: Vec<String>,
    /// Every run, by index.
    pub run_results: Vec<RunRow>,
}

/// The rows of `results`, with each run's draws of `vars` (drawn again from its seed,
/// exactly as the campaign drew them).
pub fn rows(results: &[RunResult], vars: &[Variation]) -> Vec<RunRow> {
    results
        .iter()
        .enumerate()
        .map(|(index, r)| {
            let s = &r.summary;
            RunRow {
                index,
                seed: s.seed,
                outcome: s.outcome.clone(),
                outcome_detail: s.outcome_detail.clone(),
                t_contact_s: s.t_contact_s,
                contact_agent: s.contact_agent,
                contact_by_end_agent: s.contact_by_end_agent,
                t_end_s: s.t_end_s,
                values: vars.iter().enumerate().map(|(j, v)| (v.key.clone(), v.draw(s.seed, j))).collect(),
            }
        })
        .collect()
}

pub(crate) fn outcome_color(name: &str) -> plotters::style::RGBColor {
    match name {
        "contact" => PALETTE[2],
        "timeout" => PALETTE[7],
        "diverged" => PALETTE[3],
        "agent_collision" => PALETTE[4],
        "obstacle_collision" => PALETTE[0],
        "aborted" => PALETTE[5],
        "invalid" => PALETTE[6],
        _ => PALETTE[1],
    }
}

/// The campaign figure.
pub fn figure(report: &CampaignReport, rows: &[RunRow], vars: &[Variation]) -> Figure {
    let mut panels = Vec::new();
    // Outcomes, contact first.
    let mut names: Vec<&String> = report.outcomes.keys().collect();
    names.sort_by_key(|n| (n.as_str() != "contact", n.to_string()));
    let n = report.runs.max(1) as f64;
    let mut bars = Vec::new();
    let mut notes = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let count = report.outcomes[*name] as f64;
        bars.push(Bars {
            label: None,
            bars: vec![Bar { x0: i as f64 - 0.4, x1: i as f64 + 0.4, height: count }],
            color: outcome_color(name),
        });
        // The name above the count, every other pair raised by two lines, so that long
        // names of neighbouring bars ("obstacle_collision", "timeout") do not run together.
        let lift = if i % 2 == 1 { 0.10 * n } else { 0.0 };
        notes.push(Note {
            x: i as f64 - 0.38,
            y: count + 0.03 * n + lift,
            text: format!("{count:.0} ({:.1} %)", 100.0 * count / n),
        });
        notes.push(Note { x: i as f64 - 0.38, y: count + 0.08 * n + lift, text: (*name).clone() });
    }
    panels.push(Panel {
        title: format!(
            "outcomes of {} runs: contact rate {:.1} % ({} by an end agent)",
            report.runs,
            100.0 * report.contact_rate,
            report.contacts_by_end_agent
        ),
        x_label: "outcome".into(),
        y_label: "runs".into(),
        bars,
        notes,
        y_from_zero: true,
        hide_x_ticks: true,
        ..Panel::default()
    });
    // Contact times.
    let mut times: Vec<f64> = rows.iter().filter_map(|r| r.t_contact_s).collect();
    times.sort_by(f64::total_cmp);
    if let (Some(&lo), Some(&hi)) = (times.first(), times.last()) {
        let width = ((hi - lo) / 40.0).max(0.05);
        let bins = ((hi - lo) / width).floor() as usize + 1;
        let mut counts = vec![0usize; bins];
        for t in &times {
            counts[(((t - lo) / width) as usize).min(bins - 1)] += 1;
        }
        let bars = counts
            .iter()
            .enumerate()
            .map(|(i, &c)| Bar {
                x0: lo + i as f64 * width,
                x1: lo + (i + 1) as f64 * width,
                height: c as f64,
            })
            .collect();
        let peak = counts.iter().copied().max().unwrap_or(1) as f64;
        let mut series = Vec::new();
        if let Some(p) = report.t_contact_p5_p50_p95_s {
            for (j, (name, v)) in ["p5", "p50", "p95"].iter().zip(p).enumerate() {
                series.push(Series::dashed(
                    format!("{name} {v:.2} s"),
                    [PALETTE[0], INK, PALETTE[3]][j],
                    vec![(v, 0.0), (v, peak)],
                ));
            }
        }
        panels.push(Panel {
            title: format!(
                "contact time of the {} contacts: mean {:.2} s, std {:.2} s",
                times.len(),
                report.t_contact_mean_s.unwrap_or(f64::NAN),
                report.t_contact_std_s.unwrap_or(0.0)
            ),
            x_label: "contact time (s)".into(),
            y_label: "runs per bin".into(),
            bars: vec![Bars { label: Some(format!("runs ({width:.2} s bins)")), bars, color: PALETTE[2] }],
            series,
            y_from_zero: true,
            ..Panel::default()
        });
    }
    // Outcome against the first varied key.
    if let Some(v) = vars.first() {
        let mut series = Vec::new();
        for name in &names {
            let pts: Vec<(f64, f64)> = rows
                .iter()
                .filter(|r| &&r.outcome == name)
                .filter_map(|r| r.values.get(&v.key).map(|x| (*x, r.t_contact_s.unwrap_or(r.t_end_s))))
                .collect();
            series.push(Series::markers(name.as_str(), outcome_color(name), pts).width(4));
        }
        panels.push(Panel {
            title: format!("each run: {} against the time it ended", v.key),
            x_label: v.key.clone(),
            y_label: "contact time, or end of the run (s)".into(),
            series,
            ..Panel::default()
        });
    }
    let columns = panels.len().min(3);
    Figure {
        name: "campaign".into(),
        title: format!(
            "Campaign — {} ({} runs, campaign seed {})",
            report.scenario, report.runs, report.campaign_seed
        ),
        size: (720 * columns as u32, 700),
        panels,
        columns,
    }
}

/// Writes `dir/campaign.json` and `dir/campaign.<png|svg>`; returns their paths.
pub fn write(
    dir: &Path,
    format: Format,
    report: &CampaignReport,
    results: &[RunResult],
    vars: &[Variation],
    varied_args: &[String],
) -> Result<Vec<PathBuf>, ReportError> {
    let io = |source: std::io::Error| ReportError::Io { path: dir.display().to_string(), source };
    std::fs::create_dir_all(dir).map_err(io)?;
    let rows = rows(results, vars);
    let file = CampaignFile { report, varied: varied_args.to_vec(), run_results: rows.clone() };
    let json_path = dir.join("campaign.json");
    let text = serde_json::to_string_pretty(&file).map_err(|e| io(std::io::Error::other(e)))?;
    std::fs::write(&json_path, text).map_err(io)?;
    let plot_path = plot::save(&figure(report, &rows, vars), dir, format)?;
    Ok(vec![json_path, plot_path])
}
