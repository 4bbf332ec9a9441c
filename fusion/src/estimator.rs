//! The estimation half of fusion (SPEC §7–9): merge the agents' scans at X, fit the circle,
//! and run the EKF of the target relative to X between and at scans.
//!
//! # Clutter and obstacles (issue 14)
//!
//! When the scenario has obstacles or clutter (`EstimatorConfig::clustering`), the merged
//! cloud is clustered ([`crate::cluster`]) and every cluster of at least 3 points gets a
//! free-radius circle fit. Then:
//!
//! - **Circles.** A cluster is a circle when its free fit's residuals are a circle's: rms ≤
//!   [`circle_residual_max_m`] and every point within [`point_residual_max_m`]. Failing that,
//!   the worst point is trimmed and the fit redone, up to [`MAX_TRIM`] times (a clutter
//!   return next to a body joins its cluster).
//! - **Target-like** clusters: the free fit's radius is the target's within
//!   [`TARGET_RADIUS_TOL`] · R + 3 σ_R. Each gets the known-radius fit of SPEC §8 and its
//!   measurement z with the beam-noise covariance.
//! - **Selection with a filter**: a target-like cluster is the target's when z lies in the
//!   EKF's gate, (z − ẑ)ᵀ (H P Hᵀ + R_z)⁻¹ (z − ẑ) ≤ [`TARGET_GATE_CHI2`] (χ²₂ at 99.9 %,
//!   the bearing wrapped). Several gated clusters (the target split by a gap in its outline)
//!   are fitted together, their points in cloud order. None: the scan is a **missed fix**,
//!   counted in [`ClusterCounters::target_not_found`] — a target hidden behind an obstacle,
//!   never an obstacle taken for it.
//! - **Before the filter exists** (the first fix): the target-like cluster with the most
//!   points, if it has at least [`FIRST_FIX_MIN_POINTS`]. The target is the one body of its
//!   known radius that the whole swarm faces, so it is the one seen by the most beams; clutter
//!   makes clusters of one or two points, and an obstacle of another radius is not
//!   target-like. An obstacle of the target's radius (within the tolerance) seen by more
//!   beams than the target would be taken for it: the documented limit of this rule.
//! - **Obstacles**: every other cluster of at least [`OBSTACLE_MIN_POINTS`] points whose
//!   free fit is a circle of radius ≤ [`OBSTACLE_MAX_RADIUS_M`] is an obstacle measurement for
//!   [`crate::tracks`]. A target-like cluster outside the gate is not (it may be the target
//!   with a filter gone astray, which the guidance must not avoid): an obstacle of the
//!   target's radius is therefore not tracked.
//! - Every other cluster is rejected, with its reason counted ([`ClusterCounters`]); a scan
//!   with a non-finite point is refused whole (a missed fix, counted), so no NaN reaches a
//!   fit, the filter or a track.
//!
//! Without obstacles and clutter the cloud is not clustered at all: every point is a target
//! return, so clustering could only drop the target's own edge points, and the fit sees
//! exactly the cloud it saw before issue 14 (the same bits, the same hashes). When clustering
//! runs and finds a single target cluster that holds the whole cloud, that cluster is the
//! cloud in its own order ([`crate::cluster`]), so the fit is again the same.

use crate::circle_fit::{fit_circle_beam_noise, fit_circle_free};
use crate::cluster::{Clusters, LINK_BEAMS, MIN_LINK_M};
use crate::ekf::{Ekf, EkfConfig, EkfError, InitSigmas, KnownTargetAccel, RangeBearing};
use crate::guidance::TargetView;
use crate::guidance::avoid::ObstacleView;
use crate::merge::merge_into;
use crate::tracks::{ObstacleFix, Tracks};
use lasso_core::Vec2;
use lasso_core::messages::{LidarScan, MAX_SCAN_POINTS};
use lasso_core::scenario::Scenario;

