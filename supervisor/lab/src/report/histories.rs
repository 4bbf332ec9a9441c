//! The time histories the figures plot, taken from a recording: the recorded messages, and
//! the diagnostics computed from them by the referee's own [`lasso_world::diagnostics`].

use crate::csv::applied_accels;
use crate::record::{EstimateRecord, Recording};
use lasso_core::kinematics::RelativeState;

/// What the figures need besides the histories.
#[derive(Debug, Clone)]
pub struct Context {
    /// Scenario name.
    pub scenario: String,
    /// `sim`, `run lockstep`, `run realtime`.
    pub source: String,
    /// Commanded open-end bearing, degrees.
    pub open_end_deg: f64,
    /// Integration step, s.
    pub dt_s: f64,
    /// The scenario's obstacles (SPEC §13), drawn at each snapshot.
    pub obstacles: Vec<lasso_core::obstacle::Obstacle>,
    /// The run's smallest clearance to an obstacle, m, from its summary.
    pub min_obstacle_clearance_m: Option<f64>,
    /// The guidance's margin beyond each obstacle's radius (`guidance.obstacle_margin_m`),
    /// m; `None` when the guidance does not avoid (`guidance.avoid_obstacles = false`).
    pub obstacle_margin_m: Option<f64>,
}

/// Every plotted quantity, one entry per recorded tick.
#[derive(Debug, Clone, Default)]
pub struct Histories {
    /// Agents.
    pub n: usize,
    /// Time, s.
    pub t_s: Vec<f64>,
    /// Per agent: position, m.
    pub agent_xy: Vec<Vec<(f64, f64)>>,
    /// Per agent: heading, degrees.
    pub heading_deg: Vec<Vec<f64>>,
    /// Per agent: speed, m/s.
    pub speed_mps: Vec<Vec<f64>>,
    /// Per agent: longitudinal acceleration u_V applied, m/s².
    pub accel_lon_mps2: Vec<Vec<f64>>,
    /// Per agent: lateral acceleration V u_α applied, m/s².
    pub accel_lat_mps2: Vec<Vec<f64>>,
    /// Target centre, m.
    pub target_xy: Vec<(f64, f64)>,
    /// Target heading, degrees.
    pub target_heading_deg: Vec<f64>,
    /// Target speed, m/s.
    pub target_speed_mps: Vec<f64>,
    /// Target radius, m.
    pub target_radius_m: Vec<f64>,
    /// y_X, m² (NaN where undefined).
    pub y_x_m2: Vec<f64>,
    /// The target seen from X (truth).
    pub rel_x: Vec<RelativeState>,
    /// Per chain link i–(i+1): length, m.
    pub chain_m: Vec<Vec<f64>>,
    /// Open-end bearing θ_1n, degrees.
    pub theta_1n_deg: Vec<f64>,
    /// Fusion's estimate (lidar).
    pub estimate: Vec<Option<EstimateRecord>>,
    /// Time the gripping phase began, s.
    pub grip_start_s: Option<f64>,
    /// Fusion's obstacle tracks after each tick (lidar with clustering; empty otherwise).
    pub tracks: Vec<Vec<lasso_core::obstacle::TrackSnapshot>>,
}

impl Histories {
    /// The histories of `rec`, diagnostics with the scenario's weights `lambda`.
    pub fn of(rec: &Recording, lambda: &[f64]) -> Histories {
        let n = rec.ticks.first().map_or(0, |t| t.states.len());
        let mut h = Histories {
            n,
            agent_xy: vec![Vec::new(); n],
            heading_deg: vec![Vec::new(); n],
            speed_mps: vec![Vec::new(); n],
            accel_lon_mps2: vec![Vec::new(); n],
            accel_lat_mps2: vec![Vec::new(); n],
            chain_m: vec![Vec::new(); n.saturating_sub(1)],
            ..Histories::default()
        };
        for frame in rec.ticks.iter().filter(|f| f.states.len() == n && n >= 2) {
            let msgs = frame.to_messages(rec.header.run_id);
            let r = msgs.record(lambda);
            h.t_s.push(r.t_s);
            for (i, (s, nx)) in r.states.iter().zip(r.next_states).enumerate() {
                h.agent_xy[i].push((s.position_m[0], s.position_m[1]));
                h.heading_deg[i].push(s.heading_rad.to_degrees());
                h.speed_mps[i].push(s.speed_mps);
                let (lat, lon) = applied_accels(s, nx);
                h.accel_lat_mps2[i].push(lat);
                h.accel_lon_mps2[i].push(lon);
            }
            h.target_xy.push((r.truth.position_m[0], r.truth.position_m[1]));
            h.target_heading_deg.push(r.truth.heading_rad.to_degrees());
            h.target_speed_mps.push(r.truth.speed_mps);
            h.target_radius_m.push(r.truth.radius_m);
            h.y_x_m2.push(r.diag.y_x_m2().unwrap_or(f64::NAN));
            h.rel_x.push(r.diag.rel_x);
            for (c, v) in h.chain_m.iter_mut().zip(&r.diag.chain_m) {
                c.push(*v);
            }
            h.theta_1n_deg.push(r.diag.theta_1n_rad().to_degrees());
            h.estimate.push(frame.estimate);
            h.tracks.push(frame.tracks.clone());
            if h.grip_start_s.is_none() && r.phase == lasso_core::messages::Phase::Gripping {
                h.grip_start_s = Some(r.t_s);
            }
        }
        h
    }

    /// Ticks.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// No ticks.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// `values` against time.
    pub fn against_t(&self, values: &[f64]) -> Vec<(f64, f64)> {
        self.t_s.iter().copied().zip(values.iter().copied()).collect()
    }

    /// Whether any tick carries obstacle tracks.
    pub fn has_tracks(&self) -> bool {
        self.tracks.iter().any(|t| !t.is_empty())
    }

    /// Whether any tick carries an estimate (a lidar run).
    pub fn has_estimates(&self) -> bool {
        self.estimate.iter().any(Option::is_some)
    }
}
