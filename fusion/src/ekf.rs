//! The continuous–discrete EKF of the target relative to the virtual point X (SPEC §9).
//!
//! State x = (r_X, θ_X, V_r,X, V_θ,X): range (m), bearing (rad, kept in (−π, π]) and the
//! radial and tangential relative velocity (m/s) of the target centre seen from X. The
//! model is SPEC §2 with O = X: ṙ = V_r, θ̇ = V_θ/r, V̇_r = V_θ²/r − a_X·e_r,
//! V̇_θ = −V_θ V_r/r − a_X·e_θ, plus white acceleration noise of spectral density σ_a² on
//! both velocities (the target's unknown acceleration), or optionally a known a_B.
//! Measurements are (r, θ) from the circle fit (SPEC §8), H = [I₂ 0].
//!
//! Extension (SPEC §9 leaves a_B unknown; §11's spirit: what a real system needs): the
//! filter can estimate a_B itself as a fifth state, a random walk ȧ_B = w_j of spectral
//! density σ_j² (`EkfConfig::target_accel_noise_mps3`). The target's acceleration is
//! a_B n_B with n_B the unit normal (left) of its velocity v_B = v_X + V_r e_r + V_θ e_θ, so
//! the model then needs X's velocity as well as its acceleration (see
//! [`dynamics_augmented`]). The fifth state is always carried; when it is not estimated it
//! is decoupled (zero in F's row and column, no noise, unit variance) and the first four
//! states evolve exactly as in the four-state filter. [`Ekf::mean`], [`Ekf::covariance`]
//! and [`Ekf::nees`] are the four states of SPEC §9 (the marginal of the augmented filter).
//!
//! Every operation computes into temporaries and commits only a finite state with a
//! symmetric positive definite covariance; on error the filter is left as it was.

use lasso_core::Vec2;
use lasso_core::geometry::wrap_angle;
use lasso_core::integrate::small_sin_cos;
use lasso_core::kinematics::{RelativeState, los_frame, los_frame_from};

mod model;
pub use model::{dynamics, dynamics_augmented, jacobian, jacobian_augmented};
use nalgebra::{Matrix2, Matrix4, Matrix5, Matrix5x2, Vector2, Vector4, Vector5};

/// A range–bearing fix of the target centre from X with its covariance (SPEC §8, §9).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeBearing {
    /// r = |c|, m.
    pub r_m: f64,
    /// θ = atan2 c, rad.
    pub theta_rad: f64,
    /// Covariance of (r, θ): [[m², m·rad], [m·rad, rad²]].
    pub covariance: [[f64; 2]; 2],
}

/// The target's lateral acceleration, when the filter is told it (SPEC §9: an option, not
/// the default). Held constant over a prediction interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KnownTargetAccel {
    /// a_B, normal to the target's velocity (positive turns left), m/s².
    pub accel_mps2: f64,
    /// The target's heading β, rad.
    pub heading_rad: f64,
}

/// Filter tuning (SPEC §9: chosen once for consistency, shipped in the scenario files).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfConfig {
    /// σ_a of the white acceleration noise on V_r and V_θ (`process_noise_mps2`), m/s²;
    /// the spectral density is σ_a², (m/s²)²·s.
    pub process_noise_mps2: f64,
    /// Longest RK4 substep of a prediction, s (> 0).
    pub max_substep_s: f64,
    /// Extension: `Some(σ_j)` estimates a_B as a fifth state, a random walk whose rate has
    /// spectral density σ_j² ((m/s³)²·s); `None`: a_B is unknown (SPEC §9's default).
    pub target_accel_noise_mps3: Option<f64>,
}

impl Default for EkfConfig {
    fn default() -> Self {
        EkfConfig { process_noise_mps2: 0.5, max_substep_s: 0.01, target_accel_noise_mps3: None }
    }
}

/// Standard deviations of the initial relative velocity (SPEC §9: "a large covariance").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitSigmas {
    /// σ of V_r, m/s.
    pub v_r_mps: f64,
    /// σ of V_θ, m/s.
    pub v_theta_mps: f64,
    /// σ of a_B about 0 when it is estimated, m/s².
    pub target_accel_mps2: f64,
}