/// The estimator's fixed configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorConfig {
    /// The EKF's tuning.
    pub ekf: EkfConfig,
    /// The initial velocity σ.
    pub init: InitSigmas,
    /// Extra measurement noise added to the fit's own covariance: (σ_r m, σ_θ rad).
    pub meas_floor: [f64; 2],
    /// Lidar range σ that scales the fit's covariance, m.
    pub range_noise_m: f64,
    /// Target radius R, m (known).
    pub radius_m: f64,
    /// Cluster the cloud (the scenario has obstacles or clutter; module docs).
    pub clustering: bool,
    /// The lidar's azimuth step Δ, rad (the clusters' linking distance).
    pub azimuth_step_rad: f64,
    /// Obstacle tracks shown static until their velocity is significant
    /// (`estimation.obstacle_static_until_moving`, [`crate::tracks`]).
    pub obstacle_static_until_moving: bool,
}

/// A target-like cluster's radius may differ from R by this fraction of R (plus 3 σ_R).
pub const TARGET_RADIUS_TOL: f64 = 0.2;
/// The target's gate: χ²₂ at 99.9 %.
pub const TARGET_GATE_CHI2: f64 = 13.82;
/// The fewest points of the cluster that starts the filter.
pub const FIRST_FIX_MIN_POINTS: usize = 5;
/// The fewest points of an obstacle measurement.
pub const OBSTACLE_MIN_POINTS: usize = 5;
/// The largest obstacle radius believed, m.
pub const OBSTACLE_MAX_RADIUS_M: f64 = 100.0;

/// The largest rms residual of a cluster that is a circle: 3 σ + 2 cm, m.
pub fn circle_residual_max_m(range_noise_m: f64) -> f64 {
    3.0 * range_noise_m + 0.02
}

/// The largest residual of any one point of a cluster that is a circle: 4.5 σ + 2 cm, m
/// (a point of the circle lies further out about once in 10⁵).
pub fn point_residual_max_m(range_noise_m: f64) -> f64 {
    4.5 * range_noise_m + 0.02
}

/// The most outliers trimmed from one cluster.
pub const MAX_TRIM: usize = 4;

/// What clustering did, summed over the scans (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ClusterCounters {
    /// Scans clustered.
    pub scans: u64,
    /// Clusters found.
    pub clusters: u64,
    /// Scan ticks with a filter and no cluster in its gate: missed fixes (target hidden).
    pub target_not_found: u64,
    /// Scans refused whole for a non-finite point.
    pub non_finite_scans: u64,
    /// Clusters rejected: fewer points than a target or obstacle measurement needs.
    pub too_few_points: u64,
    /// Clusters rejected: the free circle fit failed (degenerate, collinear, no convergence).
    pub fit_failed: u64,
    /// Clusters rejected: residuals too large for a circle.
    pub not_a_circle: u64,
    /// Clusters rejected: a radius no obstacle has (> [`OBSTACLE_MAX_RADIUS_M`]).
    pub implausible_radius: u64,
    /// Target-like clusters outside the gate (neither target nor obstacle).
    pub target_like_out_of_gate: u64,
    /// Obstacle measurements given to the tracks.
    pub obstacle_fixes: u64,
    /// Points outside the target's clusters that joined its fit (within the residual band).
    pub joined_points: u64,
    /// Outliers trimmed from clusters before their circle was accepted.
    pub trimmed_points: u64,
}

impl EstimatorConfig {
    /// From the scenario's `[sensing]` and `[estimation]` tables.
    pub fn from_scenario(s: &Scenario) -> EstimatorConfig {
        let e = &s.estimation;
        EstimatorConfig {
            ekf: EkfConfig {
                process_noise_mps2: e.process_noise_mps2,
                max_substep_s: s.scenario.dt_s.min(0.01),
                target_accel_noise_mps3: e.estimate_target_accel.then_some(e.target_accel_noise_mps3),
            },
            init: InitSigmas {
                v_r_mps: e.init_sigma_velocity_mps,
                v_theta_mps: e.init_sigma_velocity_mps,
                target_accel_mps2: e.init_sigma_target_accel_mps2,
            },
            meas_floor: [e.meas_noise_range_m, e.meas_noise_bearing_deg.to_radians()],
            range_noise_m: s.sensing.range_noise_m,
            radius_m: s.target.radius_m,
            clustering: !s.obstacles.is_empty() || s.sensing.clutter_per_scan > 0,
            azimuth_step_rad: s.sensing.azimuth_step_deg.to_radians(),
            obstacle_static_until_moving: e.obstacle_static_until_moving,
        }
    }
}

