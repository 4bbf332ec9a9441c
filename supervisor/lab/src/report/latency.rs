//! The latency figures of a run that carries latency reports (real time): each process's
//! latency distribution, and its latency and lateness over time with the kills marked.

use super::histories::Context;
use super::plot::{Figure, INK, Note, Panel, Series, T_LABEL, agent_color};
use crate::record::LatencyRecord;

/// Per-process latency, as cumulative distributions drawn from every sample: each report
/// carries its histogram's buckets (9 % wide, see [`lasso_core::latency`]), so each curve
/// has a point per occupied bucket; the p50/p90/p99/max of the exact HdrHistogram are
/// marked on it.
pub fn latency_histograms(ctx: &Context, reports: &[LatencyRecord]) -> Figure {
    let panels = reports
        .iter()
        .filter(|r| r.count > 0)
        .map(|r| {
            let cdf = r.cdf();
            let marks = vec![(r.p50_us, 50.0), (r.p90_us, 90.0), (r.p99_us, 99.0), (r.max_us, 100.0)];
            let notes = [
                ("p50", r.p50_us, 50.0),
                ("p90", r.p90_us, 90.0),
                ("p99", r.p99_us, 99.0),
                ("max", r.max_us, 100.0),
            ]
            .iter()
            // The maximum's label goes left of its point, so that it stays inside.
            .map(|(n, x, y)| {
                let at = if *n == "max" { x / 2.9 } else { x * 1.08 };
                Note { x: at, y: y - 4.0, text: format!("{n} {x:.0} µs") }
            })
            .collect();
            let color = if r.is_agent() { agent_color(r.agent_id as usize) } else { INK };
            let (what, x_label) = match (r.is_agent(), r.realtime) {
                (false, _) => ("cycles", "fusion's part: newest input → commands out (µs, log scale)"),
                (true, true) => ("commands", "latency, input stamp → command at the agent (µs, log scale)"),
                (true, false) => {
                    ("commands", "latency, state published → its command at the agent (µs, log scale)")
                }
            };
            let mut series = vec![
                Series::line("every sample (bucketed)", color, cdf),
                Series::markers("p50, p90, p99, max", color, marks).width(5),
            ];
            if r.hop_p50_us.is_finite() && r.hop_p99_us.is_finite() {
                let hop = vec![(r.hop_p50_us, 50.0), (r.hop_p99_us, 99.0)];
                series.push(Series::dashed("hop fusion → agent (p50, p99)", INK, hop.clone()));
                series.push(Series::markers("", INK, hop).width(4).unlabeled());
            }
            Panel {
                title: format!("{}: {} {what}, {} deadline misses", r.process(), r.count, r.deadline_misses),
                x_label: x_label.into(),
                y_label: format!("{what} at or below (%)"),
                series,
                notes,
                y_from_zero: true,
                log_x: true,
                ..Panel::default()
            }
        })
        .collect::<Vec<_>>();
    let columns = if panels.len() <= 4 { 2 } else { (panels.len() as f64).sqrt().ceil() as usize };
    let rows = panels.len().div_ceil(columns).max(1) as u32;
    Figure {
        name: "latency".into(),
        title: format!("Latency per process, cumulative — {} ({})", ctx.scenario, ctx.source),
        panels,
        columns,
        size: (750 * columns as u32, 80 + 480 * rows),
    }
}

/// Latency and lateness over time: per process, the worst latency and the worst lateness
/// of each window of ticks, with the deadline (one period) and the kills marked, so a
/// reader sees when the misses happened.
pub fn latency_over_time(ctx: &Context, reports: &[LatencyRecord], kills_s: &[f64]) -> Figure {
    let period_us = ctx.dt_s * 1e6;
    let series_of = |r: &LatencyRecord, v: &[f32]| -> Vec<(f64, f64)> {
        let w = r.window_ticks as f64 * ctx.dt_s;
        v.iter()
            .enumerate()
            .filter(|(_, y)| **y > 0.0)
            .map(|(i, y)| ((i as f64 + 0.5) * w, f64::from(*y)))
            .collect()
    };
    let mut latency = Vec::new();
    let mut lateness = Vec::new();
    for r in reports {
        let color = if r.is_agent() { agent_color(r.agent_id as usize) } else { INK };
        if r.count > 0 {
            latency.push(Series::line(r.process(), color, series_of(r, &r.window_max_us)));
        }
        if r.realtime {
            lateness.push(Series::line(r.process(), color, series_of(r, &r.window_late_us)));
        }
    }
    let t_end = reports
        .iter()
        .map(|r| r.window_max_us.len().max(r.window_late_us.len()) as f64 * r.window_ticks as f64 * ctx.dt_s)
        .fold(0.0, f64::max);
    let marks = |series: &mut Vec<Series>| {
        let hi = series.iter().flat_map(|s| s.points.iter().map(|p| p.1)).fold(period_us, f64::max);
        for &t in kills_s {
            series.push(Series::dashed("", INK, vec![(t, 1.0), (t, hi)]).unlabeled());
        }
        series.push(Series::dashed("deadline: one period", INK, vec![(0.0, period_us), (t_end, period_us)]));
    };
    marks(&mut latency);
    let w = reports.first().map_or(1, |r| r.window_ticks);
    let mut panels = vec![Panel {
        title: format!("worst latency per {:.0} ms window{}", w as f64 * ctx.dt_s * 1e3, kill_note(kills_s)),
        x_label: T_LABEL.into(),
        y_label: "latency (µs)".into(),
        series: latency,
        y_from_zero: true,
        ..Panel::default()
    }];
    if !lateness.is_empty() {
        marks(&mut lateness);
        panels.push(Panel {
            title: "worst lateness of a period's start (fusion: input → commands out)".into(),
            x_label: T_LABEL.into(),
            y_label: "lateness (µs)".into(),
            series: lateness,
            y_from_zero: true,
            ..Panel::default()
        });
    }
    let rows = panels.len() as u32;
    Figure {
        name: "latency_over_time".into(),
        title: format!("Latency over time — {} ({})", ctx.scenario, ctx.source),
        panels,
        columns: 1,
        size: (1200, 80 + 420 * rows),
    }
}

fn kill_note(kills_s: &[f64]) -> String {
    if kills_s.is_empty() { String::new() } else { "; dashed verticals: kills".into() }
}
