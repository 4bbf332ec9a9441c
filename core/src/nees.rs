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

/// The normalised estimation error squared eᵀ P⁻¹ e (SPEC §9), by a Cholesky solve;
/// `None` when P is not positive definite or a value is not finite.
pub fn nees(mean: &[f64; 4], covariance: &[[f64; 4]; 4], truth: &RelativeState) -> Option<f64> {
    let e = error(mean, truth);
    // P = L Lᵀ.
    let mut l = [[0.0f64; 4]; 4];
    for i in 0..4 {
        for j in 0..=i {
            let sum = covariance[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>();
            if i == j {
                if !(sum > 0.0 && sum.is_finite()) {
                    return None;
                }
                l[i][i] = sum.sqrt();
            } else {
                l[i][j] = sum / l[j][j];
            }
        }
    }
    // Solve L y = e; NEES = |y|².
    let mut y = [0.0f64; 4];
    for i in 0..4 {
        let sum = e[i] - (0..i).map(|k| l[i][k] * y[k]).sum::<f64>();
        y[i] = sum / l[i][i];
    }
    let v: f64 = y.iter().map(|v| v * v).sum();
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
}