/// What a scan tick gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Observation {
    /// A fix was fitted and applied (or started the filter).
    Fix(RangeBearing),
    /// No fix: too few points, no convergence, or the filter refused it.
    Missed,
}

/// The merge–fit–filter pipeline and its counters.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimator {
    cfg: EstimatorConfig,
    ekf: Option<Ekf>,
    cloud: Vec<Vec2>,
    beams: Vec<Vec2>,
    /// Clustering's buffers (module docs).
    ranges: Vec<f64>,
    clusters: Clusters,
    selected: Vec<u32>,
    sub_idx: Vec<u32>,
    used: Vec<u8>,
    sub_cloud: Vec<Vec2>,
    sub_beams: Vec<Vec2>,
    obstacle_fixes: Vec<ObstacleFix>,
    tracks: Tracks,
    cluster_counters: ClusterCounters,
    /// Scan ticks that gave a fix.
    pub fixes: u64,
    /// Scan ticks that gave none.
    pub missed_fixes: u64,
    /// EKF operations refused (non-finite input, lost positive definiteness…).
    pub filter_errors: u64,
}

impl Estimator {
    /// An estimator with no filter yet.
    pub fn new(cfg: EstimatorConfig) -> Estimator {
        // With clustering, room for four full scans in every buffer (so a scan with clutter
        // and obstacles allocates nothing once warm); without, none is used.
        let room = if cfg.clustering { 4 * MAX_SCAN_POINTS } else { 0 };
        Estimator {
            cfg,
            ekf: None,
            cloud: Vec::with_capacity(4 * 542 + room),
            beams: Vec::with_capacity(4 * 542 + room),
            ranges: Vec::with_capacity(room),
            clusters: Clusters::with_capacity(room),
            selected: Vec::with_capacity(room),
            used: Vec::with_capacity(room),
            sub_idx: Vec::with_capacity(room),
            sub_cloud: Vec::with_capacity(room),
            sub_beams: Vec::with_capacity(room),
            obstacle_fixes: Vec::with_capacity(MAX_OBSTACLE_FIXES),
            tracks: Tracks::new(cfg.init.v_r_mps).static_until_moving(cfg.obstacle_static_until_moving),
            cluster_counters: ClusterCounters::default(),
            fixes: 0,
            missed_fixes: 0,
            filter_errors: 0,
        }
    }

    /// An estimator restored from a checkpoint: its filter (if any) and its counters
    /// (fixes, missed fixes, filter errors).
    pub fn from_parts(cfg: EstimatorConfig, ekf: Option<Ekf>, counters: [u64; 3]) -> Estimator {
        let mut e = Estimator::new(cfg);
        e.ekf = ekf;
        [e.fixes, e.missed_fixes, e.filter_errors] = counters;
        e
    }

    /// The counters (fixes, missed fixes, filter errors).
    pub fn counters(&self) -> [u64; 3] {
        [self.fixes, self.missed_fixes, self.filter_errors]
    }

    /// Replaces the filter (degrade mode moves it to a new X).
    pub fn set_ekf(&mut self, ekf: Option<Ekf>) {
        self.ekf = ekf;
    }

    /// The configuration.
    pub fn config(&self) -> &EstimatorConfig {
        &self.cfg
    }

    /// The filter, once initialised.
    pub fn ekf(&self) -> Option<&Ekf> {
        self.ekf.as_ref()
    }

    /// Propagates the filter (if any) over `dt_s` with X's acceleration `a_x` and its
    /// velocity `v_x` at the start of the interval.
    pub fn predict(&mut self, dt_s: f64, a_x: Vec2, v_x: Vec2, known: Option<KnownTargetAccel>) {
        if self.cfg.clustering {
            self.tracks.predict(dt_s);
        }
        if let Some(ekf) = self.ekf.as_mut()
            && ekf.predict_moving(dt_s, a_x, Some(v_x), known).is_err()
        {
            self.filter_errors += 1;
        }
    }

