//! The minimum-norm solution of an under-determined A U = Y (SPEC §5).
//!
//! Rows are scaled to unit norm first: at t = 0 in the thesis case the cone row's norm is
//! about 1250 against 2–14 for the others, so σ_min/σ_max ≈ 4e-4 although A has full row
//! rank, and a cut-off relative to the raw σ_max would wrongly drop a row. Scaling rows
//! leaves the solution set, and so the minimum-norm solution, unchanged for a full-row-rank
//! A. The cut-off is then relative to the largest singular value of the scaled matrix.

use nalgebra::{DMatrix, DVector};
use thiserror::Error;

/// Singular values below this fraction of the largest (of the row-normalised matrix) count
/// as zero.
pub const RELATIVE_CUTOFF: f64 = 1e-10;
/// The solution must satisfy ‖AU − Y‖ ≤ this × ‖Y‖ (plus a tiny absolute floor).
pub const RESIDUAL_TOLERANCE: f64 = 1e-9;

/// Steps of iterative refinement after the SVD solve.
pub const REFINEMENT_STEPS: usize = 2;

/// Why A U = Y has no trustworthy minimum-norm solution.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SolveError {
    /// A or Y holds a non-finite value.
    #[error("non-finite entry in the system")]
    NonFinite,
    /// A row of A is (numerically) zero: that constraint cannot act on any control.
    #[error("row {row} of A is zero")]
    ZeroRow {
        /// 0-based row index.
        row: usize,
    },
    /// A does not have full row rank.
    #[error("A is rank-deficient: rank {rank} of {rows} rows (σ_min/σ_max = {sigma_ratio:e})")]
    RankDeficient {
        /// Numerical rank.
        rank: usize,
        /// Number of rows.
        rows: usize,
        /// Smallest over largest singular value of the row-normalised A.
        sigma_ratio: f64,
    },
    /// The solution does not reproduce Y.
    #[error("relative residual {relative:e} exceeds {RESIDUAL_TOLERANCE:e}")]
    Residual {
        /// ‖AU − Y‖ / ‖Y‖.
        relative: f64,
    },
    /// The SVD failed to converge.
    #[error("SVD did not converge")]
    Svd,
    /// The structured solver was given a link row not over (i, i+1) or (i, i+2), or not
    /// 2n − 3 of them (it solves the chain-with-braces system of SPEC §5 only).
    #[error("row {row} does not fit the banded chain-with-braces structure")]
    NotBanded {
        /// 0-based row index (dense order: cone, links, open end).
        row: usize,
    },
}

