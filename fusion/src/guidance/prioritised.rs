//! The prioritised minimum-norm solve of a system whose rows come in priority levels
//! (SPEC §13 "Priority"): what the guidance solves at a tick where an obstacle's
//! avoidance row has entered. Without an entered row the guidance solves exactly the
//! system of SPEC §5 with the solver the scenario names (the structured O(n) solve by
//! default), to the bit.
//!
//! # The levels
//!
//! 1. the avoidance rows that entered (module `avoid`) and the chain links (i, i + 1),
//!    which carry the rope and cannot stretch;
//! 2. the cone row of X and the open-end row (SPEC §5.1, §5.3);
//! 3. the braces (i, i + 2), which are virtual.
//!
//! Caging has 2n − 1 rows for 2n unknowns. With k entered rows there are 2n − 1 + k: from
//! k = 2 on more rows than unknowns, and something must give; even at k = 1 the square
//! system can be singular (an avoidance row against the cone row when the obstacle sits on
//! the line to the target).
//!
//! # The choice: a prioritised (lexicographic) least squares by ordered orthogonalisation
//!
//! Write the rows, each normalised to unit norm with its right side (SPEC §5: this leaves
//! the solution of a consistent row set unchanged), in priority order a₁, …, a_m, and
//! process them one at a time, keeping an orthonormal basis q₁ … q_p of the rows accepted
//! so far and the solution U = Σ z_j q_j (minimum norm: it lies in their span). Row k:
//!
//! ```text
//!   c_j = a_k·q_j,   r = a_k − Σ_j c_j q_j   (twice: "twice is enough", Giraud et al. 2005)
//!   ρ = |r|          the part of a_k the accepted rows do not already fix
//!   a_k·U = Σ_j c_j z_j + ρ z     (U = Σ z_j q_j + z r/ρ)
//!   z = (y_k − Σ_j c_j z_j) ρ / (ρ² + λ²),   q_{p+1} = r / ρ
//! ```
//!
//! With λ = 0 that is row k met exactly without moving any earlier row (r ⟂ q_j), and U
//! stays the minimum-norm solution of the accepted rows. A row with ρ ≤ [`DEPENDENT`] is
//! fixed entirely by the rows before it: it is dropped, which is what the lexicographic
//! least squares does with one dependent row (its residual is set by the higher rows; no
//! control in the null space of those rows can change it). So this is the Householder /
//! Gram–Schmidt QR of Aᵀ with its columns in priority order, the null-space projection of
//! Siciliano & Slotine (1991) without ever forming N = I − A⁺A: level 1 holds exactly,
//! level 2 as well as level 1 allows, level 3 in what is left.
//!
//! **Why not the null-space projection with pseudo-inverses**: the same answer on
//! independent rows, but it forms dense 2n × 2n projectors (and an SVD per level); the
//! ordered orthogonalisation needs one pass and a buffer of accepted directions, and
//! allocates nothing once its buffers have grown. **Why not weighted least squares**
//! (w₁ ≫ w₂ ≫ w₃, which keeps the band of the structured solve): it only approaches the
//! priority as the weight ratios grow, and squares the conditioning SPEC §5 already has to
//! manage (σ_min / σ_max ≈ 4e-4 unnormalised); a ratio large enough to make an avoidance
//! row win against the cone row makes the braces' residual invisible next to it.
//!
//! **Damping.** A row that is nearly but not exactly dependent (ρ small) would be met at
//! the cost of controls growing like 1/ρ (two obstacles on either side of an agent, an
//! avoidance row nearly parallel to the cone row). λ = [`DAMPING`] is the damped least
//! squares of Nakamura & Hanafusa (1986) along the new direction alone: a well-separated row
//! (ρ ≈ 1) is met to 1 − λ²/(1 + λ²) ≈ 4e-4 of its right side, a nearly dependent one is
//! given up smoothly, and |z| ≤ |y_k − Σ c_j z_j| / (2λ). The braces, the lowest level, are
//! put last in an order the caller chooses (those the threatened agents use go last, so
//! they are the ones given up).
//!
//! **Tried and not kept: a conditioning guard.** Damping bounds a nearly dependent row's
//! step by |y_k − Σ c_j z_j| / (2λ), 25 times its normalised residual, and in control space:
//! a row whose remainder r lies along an agent's u_V with a small coefficient (a link row
//! whose foot is near one end, μ ≈ 0.9, asks the far agent's speed with the weight 1 − μ)
//! turns that bound into tens of m/s² more for that agent, and the chain link after it, left
//! with no room, is dropped: issue 14's 3-obstacle campaign, `--seed 3`, run
//! 6722022056017115219: agent 2 fixed by its distance floor and agent row, agent 1 by its
//! agent row (u_α) and the link row of (1, 2) (coefficient −0.11 on u_V,1 against 5.4 on
//! u_α,2), u_V,1 from 60 to 120 m/s² over 0.6 s while the link (1, 2) stretched 9.9 → 11.1 m,
//! then 1086 m/s² (the one-sided rows of `step/avoid.rs` remove this run's divergence). A
//! guard dropping as dependent every row whose remainder is at most ρ_min, as the truncated
//! QR drops a column of small |R_kk|, was measured (perfect state, seeds 1–8, 1600 runs;
//! without it 1545 contacts, 5 obstacle collisions, 38 divergences): ρ_min 0.05 / 0.1 / 0.2
//! gave 1543 / 1433 / 1350 contacts, 14 / 18 / 27 obstacle collisions, 23 / 89 / 193
//! divergences. A row given up is most often an avoidance row, and the agent drives into the
//! obstacle instead of diverging.
//!
//! **Within a level** the rows are met in the order given, each exactly while the space
//! allows, rather than sharing a least-squares error. For level 3 (virtual rows) that is
//! acceptable and deliberate ("release", as the grip phase does with its end braces); levels
//! 1 and 2 have at most n + 1 + k rows, which fit in 2n unknowns unless k ≥ n − 1 rows
//! entered at once.
//!
//! **One-sided rows** (A·U ≤ y, [`PrioritisedSystem::push_upper`]; the formation rows of
//! `avoid.rs` §3, whose miss may grow faster than asked). At its turn row k is satisfied
//! by the rows before it when Σ_j c_j z_j ≤ y_k / |a_k| (the current a_k·U, normalised); it
//! is then passed over, fixing no direction, instead of being met as an equality, which
//! would pull U back onto its boundary (two nearly parallel rows asking for the same
//! motion at different rates: the second, as an equality, undoes the first's surplus
//! through the small remainder r, at controls up to |y_k − Σ c_j z_j| / (2λ)). A row passed
//! over that the finished U breaks is held as an equality in a new pass, at most
//! [`UPPER_PASSES`] passes in all: an active set that only grows. With equality rows alone
//! the solve is the single pass above, to the bit.
//!
//! # Structure and cost
//!
//! An avoidance row touches one agent's two columns (agent row) or two adjacent agents'
//! four (link row), so the system stays banded with a border of two rows and the banded QR
//! of the structured solve could take it, with a per-column row window instead of its fixed
//! offsets. This solve does not exploit the band: it is dense, O(m · p · 2n) with p ≤ 2n
//! accepted rows, O(n³). It runs only at ticks where a row has entered; at n = 4 that is a
//! 9 × 8 system (≈ 1 µs), at n = 64 about 2 · 10⁶ multiply-adds. So the avoidance is
//! limited to [`AVOID_MAX_AGENTS`] agents (the scenario validator says so).