    /// Merges `scans` (agent-id order) at X (`x`, velocity `v_x`), fits, and updates or
    /// initialises the filter (SPEC §7–9); with clustering (module docs), selects the
    /// target's cluster and updates the obstacle tracks.
    pub fn observe(&mut self, scans: &[&LidarScan], x: Vec2, v_x: Vec2) -> Observation {
        merge_into(scans, x, &mut self.cloud);
        self.beams.clear();
        for sc in scans {
            self.beams.extend(sc.points().iter().map(|p| {
                let v = Vec2::from(*p);
                v * (1.0 / v.norm().max(f64::MIN_POSITIVE))
            }));
        }
        let fix = if self.cfg.clustering {
            self.ranges.clear();
            for sc in scans {
                self.ranges.extend(sc.points().iter().map(|p| Vec2::from(*p).norm()));
            }
            self.select_target(x)
        } else {
            target_fix(&self.cfg, &self.cloud, &self.beams)
        };
        let Some(z) = fix else {
            self.missed_fixes += 1;
            return Observation::Missed;
        };
        let applied: Result<(), EkfError> = match self.ekf.as_mut() {
            Some(ekf) => ekf.update(&z).map(|_| ()),
            None => Ekf::from_first_fix(&z, v_x, &self.cfg.init, self.cfg.ekf).map(|e| self.ekf = Some(e)),
        };
        match applied {
            Ok(()) => {
                self.fixes += 1;
                Observation::Fix(z)
            }
            Err(_) => {
                self.filter_errors += 1;
                self.missed_fixes += 1;
                Observation::Missed
            }
        }
    }

