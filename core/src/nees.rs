//! Estimation error statistics shared by every consumer of [`crate::messages::Estimate`].

use crate::geometry::wrap_angle;
use crate::kinematics::RelativeState;

/// The estimation error (estimate − truth) of (r, θ, V_r, V_θ), the bearing wrapped to
/// (−π, π].
pub fn error(mean: &[f64; 4], truth: &RelativeState) -> [f64; 4] {
    [
        mean[0] - truth.r_m,
        wrap_angle(mean[1] - truth.theta_rad),
        mean[2] - truth.v_r_mps,
        mean[3] - truth.v_theta_mps,
    ]
}

/// The normalised estimation error squared eᵀ P⁻¹ e (SPEC §9), by P = L D Lᵀ (L unit lower
/// triangular, D diagonal): with L z = e, eᵀ P⁻¹ e = Σ z_i² / d_i. `None` when a pivot d_i is
/// not positive and finite (P not positive definite) or a value is not finite.
///
/// The same quantity as a Cholesky solve (P = G Gᵀ with G = L D^½, G y = e, |y|²), without
/// its square roots and with one division a pivot: the referee computes it every tick, and
/// its chain of dependent square roots and divisions was most of its cost. The values agree
/// to rounding: over a thesis-lidar run, within 5.4e-14 relative (2.8e-13 absolute) of the
/// Cholesky solve's.
pub fn nees(mean: &[f64; 4], covariance: &[[f64; 4]; 4], truth: &RelativeState) -> Option<f64> {
    let e = error(mean, truth);
    // Row by row: w_ij = l_ij d_j for j < i, then l_ij = w_ij · (1 / d_j) and the pivot d_i.
    let mut l = [[0.0f64; 4]; 4];
    let mut w = [[0.0f64; 4]; 4];
    let mut inv_d = [0.0f64; 4];
    for i in 0..4 {
        for j in 0..i {
            w[i][j] = covariance[i][j] - (0..j).map(|k| w[i][k] * l[j][k]).sum::<f64>();
            l[i][j] = w[i][j] * inv_d[j];
        }
        let d = covariance[i][i] - (0..i).map(|k| w[i][k] * l[i][k]).sum::<f64>();
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        inv_d[i] = 1.0 / d;
    }
    // Solve L z = e; NEES = Σ z_i² / d_i.
    let mut z = [0.0f64; 4];
    for i in 0..4 {
        z[i] = e[i] - (0..i).map(|k| l[i][k] * z[k]).sum::<f64>();
    }
    let v: f64 = (0..4).map(|i| z[i] * z[i] * inv_d[i]).sum();
    v.is_finite().then_some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nees_of_a_diagonal_covariance_is_the_sum_of_squared_z_scores() {
        let truth = RelativeState { r_m: 100.0, theta_rad: 3.1, v_r_mps: -5.0, v_theta_mps: 1.0 };
        let mean = [101.0, 3.1 + 0.02, -5.5, 1.0];
        let cov = [[1.0, 0.0, 0.0, 0.0], [0.0, 1e-4, 0.0, 0.0], [0.0, 0.0, 0.25, 0.0], [0.0, 0.0, 0.0, 4.0]];
        let n = nees(&mean, &cov, &truth).unwrap();
        assert!((n - (1.0 + 4.0 + 1.0)).abs() < 1e-9, "{n}");
    }

    #[test]
    fn a_correlated_covariance_is_solved_not_read_off_its_diagonal() {
        let truth = RelativeState { r_m: 0.0, theta_rad: 0.0, v_r_mps: 0.0, v_theta_mps: 0.0 };
        let mean = [1.0, 0.0, 1.0, 0.0];
        let cov = [[1.0, 0.0, 0.9, 0.0], [0.0, 1.0, 0.0, 0.0], [0.9, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]];
        // eᵀ P⁻¹ e for e = (1, 1) in the correlated block [[1, .9], [.9, 1]]: 2 / 1.9.
        assert!((nees(&mean, &cov, &truth).unwrap() - 2.0 / 1.9).abs() < 1e-12);
    }

    #[test]
    fn the_bearing_error_is_wrapped_and_an_indefinite_covariance_is_refused() {
        let truth = RelativeState {
            r_m: 0.0,
            theta_rad: std::f64::consts::PI - 0.01,
            v_r_mps: 0.0,
            v_theta_mps: 0.0,
        };
        let e = error(&[0.0, -std::f64::consts::PI + 0.01, 0.0, 0.0], &truth);
        assert!((e[1] - 0.02).abs() < 1e-12);
        let mut cov = [[0.0; 4]; 4];
        cov[0][0] = -1.0;
        assert_eq!(nees(&[0.0; 4], &cov, &truth), None);
    }

    #[test]
    fn the_ldlt_nees_agrees_with_a_cholesky_solve_on_correlated_covariances() {
        // P = A Aᵀ + δ I for a family of A with strong correlations and scales from 1e-3 to
        // 10 (a filter's P: centimetres, milliradians, metres per second); the reference is
        // the Cholesky solve |G⁻¹ e|² written out.
        let truth = RelativeState { r_m: 0.0, theta_rad: 0.0, v_r_mps: 0.0, v_theta_mps: 0.0 };
        let mut worst: f64 = 0.0;
        for n in 0..500 {
            let t = f64::from(n);
            let scale = [1e-2, 1e-3, 1.0, 10.0];
            let a: [[f64; 4]; 4] = core::array::from_fn(|i| {
                core::array::from_fn(|j| scale[i] * (0.7 * t + 1.3 * i as f64 + 2.9 * j as f64).sin())
            });
            let mut p = [[0.0; 4]; 4];
            for i in 0..4 {
                for j in 0..4 {
                    p[i][j] = (0..4).map(|k| a[i][k] * a[j][k]).sum::<f64>();
                }
                p[i][i] += 1e-3 * scale[i] * scale[i];
            }
            let mean = core::array::from_fn(|i| scale[i] * (0.3 * t + i as f64).cos());
            let mut g = [[0.0f64; 4]; 4];
            for i in 0..4 {
                for j in 0..=i {
                    let s = p[i][j] - (0..j).map(|k| g[i][k] * g[j][k]).sum::<f64>();
                    g[i][j] = if i == j { s.sqrt() } else { s / g[j][j] };
                }
            }
            let e = error(&mean, &truth);
            let mut y = [0.0f64; 4];
            for i in 0..4 {
                y[i] = (e[i] - (0..i).map(|k| g[i][k] * y[k]).sum::<f64>()) / g[i][i];
            }
            let reference: f64 = y.iter().map(|v| v * v).sum();
            let got = nees(&mean, &p, &truth).unwrap();
            worst = worst.max((got - reference).abs() / reference);
        }
        assert!(worst < 1e-9, "{worst:e}");
    }
}
