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

use crate::simd::F2;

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
    /// Longest substep of a prediction (RK4 on the state, Heun on P), s (> 0).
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
    /// constant, in n = ⌈dt/max_substep⌉ equal substeps (deterministic for a given dt): x by
    /// RK4, P (Ṗ = FP + PFᵀ + GQGᵀ) by Heun's method with F at the state's first and last
    /// RK4 stages (`heun_step` says why second order is enough), or by RK4 where Heun's P is
    /// not positive definite; P stays exactly symmetric. A filter that estimates a_B needs
    /// [`Ekf::predict_moving`].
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
        let inputs = Inputs { a_x, known, q, estimated, h, substeps: substeps as usize };
        // Heun's P, unless it fails the commit's positive-definiteness check: its O(h³)
        // error is not a congruence, so where P is nearly singular in a direction the flow
        // shears (filters without process noise, long substeps) it can lose definiteness;
        // RK4's O(h⁵) error keeps it there, as before this change.
        match self.propagate::<false>(&inputs) {
            Err(EkfError::NotPositiveDefinite { .. }) => self.propagate::<true>(&inputs),
            done => done,
        }
    }

    /// The prediction's substeps and commit: x by RK4, P by Heun's method (`RK4_P` false)
    /// or by RK4 (true, the fallback of [`Ekf::predict_moving`]).
    fn propagate<const RK4_P: bool>(&mut self, inputs: &Inputs) -> Result<(), EkfError> {
        let Inputs { a_x, known, q, estimated, h, substeps } = *inputs;
        // P is exactly symmetric (every commit stores a symmetrised matrix); a prediction
        // carries it as full rows of lane pairs (`Rows`), nalgebra's columns being P's rows.
        let (mut x, mut p) = (self.x, to_rows(&self.p));
        for n in 0..substeps {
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
            // The state's stages do not depend on P: each gives the Jacobian F at its stage
            // state, which P's stage then needs. So P's products are written after the
            // state's next stage: their arithmetic fills the wait on the state's chain (a
            // frame, a square root and two divisions a stage).
            let (m1, m2, m4) = (model(t0), model(t0 + h / 2.0), model(t0 + h));
            let (k1x, f1) = m1.eval(&x)?;
            let (k2x, f2) = m2.eval(&(x + k1x * (h / 2.0)))?;
            let k1p = m1.p_dot(&f1, &p);
            let (k3x, f3) = m2.eval(&(x + k2x * (h / 2.0)))?;
            if RK4_P {
                let k2p = m2.p_dot(&f2, &stage(&p, &k1p, h / 2.0));
                let (k4x, f4) = m4.eval(&(x + k3x * h))?;
                let k3p = m2.p_dot(&f3, &stage(&p, &k2p, h / 2.0));
                x += (k1x + k2x * 2.0 + k3x * 2.0 + k4x) * (h / 6.0);
                let k4p = m4.p_dot(&f4, &stage(&p, &k3p, h));
                p = rk4_step(&p, [&k1p, &k2p, &k3p, &k4p], h / 6.0);
            } else {
                // Heun (`heun_step`): the Euler predictor with F₁, the corrector with F₄ at
                // the state's fourth stage. F₂ and F₃ are unused here, so not computed
                // (`eval` is inlined and this loop is compiled apart for each form).
                let p_euler = stage(&p, &k1p, h);
                let (k4x, f4) = m4.eval(&(x + k3x * h))?;
                x += (k1x + k2x * 2.0 + k3x * 2.0 + k4x) * (h / 6.0);
                let k2p = m4.p_dot(&f4, &p_euler);
                p = heun_step(&p, &k1p, &k2p, h / 2.0);
            }
        }
        self.commit(x, from_rows(&p))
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
        if !all_finite(x.as_slice()) || !all_finite(p.as_slice()) {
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

/// A prediction's inputs, checked (`Ekf::predict_moving`).
#[derive(Clone, Copy)]
struct Inputs {
    a_x: Vec2,
    known: Option<KnownTargetAccel>,
    /// σ_a².
    q: f64,
    /// When a_B is estimated: X's velocity at the start and σ_j².
    estimated: Option<(Vec2, f64)>,
    /// The substep, s, and how many.
    h: f64,
    substeps: usize,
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

    /// (ẋ, F) at x: the state's derivative and its Jacobian; refuses r ≤ 0 (also at
    /// intermediate RK4 stages).
    #[inline(always)]
    fn eval(&self, x: &Vector5<f64>) -> Result<(Vector5<f64>, [[f64; 5]; 5]), EkfError> {
        if x[0].is_nan() || x[0] <= 0.0 {
            return Err(EkfError::RangeNotPositive { r_m: x[0] });
        }
        let xs: [f64; 5] = (*x).into();
        let v_x = self.estimated.map(|(v, _)| v);
        let (x_dot, f) = model::model_in_frame(&xs, self.frame(xs[1]), self.a_x, v_x, self.known);
        Ok((Vector5::from(x_dot), f))
    }

    /// Ṗ = FP + PFᵀ + GQGᵀ at the stage's P (symmetric) with the stage's Jacobian `f`.
    ///
    /// P is symmetric at every stage, so PFᵀ = (FP)ᵀ: one product, and Ṗ exactly symmetric
    /// ((FP)_ij + (FP)_ji has the bits of (FP)_ji + (FP)_ij). F's rows 0, 1 and 4 are sparse
    /// (ṙ = V_r, θ̇ = V_θ/r, ȧ_B = 0; see `model`), so FP is written out: the row of P that
    /// row 0 picks, row 1's two terms, two full rows (k = 0 … 4), and a zero row 4, two
    /// columns at a time (`F2`: packed IEEE operations, nothing fused).
    #[inline(always)]
    fn p_dot(&self, f: &[[f64; 5]; 5], p: &Rows) -> Rows {
        let zero = F2::splat(0.0);
        let mut fp = [[zero; 3]; 4];
        for c in 0..3 {
            fp[0][c] = p[2][c];
            fp[1][c] = F2::splat(f[1][0]) * p[0][c] + F2::splat(f[1][3]) * p[3][c];
            for i in 2..4 {
                fp[i][c] =
                    (1..5).fold(F2::splat(f[i][0]) * p[0][c], |acc, k| acc + F2::splat(f[i][k]) * p[k][c]);
            }
        }
        // (FP)ᵀ's row i, columns (2c, 2c + 1): (FP)_{2c,i} and (FP)_{2c+1,i}.
        let lane = |v: F2, i: usize| if i.is_multiple_of(2) { v.left() } else { v.right() };
        let mut out = [[zero; 3]; 5];
        for i in 0..4 {
            for c in 0..2 {
                let t = F2::new(lane(fp[2 * c][i / 2], i), lane(fp[2 * c + 1][i / 2], i));
                out[i][c] = fp[i][c] + t;
            }
            // Column 4: (FP)_i4 + (FP)_4i, the latter 0.
            out[i][2] = fp[i][2];
        }
        // Row 4: (FP)_4j + (FP)_j4 = (FP)_j4, the mirror of column 4; (4, 4): σ_j² if
        // estimated.
        out[4][0] = F2::new(fp[0][2].left(), fp[1][2].left());
        out[4][1] = F2::new(fp[2][2].left(), fp[3][2].left());
        out[4][2] = F2::new(self.estimated.map_or(0.0, |(_, qj)| qj), 0.0);
        // GQGᵀ on (2, 2) and (3, 3); x + (−0.0) is x, bit for bit, for every x.
        out[2][1] = out[2][1] + F2::new(self.q, -0.0);
        out[3][1] = out[3][1] + F2::new(-0.0, self.q);
        out
    }
}

/// P during a prediction: row i as three lane pairs, columns (0, 1), (2, 3) and (4, pad),
/// the pad lane 0 (it never enters a real lane).
type Rows = [[F2; 3]; 5];

/// The rows of a symmetric `p` (nalgebra's columns).
fn to_rows(p: &Matrix5<f64>) -> Rows {
    core::array::from_fn(|i| {
        [F2::new(p[(0, i)], p[(1, i)]), F2::new(p[(2, i)], p[(3, i)]), F2::new(p[(4, i)], 0.0)]
    })
}

/// The matrix of `rows`.
fn from_rows(rows: &Rows) -> Matrix5<f64> {
    Matrix5::from_fn(|i, j| {
        let v = rows[i][j / 2];
        if j.is_multiple_of(2) { v.left() } else { v.right() }
    })
}

/// P + c k (Heun's Euler predictor), both symmetric: entry by entry, so symmetric.
#[inline(always)]
fn stage(p: &Rows, k: &Rows, c: f64) -> Rows {
    let c = F2::splat(c);
    core::array::from_fn(|i| core::array::from_fn(|j| p[i][j] + k[i][j] * c))
}

/// The RK4 step P + (k₁ + 2k₂ + 2k₃ + k₄)·(h/6) (`h6` = h/6), entry by entry: symmetric.
#[inline(always)]
fn rk4_step(p: &Rows, [k1, k2, k3, k4]: [&Rows; 4], h6: f64) -> Rows {
    let (two, h6) = (F2::splat(2.0), F2::splat(h6));
    core::array::from_fn(|i| {
        core::array::from_fn(|j| p[i][j] + (k1[i][j] + k2[i][j] * two + k3[i][j] * two + k4[i][j]) * h6)
    })
}

/// Heun's step for P (the explicit trapezoidal rule): P + (k₁ + k₂)·(h/2) (`h2` = h/2),
/// k₁ = Ṗ(F₁, P) and k₂ = Ṗ(F₄, P + h k₁), with F₁ and F₄ the Jacobians at the state's first
/// and fourth RK4 stages (t and t + h). Entry by entry from symmetric k₁, k₂ and P, so P
/// stays exactly symmetric (no re-symmetrisation needed).
///
/// Why second order is enough (SPEC §9 fixes the state's model, not P's integrator): P
/// only weights the gain and the NEES. Heun's local error is O(h³): for Ṗ = L(P) + GQGᵀ
/// with L(P) = FP + PFᵀ it is h³ (L³(P) + L²(GQGᵀ))/6 plus the terms of F's change along the
/// step, against RK4's O(h⁵). Over a thesis-lidar run (h = dt = 0.01 s, one substep a
/// tick) the largest difference after a tick, in P's own scale |ΔP_ij| / √(P_ii P_jj), is
/// 3.3e-3 (near contact, r ≈ 8.5 m; median 2e-4) against the RK4 of before and against 100
/// RK4 substeps alike (RK4's own: 2.2e-7; README, "Throughput, seventh round: the EKF's
/// covariance by Heun's method"); the filter's modelling error is far larger: σ_a
/// (the spectral density's square root) is a tuning value chosen once (SPEC §9), judged by
/// a NEES band ±20 % wide over 50 runs, the target's acceleration is not white, and the
/// linearisation itself neglects the curvature of f over P's spread. Positive definiteness is not guaranteed
/// by any explicit step; `commit` checks it (Cholesky) as before, and a P that fails it
/// is propagated again by RK4 (`Ekf::predict_moving`).
#[inline(always)]
fn heun_step(p: &Rows, k1: &Rows, k2: &Rows, h2: f64) -> Rows {
    let h2 = F2::splat(h2);
    core::array::from_fn(|i| core::array::from_fn(|j| p[i][j] + (k1[i][j] + k2[i][j]) * h2))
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

/// Whether every value is finite: `values.iter().all(|v| v.is_finite())` without the early
/// exit, so the 30 tests of a commit are one straight, vectorisable pass (the same verdict).
#[inline(always)]
fn all_finite(values: &[f64]) -> bool {
    values.iter().fold(true, |all, v| all & v.is_finite())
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
