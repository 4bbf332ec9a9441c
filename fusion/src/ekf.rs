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
use lasso_core::kinematics::{RelativeState, los_frame};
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
        let mut ekf = Ekf { x: Vector5::zeros(), p: Matrix5::identity(), config };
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
        let (mut x, mut p) = (self.x, self.p);
        for n in 0..substeps as usize {
            let t0 = n as f64 * h;
            // X's velocity at time τ of the interval (for the estimated a_B only).
            let model =
                |tau: f64| Model { a_x, known, q, estimated: estimated.map(|(v, qj)| (v + a_x * tau, qj)) };
            let (k1x, k1p) = model(t0).derivative(&x, &p)?;
            let (k2x, k2p) =
                model(t0 + h / 2.0).derivative(&(x + k1x * (h / 2.0)), &(p + k1p * (h / 2.0)))?;
            let (k3x, k3p) =
                model(t0 + h / 2.0).derivative(&(x + k2x * (h / 2.0)), &(p + k2p * (h / 2.0)))?;
            let (k4x, k4p) = model(t0 + h).derivative(&(x + k3x * h), &(p + k3p * h))?;
            x += (k1x + k2x * 2.0 + k3x * 2.0 + k4x) * (h / 6.0);
            p = symmetrise(&(p + (k1p + k2p * 2.0 + k3p * 2.0 + k4p) * (h / 6.0)));
        }
        self.commit(x, p)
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
        if p.cholesky().is_none() {
            return Err(EkfError::NotPositiveDefinite { which: "state" });
        }
        x[1] = wrap_angle(x[1]);
        (self.x, self.p) = (x, p);
        Ok(())
    }
}

/// f(x) of SPEC §9 (see the module docs): the state's time derivative, units of the state
/// per second. `a_x` is X's acceleration, m/s², global frame.
pub fn dynamics(x: &[f64; 4], a_x: Vec2, known: Option<KnownTargetAccel>) -> [f64; 4] {
    let [r, theta, vr, vt] = *x;
    let (e_r, e_t) = los_frame(theta);
    let (mut a_r, mut a_t) = (-a_x.dot(e_r), -a_x.dot(e_t));
    if let Some(k) = known {
        // SPEC §2: a_B·e_r = −a_B sin(β−θ), a_B·e_θ = a_B cos(β−θ).
        let (s, c) = (k.heading_rad - theta).sin_cos();
        (a_r, a_t) = (a_r - k.accel_mps2 * s, a_t + k.accel_mps2 * c);
    }
    [vr, vt / r, vt * vt / r + a_r, -vt * vr / r + a_t]
}

/// F = ∂f/∂x exactly as SPEC §9 prints it, row-major; with a known a_B the θ column gains
/// +a_B cos(β−θ) (V_r row) and +a_B sin(β−θ) (V_θ row).
pub fn jacobian(x: &[f64; 4], a_x: Vec2, known: Option<KnownTargetAccel>) -> [[f64; 4]; 4] {
    let [r, theta, vr, vt] = *x;
    let (e_r, e_t) = los_frame(theta);
    let (mut d_vr_dtheta, mut d_vt_dtheta) = (-a_x.dot(e_t), a_x.dot(e_r));
    if let Some(k) = known {
        let (s, c) = (k.heading_rad - theta).sin_cos();
        (d_vr_dtheta, d_vt_dtheta) = (d_vr_dtheta + k.accel_mps2 * c, d_vt_dtheta + k.accel_mps2 * s);
    }
    let r2 = r * r;
    [
        [0.0, 0.0, 1.0, 0.0],
        [-vt / r2, 0.0, 0.0, 1.0 / r],
        [-vt * vt / r2, d_vr_dtheta, 0.0, 2.0 * vt / r],
        [vt * vr / r2, d_vt_dtheta, -vt / r, -vr / r],
    ]
}