impl Default for InitSigmas {
    /// 10 m/s each: the target's speed is unknown, and the initial guess is "at rest";
    /// 1 m/s² for a_B.
    fn default() -> Self {
        InitSigmas { v_r_mps: 10.0, v_theta_mps: 10.0, target_accel_mps2: 1.0 }
    }
}

/// What an update saw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Innovation {
    /// ν = z − Hx̂ (range m, bearing rad wrapped to (−π, π]).
    pub residual: [f64; 2],
    /// S = HPHᵀ + R.
    pub covariance: [[f64; 2]; 2],
    /// Normalised innovation squared νᵀS⁻¹ν (χ²(2) when the filter is consistent).
    pub nis: f64,
}

/// Why a filter operation was refused. The filter is unchanged after any of them.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum EkfError {
    /// An argument is NaN or infinite.
    #[error("non-finite input")]
    NonFiniteInput,
    /// A configuration or initial-sigma value is out of range.
    #[error("invalid {name} = {value}")]
    InvalidParameter {
        /// Which parameter.
        name: &'static str,
        /// Its value.
        value: f64,
    },
    /// The interval is negative, or needs more than [`MAX_SUBSTEPS`] substeps.
    #[error("prediction interval {dt_s} s is negative or too long")]
    BadInterval {
        /// The interval, s.
        dt_s: f64,
    },
    /// The range reached zero or below, where the polar model is singular.
    #[error("range {r_m} m is not positive")]
    RangeNotPositive {
        /// The range, m.
        r_m: f64,
    },
    /// A covariance is not symmetric positive definite (its Cholesky factorisation failed).
    #[error("{which} covariance is not positive definite")]
    NotPositiveDefinite {
        /// "state", "measurement" or "innovation".
        which: &'static str,
    },
    /// The result held a NaN or infinity.
    #[error("non-finite result")]
    NonFiniteResult,
    /// A filter that estimates a_B was asked to predict without X's velocity.
    #[error("estimating a_B needs X's velocity to predict")]
    MissingObserverVelocity,
}

/// Most substeps one [`Ekf::predict`] will take.
pub const MAX_SUBSTEPS: usize = 1_000_000;

/// Below this target speed (m/s) the target's heading, hence the direction of a_B, is
/// undefined: the a_B term is dropped (a target at rest cannot turn, SPEC §1).
pub const MIN_TARGET_SPEED_MPS: f64 = 1e-3;

/// The filter: mean, covariance and tuning.
#[derive(Debug, Clone, PartialEq)]
pub struct Ekf {
    x: Vector5<f64>,
    p: Matrix5<f64>,
    config: EkfConfig,
    /// (sin θ, cos θ) of the committed bearing x[1], set by every commit: the next
    /// prediction's first frame and the guidance's line-of-sight frame ([`Ekf::los_frame`])
    /// share this one `sin_cos` (the bits of `x[1].sin_cos()`, as both computed it before).
    sin_cos: (f64, f64),
}

