//! Known-radius circle fit to the merged cloud (SPEC §8): minimise Σ (|q_k − c| − R)² over
//! the centre c by Levenberg–Marquardt, then turn c into the EKF's measurement
//! z = (r_X, θ_X) = (|c|, atan2 c) with its covariance.
//!
//! The cloud is relative to the virtual point X (see [`crate::merge`]), so X is the origin
//! here. Two unknowns only: the 2 × 2 normal equations are solved by a closed-form Cholesky
//! (no LM crate supports nalgebra 0.35, NOTES.md). Each iteration makes one pass over the
//! cloud: the trial centre's cost and, in the same loop, its normal equations, which the
//! next iteration uses if the trial is accepted.
//!
//! # When to stop (issue 12, fourth throughput round)
//!
//! The iteration stops when the centre it returns is within the step tolerance (1 µm) of
//! the minimum, which it can tell in two ways. Either the step just solved for is itself
//! shorter than the tolerance (SPEC §8's plain rule), or the steps contract: from the
//! algebraic start the accepted steps shrink geometrically, each about ρ ≈ 10⁻³ times the
//! one before (the damping λ, 10⁻³ then 10⁻⁴ of the mean curvature, leaves that fraction
//! of each Gauss–Newton step untaken; thesis clouds: 1–75 mm, then 2–95 µm, then
//! 0.2–120 nm). With the ratio ρ = |s_k| / |s_{k−1}| of the last two steps (the previous one
//! accepted), a linearly converging iteration that takes s_k is left
//! |s_k| ρ / (1 − ρ) from its limit, and the fit stops when that is within the tolerance
//! (with ρ ≤ 0.1, so only a contracting iteration stops, and |s_k| ≤ 100 × the tolerance, so
//! the normal equations of the covariance are those of a centre at most 0.1 mm from the
//! returned one: relative 2·10⁻⁵ on a 5 m circle). On the thesis-lidar run that is 2 passes
//! over the cloud per fit instead of 2.9 (every fit stops after its second step, which the
//! old rule followed by a third pass to try a step of 0.2–120 nm); the returned centre moves
//! by that last step, at most 0.12 µm there, against the centre's σ of millimetres and the
//! fix covariance's floor of 1 mm. Measured (the ratio of the step the old rule took next to
//! the predicted distance): at most 2.5 on the thesis-lidar, -far, -obstacles and clutter
//! runs, so the returned centre is within a few tolerances of the minimum in the worst case.

use crate::ekf::RangeBearing;
use lasso_core::Vec2;
use nalgebra::{Matrix2, Matrix3, Vector3};

/// Why no centre came out of a cloud. SPEC §8: no fit means no measurement this scan.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum FitError {
    /// Fewer than 3 points: two points and a radius leave the centre ambiguous.
    #[error("{got} points, at least 3 are needed")]
    TooFewPoints {
        /// Points in the cloud.
        got: usize,
    },
    /// The points have no spread, lie on a line (a known-radius fit then has two mirror
    /// solutions), the cloud's mean is at X, or the normal matrix is singular at the
    /// solution.
    #[error("degenerate point cloud")]
    Degenerate,
    /// The iteration limit was reached before the step fell below the tolerance.
    #[error("no convergence after {iterations} iterations")]
    NoConvergence {
        /// Iterations done.
        iterations: usize,
    },
    /// A point is NaN or infinite.
    #[error("non-finite point in the cloud")]
    NonFiniteInput,
    /// The radius is not finite and positive, or the noise σ not finite and non-negative.
    #[error("invalid {name} = {value}")]
    InvalidParameter {
        /// Which parameter.
        name: &'static str,
        /// Its value.
        value: f64,
    },
}

/// Tuning of the Levenberg–Marquardt iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    /// Iteration limit (each tried step counts, accepted or not).
    pub max_iterations: usize,
    /// Converged once a step is shorter than this, m, or (with `contraction_stop`) once the
    /// contraction of the steps puts the centre within this of the minimum (module docs).
    /// The default, 1 µm, is three orders below the centre's σ of a thesis lidar fix (mm)
    /// and below the fix covariance's floor (`meas_noise_range_m`, 1 mm).
    pub step_tolerance_m: f64,
    /// Stop when the steps' contraction predicts the remaining distance to the minimum
    /// within `step_tolerance_m` (the default; module docs), or only when a step is shorter
    /// than it (`false`: one more pass over the cloud on a typical fit).
    pub contraction_stop: bool,
    /// Initial damping λ, relative to the mean curvature tr(JᵀJ)/2.
    pub initial_damping: f64,
    /// Start from the algebraic circle when it is near SPEC §8's start (see
    /// [`initial_centre`]; the default), or from SPEC §8's start itself (`false`). The
    /// minimum is the same; the algebraic start reaches it in fewer iterations.
    pub algebraic_start: bool,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            max_iterations: 100,
            step_tolerance_m: 1e-6,
            contraction_stop: true,
            initial_damping: 1e-3,
            algebraic_start: true,
        }
    }
}

/// A fitted centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircleFit {
    /// The centre relative to X, m.
    pub centre: Vec2,
    /// σ²(JᵀJ)⁻¹ at the solution, m²: the centre's covariance for range noise σ, to first
    /// order (it treats the noise as radial, so it errs on the large side for grazing
    /// beams, whose range noise is mostly tangential to the circle).
    pub covariance: [[f64; 2]; 2],
    /// Iterations used.
    pub iterations: usize,
    /// √(Σ residual² / n) at the solution (from the Gauss–Newton model of the last, shortest
    /// step), m.
    pub rms_residual_m: f64,
    /// Points fitted.
    pub n_points: usize,
}

impl CircleFit {
    /// The EKF measurement z = (|c|, atan2 c) (SPEC §8) with covariance J C Jᵀ, where J is
    /// the Jacobian of the polar map at c. `None` when the centre is at X (r = 0).
    pub fn range_bearing(&self) -> Option<RangeBearing> {
        let c = self.centre;
        let r = c.norm();
        if !(r > 0.0 && r.is_finite()) {
            return None;
        }
        let j = Matrix2::new(c.x / r, c.y / r, -c.y / (r * r), c.x / (r * r));
        let cov = j * to_matrix(self.covariance) * j.transpose();
        Some(RangeBearing { r_m: r, theta_rad: c.angle(), covariance: from_matrix(cov) })
    }
}