/// The target's velocity in the line-of-sight frame, (v_B·e_r, v_B·e_θ) = (p + V_r, q + V_θ)
/// with (p, q) = (v_X·e_r, v_X·e_θ), and its partial derivatives with respect to
/// (r, θ, V_r, V_θ): ∂p/∂θ = q, ∂q/∂θ = −p.
fn target_velocity_los(x: &[f64; 5], v_x: Vec2) -> ([f64; 2], [[f64; 4]; 2]) {
    let (e_r, e_t) = los_frame(x[1]);
    let (p, q) = (v_x.dot(e_r), v_x.dot(e_t));
    ([p + x[2], q + x[3]], [[0.0, q, 1.0, 0.0], [0.0, -p, 0.0, 1.0]])
}

/// Extension (module docs): f of the five-state model, (r, θ, V_r, V_θ, a_B). With
/// `v_x = Some(X's velocity)` the target's acceleration a_B n_B enters the velocity rows,
/// n_B the left normal of v_B: in the line-of-sight frame n_B = (−v_Bθ, v_Br) / |v_B|, so
/// a_B·e_r = −a_B v_Bθ/|v_B| and a_B·e_θ = a_B v_Br/|v_B| (SPEC §2's −a_B sin(β−θ) and
/// a_B cos(β−θ) with β the heading of v_B); ȧ_B = 0. With `None` the first four rows are
/// [`dynamics`] and the fifth state is inert.
pub fn dynamics_augmented(
    x: &[f64; 5],
    a_x: Vec2,
    v_x: Option<Vec2>,
    known: Option<KnownTargetAccel>,
) -> [f64; 5] {
    let [r, theta, vr, vt, a_b] = *x;
    let f = dynamics(&[r, theta, vr, vt], a_x, known);
    let mut out = [f[0], f[1], f[2], f[3], 0.0];
    if let Some(v_x) = v_x {
        let ([vbr, vbt], _) = target_velocity_los(x, v_x);
        let speed = vbr.hypot(vbt);
        if speed >= MIN_TARGET_SPEED_MPS {
            out[2] -= a_b * vbt / speed;
            out[3] += a_b * vbr / speed;
        }
    }
    out
}

/// ∂f/∂x of [`dynamics_augmented`], row-major, 5 × 5.
pub fn jacobian_augmented(
    x: &[f64; 5],
    a_x: Vec2,
    v_x: Option<Vec2>,
    known: Option<KnownTargetAccel>,
) -> [[f64; 5]; 5] {
    let [r, theta, vr, vt, a_b] = *x;
    let f4 = jacobian(&[r, theta, vr, vt], a_x, known);
    let mut f = [[0.0; 5]; 5];
    for i in 0..4 {
        f[i][..4].copy_from_slice(&f4[i]);
    }
    if let Some(v_x) = v_x {
        let ([vbr, vbt], [dvbr, dvbt]) = target_velocity_los(x, v_x);
        let s = vbr.hypot(vbt);
        if s >= MIN_TARGET_SPEED_MPS {
            for j in 0..4 {
                let ds = (vbr * dvbr[j] + vbt * dvbt[j]) / s;
                // ∂(−a v_Bθ / s) and ∂(a v_Br / s).
                f[2][j] -= a_b * (dvbt[j] * s - vbt * ds) / (s * s);
                f[3][j] += a_b * (dvbr[j] * s - vbr * ds) / (s * s);
            }
            f[2][4] = -vbt / s;
            f[3][4] = vbr / s;
        }
    }
    f
}

/// The inputs held over one RK4 stage.
struct Model {
    a_x: Vec2,
    known: Option<KnownTargetAccel>,
    /// σ_a², the spectral density on V_r and V_θ (GQGᵀ = diag(0, 0, q, q, q_j)).
    q: f64,
    /// When a_B is estimated: X's velocity at the stage and σ_j², the density on a_B.
    estimated: Option<(Vec2, f64)>,
}