/// Solves A U = Y for the minimum-norm U through the SVD pseudoinverse of the
/// row-normalised system. A must have at most as many rows as columns.
pub fn solve_min_norm(a: &DMatrix<f64>, y: &DVector<f64>) -> Result<DVector<f64>, SolveError> {
    if a.iter().chain(y.iter()).any(|v| !v.is_finite()) {
        return Err(SolveError::NonFinite);
    }
    let rows = a.nrows();
    let mut an = a.clone();
    let mut yn = y.clone();
    for r in 0..rows {
        let norm = an.row(r).norm();
        if norm <= f64::MIN_POSITIVE.sqrt() {
            return Err(SolveError::ZeroRow { row: r });
        }
        an.row_mut(r).scale_mut(1.0 / norm);
        yn[r] /= norm;
    }
    let svd =
        nalgebra::linalg::SVD::try_new(an.clone(), true, true, f64::EPSILON, 0).ok_or(SolveError::Svd)?;
    let s_max = svd.singular_values.max();
    let s_min = svd.singular_values.min();
    let cutoff = RELATIVE_CUTOFF * s_max;
    let rank = svd.singular_values.iter().filter(|&&s| s > cutoff).count();
    if rank < rows {
        return Err(SolveError::RankDeficient { rank, rows, sigma_ratio: s_min / s_max });
    }
    // nalgebra 0.35's SVD reproduces a well-conditioned 7 × 8 system only to ~5e-10
    // (measured over 20 000 random row-normalised matrices); one step of iterative
    // refinement with the same decomposition brings the residual to ~2e-14.
    let mut u = svd.solve(&yn, cutoff).map_err(|_| SolveError::Svd)?;
    for _ in 0..REFINEMENT_STEPS {
        let r = &yn - &an * &u;
        u += svd.solve(&r, cutoff).map_err(|_| SolveError::Svd)?;
    }
    let residual = (a * &u - y).norm();
    let scale = y.norm();
    if residual.is_nan() || (residual > RESIDUAL_TOLERANCE * scale && residual > 1e-12) {
        return Err(SolveError::Residual { relative: residual / scale.max(f64::MIN_POSITIVE) });
    }
    if u.iter().any(|v| !v.is_finite()) {
        return Err(SolveError::NonFinite);
    }
    Ok(u)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn matrix(rows: usize, cols: usize, data: &[f64]) -> DMatrix<f64> {
        DMatrix::from_row_slice(rows, cols, &data[..rows * cols])
    }

    proptest! {
        #[test]
        fn solution_reproduces_y_and_is_the_minimum_norm_one(
            data in proptest::collection::vec(-10.0f64..10.0, 7 * 8),
            scales in proptest::collection::vec(0.01f64..2000.0, 7),
            rhs in proptest::collection::vec(-100.0f64..100.0, 7),
        ) {
            let mut a = matrix(7, 8, &data);
            for (r, s) in scales.iter().enumerate() {
                a.row_mut(r).scale_mut(*s);
            }
            let y = DVector::from_column_slice(&rhs);
            let svd = a.clone().svd(false, false);
            prop_assume!(svd.singular_values.min() > 1e-6 * svd.singular_values.max());
            let u = solve_min_norm(&a, &y).unwrap();
            prop_assert!((&a * &u - &y).norm() <= 1e-9 * y.norm() + 1e-12);
            // Minimum norm: U has no component along the null space of A (A is 7 × 8 with
            // full row rank, so the null space is the right singular vector of σ = 0 of A
            // padded with a zero row).
            let padded = a.clone().insert_row(7, 0.0);
            let svd = padded.svd(false, true);
            let v_t = svd.v_t.unwrap();
            let (k, _) = svd.singular_values.argmin();
            let null = v_t.row(k).transpose();
            prop_assert!((&a * &null).norm() < 1e-9 * a.norm());
            prop_assert!(u.dot(&null).abs() <= 1e-9 * u.norm().max(1e-300), "component {} along the null space", u.dot(&null));
        }
    }

    #[test]
    fn a_repeated_row_is_reported_as_rank_deficient() {
        let a = matrix(3, 4, &[1.0, 2.0, 3.0, 4.0, 0.0, 1.0, 0.0, 1.0, 2.0, 4.0, 6.0, 8.0]);
        let y = DVector::from_column_slice(&[1.0, 2.0, 2.0]);
        assert!(matches!(solve_min_norm(&a, &y), Err(SolveError::RankDeficient { rank: 2, rows: 3, .. })));
    }

    #[test]
    fn a_zero_row_is_reported_not_divided_by() {
        let a = matrix(2, 3, &[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let y = DVector::from_column_slice(&[1.0, 0.0]);
        assert_eq!(solve_min_norm(&a, &y), Err(SolveError::ZeroRow { row: 1 }));
    }

    #[test]
    fn badly_scaled_full_rank_rows_are_kept() {
        // One row 1e4 times the others, as the cone row is at t = 0: the scaling must not
        // make it look rank-deficient.
        let a = matrix(2, 3, &[1250.0, 300.0, 0.0, 0.0, 2.0, 1.0]);
        let y = DVector::from_column_slice(&[10.0, 1.0]);
        let u = solve_min_norm(&a, &y).unwrap();
        assert!((&a * &u - &y).norm() < 1e-9 * y.norm());
    }

    #[test]
    fn a_nan_is_an_error_not_a_solution() {
        let a = matrix(1, 2, &[f64::NAN, 1.0]);
        let y = DVector::from_column_slice(&[1.0]);
        assert_eq!(solve_min_norm(&a, &y), Err(SolveError::NonFinite));
    }
}