    /// Clusters the cloud, selects the target's cluster(s) and feeds the obstacle
    /// measurements to the tracks (module docs). The target's measurement, if any.
    fn select_target(&mut self, x: Vec2) -> Option<RangeBearing> {
        let c = &mut self.cluster_counters;
        c.scans += 1;
        if !self.cloud.iter().all(|p| p.is_finite()) || !self.ranges.iter().all(|r| r.is_finite()) {
            c.non_finite_scans += 1;
            self.tracks.begin_scan();
            self.tracks.end_scan();
            return None;
        }
        let step = self.cfg.azimuth_step_rad;
        let ranges = &self.ranges;
        self.clusters.run(&self.cloud, |i| MIN_LINK_M.max(LINK_BEAMS * ranges[i] * step));
        c.clusters += self.clusters.clusters.len() as u64;
        let sigma = self.cfg.range_noise_m;
        let radius = self.cfg.radius_m;
        let ekf = self.ekf.as_ref();
        // Each point's use: FREE, TARGET or OBSTACLE.
        self.used.clear();
        self.used.resize(self.cloud.len(), FREE);
        self.obstacle_fixes.clear();
        let mut best_first: Option<(usize, RangeBearing)> = None;
        self.selected.clear();
        let (mut gated, mut gated_z) = (0usize, None);
        for cl in &self.clusters.clusters {
            let members = self.clusters.of(cl);
            if members.len() < 3 {
                c.too_few_points += 1;
                continue;
            }
            gather(members, &self.cloud, &self.beams, &mut self.sub_cloud, &mut self.sub_beams);
            self.sub_idx.clear();
            self.sub_idx.extend_from_slice(members);
            // The free fit, trimming up to MAX_TRIM outliers (clutter next to a body joins
            // its cluster) one at a time, the worst first.
            let mut trims = 0;
            let free = loop {
                let Ok(free) = fit_circle_free(&self.sub_cloud, sigma) else { break Err(true) };
                let (worst, worst_m) = self
                    .sub_cloud
                    .iter()
                    .map(|q| ((*q - free.centre).norm() - free.radius_m).abs())
                    .enumerate()
                    .fold((0, 0.0f64), |(bi, bm), (i, m)| if m > bm { (i, m) } else { (bi, bm) });
                if free.rms_residual_m <= circle_residual_max_m(sigma)
                    && worst_m <= point_residual_max_m(sigma)
                {
                    break Ok(free);
                }
                if trims == MAX_TRIM || self.sub_cloud.len() <= OBSTACLE_MIN_POINTS {
                    break Err(false);
                }
                self.sub_cloud.remove(worst);
                self.sub_beams.remove(worst);
                self.sub_idx.remove(worst);
                trims += 1;
            };
            c.trimmed_points += trims as u64;
            let free = match free {
                Ok(f) => f,
                Err(true) => {
                    c.fit_failed += 1;
                    continue;
                }
                Err(false) => {
                    c.not_a_circle += 1;
                    continue;
                }
            };
            let members = &self.sub_idx[..];
            let sigma_r = free.covariance[2][2].max(0.0).sqrt();
            let target_like = (free.radius_m - radius).abs() <= TARGET_RADIUS_TOL * radius + 3.0 * sigma_r;
            if target_like {
                let z = target_fix(&self.cfg, &self.sub_cloud, &self.sub_beams);
                match (ekf, z) {
                    (Some(e), Some(z)) if gate_d2(e, &z).is_some_and(|d2| d2 <= TARGET_GATE_CHI2) => {
                        mark(&mut self.used, members, TARGET);
                        gated += 1;
                        gated_z = Some(z);
                    }
                    (None, Some(z)) if members.len() >= FIRST_FIX_MIN_POINTS => {
                        if best_first.is_none_or(|(n, _)| members.len() > n) {
                            best_first = Some((members.len(), z));
                            self.selected.clear();
                            self.selected.extend_from_slice(members);
                        }
                    }
                    _ => c.target_like_out_of_gate += 1,
                }
                continue;
            }
            if members.len() < OBSTACLE_MIN_POINTS {
                c.too_few_points += 1;
            } else if free.radius_m > OBSTACLE_MAX_RADIUS_M {
                c.implausible_radius += 1;
            } else if self.obstacle_fixes.len() < MAX_OBSTACLE_FIXES {
                mark(&mut self.used, members, OBSTACLE);
                let cv = free.covariance;
                self.obstacle_fixes.push(ObstacleFix {
                    centre: x + free.centre,
                    centre_cov: [[cv[0][0], cv[0][1]], [cv[1][0], cv[1][1]]],
                    radius_m: free.radius_m,
                    radius_var_m2: cv[2][2],
                });
            }
        }
        c.obstacle_fixes += self.obstacle_fixes.len() as u64;
        self.tracks.begin_scan();
        for z in &self.obstacle_fixes {
            self.tracks.update(z);
        }
        self.tracks.end_scan();
        let have_filter = ekf.is_some();
        let z = match (have_filter, gated) {
            (false, _) => best_first.map(|(_, z)| {
                mark(&mut self.used, &self.selected, TARGET);
                z
            }),
            (true, 0) => {
                c.target_not_found += 1;
                None
            }
            (true, 1) => gated_z,
            // The target in pieces: one fit of all of them, in cloud order.
            (true, _) => self.fit_used(),
        }?;
        // The target's points that clustering left apart (grazing edges, gaps): every free
        // point within the residual band of the fitted circle joins, and the fit is redone.
        let centre = Vec2::from_angle(z.theta_rad) * z.r_m;
        let band = circle_residual_max_m(sigma);
        let mut joined = 0;
        for (u, q) in self.used.iter_mut().zip(&self.cloud) {
            if *u == FREE && ((*q - centre).norm() - radius).abs() <= band {
                *u = TARGET;
                joined += 1;
            }
        }
        self.cluster_counters.joined_points += joined;
        if joined == 0 { Some(z) } else { self.fit_used() }
    }

    /// The target's fit of the points marked TARGET, in cloud order.
    fn fit_used(&mut self) -> Option<RangeBearing> {
        self.selected.clear();
        let used = &self.used;
        self.selected.extend((0..used.len() as u32).filter(|&i| used[i as usize] == TARGET));
        gather(&self.selected, &self.cloud, &self.beams, &mut self.sub_cloud, &mut self.sub_beams);
        target_fix(&self.cfg, &self.sub_cloud, &self.sub_beams)
    }

    /// The clustering's counters (module docs).
    pub fn cluster_counters(&self) -> &ClusterCounters {
        &self.cluster_counters
    }

    /// The obstacle tracks (clustering only).
    pub fn tracks(&self) -> &Tracks {
        &self.tracks
    }