impl Model {
    /// (ẋ, Ṗ) at (x, P); refuses r ≤ 0 (also at intermediate RK4 stages).
    fn derivative(
        &self,
        x: &Vector5<f64>,
        p: &Matrix5<f64>,
    ) -> Result<(Vector5<f64>, Matrix5<f64>), EkfError> {
        if x[0].is_nan() || x[0] <= 0.0 {
            return Err(EkfError::RangeNotPositive { r_m: x[0] });
        }
        let xs: [f64; 5] = (*x).into();
        let v_x = self.estimated.map(|(v, _)| v);
        let jac = jacobian_augmented(&xs, self.a_x, v_x, self.known);
        let f = Matrix5::from_fn(|i, j| jac[i][j]);
        // P is symmetric at every stage, so PFᵀ = (FP)ᵀ: one product, and Ṗ exactly symmetric.
        let fp = f * p;
        let mut p_dot = fp + fp.transpose();
        p_dot[(2, 2)] += self.q;
        p_dot[(3, 3)] += self.q;
        if let Some((_, qj)) = self.estimated {
            p_dot[(4, 4)] += qj;
        }
        Ok((Vector5::from(dynamics_augmented(&xs, self.a_x, v_x, self.known)), p_dot))
    }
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

fn symmetrise(p: &Matrix5<f64>) -> Matrix5<f64> {
    (p + p.transpose()) * 0.5
}

fn symmetrise2(p: &Matrix2<f64>) -> Matrix2<f64> {
    (p + p.transpose()) * 0.5
}

fn from_m5(p: &Matrix5<f64>) -> [[f64; 5]; 5] {
    [0, 1, 2, 3, 4].map(|i| [0, 1, 2, 3, 4].map(|j| p[(i, j)]))
}

#[cfg(test)]
fn from_m4(p: &Matrix4<f64>) -> [[f64; 4]; 4] {
    [0, 1, 2, 3].map(|i| [0, 1, 2, 3].map(|j| p[(i, j)]))
}

fn from_m2(p: &Matrix2<f64>) -> [[f64; 2]; 2] {
    [[p[(0, 0)], p[(0, 1)]], [p[(1, 0)], p[(1, 1)]]]
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand_distr::{Distribution, StandardNormal};

    fn fix(r_m: f64, theta_rad: f64, sr: f64, st: f64) -> RangeBearing {
        RangeBearing { r_m, theta_rad, covariance: [[sr * sr, 0.0], [0.0, st * st]] }
    }

    /// The exact polar state of a relative position/velocity (SPEC §2).
    fn polar(p: Vec2, v: Vec2) -> [f64; 4] {
        let s = RelativeState::between(Vec2::ZERO, Vec2::ZERO, p, v);
        [s.r_m, s.theta_rad, s.v_r_mps, s.v_theta_mps]
    }

    fn assert_spd_and_symmetric(ekf: &Ekf) {
        let p = ekf.covariance();
        let m = Matrix4::from_fn(|i, j| p[i][j]);
        assert_eq!(m, m.transpose(), "not exactly symmetric");
        assert!(m.symmetric_eigenvalues().iter().all(|&l| l > 0.0), "{m}");
    }

    fn known_strategy() -> impl Strategy<Value = Option<KnownTargetAccel>> {
        prop_oneof![
            Just(None),
            (-3.0..3.0f64, -3.2..3.2f64)
                .prop_map(|(a, b)| Some(KnownTargetAccel { accel_mps2: a, heading_rad: b })),
        ]
    }

    proptest! {
        #[test]
        fn the_jacobian_matches_a_central_finite_difference_of_the_dynamics(
            r in 1.0..300.0f64, theta in -3.2..3.2f64, vr in -30.0..30.0f64, vt in -30.0..30.0f64,
            ax in -5.0..5.0f64, ay in -5.0..5.0f64, known in known_strategy(),
        ) {
            let x = [r, theta, vr, vt];
            let a = Vec2::new(ax, ay);
            let f = jacobian(&x, a, known);
            for j in 0..4 {
                let h = 1e-6 * x[j].abs().max(1.0);
                let (mut xp, mut xm) = (x, x);
                xp[j] += h;
                xm[j] -= h;
                let (fp, fm) = (dynamics(&xp, a, known), dynamics(&xm, a, known));
                for i in 0..4 {
                    let fd = (fp[i] - fm[i]) / (2.0 * h);
                    prop_assert!((fd - f[i][j]).abs() <= 1e-6 * (1.0 + f[i][j].abs()),
                        "F[{}][{}] = {} vs {}", i, j, f[i][j], fd);
                }
            }
        }

        #[test]
        fn the_augmented_jacobian_matches_a_central_finite_difference_of_the_augmented_dynamics(
            r in 1.0..300.0f64, theta in -3.2..3.2f64, vr in -30.0..30.0f64, vt in -30.0..30.0f64,
            a_b in -2.0..2.0f64, ax in -5.0..5.0f64, ay in -5.0..5.0f64,
            vx in -12.0..12.0f64, vy in -12.0..12.0f64,
        ) {
            let x = [r, theta, vr, vt, a_b];
            let (a, v) = (Vec2::new(ax, ay), Some(Vec2::new(vx, vy)));
            // Away from a target at rest, where the direction of a_B is undefined.
            let (e_r, e_t) = los_frame(theta);
            prop_assume!((vx * e_r.x + vy * e_r.y + vr).hypot(vx * e_t.x + vy * e_t.y + vt) > 0.5);
            let f = jacobian_augmented(&x, a, v, None);
            for j in 0..5 {
                let h = 1e-6 * x[j].abs().max(1.0);
                let (mut xp, mut xm) = (x, x);
                xp[j] += h;
                xm[j] -= h;
                let (fp, fm) = (dynamics_augmented(&xp, a, v, None), dynamics_augmented(&xm, a, v, None));
                for i in 0..5 {
                    let fd = (fp[i] - fm[i]) / (2.0 * h);
                    prop_assert!((fd - f[i][j]).abs() <= 1e-5 * (1.0 + f[i][j].abs()),
                        "F[{}][{}] = {} vs {}", i, j, f[i][j], fd);
                }
            }
        }

        #[test]
        fn the_covariance_stays_symmetric_positive_definite_over_random_predicts_and_updates(
            ops in prop::collection::vec(
                (0.0..0.3f64, -3.0..3.0f64, -3.0..3.0f64, any::<bool>(), -4.0..1.0f64, any::<u64>()), 1..60),
            q in 0.0..2.0f64,
        ) {
            let cfg = EkfConfig { process_noise_mps2: q, max_substep_s: 0.02, target_accel_noise_mps3: None };
            let first = fix(120.0, 2.9, 0.1, 0.002);
            let mut ekf = Ekf::from_first_fix(&first, Vec2::new(4.2, 9.1), &InitSigmas::default(), cfg).unwrap();
            for (dt, ax, ay, do_update, log_sigma, seed) in ops {
                ekf.predict(dt, Vec2::new(ax, ay), None).unwrap();
                assert_spd_and_symmetric(&ekf);
                if do_update {
                    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
                    let [r, th, _, _] = ekf.mean();
                    let s = 10f64.powf(log_sigma);
                    let n: f64 = StandardNormal.sample(&mut rng);
                    let z = fix(r + s * n, th + s * 0.01 * n, s, s * 0.01);
                    ekf.update(&z).unwrap();
                    assert_spd_and_symmetric(&ekf);
                }
            }
            prop_assert!(ekf.sigmas().iter().all(|s| s.is_finite() && *s > 0.0));
        }
    }

    #[test]
    fn with_zero_process_noise_the_prediction_follows_exactly_known_relative_motion() {
        let cfg = EkfConfig { process_noise_mps2: 0.0, max_substep_s: 0.01, target_accel_noise_mps3: None };
        let (p0, v0) = (Vec2::new(150.0, 150.0), Vec2::new(-9.2, -6.3));
        let a_x = Vec2::new(0.4, -0.7);
        let known = KnownTargetAccel { accel_mps2: 0.5, heading_rad: 2.0 };
        let a_b = Vec2::new(-known.heading_rad.sin(), known.heading_rad.cos()) * known.accel_mps2;
        let cases = [(Vec2::ZERO, None), (a_x, None), (a_x, Some(known))];
        for (a_x, known) in cases {
            let a_rel = known.map_or(Vec2::ZERO, |_| a_b) - a_x;
            let truth = |t: f64| polar(p0 + v0 * t + a_rel * (0.5 * t * t), v0 + a_rel * t);
            let x0 = truth(0.0);
            let p = Matrix4::identity();
            let mut one = Ekf::from_parts(x0, from_m4(&p), cfg).unwrap();
            let mut many = one.clone();
            one.predict(10.0, a_x, known).unwrap();
            for _ in 0..200 {
                many.predict(0.05, a_x, known).unwrap();
            }
            let want = truth(10.0);
            for ekf in [&one, &many] {
                let got = ekf.mean();
                assert!((got[0] - want[0]).abs() < 1e-6, "{got:?} vs {want:?}");
                assert!(wrap_angle(got[1] - want[1]).abs() < 1e-8, "{got:?} vs {want:?}");
                assert!((got[2] - want[2]).abs() < 1e-6 && (got[3] - want[3]).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn a_huge_measurement_covariance_barely_moves_the_mean() {
        let mut ekf = Ekf::from_first_fix(
            &fix(80.0, 0.3, 0.1, 0.01),
            Vec2::new(3.0, 1.0),
            &InitSigmas::default(),
            EkfConfig::default(),
        )
        .unwrap();
        let before = ekf.mean();
        let innovation = ekf.update(&fix(90.0, 0.5, 1e6, 1e4)).unwrap();
        let after = ekf.mean();
        assert!((innovation.residual[0] - 10.0).abs() < 1e-12);
        assert!(before.iter().zip(after).all(|(b, a)| (a - b).abs() < 1e-9), "{before:?} {after:?}");
        let tight = ekf.update(&fix(90.0, 0.5, 0.01, 0.001)).unwrap();
        assert!((ekf.mean()[0] - 90.0).abs() < 0.1, "a tight fix does move it: {tight:?}");
    }

    #[test]
    fn a_bearing_just_across_the_seam_gives_a_small_innovation() {
        let eps = 1e-3;
        let x0 = [50.0, -std::f64::consts::PI + eps, -5.0, 1.0];
        let p = [[0.01, 0.0, 0.0, 0.0], [0.0, 1e-4, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        let mut ekf = Ekf::from_parts(x0, p, EkfConfig::default()).unwrap();
        let innovation = ekf.update(&fix(50.0, std::f64::consts::PI - eps, 0.1, 0.01)).unwrap();
        assert!((innovation.residual[1] + 2.0 * eps).abs() < 1e-12, "{innovation:?}");
        assert!(innovation.nis < 1.0);
        let theta = ekf.mean()[1];
        assert!(theta.abs() > std::f64::consts::PI - 2.0 * eps && theta > -std::f64::consts::PI, "{theta}");
    }

    #[test]
    fn bad_inputs_are_refused_and_leave_the_filter_unchanged() {
        let mut ekf = Ekf::from_first_fix(
            &fix(80.0, 0.3, 0.1, 0.01),
            Vec2::new(3.0, 1.0),
            &InitSigmas::default(),
            EkfConfig::default(),
        )
        .unwrap();
        let saved = ekf.clone();
        assert_eq!(ekf.predict(f64::NAN, Vec2::ZERO, None), Err(EkfError::NonFiniteInput));
        assert_eq!(ekf.predict(-0.1, Vec2::ZERO, None), Err(EkfError::BadInterval { dt_s: -0.1 }));
        assert_eq!(ekf.predict(1e5, Vec2::ZERO, None), Err(EkfError::BadInterval { dt_s: 1e5 }));
        assert_eq!(ekf.update(&fix(80.0, f64::INFINITY, 0.1, 0.01)), Err(EkfError::NonFiniteInput));
        let not_pd = RangeBearing { r_m: 80.0, theta_rad: 0.3, covariance: [[1.0, 2.0], [2.0, 1.0]] };
        assert_eq!(ekf.update(&not_pd), Err(EkfError::NotPositiveDefinite { which: "measurement" }));
        assert_eq!(ekf, saved);
        // Head-on into X (V_θ = 0): the range would go negative, which the polar model cannot
        // hold.
        let head_on = Vec2::from_angle(0.3) * 4.0;
        let mut ekf = Ekf::from_first_fix(
            &fix(80.0, 0.3, 0.1, 0.01),
            head_on,
            &InitSigmas::default(),
            EkfConfig::default(),
        )
        .unwrap();
        let saved = ekf.clone();
        assert!(matches!(ekf.predict(30.0, Vec2::ZERO, None), Err(EkfError::RangeNotPositive { .. })));
        assert_eq!(ekf, saved);
        let p = [[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        let r = Ekf::from_parts([10.0, 0.0, 0.0, 0.0], p, EkfConfig::default());
        assert_eq!(r, Err(EkfError::NotPositiveDefinite { which: "state" }));
        assert!(ekf.nees([f64::NAN; 4]).is_err());
    }

    #[test]
    fn the_first_fix_sets_the_velocity_of_a_target_at_rest() {
        let v_x = Vec2::new(4.2262, 9.0631);
        let ekf = Ekf::from_first_fix(
            &fix(205.66, 0.785, 0.1, 0.001),
            v_x,
            &InitSigmas::default(),
            EkfConfig::default(),
        )
        .unwrap();
        let want = polar(Vec2::from_angle(0.785) * 205.66, -v_x);
        let got = ekf.mean();
        assert!(got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-12), "{got:?} vs {want:?}");
        let s = ekf.sigmas();
        assert!((s[0] - 0.1).abs() < 1e-15 && (s[2] - 10.0).abs() < 1e-15);
    }

    #[test]
    fn the_average_nees_over_sets_of_50_monte_carlo_runs_stays_in_the_chi_square_band() {
        // Synthetic problem, independent of the lidar: X at constant velocity, the target at
        // a constant velocity drawn from the prior the filter assumes (N(0, 5² I), i.e. "at
        // rest" with σ 5 m/s), polar fixes with known Gaussian noise at 20 Hz for 10 s.
        // With Q = 0 the filter's memory is unbounded, so one set of 50 runs gives per-step
        // averages that move together: whether most steps fall in the band is nearly one
        // coin toss per set. Ten independent sets of 50 make the check a statistic.
        let (sets, runs, steps, dt) = (10, 50, 200, 0.05);
        let (sr, st) = (0.1, 0.002);
        let v_x = Vec2::from_angle(65f64.to_radians()) * 10.0;
        let p0 = Vec2::new(150.0, 150.0);
        // One RK4 step per 50 ms: its error is far below the noise at r > 20 m.
        let cfg = EkfConfig { process_noise_mps2: 0.0, max_substep_s: dt, target_accel_noise_mps3: None };
        let init = InitSigmas { v_r_mps: 5.0, v_theta_mps: 5.0, ..InitSigmas::default() };
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(2026);
        let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
        let (mut inside, mut grand) = (0, 0.0);
        for _ in 0..sets {
            let mut sum = vec![0.0; steps + 1];
            for _ in 0..runs {
                // Redraw a target that would pass within 20 m of X (the polar model's
                // singularity, which the cage keeps the target away from).
                let v_rel = loop {
                    let v = Vec2::new(5.0 * n(), 5.0 * n()) - v_x;
                    let t_min = (-p0.dot(v) / v.norm_sq()).clamp(0.0, steps as f64 * dt);
                    if (p0 + v * t_min).norm() > 20.0 {
                        break v;
                    }
                };
                let truth = |t: f64| polar(p0 + v_rel * t, v_rel);
                let mut measure = |x: [f64; 4]| fix(x[0] + sr * n(), x[1] + st * n(), sr, st);
                let mut ekf = Ekf::from_first_fix(&measure(truth(0.0)), v_x, &init, cfg).unwrap();
                sum[0] += ekf.nees(truth(0.0)).unwrap();
                for (k, s) in sum.iter_mut().enumerate().skip(1) {
                    let t = k as f64 * dt;
                    ekf.predict(dt, Vec2::ZERO, None).unwrap();
                    ekf.update(&measure(truth(t))).unwrap();
                    *s += ekf.nees(truth(t)).unwrap();
                }
            }
            // SPEC §9: the two-sided 95 % band of χ²(4N)/N for N = 50.
            inside += sum.iter().filter(|s| (3.25..=4.82).contains(&(**s / runs as f64))).count();
            grand += sum.iter().sum::<f64>() / (runs * (steps + 1)) as f64;
        }
        let (fraction, grand) = (inside as f64 / (sets * (steps + 1)) as f64, grand / sets as f64);
        assert!(fraction >= 0.8, "{:.0} % of (set, step) averages in band", 100.0 * fraction);
        // 500 runs: the grand mean's standard error is about √(8/500) ≈ 0.13.
        assert!((3.65..4.35).contains(&grand), "grand mean NEES {grand}");
    }

    /// A target on a circular arc (constant speed, constant a_B) relative to an observer at
    /// the origin moving at `v_x`: its exact five-state truth at `t`.
    fn turning_truth(p0: Vec2, speed: f64, beta0: f64, a_b: f64, v_x: Vec2, t: f64) -> [f64; 5] {
        let omega = a_b / speed;
        let (p, beta) = if omega.abs() < 1e-12 {
            (p0 + Vec2::from_angle(beta0) * (speed * t), beta0)
        } else {
            let rho = speed / omega;
            let b = beta0 + omega * t;
            (p0 + Vec2::new(b.sin() - beta0.sin(), beta0.cos() - b.cos()) * rho, b)
        };
        let [r, th, vr, vt] = polar(p - v_x * t, Vec2::from_angle(beta) * speed - v_x);
        [r, th, vr, vt, a_b]
    }

    fn augmented(q_j: f64) -> EkfConfig {
        EkfConfig { process_noise_mps2: 0.0, max_substep_s: 0.05, target_accel_noise_mps3: Some(q_j) }
    }

    #[test]
    fn the_augmented_filter_learns_a_constant_target_acceleration_and_follows_the_turn() {
        let v_x = Vec2::new(4.2, 9.1);
        let (p0, speed, beta0, a_b) = (Vec2::new(150.0, 150.0), 5.0, std::f64::consts::PI, -0.7);
        let truth = |t: f64| turning_truth(p0, speed, beta0, a_b, v_x, t);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
        let (sr, st) = (0.01, 1e-4);
        let x0 = truth(0.0);
        let mut ekf = Ekf::from_first_fix(
            &fix(x0[0] + sr * n(), x0[1] + st * n(), sr, st),
            v_x,
            &InitSigmas::default(),
            augmented(0.0),
        )
        .unwrap();
        let blind = EkfConfig { target_accel_noise_mps3: None, ..augmented(0.0) };
        let mut four =
            Ekf::from_first_fix(&fix(x0[0], x0[1], sr, st), v_x, &InitSigmas::default(), blind).unwrap();
        assert_eq!(four.target_accel(), None);
        assert_eq!(ekf.predict(0.05, Vec2::ZERO, None), Err(EkfError::MissingObserverVelocity));
        for k in 1..=400 {
            let t = k as f64 * 0.05;
            ekf.predict_moving(0.05, Vec2::ZERO, Some(v_x), None).unwrap();
            four.predict(0.05, Vec2::ZERO, None).unwrap();
            let x = truth(t);
            let z = fix(x[0] + sr * n(), x[1] + st * n(), sr, st);
            ekf.update(&z).unwrap();
            four.update(&z).unwrap();
        }
        let (a_hat, sigma) = ekf.target_accel().unwrap();
        assert!((a_hat - a_b).abs() < 3.0 * sigma && sigma < 0.05, "â_B = {a_hat} ± {sigma}");
        // The four-state filter, blind to the turn, lags it: its NEES is far above χ²(4)'s.
        let t_end = truth(20.0);
        let truth4 = [t_end[0], t_end[1], t_end[2], t_end[3]];
        assert!(ekf.nees(truth4).unwrap() < 20.0, "augmented NEES {}", ekf.nees(truth4).unwrap());
        assert!(four.nees(truth4).unwrap() > 100.0, "four-state NEES {}", four.nees(truth4).unwrap());
    }

    #[test]
    fn the_augmented_filter_is_consistent_on_turning_targets_over_sets_of_50_runs() {
        // Each run starts from the truth plus a draw from the initial covariance, so the
        // prior is exact; a_B ~ U(−1, 1), heading uniform, 5 m/s; polar fixes at 20 Hz, 10 s.
        let (sets, runs, steps, dt) = (6, 50, 200, 0.05);
        let (sr, st) = (0.05, 5e-4);
        let v_x = Vec2::from_angle(65f64.to_radians()) * 10.0;
        let p0_sigma = [sr, st, 1.0, 1.0, 0.3];
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(2027);
        let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
        let mut u = Xoshiro256PlusPlus::seed_from_u64(99);
        let (mut inside, mut grand) = (0, 0.0);
        for _ in 0..sets {
            let mut sum = vec![0.0; steps + 1];
            for _ in 0..runs {
                let a_b = rand_distr::Uniform::new(-1.0, 1.0).unwrap().sample(&mut u);
                let beta0 = rand_distr::Uniform::new(-std::f64::consts::PI, std::f64::consts::PI)
                    .unwrap()
                    .sample(&mut u);
                let truth = |t: f64| turning_truth(Vec2::new(150.0, 150.0), 5.0, beta0, a_b, v_x, t);
                let x0 = truth(0.0);
                let mean: [f64; 5] = std::array::from_fn(|i| x0[i] + p0_sigma[i] * n());
                let mut cov = [[0.0; 5]; 5];
                for i in 0..5 {
                    cov[i][i] = p0_sigma[i] * p0_sigma[i];
                }
                let mut ekf = Ekf::from_parts_augmented(mean, cov, augmented(0.0)).unwrap();
                let four = |x: [f64; 5]| [x[0], x[1], x[2], x[3]];
                sum[0] += ekf.nees(four(x0)).unwrap();
                for (k, s) in sum.iter_mut().enumerate().skip(1) {
                    let t = k as f64 * dt;
                    ekf.predict_moving(dt, Vec2::ZERO, Some(v_x), None).unwrap();
                    let x = truth(t);
                    ekf.update(&fix(x[0] + sr * n(), x[1] + st * n(), sr, st)).unwrap();
                    *s += ekf.nees(four(x)).unwrap();
                }
            }
            inside += sum.iter().filter(|s| (3.25..=4.82).contains(&(**s / runs as f64))).count();
            grand += sum.iter().sum::<f64>() / (runs * (steps + 1)) as f64;
        }
        let (fraction, grand) = (inside as f64 / (sets * (steps + 1)) as f64, grand / sets as f64);
        eprintln!("augmented: {:.1} % in band, grand mean NEES {grand:.3}", 100.0 * fraction);
        assert!(fraction >= 0.8, "{:.0} % of (set, step) averages in band", 100.0 * fraction);
        assert!((3.6..4.4).contains(&grand), "grand mean NEES {grand}");
    }
}