/// A row whose part outside the accepted rows' span has at most this norm (the rows are
/// unit vectors) is dependent on them and dropped.
pub const DEPENDENT: f64 = 1e-9;

/// Passes of [`PrioritisedSystem::solve`] at most: one, and one more per round of
/// one-sided rows that a pass broke.
pub const UPPER_PASSES: usize = 3;

/// A one-sided row counts as broken when A·U − y exceeds this share of max(|y|, 1).
pub const UPPER_TOLERANCE: f64 = 1e-9;

/// λ of the damped step along each new direction (see the module documentation).
pub const DAMPING: f64 = 0.02;

/// The most agents for which the guidance avoids obstacles: the prioritised solve is dense,
/// O(n³) (about 2 · 10⁶ multiply-adds a tick at 64 agents while a row has entered).
pub const AVOID_MAX_AGENTS: usize = lasso_core::scenario::MAX_AVOID_AGENTS;

/// Why the prioritised system has no solution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PrioritisedError {
    /// A coefficient or right side is not finite.
    #[error("non-finite entry in the prioritised system")]
    NonFinite,
    /// No row was given, or the first row of the highest level is zero.
    #[error("the prioritised system has no usable row")]
    Empty,
}

/// What the solve did with the rows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PrioritisedReport {
    /// Rows met (accepted).
    pub accepted: usize,
    /// Rows dropped as dependent on higher ones (or a zero row).
    pub dropped: usize,
    /// One-sided rows passed over because the rows before them already satisfied them.
    pub passed: usize,
}