/// Fits a circle of known `radius_m` to `points` (relative to X, m) with default
/// [`FitOptions`]; `range_sigma_m` is the lidar range noise σ that scales the covariance.
pub fn fit_circle(points: &[Vec2], radius_m: f64, range_sigma_m: f64) -> Result<CircleFit, FitError> {
    fit_circle_with(points, radius_m, range_sigma_m, &FitOptions::default())
}

/// As [`fit_circle`], with explicit options.
pub fn fit_circle_with(
    points: &[Vec2],
    radius_m: f64,
    range_sigma_m: f64,
    opts: &FitOptions,
) -> Result<CircleFit, FitError> {
    fit::<false>(points, &[], radius_m, range_sigma_m, opts).map(|(fit, _)| fit)
}

/// A 2 × 2 covariance, row-major, m².
pub type Covariance2 = [[f64; 2]; 2];

/// As [`fit_circle`], and the centre's covariance under noise along each beam (SPEC §7–8):
/// `beams[k]` is the unit direction of the beam that measured `points[k]`. A beam's range
/// noise σ moves its residual |q − c| − R by σ (u·d), u the circle's outward normal at the
/// point and d the beam, so the first-order covariance of the least-squares centre is
/// A⁻¹ M A⁻¹ with A = Σ u uᵀ (= JᵀJ) and M = Σ σ² (u·d)² u uᵀ. Grazing beams (u ⊥ d)
/// carry little information about the centre; the radial model of [`CircleFit::covariance`]
/// overstates it by about 1.7 in the thesis geometry.
///
/// M is summed in the fit's own passes over the cloud (the same unit vectors u), so it
/// costs no pass of its own: A and M are those of the last accepted centre, within 100
/// step tolerances (0.1 mm) of the returned one (module docs). `None` for the beam covariance when A is too
/// ill-conditioned to invert, or `beams` does not match `points` in length; `beam_sigma_m`
/// scales M.
pub fn fit_circle_beam_noise(
    points: &[Vec2],
    beams: &[Vec2],
    radius_m: f64,
    range_sigma_m: f64,
    beam_sigma_m: f64,
) -> Result<(CircleFit, Option<Covariance2>), FitError> {
    if beams.len() != points.len() {
        return fit_circle(points, radius_m, range_sigma_m).map(|f| (f, None));
    }
    let (fit, at_c) = fit::<true>(points, beams, radius_m, range_sigma_m, &FitOptions::default())?;
    Ok((fit, beam_noise_covariance(at_c.jtj, at_c.m, beam_sigma_m)))
}

/// The Levenberg–Marquardt iteration of SPEC §8 from [`initial_centre`]; with `BEAMS`, each
/// pass also sums [`AtCentre::m`] over `beams` (as long as `points`). Returns the fit and the
/// sums of the last accepted centre.
fn fit<const BEAMS: bool>(
    points: &[Vec2],
    beams: &[Vec2],
    radius_m: f64,
    range_sigma_m: f64,
    opts: &FitOptions,
) -> Result<(CircleFit, AtCentre), FitError> {
    if !(radius_m.is_finite() && radius_m > 0.0) {
        return Err(FitError::InvalidParameter { name: "radius_m", value: radius_m });
    }
    if !(range_sigma_m.is_finite() && range_sigma_m >= 0.0) {
        return Err(FitError::InvalidParameter { name: "range_sigma_m", value: range_sigma_m });
    }
    if points.len() < 3 {
        return Err(FitError::TooFewPoints { got: points.len() });
    }
    if !points.iter().all(|p| p.is_finite()) {
        return Err(FitError::NonFiniteInput);
    }
    let beams = if BEAMS { &beams[..points.len()] } else { beams };
    let mut c = initial_centre(points, radius_m, opts.algebraic_start)?;
    let mut at_c = evaluate::<BEAMS>(points, beams, c, radius_m);
    let mut lambda = opts.initial_damping;
    // The length of the step that led to c, when it was accepted in the iteration before.
    let mut last_accepted: Option<f64> = None;
    for iteration in 1..=opts.max_iterations {
        let mu = lambda * 0.5 * (at_c.jtj[0] + at_c.jtj[2]);
        let damped = [at_c.jtj[0] + mu, at_c.jtj[1], at_c.jtj[2] + mu];
        let Some(step) = solve_spd2(damped, [-at_c.jtr[0], -at_c.jtr[1]]) else {
            return Err(FitError::Degenerate);
        };
        // Converged: the step is taken without another pass over the cloud to try it (it is
        // shorter than the tolerance, or the steps' contraction puts c + step within the
        // tolerance of the minimum; module docs), and the covariance is that of the normal
        // equations at the centre it started from, at most 100 tolerances away.
        let tolerance = opts.step_tolerance_m.max(4.0 * f64::EPSILON * c.norm());
        let length = step.norm();
        let contracted = opts.contraction_stop
            && last_accepted.is_some_and(|before| {
                let rho = length / before;
                rho <= 0.1 && length <= 100.0 * tolerance && length * rho <= tolerance * (1.0 - rho)
            });
        if length <= tolerance || contracted {
            return finish(points.len(), c, step, &at_c, range_sigma_m, iteration).map(|f| (f, at_c));
        }
        let trial = c + step;
        // One pass over the cloud per iteration: the trial's cost, and its normal
        // equations for the next iteration should it be accepted.
        let at_trial = evaluate::<BEAMS>(points, beams, trial, radius_m);
        if at_trial.cost < at_c.cost {
            (c, at_c) = (trial, at_trial);
            lambda = (lambda * 0.1).max(1e-12);
            last_accepted = Some(length);
        } else {
            // A rejected trial: the next step is shortened by the damping, not by
            // convergence, so its ratio to this one says nothing.
            lambda *= 10.0;
            last_accepted = None;
        }
    }
    Err(FitError::NoConvergence { iterations: opts.max_iterations })
}

