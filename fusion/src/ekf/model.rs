//! The filter's model (SPEC §9 and the a_B extension of the module docs of `ekf`): f(x) and
//! its Jacobian F = ∂f/∂x, evaluated together at each RK4 stage so that they share one
//! `sin_cos` of θ and one square root of the target's speed.

use super::{KnownTargetAccel, MIN_TARGET_SPEED_MPS};
use lasso_core::Vec2;
use lasso_core::kinematics::los_frame;

/// f(x) of SPEC §9 (see the module docs): the state's time derivative, units of the state
/// per second. `a_x` is X's acceleration, m/s², global frame.
pub fn dynamics(x: &[f64; 4], a_x: Vec2, known: Option<KnownTargetAccel>) -> [f64; 4] {
    let (f, _) = model_at(&[x[0], x[1], x[2], x[3], 0.0], a_x, None, known);
    [f[0], f[1], f[2], f[3]]
}

/// F = ∂f/∂x exactly as SPEC §9 prints it, row-major; with a known a_B the θ column gains
/// +a_B cos(β−θ) (V_r row) and +a_B sin(β−θ) (V_θ row).
pub fn jacobian(x: &[f64; 4], a_x: Vec2, known: Option<KnownTargetAccel>) -> [[f64; 4]; 4] {
    let (_, f) = model_at(&[x[0], x[1], x[2], x[3], 0.0], a_x, None, known);
    [0, 1, 2, 3].map(|i| [f[i][0], f[i][1], f[i][2], f[i][3]])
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
    model_at(x, a_x, v_x, known).0
}

/// ∂f/∂x of [`dynamics_augmented`], row-major, 5 × 5.
pub fn jacobian_augmented(
    x: &[f64; 5],
    a_x: Vec2,
    v_x: Option<Vec2>,
    known: Option<KnownTargetAccel>,
) -> [[f64; 5]; 5] {
    model_at(x, a_x, v_x, known).1
}

/// (f, F) of the five-state model at x: [`dynamics_augmented`] and [`jacobian_augmented`]
/// in one evaluation.
///
/// With (p, q) = (v_X·e_r, v_X·e_θ) the target's velocity in the line-of-sight frame is
/// (v_Br, v_Bθ) = (p + V_r, q + V_θ), and ∂p/∂θ = q, ∂q/∂θ = −p.
pub(super) fn model_at(
    x: &[f64; 5],
    a_x: Vec2,
    v_x: Option<Vec2>,
    known: Option<KnownTargetAccel>,
) -> ([f64; 5], [[f64; 5]; 5]) {
    model_in_frame(x, los_frame(x[1]), a_x, v_x, known)
}

/// [`model_at`] with the line-of-sight frame (e_r, e_θ) of x's θ given. Inlined: the
/// prediction calls it at four RK4 stages a tick and reads F's entries where they are made.
#[inline(always)]
pub(super) fn model_in_frame(
    x: &[f64; 5],
    (e_r, e_t): (Vec2, Vec2),
    a_x: Vec2,
    v_x: Option<Vec2>,
    known: Option<KnownTargetAccel>,
) -> ([f64; 5], [[f64; 5]; 5]) {
    let [r, theta, vr, vt, a_b] = *x;
    let (ax_r, ax_t) = (a_x.dot(e_r), a_x.dot(e_t));
    // SPEC §2 with O = X: the observer's acceleration enters with a minus sign.
    let (mut a_r, mut a_t) = (-ax_r, -ax_t);
    let (mut d_vr_dtheta, mut d_vt_dtheta) = (-ax_t, ax_r);
    if let Some(k) = known {
        // SPEC §2: a_B·e_r = −a_B sin(β−θ), a_B·e_θ = a_B cos(β−θ).
        let (s, c) = (k.heading_rad - theta).sin_cos();
        (a_r, a_t) = (a_r - k.accel_mps2 * s, a_t + k.accel_mps2 * c);
        (d_vr_dtheta, d_vt_dtheta) = (d_vr_dtheta + k.accel_mps2 * c, d_vt_dtheta + k.accel_mps2 * s);
    }
    // One division for every 1/r and 1/r² of f and F (each a product with 1/r instead of
    // a quotient: rounding only; the model is evaluated at four RK4 stages every tick).
    let inv_r = 1.0 / r;
    let inv_r2 = inv_r * inv_r;
    let (vt_r, vr_r) = (vt * inv_r, vr * inv_r);
    let mut f = [vr, vt_r, vt * vt_r + a_r, -vt * vr_r + a_t, 0.0];
    let mut jac = [
        [0.0, 0.0, 1.0, 0.0, 0.0],
        [-vt * inv_r2, 0.0, 0.0, inv_r, 0.0],
        [-vt * vt * inv_r2, d_vr_dtheta, 0.0, 2.0 * vt_r, 0.0],
        [vt * vr * inv_r2, d_vt_dtheta, -vt_r, -vr_r, 0.0],
        [0.0; 5],
    ];
    if let Some(v_x) = v_x {
        let (p, q) = (v_x.dot(e_r), v_x.dot(e_t));
        let (vbr, vbt) = (p + vr, q + vt);
        let (dvbr, dvbt) = ([0.0, q, 1.0, 0.0], [0.0, -p, 0.0, 1.0]);
        let s = Vec2::new(vbr, vbt).norm();
        if s >= MIN_TARGET_SPEED_MPS {
            // 1/s once: the quotients below are products with it (rounding only).
            let inv_s = 1.0 / s;
            let a_inv_s2 = a_b * (inv_s * inv_s);
            let (nbr, nbt) = (vbr * inv_s, vbt * inv_s);
            f[2] -= a_b * nbt;
            f[3] += a_b * nbr;
            for j in 0..4 {
                let ds = (vbr * dvbr[j] + vbt * dvbt[j]) * inv_s;
                // ∂(−a v_Bθ / s) and ∂(a v_Br / s).
                jac[2][j] -= (dvbt[j] * s - vbt * ds) * a_inv_s2;
                jac[3][j] += (dvbr[j] * s - vbr * ds) * a_inv_s2;
            }
            jac[2][4] = -nbt;
            jac[3][4] = nbr;
        }
    }
    (f, jac)
}