/// The buffers of [`PrioritisedSystem::solve`], and the rows being assembled; reused from
/// tick to tick (no allocation once they have grown).
#[derive(Debug, Clone, Default)]
pub struct PrioritisedSystem {
    cols: usize,
    /// Row-major rows as pushed, `cols` each.
    rows: Vec<f64>,
    rhs: Vec<f64>,
    /// Per row: whether it is one-sided (A·U ≤ y, [`PrioritisedSystem::push_upper`]), and
    /// whether the solve has had to hold it as an equality (see [`PrioritisedSystem::solve`]).
    upper: Vec<bool>,
    held: Vec<bool>,
    /// The accepted orthonormal directions, `cols` each.
    q: Vec<f64>,
    /// The solution's coordinates along each accepted direction.
    z: Vec<f64>,
    /// Scratch: the current row's projections and its remainder.
    c: Vec<f64>,
    r: Vec<f64>,
}

impl PrioritisedSystem {
    /// Starts a system of `cols` unknowns with no rows.
    pub fn begin(&mut self, cols: usize) {
        self.cols = cols;
        self.rows.clear();
        self.rhs.clear();
        self.upper.clear();
        self.held.clear();
    }

    /// Makes room for `rows` rows of `cols` unknowns, so that no push or solve of a system
    /// up to that size allocates (a no-op once the buffers are that large).
    pub fn reserve(&mut self, rows: usize, cols: usize) {
        let grow = |v: &mut Vec<f64>, len: usize| v.reserve(len.saturating_sub(v.len()));
        grow(&mut self.rows, rows * cols);
        grow(&mut self.rhs, rows);
        self.upper.reserve(rows.saturating_sub(self.upper.len()));
        self.held.reserve(rows.saturating_sub(self.held.len()));
        grow(&mut self.q, cols * cols);
        grow(&mut self.z, cols);
        grow(&mut self.c, cols);
        grow(&mut self.r, cols);
    }

    /// Number of rows pushed.
    pub fn len(&self) -> usize {
        self.rhs.len()
    }

    /// Whether no row was pushed.
    pub fn is_empty(&self) -> bool {
        self.rhs.is_empty()
    }

    /// Appends a zero row with right side `rhs` and returns its coefficients to fill.
    /// Rows must be pushed in priority order, highest first.
    pub fn push(&mut self, rhs: f64) -> &mut [f64] {
        let start = self.rows.len();
        self.rows.resize(start + self.cols, 0.0);
        self.rhs.push(rhs);
        self.upper.push(false);
        self.held.push(false);
        &mut self.rows[start..]
    }

    /// [`PrioritisedSystem::push`] for a one-sided row A·U ≤ `rhs` (see
    /// [`PrioritisedSystem::solve`]).
    pub fn push_upper(&mut self, rhs: f64) -> &mut [f64] {
        let start = self.rows.len();
        self.rows.resize(start + self.cols, 0.0);
        self.rhs.push(rhs);
        self.upper.push(true);
        self.held.push(false);
        &mut self.rows[start..]
    }

    /// [`PrioritisedSystem::push_pair`] for a one-sided row A·U ≤ `rhs`.
    pub fn push_pair_upper(&mut self, i: usize, coef_i: [f64; 2], j: usize, coef_j: [f64; 2], rhs: f64) {
        let row = self.push_upper(rhs);
        row[2 * i] += coef_i[0];
        row[2 * i + 1] += coef_i[1];
        row[2 * j] += coef_j[0];
        row[2 * j + 1] += coef_j[1];
    }