/// σ² A⁻¹ M A⁻¹ for symmetric 2 × 2 A and M stored as (xx, xy, yy) (see
/// [`fit_circle_beam_noise`]); `None` when A is too ill-conditioned to invert.
fn beam_noise_covariance(a: [f64; 3], m: [f64; 3], sigma_m: f64) -> Option<[[f64; 2]; 2]> {
    let s2 = sigma_m * sigma_m;
    let m = [s2 * m[0], s2 * m[1], s2 * m[2]];
    let det = a[0] * a[2] - a[1] * a[1];
    if !(det.is_finite() && det > 1e-12 * (a[0] + a[2]).powi(2)) {
        return None;
    }
    let inv = [a[2] / det, -a[1] / det, a[0] / det];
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
    let cov = [[c[0][0], sym], [sym, c[1][1]]];
    cov.iter().flatten().all(|v| v.is_finite()).then_some(cov)
}

/// Solves the symmetric positive definite 2 × 2 system [[a, b], [b, d]] x = y by Cholesky;
/// `None` unless it is positive definite with a finite solution.
fn solve_spd2([a, b, d]: [f64; 3], y: [f64; 2]) -> Option<Vec2> {
    if a.is_nan() || a <= 0.0 {
        return None;
    }
    let l11 = a.sqrt();
    let l21 = b / l11;
    let l22_sq = d - l21 * l21;
    if l22_sq.is_nan() || l22_sq <= 0.0 {
        return None;
    }
    let l22 = l22_sq.sqrt();
    let z0 = y[0] / l11;
    let z1 = (y[1] - l21 * z0) / l22;
    let x1 = z1 / l22;
    let x0 = (z0 - l21 * x1) / l11;
    let x = Vec2::new(x0, x1);
    x.is_finite().then_some(x)
}

/// The start of the iteration. SPEC §8's is the cloud's mean pushed outward by R along the
/// line of sight from X (the visible arc faces X, so the centre lies beyond it); the
/// algebraic (Kåsa) circle through the cloud is closer, and is taken when it lies within R
/// of SPEC's start (on the same side of the arc, so the iteration reaches the same
/// minimum). Both come from the same two passes (the mean; the scatter and the third
/// moments about it): the minimum is SPEC §8's, only fewer iterations reach it (the
/// algebraic centre is within the noise of the minimum, where SPEC's start is about
/// 0.36 R beyond it on a half-circle arc; 2–3 iterations instead of 4–5).
fn initial_centre(points: &[Vec2], radius_m: f64, algebraic_start: bool) -> Result<Vec2, FitError> {
    let n = points.len() as f64;
    let mean = points.iter().fold(Vec2::ZERO, |a, p| a + *p) * (1.0 / n);
    // The scatter matrix's eigenvalue ratio measures collinearity (λ_min = det / λ_max).
    let (mut sxx, mut sxy, mut syy, mut sxz, mut syz) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for p in points {
        let d = *p - mean;
        let z = d.x * d.x + d.y * d.y;
        (sxx, sxy, syy) = (sxx + d.x * d.x, sxy + d.x * d.y, syy + d.y * d.y);
        (sxz, syz) = (sxz + d.x * z, syz + d.y * z);
    }
    let half_trace = 0.5 * (sxx + syy);
    let lambda_max = half_trace + (0.25 * (sxx - syy).powi(2) + sxy * sxy).sqrt();
    let det = sxx * syy - sxy * sxy;
    let lambda_min = det / lambda_max;
    let distance = mean.norm();
    if !(lambda_max > 0.0 && lambda_min > 1e-12 * lambda_max && distance > 0.0) {
        return Err(FitError::Degenerate);
    }
    let pushed = mean + mean * (radius_m / distance);
    // Kåsa: minimise Σ (|u|² + D u_x + E u_y + F)² over (D, E, F), u = q − mean. Σ u = 0
    // splits the normal equations: S (D, E)ᵀ = −(Σ u_x |u|², Σ u_y |u|²)ᵀ with S the
    // scatter (positive definite here), and the centre is mean − (D, E)/2.
    let (gx, gy) = (-sxz, -syz);
    let (dd, ee) = ((syy * gx - sxy * gy) / det, (sxx * gy - sxy * gx) / det);
    let algebraic = mean - Vec2::new(dd, ee) * 0.5;
    let near = algebraic.is_finite() && (algebraic - pushed).norm() <= radius_m;
    Ok(if algebraic_start && near { algebraic } else { pushed })
}

/// The cost and the normal equations at one centre.
struct AtCentre {
    /// Σ r_k², r_k = |q_k − c| − R, m².
    cost: f64,
    /// JᵀJ as (xx, xy, yy).
    jtj: [f64; 3],
    /// Jᵀr.
    jtr: [f64; 2],
    /// Σ (u_k·d_k)² u_k u_kᵀ as (xx, xy, yy), d_k the beam of point k (zero unless the
    /// pass was given the beams).
    m: [f64; 3],
}

/// The cost Σ (|q_k − c| − R)² with JᵀJ and Jᵀr in one pass: the gradient of r_k in c is
/// the unit vector from q_k to c, the distance's own quotient. A point at c contributes
/// no gradient (the residual is not differentiable there). With `BEAMS`, also
/// [`AtCentre::m`] from the same unit vectors and `beams[k]`.
///
/// The sums run in [`LANES`] interleaved partial sums (point k into lane k mod 4, the
/// lanes added in order at the end), so that the CPU overlaps the points' square roots and
/// divisions instead of waiting on one chain of additions; the totals differ from one
/// running sum by rounding only.
///
/// On x86-64 the lanes go two at a time through [`F2`](crate::simd::F2) (issue 12, sixth
/// round): one sweep over the cloud takes the points of lanes 0 and 1 of every block of
/// four, a second sweep those of lanes 2 and 3, each point's terms computed in its own SSE2
/// lane with the scalar term's operations in its order (packed IEEE 754 operations round
/// lane by lane, nothing fused), and each lane's sum takes its points in the same order as
/// the scalar pass: the same bits as [`evaluate_scalar`] (tested bit for bit), with a packed
/// square root and division per pair and nine two-lane sums that stay in registers.
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
fn evaluate<const BEAMS: bool>(points: &[Vec2], beams: &[Vec2], c: Vec2, radius_m: f64) -> AtCentre {
    use crate::simd::F2;
    let full = points.len() - points.len() % LANES;
    // Per lane: cost, JᵀJ (xx, xy, yy), Jᵀr (x, y), M (xx, xy, yy).
    let mut acc = [[0.0f64; LANES]; 9];
    let (cx, cy, radius) = (F2::splat(c.x), F2::splat(c.y), F2::splat(radius_m));
    for half in [0, 2] {
        let mut sums = [F2::splat(0.0); 9];
        for base in (half..full).step_by(LANES) {
            let (p, q) = (points[base], points[base + 1]);
            let dx = cx - F2::new(p.x, q.x);
            let dy = cy - F2::new(p.y, q.y);
            let (dist, inv) = roots_f2(dx * dx + dy * dy);
            let r = dist - radius;
            let (ux, uy) = (dx * inv, dy * inv);
            let (xx, xy, yy) = (ux * ux, ux * uy, uy * uy);
            sums[0] = sums[0] + r * r;
            sums[1] = sums[1] + xx;
            sums[2] = sums[2] + xy;
            sums[3] = sums[3] + yy;
            sums[4] = sums[4] + ux * r;
            sums[5] = sums[5] + uy * r;
            if BEAMS {
                let (a, b) = (beams[base], beams[base + 1]);
                let ud = ux * F2::new(a.x, b.x) + uy * F2::new(a.y, b.y);
                let w = ud * ud;
                sums[6] = sums[6] + w * xx;
                sums[7] = sums[7] + w * xy;
                sums[8] = sums[8] + w * yy;
            }
        }
        for (a, s) in acc.iter_mut().zip(sums) {
            [a[half], a[half + 1]] = s.to_array();
        }
    }
    add_tail::<BEAMS>(points, beams, full, c, radius_m, &mut acc);
    reduce(acc)
}