    /// The confirmed obstacle tracks as the guidance avoids them: predicted to the current
    /// tick, each radius widened by its track's uncertainty ([`crate::tracks`]). Empty
    /// without clustering.
    pub fn obstacle_views(&self) -> &[ObstacleView] {
        self.tracks.views()
    }

    /// The estimated a_B, m/s² (extension of SPEC §9), once the filter exists and when it
    /// estimates a_B.
    pub fn target_accel(&self) -> Option<f64> {
        self.ekf.as_ref()?.target_accel().map(|(a, _)| a)
    }

    /// The target as the guidance sees it from the estimate (SPEC §9): p̂_B = X + r̂ e_r,
    /// v̂_B = v_X + V̂_r e_r + V̂_θ e_θ; a_B as given (0 unless known).
    pub fn view(&self, x: Vec2, v_x: Vec2, lateral_accel_mps2: f64) -> Option<TargetView> {
        let ekf = self.ekf.as_ref()?;
        let (rel, (e_r, e_t)) = (ekf.relative_state(), ekf.los_frame());
        Some(TargetView {
            position: x + e_r * rel.r_m,
            velocity: v_x + e_r * rel.v_r_mps + e_t * rel.v_theta_mps,
            lateral_accel_mps2,
            radius_m: self.cfg.radius_m,
        })
    }
}

/// A point's use in a clustered scan.
const FREE: u8 = 0;
const TARGET: u8 = 1;
const OBSTACLE: u8 = 2;

fn mark(used: &mut [u8], members: &[u32], what: u8) {
    for &i in members {
        used[i as usize] = what;
    }
}

/// The most obstacle measurements taken from one scan.
const MAX_OBSTACLE_FIXES: usize = 256;

/// The known-radius fit of `cloud` (SPEC §8) with the beam-noise covariance and the
/// measurement floors: the target's measurement, or `None`.
fn target_fix(cfg: &EstimatorConfig, cloud: &[Vec2], beams: &[Vec2]) -> Option<RangeBearing> {
    let sigma = cfg.range_noise_m;
    fit_circle_beam_noise(cloud, beams, cfg.radius_m, sigma.max(1e-6), sigma)
        .ok()
        .map(|(mut f, beam_cov)| {
            if let Some(c) = beam_cov {
                f.covariance = c;
            }
            f
        })
        .and_then(|f| f.range_bearing())
        .map(|mut z| {
            let [fr, ft] = cfg.meas_floor;
            z.covariance[0][0] += fr * fr;
            z.covariance[1][1] += ft * ft;
            z
        })
}

/// Copies the points and beams of `members` (indices into `cloud`) into the buffers.
fn gather(
    members: &[u32],
    cloud: &[Vec2],
    beams: &[Vec2],
    sub_cloud: &mut Vec<Vec2>,
    sub_beams: &mut Vec<Vec2>,
) {
    sub_cloud.clear();
    sub_beams.clear();
    sub_cloud.extend(members.iter().map(|&i| cloud[i as usize]));
    sub_beams.extend(members.iter().map(|&i| beams[i as usize]));
}

/// The squared Mahalanobis distance of `z` from the filter's predicted measurement,
/// (z − ẑ)ᵀ (H P Hᵀ + R_z)⁻¹ (z − ẑ), the bearing wrapped to (−π, π]; `None` when the
/// innovation covariance is not positive definite or the result not finite.
fn gate_d2(ekf: &Ekf, z: &RangeBearing) -> Option<f64> {
    let (m, p) = (ekf.mean(), ekf.covariance());
    let d_theta =
        (z.theta_rad - m[1] + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
    let nu = [z.r_m - m[0], d_theta];
    let (a, b, d) = (
        p[0][0] + z.covariance[0][0],
        0.5 * (p[0][1] + p[1][0] + z.covariance[0][1] + z.covariance[1][0]),
        p[1][1] + z.covariance[1][1],
    );
    let det = a * d - b * b;
    if !(a > 0.0 && det > 0.0) {
        return None;
    }
    let d2 = (d * nu[0] * nu[0] - 2.0 * b * nu[0] * nu[1] + a * nu[1] * nu[1]) / det;
    d2.is_finite().then_some(d2)
}

#[cfg(test)]
mod tests;