    /// Appends a row over the controls (u_α, u_V) of agents `i` and `j` (pass the same
    /// agent with zero coefficients for a one-agent row).
    pub fn push_pair(&mut self, i: usize, coef_i: [f64; 2], j: usize, coef_j: [f64; 2], rhs: f64) {
        let row = self.push(rhs);
        row[2 * i] += coef_i[0];
        row[2 * i + 1] += coef_i[1];
        row[2 * j] += coef_j[0];
        row[2 * j + 1] += coef_j[1];
    }

    /// Solves the rows in priority order (module documentation) into `u` (`cols` entries).
    ///
    /// A one-sided row (A·U ≤ y) that the rows before it already satisfy is passed over:
    /// its direction is not fixed, so it neither pulls the solution back to its boundary nor
    /// uses up a degree of freedom. If the finished solution breaks a passed-over row, that
    /// row is held as an equality and the pass repeated, at most [`UPPER_PASSES`] times
    /// (an active set that only grows, as the caller's); after the last pass the solution
    /// stands as it is.
    pub fn solve(&mut self, u: &mut Vec<f64>) -> Result<PrioritisedReport, PrioritisedError> {
        if self.rows.iter().chain(&self.rhs).any(|v| !v.is_finite()) {
            return Err(PrioritisedError::NonFinite);
        }
        self.held.iter_mut().for_each(|h| *h = false);
        let mut report = self.pass(u)?;
        for _ in 1..UPPER_PASSES {
            let mut any = false;
            for k in 0..self.rhs.len() {
                if self.upper[k]
                    && !self.held[k]
                    && self.residual(k, u) > UPPER_TOLERANCE * self.rhs[k].abs().max(1.0)
                {
                    self.held[k] = true;
                    any = true;
                }
            }
            if !any {
                break;
            }
            report = self.pass(u)?;
        }
        Ok(report)
    }

    /// One ordered orthogonalisation over the rows (module documentation).
    fn pass(&mut self, u: &mut Vec<f64>) -> Result<PrioritisedReport, PrioritisedError> {
        let cols = self.cols;
        self.q.clear();
        self.z.clear();
        self.r.clear();
        self.r.resize(cols, 0.0);
        let mut report = PrioritisedReport::default();
        for (k, &y) in self.rhs.iter().enumerate() {
            let a = &self.rows[k * cols..(k + 1) * cols];
            let norm = a.iter().map(|v| v * v).sum::<f64>().sqrt();
            let accepted = self.z.len();
            if norm <= f64::MIN_POSITIVE.sqrt() || accepted == cols {
                report.dropped += 1;
                continue;
            }
            let inv = 1.0 / norm;
            self.r.iter_mut().zip(a).for_each(|(r, v)| *r = v * inv);
            self.c.clear();
            self.c.resize(accepted, 0.0);
            for _ in 0..2 {
                for (j, cj) in self.c.iter_mut().enumerate() {
                    let q = &self.q[j * cols..(j + 1) * cols];
                    let d: f64 = q.iter().zip(&self.r).map(|(a, b)| a * b).sum();
                    self.r.iter_mut().zip(q).for_each(|(r, qv)| *r -= d * qv);
                    *cj += d;
                }
            }
            let rho = self.r.iter().map(|v| v * v).sum::<f64>().sqrt();
            if rho <= DEPENDENT {
                report.dropped += 1;
                continue;
            }
            let met: f64 = self.c.iter().zip(&self.z).map(|(c, z)| c * z).sum();
            // One-sided and already satisfied by the rows before it: passed over (`solve`).
            if self.upper[k] && !self.held[k] && met <= y * inv {
                report.passed += 1;
                continue;
            }
            let z = (y * inv - met) * rho / (rho * rho + DAMPING * DAMPING);
            let inv_rho = 1.0 / rho;
            self.q.extend(self.r.iter().map(|v| v * inv_rho));
            self.z.push(z);
            report.accepted += 1;
        }
        if report.accepted == 0 && report.passed == 0 {
            return Err(PrioritisedError::Empty);
        }
        u.clear();
        u.resize(cols, 0.0);
        for (j, &z) in self.z.iter().enumerate() {
            let q = &self.q[j * cols..(j + 1) * cols];
            u.iter_mut().zip(q).for_each(|(ui, qv)| *ui += z * qv);
        }
        if u.iter().any(|v| !v.is_finite()) {
            return Err(PrioritisedError::NonFinite);
        }
        Ok(report)
    }

