//! The project's one CSV schema: the time histories the thesis plots (its figures 9–17).
//! One row per tick; later exports extend it with more columns at the end.

use lasso_core::messages::AgentState;
use lasso_core::obstacle::{Obstacle, TrackSnapshot};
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
    let y = d.y_x_m2().map_or(String::new(), |y| format!("{y}"));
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
    v.push(format!("{}", d.r_1n_m()));
    v.push(format!("{}", d.theta_1n_rad().to_degrees()));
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

/// Per obstacle, the columns of fusion's track of it (after [`track_block_header`]'s doc).
const TRACK_COLUMNS: [&str; 16] = [
    "track_id",
    "track_confirmed",
    "track_x_m",
    "track_y_m",
    "track_vx_mps",
    "track_vy_mps",
    "track_radius_m",
    "track_x_sigma_m",
    "track_y_sigma_m",
    "track_vx_sigma_mps",
    "track_vy_sigma_mps",
    "track_radius_sigma_m",
    "track_view_radius_m",
    "track_keep_out_m",
    "track_centre_error_m",
    "track_radius_error_m",
];

/// The columns of fusion's obstacle tracks (lidar with obstacles; issue 14 item 3), after
/// every other: per scenario obstacle k, the track of it ([`TrackSnapshot::of_obstacle`]:
/// the nearest whose centre lies within the obstacle's disc, blank when fusion has none):
/// its number, whether the guidance sees it (1/0), centre, velocity, radius R̂, their
/// standard deviations, the widened radius the guidance avoids (`view_radius`), the
/// distance from the estimated centre that the guidance keeps clear (`keep_out` = that
/// radius + `obstacle_margin_m`), and the errors of centre and radius against the truth;
/// then the number of tracks and of confirmed tracks.
pub fn track_block_header(n_obstacles: usize) -> String {
    let mut cols: Vec<String> = Vec::new();
    for k in 1..=n_obstacles {
        cols.extend(TRACK_COLUMNS.iter().map(|c| format!("obstacle{k}_{c}")));
    }
    cols.extend(["tracks".to_string(), "tracks_confirmed".to_string()]);
    cols.join(",")
}

/// The fields of [`track_block_header`] for one tick (margin `margin_m`).
pub fn track_block_fields(r: &TickRecord<'_>, obstacles: &[Obstacle], margin_m: f64) -> Vec<String> {
    let mut v = Vec::with_capacity(obstacles.len() * TRACK_COLUMNS.len() + 2);
    for o in obstacles {
        match TrackSnapshot::of_obstacle(r.tracks, o, r.t_s) {
            Some(t) => {
                v.push(t.id.to_string());
                v.push(u8::from(t.confirmed).to_string());
                let err = (t.centre() - o.centre_at(r.t_s)).norm();
                v.extend(
                    [t.centre_m[0], t.centre_m[1], t.velocity_mps[0], t.velocity_mps[1], t.radius_m]
                        .into_iter()
                        .chain(t.sigmas)
                        .chain([t.view_radius_m, t.view_radius_m + margin_m, err, t.radius_m - o.radius_m])
                        .map(|x| format!("{x}")),
                );
            }
            None => v.extend(std::iter::repeat_n(String::new(), TRACK_COLUMNS.len())),
        }
    }
    v.push(r.tracks.len().to_string());
    v.push(r.tracks.iter().filter(|t| t.confirmed).count().to_string());
    v
}

/// The obstacles whose tracks a run's CSV shows: the scenario's, with lidar (fusion tracks
/// them); none in perfect-state mode (fusion knows them exactly).
pub fn tracked_obstacles(s: &lasso_core::scenario::Scenario) -> Vec<Obstacle> {
    match s.sensing.mode {
        lasso_core::scenario::SensingMode::Lidar => s.obstacles(),
        lasso_core::scenario::SensingMode::Perfect => Vec::new(),
    }
}

/// The header of `tracks.csv`: one row per track and tick (every track, the unconfirmed and
/// those of no obstacle too: clutter, an obstacle split or merged by the clustering).
pub const TRACKS_HEADER: &str = "t_s,tick,id,confirmed,hits,unseen_s,x_m,y_m,vx_mps,vy_mps,radius_m,x_sigma_m,y_sigma_m,vx_sigma_mps,vy_sigma_mps,radius_sigma_m,view_radius_m,obstacle,centre_error_m";

/// The rows of `tracks.csv` for one tick; `obstacle` is the 1-based scenario obstacle whose
/// track it is ([`TrackSnapshot::of_obstacle`]), blank for none.
pub fn track_rows(r: &TickRecord<'_>, obstacles: &[Obstacle]) -> Vec<String> {
    r.tracks
        .iter()
        .map(|t| {
            let mine = obstacles
                .iter()
                .enumerate()
                .find(|(_, o)| TrackSnapshot::of_obstacle(r.tracks, o, r.t_s).is_some_and(|m| m.id == t.id));
            let mut f: Vec<String> = vec![
                format!("{}", r.t_s),
                r.tick.to_string(),
                t.id.to_string(),
                u8::from(t.confirmed).to_string(),
                t.hits.to_string(),
            ];
            f.extend(
                [t.unseen_s, t.centre_m[0], t.centre_m[1], t.velocity_mps[0], t.velocity_mps[1], t.radius_m]
                    .into_iter()
                    .chain(t.sigmas)
                    .chain([t.view_radius_m])
                    .map(|x| format!("{x}")),
            );
            match mine {
                Some((k, o)) => {
                    f.push((k + 1).to_string());
                    f.push(format!("{}", (t.centre() - o.centre_at(r.t_s)).norm()));
                }
                None => f.extend([String::new(), String::new()]),
            }
            f.join(",")
        })
        .collect()
}

/// Writes the CSV rows of a run.
pub struct CsvWriter<W: Write> {
    out: W,
    /// The obstacles whose tracks get columns (none: no track columns).
    obstacles: Vec<Obstacle>,
    margin_m: f64,
}

impl<W: Write> CsvWriter<W> {
    /// Writes the header for `n` agents.
    pub fn new(out: W, n: usize) -> io::Result<Self> {
        Self::with_tracks(out, n, &[], 0.0)
    }

    /// Writes the header for `n` agents and, when `obstacles` is not empty, the columns of
    /// fusion's tracks of them ([`track_block_header`]; margin `margin_m`).
    pub fn with_tracks(mut out: W, n: usize, obstacles: &[Obstacle], margin_m: f64) -> io::Result<Self> {
        if obstacles.is_empty() {
            writeln!(out, "{}", header(n))?;
        } else {
            writeln!(out, "{},{}", header(n), track_block_header(obstacles.len()))?;
        }
        Ok(CsvWriter { out, obstacles: obstacles.to_vec(), margin_m })
    }

    /// Writes one tick. u_α and u_V are the controls the agents applied over the step (after
    /// their local limits); the accelerations are V u_α (lateral) and u_V (longitudinal).
    pub fn row(&mut self, r: &TickRecord<'_>) -> io::Result<()> {
        let mut f = row_fields(r);
        if !self.obstacles.is_empty() {
            f.extend(track_block_fields(r, &self.obstacles, self.margin_m));
        }
        writeln!(self.out, "{}", f.join(","))
    }

    /// Flushes and returns the writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}