/// Point k's nine terms (see [`evaluate`]) from d = c − q_k, |d| and 1/|d| (0 at d = 0):
/// r², u uᵀ, u r and (u·d_k)² u uᵀ (zero without `BEAMS`).
#[inline(always)]
fn term<const BEAMS: bool>(
    beams: &[Vec2],
    k: usize,
    d: Vec2,
    dist: f64,
    inv: f64,
    radius_m: f64,
) -> [f64; 9] {
    let r = dist - radius_m;
    let u = d * inv;
    let (xx, xy, yy) = (u.x * u.x, u.x * u.y, u.y * u.y);
    let w = if BEAMS {
        let ud = u.dot(beams[k]);
        ud * ud
    } else {
        0.0
    };
    [r * r, xx, xy, yy, u.x * r, u.y * r, w * xx, w * xy, w * yy]
}

/// The points after the last whole block of four (`full`..), into lanes 0, 1, 2 in order.
#[inline(always)]
fn add_tail<const BEAMS: bool>(
    points: &[Vec2],
    beams: &[Vec2],
    full: usize,
    c: Vec2,
    radius_m: f64,
    acc: &mut [[f64; LANES]; 9],
) {
    let width = if BEAMS { 9 } else { 6 };
    for (lane, k) in (full..points.len()).enumerate() {
        let d = c - points[k];
        let (dist, inv) = root(d.norm_sq());
        let t = term::<BEAMS>(beams, k, d, dist, inv, radius_m);
        for (a, v) in acc.iter_mut().zip(t).take(width) {
            a[lane] += v;
        }
    }
}

/// The lanes' totals, (lane 0 + lane 1) + (lane 2 + lane 3).
#[inline(always)]
fn reduce(acc: [[f64; LANES]; 9]) -> AtCentre {
    let [cost, xx, xy, yy, rx, ry, mxx, mxy, myy] = acc.map(|a| (a[0] + a[1]) + (a[2] + a[3]));
    AtCentre { cost, jtj: [xx, xy, yy], jtr: [rx, ry], m: [mxx, mxy, myy] }
}

/// [`evaluate`] on targets without SSE2's packed forms.
#[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
fn evaluate<const BEAMS: bool>(points: &[Vec2], beams: &[Vec2], c: Vec2, radius_m: f64) -> AtCentre {
    evaluate_scalar::<BEAMS>(points, beams, c, radius_m)
}

/// [`evaluate`] a point at a time (the reference of the two-lane form's bits, and its form
/// on other targets): block by block of four, the four points into their own lanes.
#[cfg_attr(all(target_arch = "x86_64", target_feature = "sse2"), allow(dead_code))]
fn evaluate_scalar<const BEAMS: bool>(points: &[Vec2], beams: &[Vec2], c: Vec2, radius_m: f64) -> AtCentre {
    let mut acc = [[0.0f64; LANES]; 9];
    let width = if BEAMS { 9 } else { 6 };
    let full = points.len() - points.len() % LANES;
    for base in (0..full).step_by(LANES) {
        for lane in 0..LANES {
            let d = c - points[base + lane];
            let (dist, inv) = root(d.norm_sq());
            let t = term::<BEAMS>(beams, base + lane, d, dist, inv, radius_m);
            for (a, v) in acc.iter_mut().zip(t).take(width) {
                a[lane] += v;
            }
        }
    }
    add_tail::<BEAMS>(points, beams, full, c, radius_m, &mut acc);
    reduce(acc)
}

/// (√s, 1/√s), the reciprocal 0 unless √s > 0 (a point at the centre has no gradient; NaN
/// gives 0 too).
#[inline(always)]
fn root(norm_sq: f64) -> (f64, f64) {
    let dist = norm_sq.sqrt();
    (dist, if dist > 0.0 { 1.0 / dist } else { 0.0 })
}

/// [`root`] of two values at once: one `sqrtpd` and one `divpd` (IEEE 754's correctly
/// rounded square root and quotient, lane by lane: the bits of `sqrtsd` and `divsd`), the
/// reciprocal masked to 0 where √s > 0 fails, as [`root`]'s branch does. [`evaluate`]'s
/// roots.
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
#[inline(always)]
fn roots_f2(norm_sq: crate::simd::F2) -> (crate::simd::F2, crate::simd::F2) {
    let dist = norm_sq.sqrt();
    (dist, dist.recip_where_positive())
}

/// [`roots_f2`] of an array (the tests' view of it).
#[cfg(all(test, target_arch = "x86_64", target_feature = "sse2"))]
fn roots2(norm_sq: [f64; 2]) -> ([f64; 2], [f64; 2]) {
    let (dist, inv) = roots_f2(crate::simd::F2::new(norm_sq[0], norm_sq[1]));
    (dist.to_array(), inv.to_array())
}