    /// Row `k` times `u` minus its right side (unscaled).
    pub fn residual(&self, k: usize, u: &[f64]) -> f64 {
        let a = &self.rows[k * self.cols..(k + 1) * self.cols];
        a.iter().zip(u).map(|(a, b)| a * b).sum::<f64>() - self.rhs[k]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    fn random_rows(rng: &mut Xoshiro256PlusPlus, m: usize, cols: usize) -> (Vec<Vec<f64>>, Vec<f64>) {
        let rows = (0..m).map(|_| (0..cols).map(|_| rng.random_range(-3.0..3.0)).collect()).collect();
        let rhs = (0..m).map(|_| rng.random_range(-5.0..5.0)).collect();
        (rows, rhs)
    }

    fn system(rows: &[Vec<f64>], rhs: &[f64]) -> PrioritisedSystem {
        let mut s = PrioritisedSystem::default();
        s.begin(rows[0].len());
        for (r, &y) in rows.iter().zip(rhs) {
            s.push(y).copy_from_slice(r);
        }
        s
    }

    #[test]
    fn independent_rows_are_met_and_the_solution_is_the_minimum_norm_one_up_to_the_damping() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        for case in 0..200 {
            let cols = 2 + case % 9;
            let m = 1 + case % cols;
            let (rows, rhs) = random_rows(&mut rng, m, cols);
            let a = DMatrix::from_fn(m, cols, |i, j| rows[i][j]);
            let norms: Vec<f64> = rows.iter().map(|r| r.iter().map(|v| v * v).sum::<f64>().sqrt()).collect();
            let normalised = DMatrix::from_fn(m, cols, |i, j| rows[i][j] / norms[i]);
            // Every ρ is at least the smallest singular value of the normalised rows.
            if normalised.svd(false, false).singular_values.min() < 0.3 {
                continue;
            }
            let mut u = Vec::new();
            let rep = system(&rows, &rhs).solve(&mut u).unwrap();
            assert_eq!(rep, PrioritisedReport { accepted: m, dropped: 0, passed: 0 });
            // The undamped minimum-norm solution, by the SVD solve of SPEC §5.
            let exact = crate::guidance::solve_min_norm(&a, &DVector::from_column_slice(&rhs)).unwrap();
            let diff = exact.iter().zip(&u).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            // The damping costs at most λ² / ρ² of each step, ρ ≥ the smallest singular
            // value of the normalised rows; here ρ is well away from 0.
            assert!(diff <= 0.05 * exact.amax().max(1.0), "case {case}: {diff} against {}", exact.amax());
        }
    }

    #[test]
    fn a_lower_row_that_contradicts_a_higher_one_gives_way_and_the_higher_one_holds() {
        // Two unknowns; level 1: u₀ + u₁ = 1; level 2: u₀ + u₁ = 5 (dependent, contradicts);
        // level 3: u₀ − u₁ = 0.
        let rows = vec![vec![1.0, 1.0], vec![2.0, 2.0], vec![1.0, -1.0]];
        let mut u = Vec::new();
        let rep = system(&rows, &[1.0, 10.0, 0.0]).solve(&mut u).unwrap();
        assert_eq!(rep, PrioritisedReport { accepted: 2, dropped: 1, passed: 0 });
        assert!((u[0] + u[1] - 1.0).abs() < 1e-3, "{u:?}");
        assert!((u[0] - u[1]).abs() < 1e-9, "{u:?}");
    }