impl Ekf {
    /// Initialises from the first fix (SPEC §9): (r, θ) from `fix` with its covariance,
    /// the relative velocity as if the target were at rest, V_r = −v_X·e_r and
    /// V_θ = −v_X·e_θ (`v_x` is X's velocity, m/s), with σ from `init`; a_B (if estimated)
    /// from 0 with σ `init.target_accel_mps2`.
    pub fn from_first_fix(
        fix: &RangeBearing,
        v_x: Vec2,
        init: &InitSigmas,
        config: EkfConfig,
    ) -> Result<Self, EkfError> {
        let rz = measurement_cov(fix)?;
        if !v_x.is_finite() {
            return Err(EkfError::NonFiniteInput);
        }
        for (name, value) in [
            ("v_r_mps", init.v_r_mps),
            ("v_theta_mps", init.v_theta_mps),
            ("target_accel_mps2", init.target_accel_mps2),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(EkfError::InvalidParameter { name, value });
            }
        }
        let theta = wrap_angle(fix.theta_rad);
        let (e_r, e_t) = los_frame(theta);
        let mut p = Matrix5::zeros();
        p.fixed_view_mut::<2, 2>(0, 0).copy_from(&rz);
        p[(2, 2)] = init.v_r_mps * init.v_r_mps;
        p[(3, 3)] = init.v_theta_mps * init.v_theta_mps;
        p[(4, 4)] =
            if config.target_accel_noise_mps3.is_some() { init.target_accel_mps2.powi(2) } else { 1.0 };
        let x = [fix.r_m, theta, -v_x.dot(e_r), -v_x.dot(e_t), 0.0];
        Ekf::from_parts_augmented(x, from_m5(&p), config)
    }

    /// A filter from a saved four-state mean and covariance (freeze and thaw): the inverse
    /// of [`Ekf::mean`] and [`Ekf::covariance`]. An estimated a_B starts at 0 with unit
    /// variance, uncorrelated.
    pub fn from_parts(
        mean: [f64; 4],
        covariance: [[f64; 4]; 4],
        config: EkfConfig,
    ) -> Result<Self, EkfError> {
        let mut p = [[0.0; 5]; 5];
        for i in 0..4 {
            p[i][..4].copy_from_slice(&covariance[i]);
        }
        p[4][4] = 1.0;
        Ekf::from_parts_augmented([mean[0], mean[1], mean[2], mean[3], 0.0], p, config)
    }

    /// A filter from a saved five-state mean (the four of SPEC §9, then a_B) and covariance.
    pub fn from_parts_augmented(
        mean: [f64; 5],
        covariance: [[f64; 5]; 5],
        config: EkfConfig,
    ) -> Result<Self, EkfError> {
        validate_config(&config)?;
        let mut x = Vector5::from(mean);
        let mut p = Matrix5::from_fn(|i, j| covariance[i][j]);
        if !(x.iter().chain(p.iter()).all(|v| v.is_finite())) {
            return Err(EkfError::NonFiniteInput);
        }
        if config.target_accel_noise_mps3.is_none() {
            // Not estimated: the fifth state is the decoupled placeholder.
            x[4] = 0.0;
            for i in 0..4 {
                p[(i, 4)] = 0.0;
                p[(4, i)] = 0.0;
            }
            p[(4, 4)] = 1.0;
        }
        let mut ekf = Ekf { x: Vector5::zeros(), p: Matrix5::identity(), config, sin_cos: (0.0, 1.0) };
        ekf.commit(x, symmetrise(&p))?;
        Ok(ekf)
    }

    /// Whether a_B is a state of this filter.
    pub fn estimates_target_accel(&self) -> bool {
        self.config.target_accel_noise_mps3.is_some()
    }

    /// Propagates mean and covariance over `dt_s` (s, ≥ 0) with X's commanded acceleration
    /// `a_x` (m/s², global frame) and optionally a known target acceleration, both held
    /// constant. RK4 on (x, P) jointly, Ṗ = FP + PFᵀ + GQGᵀ, in n = ⌈dt/max_substep⌉ equal
    /// substeps (deterministic for a given dt); P is re-symmetrised after every substep.
    /// A filter that estimates a_B needs [`Ekf::predict_moving`].
    pub fn predict(&mut self, dt_s: f64, a_x: Vec2, known: Option<KnownTargetAccel>) -> Result<(), EkfError> {
        self.predict_moving(dt_s, a_x, None, known)
    }

    /// [`Ekf::predict`] with X's velocity `v_x` at the start of the interval (m/s, global
    /// frame; it then changes at `a_x`), which the estimated a_B needs to know the
    /// direction of the target's velocity. A known a_B takes the estimate's place.
    pub fn predict_moving(
        &mut self,
        dt_s: f64,
        a_x: Vec2,
        v_x: Option<Vec2>,
        known: Option<KnownTargetAccel>,
    ) -> Result<(), EkfError> {
        let known_finite = known.is_none_or(|k| k.accel_mps2.is_finite() && k.heading_rad.is_finite());
        if !(dt_s.is_finite() && a_x.is_finite() && known_finite && v_x.is_none_or(|v| v.is_finite())) {
            return Err(EkfError::NonFiniteInput);
        }
        let substeps = (dt_s / self.config.max_substep_s).ceil();
        if !(dt_s >= 0.0 && substeps <= MAX_SUBSTEPS as f64) {
            return Err(EkfError::BadInterval { dt_s });
        }
        let estimated = match (self.config.target_accel_noise_mps3, known) {
            (Some(sigma_j), None) => match v_x {
                Some(v) => Some((v, sigma_j * sigma_j)),
                None => return Err(EkfError::MissingObserverVelocity),
            },
            _ => None,
        };
        let q = self.config.process_noise_mps2.powi(2);
        let h = dt_s / substeps.max(1.0);
        // P is exactly symmetric (every commit stores a symmetrised matrix), and so is every
        // RK4 stage's: 15 distinct entries carry the propagation (`symmetric`).
        // nalgebra's column arrays are P's rows, P being symmetric: a plain copy.
        let (mut x, mut p): (_, M5) = (self.x, self.p.into());
        for n in 0..substeps as usize {
            let t0 = n as f64 * h;
            // The substep's bearing and its (sin, cos): each stage's frame is this one
            // rotated by the stage's small change of bearing (`Model::frame`). The first
            // substep starts from the committed bearing, whose (sin, cos) the commit kept.
            let base = (x[1], if n == 0 { self.sin_cos } else { x[1].sin_cos() });
            // X's velocity at time τ of the interval (for the estimated a_B only).
            let model = |tau: f64| Model {
                a_x,
                known,
                q,
                estimated: estimated.map(|(v, qj)| (v + a_x * tau, qj)),
                base,
            };
            let (k1x, k1p) = model(t0).derivative(&x, &p)?;
            let (k2x, k2p) =
                model(t0 + h / 2.0).derivative(&(x + k1x * (h / 2.0)), &stage(&p, &k1p, h / 2.0))?;
            let (k3x, k3p) =
                model(t0 + h / 2.0).derivative(&(x + k2x * (h / 2.0)), &stage(&p, &k2p, h / 2.0))?;
            let (k4x, k4p) = model(t0 + h).derivative(&(x + k3x * h), &stage(&p, &k3p, h))?;
            x += (k1x + k2x * 2.0 + k3x * 2.0 + k4x) * (h / 6.0);
            p = rk4_step(&p, [&k1p, &k2p, &k3p, &k4p], h / 6.0);
        }
        self.commit(x, Matrix5::from(p))
    }

    /// Updates with a fix, H = [I₂ 0]: bearing innovation wrapped to (−π, π], Joseph-form
    /// covariance update (I − KH)P(I − KH)ᵀ + KRKᵀ, re-symmetrised. Returns the innovation
    /// and its NIS.
    pub fn update(&mut self, fix: &RangeBearing) -> Result<Innovation, EkfError> {
        let rz = measurement_cov(fix)?;
        let nu = Vector2::new(fix.r_m - self.x[0], wrap_angle(fix.theta_rad - self.x[1]));
        let s = symmetrise2(&(self.p.fixed_view::<2, 2>(0, 0) + rz));
        let s_inv =
            s.cholesky().map(|c| c.inverse()).ok_or(EkfError::NotPositiveDefinite { which: "innovation" })?;
        let k: Matrix5x2<f64> = self.p.fixed_view::<5, 2>(0, 0) * s_inv;
        let mut i_kh = Matrix5::identity();
        i_kh.fixed_view_mut::<5, 2>(0, 0).copy_from(&(Matrix5x2::identity() - k));
        let p = symmetrise(&(i_kh * self.p * i_kh.transpose() + k * rz * k.transpose()));
        let nis = (nu.transpose() * s_inv * nu)[(0, 0)];
        if !nis.is_finite() {
            return Err(EkfError::NonFiniteResult);
        }
        self.commit(self.x + k * nu, p)?;
        Ok(Innovation { residual: [nu.x, nu.y], covariance: from_m2(&s), nis })
    }

    /// The normalised estimation error squared eᵀP⁻¹e of the four states of SPEC §9 against
    /// `truth` (same layout as [`Ekf::mean`]), bearing error wrapped; χ²(4) when the filter
    /// is consistent.
    pub fn nees(&self, truth: [f64; 4]) -> Result<f64, EkfError> {
        if !truth.iter().all(|v| v.is_finite()) {
            return Err(EkfError::NonFiniteInput);
        }
        let mut e = Vector4::from(truth) - self.x.fixed_rows::<4>(0);
        e[1] = wrap_angle(e[1]);
        let p4: Matrix4<f64> = self.p.fixed_view::<4, 4>(0, 0).into_owned();
        let chol = p4.cholesky().ok_or(EkfError::NotPositiveDefinite { which: "state" })?;
        Ok(e.dot(&chol.solve(&e)))
    }

    /// The mean (r m, θ rad, V_r m/s, V_θ m/s).
    pub fn mean(&self) -> [f64; 4] {
        [self.x[0], self.x[1], self.x[2], self.x[3]]
    }

    /// The covariance of [`Ekf::mean`], row-major, in its units squared.
    pub fn covariance(&self) -> [[f64; 4]; 4] {
        [0, 1, 2, 3].map(|i| [0, 1, 2, 3].map(|j| self.p[(i, j)]))
    }

    /// The full mean, a_B (or its placeholder) fifth: the inverse of
    /// [`Ekf::from_parts_augmented`] (checkpoints).
    pub fn mean_augmented(&self) -> [f64; 5] {
        [0, 1, 2, 3, 4].map(|i| self.x[i])
    }

    /// The full covariance, row-major (checkpoints).
    pub fn covariance_augmented(&self) -> [[f64; 5]; 5] {
        [0, 1, 2, 3, 4].map(|i| [0, 1, 2, 3, 4].map(|j| self.p[(i, j)]))
    }

    /// The estimated a_B (m/s²) and its σ, when the filter estimates it.
    pub fn target_accel(&self) -> Option<(f64, f64)> {
        self.estimates_target_accel().then(|| (self.x[4], self.p[(4, 4)].sqrt()))
    }

    /// Standard deviation of each component (m, rad, m/s, m/s).
    pub fn sigmas(&self) -> [f64; 4] {
        [0, 1, 2, 3].map(|i| self.p[(i, i)].sqrt())
    }

    /// The line-of-sight frame (e_r, e_θ) of the mean's bearing: `los_frame(θ̂)`, from the
    /// (sin θ̂, cos θ̂) the last commit computed.
    pub fn los_frame(&self) -> (Vec2, Vec2) {
        los_frame_from(self.sin_cos.0, self.sin_cos.1)
    }

    /// The mean as a [`RelativeState`] of the target from X.
    pub fn relative_state(&self) -> RelativeState {
        RelativeState { r_m: self.x[0], theta_rad: self.x[1], v_r_mps: self.x[2], v_theta_mps: self.x[3] }
    }

    /// The tuning in use.
    pub fn config(&self) -> &EkfConfig {
        &self.config
    }

    /// Stores (x, P) only if x is finite with r > 0 and P is positive definite.
    fn commit(&mut self, mut x: Vector5<f64>, p: Matrix5<f64>) -> Result<(), EkfError> {
        if !x.iter().chain(p.iter()).all(|v| v.is_finite()) {
            return Err(EkfError::NonFiniteResult);
        }
        if x[0] <= 0.0 {
            return Err(EkfError::RangeNotPositive { r_m: x[0] });
        }
        if !is_positive_definite(&p) {
            return Err(EkfError::NotPositiveDefinite { which: "state" });
        }
        x[1] = wrap_angle(x[1]);
        (self.x, self.p, self.sin_cos) = (x, p, x[1].sin_cos());
        Ok(())
    }
}