/// [`root`] of two values (targets without SSE2's packed forms).
#[cfg(all(test, not(all(target_arch = "x86_64", target_feature = "sse2"))))]
fn roots2(norm_sq: [f64; 2]) -> ([f64; 2], [f64; 2]) {
    let ((d0, i0), (d1, i1)) = (root(norm_sq[0]), root(norm_sq[1]));
    ([d0, d1], [i0, i1])
}

/// Interleaved partial sums of [`evaluate`].
const LANES: usize = 4;

/// The fit at c + `step` from the normal equations at c (`at_c`): the covariance of c's
/// normal equations, and the cost of the Gauss–Newton model of the step,
/// Σr² + 2 sᵀJᵀr + sᵀJᵀJ s, exact to second order in a step shorter than the tolerance.
fn finish(
    n_points: usize,
    c: Vec2,
    step: Vec2,
    at_c: &AtCentre,
    sigma: f64,
    iterations: usize,
) -> Result<CircleFit, FitError> {
    let c_final = c + step;
    let [a, b, d] = at_c.jtj;
    // Reject a normal matrix too ill-conditioned to invert meaningfully.
    let det = a * d - b * b;
    let trace = a + d;
    if det.is_nan() || det <= 1e-12 * trace * trace {
        return Err(FitError::Degenerate);
    }
    let k = sigma * sigma / det;
    let covariance = [[d * k, -b * k], [-b * k, a * k]];
    if !(c_final.is_finite() && covariance.iter().flatten().all(|v| v.is_finite())) {
        return Err(FitError::Degenerate);
    }
    let s = step;
    let model_cost = at_c.cost
        + 2.0 * (s.x * at_c.jtr[0] + s.y * at_c.jtr[1])
        + (s.x * s.x * a + 2.0 * s.x * s.y * b + s.y * s.y * d);
    let rms_residual_m = (model_cost.max(0.0) / n_points as f64).sqrt();
    Ok(CircleFit { centre: c_final, covariance, iterations, rms_residual_m, n_points })
}

fn to_matrix(a: [[f64; 2]; 2]) -> Matrix2<f64> {
    Matrix2::new(a[0][0], a[0][1], a[1][0], a[1][1])
}

fn from_matrix(m: Matrix2<f64>) -> [[f64; 2]; 2] {
    [[m[(0, 0)], m[(0, 1)]], [m[(1, 0)], m[(1, 1)]]]
}

/// A circle of unknown radius fitted to a cluster (issue 14: an obstacle's outline, or the
/// check that a cluster has the target's radius).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FreeCircleFit {
    /// Centre, m (the points' frame).
    pub centre: Vec2,
    /// Radius, m.
    pub radius_m: f64,
    /// Covariance of (c_x, c_y, R), m²: s² (JᵀJ)⁻¹, s the larger of the range noise σ and the
    /// residuals' own standard deviation (a cluster that is not quite a circle says so).
    pub covariance: [[f64; 3]; 3],
    /// √(mean of squared residuals), m.
    pub rms_residual_m: f64,
    /// Points used.
    pub n_points: usize,
}

/// Fits a circle of free radius to `points`: the algebraic (Kåsa) fit about the points'
/// mean, then Gauss–Newton on the geometric residuals |q − c| − R (at most 20 steps, to a
/// 1 µm step). Errors as [`fit_circle`]'s: fewer than 3 points, non-finite ones, a
/// degenerate or collinear set, no convergence.
pub fn fit_circle_free(points: &[Vec2], range_sigma_m: f64) -> Result<FreeCircleFit, FitError> {
    if !(range_sigma_m.is_finite() && range_sigma_m >= 0.0) {
        return Err(FitError::InvalidParameter { name: "range_sigma_m", value: range_sigma_m });
    }
    let n = points.len();
    if n < 3 {
        return Err(FitError::TooFewPoints { got: n });
    }
    if !points.iter().all(|p| p.is_finite()) {
        return Err(FitError::NonFiniteInput);
    }
    let mean = points.iter().fold(Vec2::ZERO, |a, p| a + *p) * (1.0 / n as f64);
    // Kåsa: u·u + D u_x + E u_y + F = 0 in the least-squares sense, u = q − mean.
    let (mut a, mut b) = (Matrix3::zeros(), Vector3::zeros());
    for p in points {
        let u = *p - mean;
        let row = Vector3::new(u.x, u.y, 1.0);
        a += row * row.transpose();
        b -= row * u.norm_sq();
    }
    let sol = a.lu().solve(&b).ok_or(FitError::Degenerate)?;
    let mut c = Vec2::new(-0.5 * sol[0], -0.5 * sol[1]);
    let r2 = c.norm_sq() - sol[2];
    if !(r2 > 0.0 && r2.is_finite()) {
        return Err(FitError::Degenerate);
    }
    let mut radius = r2.sqrt();
    for _ in 0..20 {
        let (jtj, jtr, _) = free_normal_equations(points, mean, c, radius);
        let step = jtj.cholesky().ok_or(FitError::Degenerate)?.solve(&(-jtr));
        c += Vec2::new(step[0], step[1]);
        radius += step[2];
        if !(c.is_finite() && radius.is_finite() && radius > 0.0) {
            return Err(FitError::Degenerate);
        }
        if step.norm() <= 1e-6 {
            let (jtj, _, ss) = free_normal_equations(points, mean, c, radius);
            let inv = jtj.try_inverse().ok_or(FitError::Degenerate)?;
            let dof = if n > 3 { (n - 3) as f64 } else { 1.0 };
            let s2 = range_sigma_m.powi(2).max(ss / dof);
            let cov = inv * s2;
            let covariance = [
                [cov[(0, 0)], cov[(0, 1)], cov[(0, 2)]],
                [cov[(1, 0)], cov[(1, 1)], cov[(1, 2)]],
                [cov[(2, 0)], cov[(2, 1)], cov[(2, 2)]],
            ];
            if !covariance.iter().flatten().all(|v| v.is_finite()) {
                return Err(FitError::Degenerate);
            }
            return Ok(FreeCircleFit {
                centre: mean + c,
                radius_m: radius,
                covariance,
                rms_residual_m: (ss / n as f64).sqrt(),
                n_points: n,
            });
        }
    }
    Err(FitError::NoConvergence { iterations: 20 })
}