    #[test]
    fn more_rows_than_unknowns_keep_the_first_ones_and_drop_the_rest() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        for _ in 0..50 {
            let (rows, rhs) = random_rows(&mut rng, 9, 6);
            let mut s = system(&rows, &rhs);
            let mut u = Vec::new();
            let rep = s.solve(&mut u).unwrap();
            assert_eq!(rep.accepted + rep.dropped + rep.passed, 9);
            assert!(rep.accepted <= 6);
            // The first row is met to the damping's share at most.
            let norm = rows[0].iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!(s.residual(0, &u).abs() <= 1e-3 * rhs[0].abs() + 1e-9 * norm, "{}", s.residual(0, &u));
        }
    }

    #[test]
    fn a_one_sided_row_already_satisfied_is_passed_over_and_a_broken_one_is_held() {
        // Two unknowns. Level 1: u₀ ≤ −3 (one-sided); level 2: 2 u₀ + 0.2 u₁ ≤ −1 (one-sided,
        // nearly the same direction, less demanding); level 3: u₀ + u₁ = 4.
        let rows = [[1.0, 0.0], [2.0, 0.2], [1.0, 1.0]];
        let mut s = PrioritisedSystem::default();
        s.begin(2);
        s.push_upper(-3.0).copy_from_slice(&rows[0]);
        s.push_upper(-1.0).copy_from_slice(&rows[1]);
        s.push(4.0).copy_from_slice(&rows[2]);
        let mut u = Vec::new();
        let rep = s.solve(&mut u).unwrap();
        // The first is met (to the damping's share), the second is satisfied by it and passed
        // over, so the third is met in what is left (to the damping's share, λ²/ρ² with
        // ρ = 1/√2), and the second still holds.
        assert_eq!(rep, PrioritisedReport { accepted: 2, dropped: 0, passed: 1 });
        assert!((u[0] + 3.0).abs() < 1.5e-3, "{u:?}");
        assert!((u[0] + u[1] - 4.0).abs() < 0.01, "{u:?}");
        assert!(s.residual(1, &u) < -3.0, "{u:?}");
        // Held as an equality the second pulls the solution back onto its boundary (to within
        // the damping, λ²/ρ² ≈ 4 % with ρ ≈ 0.1), through the small part of its row outside
        // the first's, at a large control, and the third is given up.
        let mut e = PrioritisedSystem::default();
        e.begin(2);
        e.push(-3.0).copy_from_slice(&rows[0]);
        e.push(-1.0).copy_from_slice(&rows[1]);
        e.push(4.0).copy_from_slice(&rows[2]);
        let mut ue = Vec::new();
        assert_eq!(e.solve(&mut ue).unwrap(), PrioritisedReport { accepted: 2, dropped: 1, passed: 0 });
        assert!(e.residual(1, &ue).abs() < 0.25 && ue[1] > 20.0, "{ue:?}");
        // A one-sided row that the first pass satisfies at its turn but a lower row then
        // breaks is held in the next pass: level 1 u₀ ≤ 1, level 2 u₀ = 5 (equality).
        let mut b = PrioritisedSystem::default();
        b.begin(2);
        b.push_upper(1.0).copy_from_slice(&[1.0, 0.0]);
        b.push(5.0).copy_from_slice(&[1.0, 0.0]);
        let rep = b.solve(&mut u).unwrap();
        assert!(b.residual(0, &u) <= 1e-3, "{u:?}");
        assert_eq!(rep, PrioritisedReport { accepted: 1, dropped: 1, passed: 0 });
        // A one-sided row that no control at all breaks is passed over from the start.
        let mut p = PrioritisedSystem::default();
        p.begin(2);
        p.push_upper(5.0).copy_from_slice(&[1.0, 0.0]);
        p.push(1.0).copy_from_slice(&[0.0, 1.0]);
        let rep = p.solve(&mut u).unwrap();
        assert_eq!(rep, PrioritisedReport { accepted: 1, dropped: 0, passed: 1 });
        assert_eq!(u, vec![0.0, 1.0 / (1.0 + DAMPING * DAMPING)]);
    }

    #[test]
    fn a_non_finite_row_is_an_error_not_a_solution() {
        let mut u = Vec::new();
        let rows = vec![vec![1.0, f64::NAN]];
        assert_eq!(system(&rows, &[1.0]).solve(&mut u), Err(PrioritisedError::NonFinite));
        let rows = vec![vec![0.0, 0.0]];
        assert_eq!(system(&rows, &[1.0]).solve(&mut u), Err(PrioritisedError::Empty));
    }
}
