//! The project's one CSV schema: the time histories the thesis plots (its figures 9–17).
//! One row per tick; later exports extend it with more columns at the end.

use lasso_core::messages::AgentState;
use lasso_world::TickRecord;
use std::io::{self, Write};

/// The header row for `n` agents.
pub fn header(n: usize) -> String {
    let mut cols: Vec<String> = vec!["t_s".into(), "tick".into(), "phase".into()];
    for i in 1..=n {
        for c in [
            "x_m",
            "y_m",
            "heading_deg",
            "speed_mps",
            "u_alpha_radps",
            "u_v_mps2",
            "accel_lat_mps2",
            "accel_lon_mps2",
        ] {
            cols.push(format!("agent{i}_{c}"));
        }
    }
    for c in [
        "target_x_m",
        "target_y_m",
        "target_heading_deg",
        "x_x_m",
        "x_y_m",
        "r_x_m",
        "theta_x_deg",
        "v_r_x_mps",
        "v_theta_x_mps",
        "y_x_m2",
    ] {
        cols.push(c.into());
    }
    for i in 1..n {
        cols.push(format!("r_{i}_{}_m", i + 1));
    }
    cols.push(format!("r_1_{n}_m"));
    cols.push(format!("theta_1_{n}_deg"));
    // Lidar mode (blank otherwise): the fix, the estimate and its 3σ, the NEES (SPEC §9).
    for c in [
        "fix_r_m",
        "fix_theta_deg",
        "est_r_m",
        "est_theta_deg",
        "est_v_r_mps",
        "est_v_theta_mps",
        "est_r_3sigma_m",
        "est_theta_3sigma_deg",
        "est_v_r_3sigma_mps",
        "est_v_theta_3sigma_mps",
        "nees",
    ] {
        cols.push(c.into());
    }
    cols.join(",")
}

/// The lateral (V u_α) and longitudinal (u_V) accelerations of an agent over the step
/// from `state` to `next`, which carries the controls applied, m/s².
pub fn applied_accels(state: &AgentState, next: &AgentState) -> (f64, f64) {
    (state.speed_mps * next.applied_u_alpha_radps, next.applied_u_v_mps2)
}

/// The fields of one row, in [`header`] order (blank where a value does not exist).
pub fn row_fields(r: &TickRecord<'_>) -> Vec<String> {
    let mut v: Vec<String> = vec![format!("{}", r.t_s), r.tick.to_string(), r.phase.name().into()];
    for (s, nx) in r.states.iter().zip(r.next_states) {
        let (ua, uv) = (nx.applied_u_alpha_radps, nx.applied_u_v_mps2);
        let (lat, lon) = applied_accels(s, nx);
        for x in [s.position_m[0], s.position_m[1], s.heading_rad.to_degrees(), s.speed_mps, ua, uv, lat, lon]
        {
            v.push(format!("{x}"));
        }
    }
    let d = &r.diag;
    let y = d.y_x_m2.map_or(String::new(), |y| format!("{y}"));
    for x in [
        r.truth.position_m[0],
        r.truth.position_m[1],
        r.truth.heading_rad.to_degrees(),
        d.x.x,
        d.x.y,
        d.rel_x.r_m,
        d.rel_x.theta_rad.to_degrees(),
        d.rel_x.v_r_mps,
        d.rel_x.v_theta_mps,
    ] {
        v.push(format!("{x}"));
    }
    v.push(y);
    v.extend(d.chain_m.iter().map(|x| format!("{x}")));
    v.push(format!("{}", d.r_1n_m));
    v.push(format!("{}", d.theta_1n_rad.to_degrees()));
    let deg = 1f64.to_degrees();
    match r.estimate {
        Some(e) => {
            if e.fix_valid == 1 {
                v.push(format!("{}", e.fix[0]));
                v.push(format!("{}", e.fix[1].to_degrees()));
            } else {
                v.extend([String::new(), String::new()]);
            }
            if e.valid == 1 {
                let sd = e.sigmas();
                let scale = [1.0, deg, 1.0, 1.0];
                v.extend((0..4).map(|i| format!("{}", e.mean[i] * scale[i])));
                v.extend((0..4).map(|i| format!("{}", 3.0 * sd[i] * scale[i])));
                let nees = lasso_core::nees::nees(&e.mean, &e.covariance, &d.rel_x);
                v.push(nees.map_or(String::new(), |x| format!("{x}")));
            } else {
                v.extend(std::iter::repeat_n(String::new(), 9));
            }
        }
        None => v.extend(std::iter::repeat_n(String::new(), 11)),
    }
    v
}

/// Writes the CSV rows of a run.
pub struct CsvWriter<W: Write> {
    out: W,
}

impl<W: Write> CsvWriter<W> {
    /// Writes the header for `n` agents.
    pub fn new(mut out: W, n: usize) -> io::Result<Self> {
        writeln!(out, "{}", header(n))?;
        Ok(CsvWriter { out })
    }

    /// Writes one tick. u_α and u_V are the controls the agents applied over the step (after
    /// their local limits); the accelerations are V u_α (lateral) and u_V (longitudinal).
    pub fn row(&mut self, r: &TickRecord<'_>) -> io::Result<()> {
        writeln!(self.out, "{}", row_fields(r).join(","))
    }

    /// Flushes and returns the writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}