/// The inputs held over one RK4 stage.
struct Model {
    a_x: Vec2,
    known: Option<KnownTargetAccel>,
    /// σ_a², the spectral density on V_r and V_θ (GQGᵀ = diag(0, 0, q, q, q_j)).
    q: f64,
    /// When a_B is estimated: X's velocity at the stage and σ_j², the density on a_B.
    estimated: Option<(Vec2, f64)>,
    /// The substep's first bearing θ₀ and its (sin θ₀, cos θ₀).
    base: (f64, (f64, f64)),
}

impl Model {
    /// The line-of-sight frame (e_r, e_θ) of the stage bearing `theta_rad`: (sin θ₀, cos θ₀)
    /// rotated by δ = θ − θ₀ by the angle-addition formulas, sin δ and cos δ from their
    /// series (`small_sin_cos`; a stage moves the bearing by θ̇ h/2 or θ̇ h, far below its
    /// 0.05 rad); `sin_cos` of θ itself for a larger δ. Within a few 1e-16 of `los_frame(θ)`.
    fn frame(&self, theta_rad: f64) -> (Vec2, Vec2) {
        let (theta0, (s0, c0)) = self.base;
        let (s, c) = match small_sin_cos(theta_rad - theta0) {
            Some((sd, cd)) => (s0 * cd + c0 * sd, c0 * cd - s0 * sd),
            None => theta_rad.sin_cos(),
        };
        los_frame_from(s, c)
    }

