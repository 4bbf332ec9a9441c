//! The estimation half of fusion (SPEC §7–9): merge the agents' scans at X, fit the circle,
//! and run the EKF of the target relative to X between and at scans.

use crate::circle_fit::fit_circle;
use crate::ekf::{Ekf, EkfConfig, EkfError, InitSigmas, KnownTargetAccel, RangeBearing};
use crate::guidance::TargetView;
use crate::merge::merge_into;
use lasso_core::Vec2;
use lasso_core::kinematics::los_frame;
use lasso_core::messages::LidarScan;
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
        Estimator {
            cfg,
            ekf: None,
            cloud: Vec::with_capacity(4 * 542),
            beams: Vec::with_capacity(4 * 542),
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

    /// The obstacles as the lidar has tracked them (SPEC §13, issue 14 item 3), for the
    /// guidance's avoidance rows in lidar mode. A placeholder: the sensing branch (`osense`)
    /// fills it with its tracks; until then it is empty and the guidance sees no obstacle
    /// in lidar mode.
    pub fn obstacle_views(&self) -> &[crate::guidance::avoid::ObstacleView] {
        &[]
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
        if let Some(ekf) = self.ekf.as_mut()
            && ekf.predict_moving(dt_s, a_x, Some(v_x), known).is_err()
        {
            self.filter_errors += 1;
        }
    }

    /// Merges `scans` (agent-id order) at X (`x`, velocity `v_x`), fits, and updates or
    /// initialises the filter (SPEC §7–9).
    pub fn observe(&mut self, scans: &[&LidarScan], x: Vec2, v_x: Vec2) -> Observation {
        merge_into(scans, x, &mut self.cloud);
        self.beams.clear();
        for sc in scans {
            self.beams.extend(sc.points().iter().map(|p| {
                let v = Vec2::from(*p);
                v * (1.0 / v.norm().max(f64::MIN_POSITIVE))
            }));
        }
        let sigma = self.cfg.range_noise_m;
        let fix = fit_circle(&self.cloud, self.cfg.radius_m, sigma.max(1e-6))
            .ok()
            .map(|mut f| {
                if let Some(c) = beam_noise_covariance(&self.cloud, &self.beams, f.centre, sigma) {
                    f.covariance = c;
                }
                f
            })
            .and_then(|f| f.range_bearing())
            .map(|mut z| {
                let [fr, ft] = self.cfg.meas_floor;
                z.covariance[0][0] += fr * fr;
                z.covariance[1][1] += ft * ft;
                z
            });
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

    /// The estimated a_B, m/s² (extension of SPEC §9), once the filter exists and when it
    /// estimates a_B.
    pub fn target_accel(&self) -> Option<f64> {
        self.ekf.as_ref()?.target_accel().map(|(a, _)| a)
    }

    /// The target as the guidance sees it from the estimate (SPEC §9): p̂_B = X + r̂ e_r,
    /// v̂_B = v_X + V̂_r e_r + V̂_θ e_θ; a_B as given (0 unless known).
    pub fn view(&self, x: Vec2, v_x: Vec2, lateral_accel_mps2: f64) -> Option<TargetView> {
        let rel = self.ekf.as_ref()?.relative_state();
        let (e_r, e_t) = los_frame(rel.theta_rad);
        Some(TargetView {
            position: x + e_r * rel.r_m,
            velocity: v_x + e_r * rel.v_r_mps + e_t * rel.v_theta_mps,
            lateral_accel_mps2,
            radius_m: self.cfg.radius_m,
        })
    }
}

/// The first-order covariance of the least-squares centre when the noise is along each
/// beam, not radial (SPEC §7–8): a beam's range noise σ moves its residual
/// |q − c| − R by σ (u·d), with u the circle's outward normal at the point and d the beam
/// direction, so Cov = A⁻¹ M A⁻¹ with A = Σ u uᵀ and M = Σ σ² (u·d)² u uᵀ. Grazing beams
/// (u ⊥ d) carry little information about the centre; treating their noise as radial
/// overstates the covariance by about 1.7 in the thesis geometry. `None` when A is singular.
fn beam_noise_covariance(
    cloud: &[Vec2],
    beams: &[Vec2],
    centre: Vec2,
    sigma_m: f64,
) -> Option<[[f64; 2]; 2]> {
    let (mut a, mut m) = ([0.0f64; 3], [0.0f64; 3]);
    for (q, d) in cloud.iter().zip(beams) {
        let off = *q - centre;
        let u = off * (1.0 / off.norm().max(f64::MIN_POSITIVE));
        let w = sigma_m * sigma_m * u.dot(*d).powi(2);
        let uu = [u.x * u.x, u.x * u.y, u.y * u.y];
        for i in 0..3 {
            a[i] += uu[i];
            m[i] += w * uu[i];
        }
    }
    let det = a[0] * a[2] - a[1] * a[1];
    if !(det.is_finite() && det > 1e-12 * (a[0] + a[2]).powi(2)) {
        return None;
    }
    let inv = [a[2] / det, -a[1] / det, a[0] / det];
    // A⁻¹ M A⁻¹ for symmetric 2 × 2 matrices stored as (xx, xy, yy).
    let mul = |p: [f64; 3], q: [f64; 3]| {
        [
            [p[0] * q[0] + p[1] * q[1], p[0] * q[1] + p[1] * q[2]],
            [p[1] * q[0] + p[2] * q[1], p[1] * q[1] + p[2] * q[2]],
        ]
    };
    let im = mul(inv, m);
    let c = [
        [im[0][0] * inv[0] + im[0][1] * inv[1], im[0][0] * inv[1] + im[0][1] * inv[2]],
        [im[1][0] * inv[0] + im[1][1] * inv[1], im[1][0] * inv[1] + im[1][1] * inv[2]],
    ];
    let sym = 0.5 * (c[0][1] + c[1][0]);
    Some([[c[0][0], sym], [sym, c[1][1]]])
}