/// JᵀJ, Jᵀr and Σ r² of the residuals r = |q − mean − c| − R over (c_x, c_y, R).
fn free_normal_equations(
    points: &[Vec2],
    mean: Vec2,
    c: Vec2,
    radius: f64,
) -> (Matrix3<f64>, Vector3<f64>, f64) {
    let (mut jtj, mut jtr, mut ss) = (Matrix3::zeros(), Vector3::zeros(), 0.0);
    for p in points {
        let off = *p - mean - c;
        let d = off.norm().max(f64::MIN_POSITIVE);
        let r = d - radius;
        let j = Vector3::new(-off.x / d, -off.y / d, -1.0);
        jtj += j * j.transpose();
        jtr += j * r;
        ss += r * r;
    }
    (jtj, jtr, ss)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand_distr::{Distribution, StandardNormal};

    /// The thesis lidar's step, rad (SPEC §7).
    const STEP: f64 = 0.332_409_9 * std::f64::consts::PI / 180.0;
    /// χ²(2) quantile at a false-alarm rate of 1e-6: −2 ln 1e-6.
    const CHI2_2_1E6: f64 = 27.63;

    /// The near-side arc a lidar at X (the origin) sees: one point per beam −π + kΔ that
    /// hits within 210 m, with Gaussian range noise σ along the beam.
    fn visible_arc(centre: Vec2, r: f64, sigma: f64, rng: &mut Xoshiro256PlusPlus) -> Vec<Vec2> {
        let c = centre.norm_sq() - r * r;
        let mut out = Vec::new();
        for k in 0..1083 {
            let d = Vec2::from_angle(-std::f64::consts::PI + f64::from(k) * STEP);
            let b = -d.dot(centre);
            let disc = b * b - c;
            if b < 0.0 && disc >= 0.0 {
                let s = c / (disc.sqrt() - b);
                if s <= 210.0 {
                    let n: f64 = StandardNormal.sample(rng);
                    out.push(d * (s + sigma * n));
                }
            }
        }
        out
    }

    fn nees(fit: &CircleFit, truth: Vec2) -> f64 {
        let e = Vector2::new(fit.centre.x - truth.x, fit.centre.y - truth.y);
        let inv = to_matrix(fit.covariance).try_inverse().unwrap();
        (e.transpose() * inv * e)[(0, 0)]
    }

    #[test]
    fn exact_points_recover_the_centre_to_1e_9() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        for (centre, r) in [(Vec2::new(150.0, 140.0), 5.0), (Vec2::new(-4.0, -3.0), 1.0)] {
            let fit = fit_circle(&visible_arc(centre, r, 0.0, &mut rng), r, 0.05).unwrap();
            assert!((fit.centre - centre).norm() < 1e-9, "{fit:?}");
            assert!(fit.rms_residual_m < 1e-9);
        }
    }

    proptest! {
        #[test]
        fn noisy_arcs_recover_the_centre_within_the_reported_covariance(
            range in 5.0..210.0f64, bearing in -3.2..3.2f64, radius_frac in 0.0..1.0f64,
            sigma in 0.001..0.2f64, seed in any::<u64>(),
        ) {
            let r = 1.0 + radius_frac * (10.0f64.min(0.9 * range) - 1.0);
            let centre = Vec2::from_angle(bearing) * range;
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
            let cloud = visible_arc(centre, r, sigma, &mut rng);
            match fit_circle(&cloud, r, sigma) {
                Err(FitError::TooFewPoints { got }) => prop_assert!(got < 3 && got == cloud.len()),
                Err(e) => prop_assert!(false, "{} points: {:?}", cloud.len(), e),
                Ok(fit) => {
                    prop_assert!(cloud.len() >= 3);
                    let q = nees(&fit, centre);
                    prop_assert!(q < CHI2_2_1E6, "NEES {} with {} points: {:?}", q, cloud.len(), fit);
                }
            }
        }
    }

    /// Mean NEES of `runs` fits of arcs around `centre` (radius 5 m, σ 0.05 m), the noise
    /// moved off the beam onto the circle's normal when `radial`.
    fn mean_nees(centre: Vec2, radial: bool, runs: u32, rng: &mut Xoshiro256PlusPlus) -> f64 {
        let (r, sigma) = (5.0, 0.05);
        let total: f64 = (0..runs)
            .map(|_| {
                let mut cloud = visible_arc(centre, r, 0.0, rng);
                for q in cloud.iter_mut() {
                    let n: f64 = StandardNormal.sample(rng);
                    let along = if radial { *q - centre } else { *q };
                    *q += along * (sigma * n / along.norm());
                }
                nees(&fit_circle(&cloud, r, sigma).unwrap(), centre)
            })
            .sum();
        total / f64::from(runs)
    }

    #[test]
    fn the_reported_covariance_matches_the_scatter_of_fits_under_radial_noise() {
        // With noise along the circle's normal, σ²(JᵀJ)⁻¹ is the first-order covariance, so
        // the mean NEES is 2 (χ²(2)); its standard error over 1000 fits is about 0.06.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        for centre in [Vec2::new(30.0, 40.0), Vec2::new(-120.0, 90.0)] {
            let mean = mean_nees(centre, true, 1000, &mut rng);
            assert!((1.75..2.25).contains(&mean), "mean NEES {mean} at {centre:?}");
        }
    }

    #[test]
    fn under_lidar_range_noise_the_reported_covariance_errs_on_the_large_side() {
        // Range noise on grazing beams is mostly tangential to the circle, so the radial
        // model overstates the noise: the mean NEES falls below 2, never above.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(8);
        let mean = mean_nees(Vec2::new(30.0, 40.0), false, 1000, &mut rng);
        assert!((0.8..1.9).contains(&mean), "mean NEES {mean}");
    }

    #[test]
    fn fewer_than_three_points_return_too_few_points() {
        let two = [Vec2::new(10.0, 0.0), Vec2::new(10.0, 1.0)];
        assert_eq!(fit_circle(&two, 5.0, 0.05), Err(FitError::TooFewPoints { got: 2 }));
        assert_eq!(fit_circle(&[], 5.0, 0.05), Err(FitError::TooFewPoints { got: 0 }));
    }

    #[test]
    fn collinear_or_coincident_points_return_degenerate() {
        let line: Vec<Vec2> =
            (0..20).map(|k| Vec2::new(30.0 + 0.1 * f64::from(k), 7.0 - 0.3 * f64::from(k))).collect();
        assert_eq!(fit_circle(&line, 5.0, 0.05), Err(FitError::Degenerate));
        let same = [Vec2::new(30.0, 7.0); 5];
        assert_eq!(fit_circle(&same, 5.0, 0.05), Err(FitError::Degenerate));
    }

    #[test]
    fn non_finite_input_and_bad_parameters_are_rejected() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
        let mut cloud = visible_arc(Vec2::new(40.0, 0.0), 5.0, 0.05, &mut rng);
        assert!(matches!(fit_circle(&cloud, 0.0, 0.05), Err(FitError::InvalidParameter { .. })));
        assert!(matches!(fit_circle(&cloud, 5.0, f64::NAN), Err(FitError::InvalidParameter { .. })));
        cloud[3].y = f64::INFINITY;
        assert_eq!(fit_circle(&cloud, 5.0, 0.05), Err(FitError::NonFiniteInput));
    }

    #[test]
    fn an_iteration_limit_too_small_returns_no_convergence() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        let cloud = visible_arc(Vec2::new(100.0, -20.0), 8.0, 0.1, &mut rng);
        let opts = FitOptions { max_iterations: 1, ..FitOptions::default() };
        assert_eq!(fit_circle_with(&cloud, 8.0, 0.1, &opts), Err(FitError::NoConvergence { iterations: 1 }));
        assert!(fit_circle(&cloud, 8.0, 0.1).is_ok());
    }

    #[test]
    fn range_bearing_carries_the_covariance_through_the_polar_jacobian() {
        let fit = CircleFit {
            centre: Vec2::new(0.0, 20.0),
            covariance: [[0.04, 0.01], [0.01, 0.09]],
            iterations: 1,
            rms_residual_m: 0.0,
            n_points: 10,
        };
        let z = fit.range_bearing().unwrap();
        assert!((z.r_m - 20.0).abs() < 1e-12);
        assert!((z.theta_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        // At θ = π/2: r varies with y, θ with −x / r.
        let expected = [[0.09, -0.01 / 20.0], [-0.01 / 20.0, 0.04 / 400.0]];
        for (got, want) in z.covariance.iter().flatten().zip(expected.iter().flatten()) {
            assert!((got - want).abs() < 1e-15, "{z:?}");
        }
        assert!(CircleFit { centre: Vec2::ZERO, ..fit }.range_bearing().is_none());
    }

    #[test]
    fn a_free_fit_recovers_centre_and_radius_of_a_noisy_arc() {
        // A 100° arc of a 3 m circle, 40 points with ±2 cm deterministic wiggle.
        let (c, r) = (Vec2::new(40.0, -12.0), 3.0);
        let pts: Vec<Vec2> = (0..40)
            .map(|k| {
                let a = 2.0 + 1.75 * k as f64 / 39.0;
                c + Vec2::from_angle(a) * (r + 0.02 * ((k * 37 % 11) as f64 / 5.0 - 1.0))
            })
            .collect();
        let f = fit_circle_free(&pts, 0.02).unwrap();
        assert!((f.centre - c).norm() < 0.05 && (f.radius_m - r).abs() < 0.05, "{f:?}");
        let sigma_r = f.covariance[2][2].sqrt();
        assert!(sigma_r > 0.0 && sigma_r < 0.05, "{f:?}");
        assert!(f.rms_residual_m < 0.02);
        // Collinear points have no circle; two points are too few.
        let line: Vec<Vec2> = (0..10).map(|k| Vec2::new(k as f64, 2.0 * k as f64)).collect();
        assert!(fit_circle_free(&line, 0.01).map_or(true, |f| f.radius_m > 1e6));
        assert_eq!(fit_circle_free(&pts[..2], 0.01).unwrap_err(), FitError::TooFewPoints { got: 2 });
    }

    /// The covariance of [`fit_circle_beam_noise`] computed apart, at the fitted centre,
    /// as the estimator did before it was folded into the fit's passes.
    fn beam_covariance_at(cloud: &[Vec2], beams: &[Vec2], centre: Vec2, sigma: f64) -> [[f64; 2]; 2] {
        let (mut a, mut m) = ([0.0; 3], [0.0; 3]);
        for (q, d) in cloud.iter().zip(beams) {
            let u = (*q - centre) * (1.0 / (*q - centre).norm());
            let w = u.dot(*d).powi(2);
            let t = [u.x * u.x, u.x * u.y, u.y * u.y];
            for i in 0..3 {
                a[i] += t[i];
                m[i] += w * t[i];
            }
        }
        beam_noise_covariance(a, m, sigma).unwrap()
    }

    proptest! {
        #[test]
        fn the_algebraic_start_reaches_spec_s_minimum_in_fewer_iterations(
            range in 8.0..210.0f64, bearing in -3.2..3.2f64, sigma in 0.001..0.1f64, seed in any::<u64>(),
        ) {
            let r = 5.0;
            let centre = Vec2::from_angle(bearing) * range;
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
            let cloud = visible_arc(centre, r, sigma, &mut rng);
            prop_assume!(cloud.len() >= 3);
            let spec = FitOptions { algebraic_start: false, ..FitOptions::default() };
            let (a, b) = (fit_circle(&cloud, r, sigma).unwrap(), fit_circle_with(&cloud, r, sigma, &spec).unwrap());
            // The minimum itself: SPEC §8's plain rule with a tolerance of 1e-12 m.
            let tight = FitOptions { contraction_stop: false, step_tolerance_m: 1e-12, ..FitOptions::default() };
            let min = fit_circle_with(&cloud, r, sigma, &tight).unwrap();
            // Both starts end within a few step tolerances (1 µm) of the minimum (module docs).
            let tol = FitOptions::default().step_tolerance_m;
            prop_assert!((a.centre - min.centre).norm() <= 4.0 * tol, "{:?} against {:?}", a, min);
            prop_assert!((b.centre - min.centre).norm() <= 4.0 * tol, "{:?} against {:?}", b, min);
            prop_assert!(a.iterations <= b.iterations, "{} against {}", a.iterations, b.iterations);
            // The contraction stop never takes more iterations than the plain rule.
            let plain = FitOptions { contraction_stop: false, ..FitOptions::default() };
            let p = fit_circle_with(&cloud, r, sigma, &plain).unwrap();
            prop_assert!(a.iterations <= p.iterations, "{} against {}", a.iterations, p.iterations);
            // The beams of the arc: the points' own directions from the lidar at X.
            let beams: Vec<Vec2> = cloud.iter().map(|q| *q * (1.0 / q.norm())).collect();
            let (f, cov) = fit_circle_beam_noise(&cloud, &beams, r, sigma, sigma).unwrap();
            prop_assert_eq!(f, a);
            let (cov, want) = (cov.unwrap(), beam_covariance_at(&cloud, &beams, f.centre, sigma));
            // A and M come from a centre at most 0.1 mm from the returned one (module docs):
            // relative 2e-5 on this 5 m circle.
            for (g, w) in cov.iter().flatten().zip(want.iter().flatten()) {
                prop_assert!((g - w).abs() <= 1e-4 * want[0][0].max(want[1][1]), "{:?} against {:?}", cov, want);
            }
        }
    }

    #[test]
    fn the_paired_roots_have_the_bits_of_the_scalar_ones() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(13);
        let special =
            [0.0, -0.0, f64::MIN_POSITIVE, 5e-324, 1.0, 2.0, f64::MAX, f64::INFINITY, f64::NAN, -1.0];
        let mut values: Vec<f64> = special.to_vec();
        values.extend((0..20_000).map(|_| {
            let n: f64 = StandardNormal.sample(&mut rng);
            (n * 12.0).exp2() * 40_000.0
        }));
        let bits = |(a, b): (f64, f64)| (a.to_bits(), b.to_bits());
        for pair in values.windows(2) {
            let (dist, inv) = roots2([pair[0], pair[1]]);
            for lane in 0..2 {
                let (sd, si) = root(pair[lane]);
                if sd.is_nan() {
                    assert!(dist[lane].is_nan() && inv[lane] == 0.0, "{pair:?}");
                } else {
                    assert_eq!(bits((dist[lane], inv[lane])), bits((sd, si)), "{pair:?}");
                }
            }
        }
    }

    #[test]
    fn the_two_lane_pass_has_the_bits_of_the_scalar_one() {
        // Thesis-like arcs of every length mod 4 (the tail's lanes), noisy and exact, with
        // and without the beams, at the algebraic start and off it; plus a point at the
        // centre (no gradient), a point far off and clouds of 0-3 points.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(14);
        let bits = |a: &AtCentre| {
            let v = [a.cost, a.jtj[0], a.jtj[1], a.jtj[2], a.jtr[0], a.jtr[1], a.m[0], a.m[1], a.m[2]];
            v.map(f64::to_bits)
        };
        let mut clouds: Vec<Vec<Vec2>> = Vec::new();
        for k in 0..24 {
            let centre = Vec2::from_angle(0.3 + 0.41 * f64::from(k)) * (8.0 + 8.5 * f64::from(k));
            let sigma = if k % 3 == 0 { 0.0 } else { 0.05 };
            let arc = visible_arc(centre, 5.0, sigma, &mut rng);
            for cut in 0..4 {
                clouds.push(arc[..arc.len().saturating_sub(cut)].to_vec());
            }
        }
        clouds.push(vec![
            Vec2::new(30.0, 4.0),
            Vec2::new(31.0, 5.0),
            Vec2::new(29.0, 6.0),
            Vec2::new(30.0, 5.0),
        ]);
        clouds.push(vec![Vec2::new(1e6, -3e5), Vec2::new(30.0, 5.0), Vec2::new(31.0, 5.5)]);
        clouds.extend((0..4).map(|n| vec![Vec2::new(12.0, -7.0); n]));
        let mut checked = 0;
        for cloud in &clouds {
            let beams: Vec<Vec2> =
                cloud.iter().map(|q| *q * (1.0 / q.norm().max(f64::MIN_POSITIVE))).collect();
            let start = initial_centre(cloud, 5.0, true).unwrap_or(Vec2::new(30.0, 5.0));
            for c in [start, start + Vec2::new(0.013, -0.002), Vec2::new(30.0, 5.0), Vec2::new(12.0, -7.0)] {
                assert_eq!(
                    bits(&evaluate::<false>(cloud, &[], c, 5.0)),
                    bits(&evaluate_scalar::<false>(cloud, &[], c, 5.0))
                );
                assert_eq!(
                    bits(&evaluate::<true>(cloud, &beams, c, 5.0)),
                    bits(&evaluate_scalar::<true>(cloud, &beams, c, 5.0))
                );
                checked += 1;
            }
        }
        assert_eq!(checked, 4 * clouds.len());
    }

    #[test]
    fn the_contraction_stop_saves_a_pass_and_stays_within_the_tolerance() {
        // Thesis-like arcs: R = 5 m at 20–200 m, σ = 5 cm. The plain rule's last pass tries a
        // step far below the tolerance; the contraction stop takes it untried.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(12);
        let tight = FitOptions { contraction_stop: false, step_tolerance_m: 1e-12, ..FitOptions::default() };
        let plain = FitOptions { contraction_stop: false, ..FitOptions::default() };
        let (mut fewer, mut runs) = (0, 0);
        for k in 0..40 {
            let centre = Vec2::from_angle(0.7 + 0.13 * f64::from(k)) * (20.0 + 4.5 * f64::from(k));
            let cloud = visible_arc(centre, 5.0, 0.05, &mut rng);
            let (f, p, min) = (
                fit_circle(&cloud, 5.0, 0.05).unwrap(),
                fit_circle_with(&cloud, 5.0, 0.05, &plain).unwrap(),
                fit_circle_with(&cloud, 5.0, 0.05, &tight).unwrap(),
            );
            assert!((f.centre - min.centre).norm() <= 1e-6, "{f:?} against {min:?}");
            assert!((p.centre - min.centre).norm() <= 1e-8, "{p:?} against {min:?}");
            assert!(f.iterations <= p.iterations);
            fewer += usize::from(f.iterations < p.iterations);
            runs += 1;
        }
        assert!(fewer * 2 > runs, "{fewer} of {runs} fits saved a pass");
    }

    #[test]
    fn mismatched_beams_fall_back_to_the_radial_covariance() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(4);
        let cloud = visible_arc(Vec2::new(60.0, 10.0), 5.0, 0.02, &mut rng);
        let (f, cov) = fit_circle_beam_noise(&cloud, &cloud[1..], 5.0, 0.02, 0.02).unwrap();
        assert_eq!(f, fit_circle(&cloud, 5.0, 0.02).unwrap());
        assert_eq!(cov, None);
    }
}