    /// (ẋ, Ṗ) at (x, P); refuses r ≤ 0 (also at intermediate RK4 stages).
    fn derivative(&self, x: &Vector5<f64>, p: &M5) -> Result<(Vector5<f64>, M5), EkfError> {
        if x[0].is_nan() || x[0] <= 0.0 {
            return Err(EkfError::RangeNotPositive { r_m: x[0] });
        }
        let xs: [f64; 5] = (*x).into();
        let v_x = self.estimated.map(|(v, _)| v);
        let (x_dot, f) = model::model_in_frame(&xs, self.frame(xs[1]), self.a_x, v_x, self.known);
        // P is symmetric at every stage, so PFᵀ = (FP)ᵀ: one product, and Ṗ exactly symmetric.
        // F's rows 0, 1 and 4 are sparse (ṙ = V_r, θ̇ = V_θ/r, ȧ_B = 0; see `model`), so FP
        // is written out: the rows of P they pick, two full rows, and a zero row.
        let mut fp = [[0.0f64; 5]; 5];
        for j in 0..5 {
            fp[0][j] = p[2][j];
            fp[1][j] = f[1][0] * p[0][j] + f[1][3] * p[3][j];
            for i in 2..4 {
                fp[i][j] = (0..5).fold(0.0, |acc, k| acc + f[i][k] * p[k][j]);
            }
        }
        // Ṗ = FP + (FP)ᵀ + GQGᵀ on the upper triangle, mirrored (`symmetric`).
        let mut p_dot = symmetric(|i, j| fp[i][j] + fp[j][i]);
        p_dot[2][2] += self.q;
        p_dot[3][3] += self.q;
        if let Some((_, qj)) = self.estimated {
            p_dot[4][4] += qj;
        }
        Ok((Vector5::from(x_dot), p_dot))
    }
}

