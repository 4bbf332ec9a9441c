//! `lasso report`: the thesis's figures from any recording, and the campaign plot.

pub mod campaign;
pub mod figures;
pub mod histories;
pub mod latency;
pub mod plot;
mod png;

use crate::record::Recording;
pub use plot::Format;
use std::path::{Path, PathBuf};

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The recording's scenario does not parse (written by an incompatible build).
    #[error("the recording's scenario: {0}")]
    Scenario(#[from] lasso_core::scenario::ScenarioError),
    /// The recording has no tick to plot.
    #[error("the recording has no complete tick")]
    NoTicks,
    /// The output directory could not be made.
    #[error("creating {path}: {source}")]
    Io {
        /// The directory.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A figure could not be drawn.
    #[error(transparent)]
    Plot(#[from] plot::PlotError),
}

/// What a report wrote and left out.
#[derive(Debug, Clone)]
pub struct Written {
    /// Each figure's file and what it shows.
    pub figures: Vec<(PathBuf, String)>,
    /// Figures left out, and why.
    pub omitted: Vec<(&'static str, &'static str)>,
}

/// Draws every figure of `rec` into `dir` (created if needed).
pub fn write_report(rec: &Recording, dir: &Path, format: Format) -> Result<Written, ReportError> {
    let scenario = rec.scenario()?;
    let h = histories::Histories::of(rec, &scenario.lambda_weights());
    if h.is_empty() {
        return Err(ReportError::NoTicks);
    }
    std::fs::create_dir_all(dir)
        .map_err(|source| ReportError::Io { path: dir.display().to_string(), source })?;
    let ctx = histories::Context {
        scenario: scenario.scenario.name.clone(),
        source: rec.header.source.clone(),
        open_end_deg: scenario.guidance.open_end_deg,
        dt_s: scenario.scenario.dt_s,
        obstacles: scenario.obstacles(),
        min_obstacle_clearance_m: rec
            .summary
            .as_ref()
            .and_then(|s| s.get("min_obstacle_clearance_m"))
            .and_then(|v| v.as_f64()),
        obstacle_margin_m: scenario.guidance.avoid_obstacles.then_some(scenario.guidance.obstacle_margin_m),
    };
    let mut written = Vec::new();
    let kills_s: Vec<f64> = rec.faults.iter().filter(|f| f.pid != 0).map(|f| f.at_s).collect();
    for (fig, what) in figures::all(&h, &ctx, &rec.latency, &kills_s) {
        written.push((plot::save(&fig, dir, format)?, what));
    }
    Ok(Written { figures: written, omitted: figures::omitted(&h, &rec.latency) })
}
