//! CSV: every column of `sim --csv` (the [`crate::csv`] schema, row for row the same
//! text), then what only a recording has.

use super::ExportError;
use crate::record::{Recording, TickFrame};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Columns after the `sim --csv` ones, for `n` agents.
fn extra_columns(n: usize) -> Vec<String> {
    let mut cols: Vec<String> =
        ["target_speed_mps", "target_lateral_accel_mps2", "target_radius_m"].map(String::from).to_vec();
    for i in 1..=n {
        for c in [
            "cmd_u_alpha_radps",
            "cmd_u_v_mps2",
            "cmd_flags",
            "limit_flags",
            "state_stamp_ns",
            "cmd_stamp_ns",
            "input_stamp_ns",
        ] {
            cols.push(format!("agent{i}_{c}"));
        }
    }
    cols.extend(["est_valid", "est_driving", "fixes", "missed_fixes"].map(String::from));
    cols
}

/// The header of the exported CSV for `n` agents: `sim --csv`'s, then the extra columns
/// (without obstacles; with them, fusion's track columns follow `sim --csv`'s with lidar, and
/// each obstacle's centre and radius come last).
pub fn extended_header(n: usize) -> String {
    format!("{},{}", crate::csv::header(n), extra_columns(n).join(","))
}

fn extra_fields(f: &TickFrame) -> Vec<String> {
    let t = &f.truth;
    let mut v: Vec<String> =
        [t.speed_mps, t.lateral_accel_mps2, t.radius_m].iter().map(|x| format!("{x}")).collect();
    for ((s, c), nx) in f.states.iter().zip(&f.commands).zip(&f.next_states) {
        v.extend([
            format!("{}", c.u_alpha_radps),
            format!("{}", c.u_v_mps2),
            c.flags.to_string(),
            nx.limit_flags.to_string(),
            s.stamp_ns.to_string(),
            c.stamp_ns.to_string(),
            c.input_stamp_ns.to_string(),
        ]);
    }
    match &f.estimate {
        Some(e) => v.extend([
            u8::from(e.valid).to_string(),
            u8::from(e.driving).to_string(),
            e.fixes.to_string(),
            e.missed_fixes.to_string(),
        ]),
        None => v.extend(std::iter::repeat_n(String::new(), 4)),
    }
    v
}

/// Writes `dir/timeseries.csv`; returns its path.
pub fn write_csv(rec: &Recording, dir: &Path) -> Result<PathBuf, ExportError> {
    let scenario = rec.scenario()?;
    let lambda = scenario.lambda_weights();
    let path = dir.join("timeseries.csv");
    let io = |source| ExportError::Io { path: path.display().to_string(), source };
    std::fs::create_dir_all(dir).map_err(io)?;
    let mut out = std::io::BufWriter::new(std::fs::File::create(&path).map_err(io)?);
    let n = rec.ticks.first().map_or(scenario.n_agents(), |t| t.states.len());
    // SPEC §13: each obstacle's centre and radius, after every other column (none without).
    let obstacles = scenario.obstacles();
    let obstacle_cols =
        (1..=obstacles.len()).flat_map(|k| ["x_m", "y_m", "radius_m"].map(|c| format!(",obstacle{k}_{c}")));
    // With lidar, fusion's track of each (`crate::csv::track_block_header`), right after
    // sim --csv's own columns, as `sim --csv` writes them.
    let tracked = crate::csv::tracked_obstacles(&scenario);
    let margin = scenario.guidance.obstacle_margin_m;
    let sim_header = if tracked.is_empty() {
        crate::csv::header(n)
    } else {
        format!("{},{}", crate::csv::header(n), crate::csv::track_block_header(tracked.len()))
    };
    writeln!(out, "{sim_header},{}{}", extra_columns(n).join(","), obstacle_cols.collect::<String>())
        .map_err(io)?;
    for f in rec.ticks.iter().filter(|f| f.states.len() == n) {
        let msgs = f.to_messages(rec.header.run_id);
        let r = msgs.record(&lambda);
        let mut fields = crate::csv::row_fields(&r);
        if !tracked.is_empty() {
            fields.extend(crate::csv::track_block_fields(&r, &tracked, margin));
        }
        fields.extend(extra_fields(f));
        for o in &obstacles {
            let c = o.centre_at(f.t_s);
            fields.extend([c.x, c.y, o.radius_m].map(|v| format!("{v}")));
        }
        writeln!(out, "{}", fields.join(",")).map_err(io)?;
    }
    out.flush().map_err(io)?;
    Ok(path)
}