/// A 5 × 5 matrix, row-major: the covariance during a prediction.
type M5 = [[f64; 5]; 5];

/// The symmetric matrix whose upper triangle (i ≤ j) is `entry(i, j)`, mirrored.
///
/// The filter's P is exactly symmetric (every commit stores a symmetrised matrix);
/// Ṗ = FP + (FP)ᵀ + GQGᵀ is exactly symmetric entry by entry ((FP)_ij + (FP)_ji has the
/// bits of (FP)_ji + (FP)_ij), and so is every RK4 stage P + c k built from them. So the
/// upper triangle is computed, 15 of 25 entries, with the bits of the full matrices'.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // (i, j) and its mirror (j, i) are both written
fn symmetric(mut entry: impl FnMut(usize, usize) -> f64) -> M5 {
    let mut out = [[0.0; 5]; 5];
    for i in 0..5 {
        for j in i..5 {
            let v = entry(i, j);
            out[i][j] = v;
            out[j][i] = v;
        }
    }
    out
}

/// P + c k (an RK4 stage's input), both symmetric.
#[inline(always)]
fn stage(p: &M5, k: &M5, c: f64) -> M5 {
    symmetric(|i, j| p[i][j] + k[i][j] * c)
}

/// The RK4 step P + (k₁ + 2k₂ + 2k₃ + k₄)·(h/6) (`h6` = h/6), in the order of operations
/// of the full-matrix expression, symmetrised as the full matrix was, (a + a)·0.5: the
/// bits of a, or ∞ where a + a overflows, as before.
#[inline(always)]
fn rk4_step(p: &M5, [k1, k2, k3, k4]: [&M5; 4], h6: f64) -> M5 {
    symmetric(|i, j| {
        let a = p[i][j] + (k1[i][j] + k2[i][j] * 2.0 + k3[i][j] * 2.0 + k4[i][j]) * h6;
        (a + a) * 0.5
    })
}

fn validate_config(c: &EkfConfig) -> Result<(), EkfError> {
    if !(c.process_noise_mps2.is_finite() && c.process_noise_mps2 >= 0.0) {
        let value = c.process_noise_mps2;
        return Err(EkfError::InvalidParameter { name: "process_noise_mps2", value });
    }
    if !(c.max_substep_s.is_finite() && c.max_substep_s > 0.0) {
        return Err(EkfError::InvalidParameter { name: "max_substep_s", value: c.max_substep_s });
    }
    if let Some(value) = c.target_accel_noise_mps3
        && !(value.is_finite() && value >= 0.0)
    {
        return Err(EkfError::InvalidParameter { name: "target_accel_noise_mps3", value });
    }
    Ok(())
}

/// The fix's covariance, symmetrised, if finite and positive definite.
fn measurement_cov(fix: &RangeBearing) -> Result<Matrix2<f64>, EkfError> {
    let c = fix.covariance;
    let rz = symmetrise2(&Matrix2::new(c[0][0], c[0][1], c[1][0], c[1][1]));
    if !(fix.r_m.is_finite() && fix.theta_rad.is_finite() && rz.iter().all(|v| v.is_finite())) {
        return Err(EkfError::NonFiniteInput);
    }
    match rz.cholesky() {
        Some(_) => Ok(rz),
        None => Err(EkfError::NotPositiveDefinite { which: "measurement" }),
    }
}

/// Whether the Cholesky factorisation of the symmetric `p` (its lower triangle) exists:
/// every pivot finite and > 0. The same column-by-column operations, and so the same
/// verdict, as nalgebra's `cholesky().is_some()`, without building its factor in a generic
/// matrix (the filter checks P this way every tick).
fn is_positive_definite(p: &Matrix5<f64>) -> bool {
    let mut l = [[0.0f64; 5]; 5];
    for j in 0..5 {
        for i in j..5 {
            let mut v = p[(i, j)];
            for (ljk, lik) in l[j][..j].iter().zip(&l[i][..j]) {
                v += -ljk * lik;
            }
            if i == j {
                // A NaN fails as in nalgebra's `try_sqrt`.
                if v.is_nan() || v <= 0.0 {
                    return false;
                }
                l[j][j] = v.sqrt();
            } else {
                l[i][j] = v / l[j][j];
            }
        }
    }
    true
}

fn symmetrise(p: &Matrix5<f64>) -> Matrix5<f64> {
    (p + p.transpose()) * 0.5
}

fn symmetrise2(p: &Matrix2<f64>) -> Matrix2<f64> {
    (p + p.transpose()) * 0.5
}

fn from_m5(p: &Matrix5<f64>) -> [[f64; 5]; 5] {
    [0, 1, 2, 3, 4].map(|i| [0, 1, 2, 3, 4].map(|j| p[(i, j)]))
}

fn from_m2(p: &Matrix2<f64>) -> [[f64; 2]; 2] {
    [[p[(0, 0)], p[(0, 1)]], [p[(1, 0)], p[(1, 1)]]]
}

#[cfg(test)]
mod tests;
