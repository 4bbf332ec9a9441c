//! The minimum-norm solve of a caging system whose link graph is any subset of the chain
//! with braces that stays banded — in use, the gripping phase's graph with the two end
//! braces released (`RigidGraph::without_end_braces`, 2n − 5 links; `FusionState::guide`)
//! — in O(n) time and memory, exact (not an approximation).
//!
//! # Why a second banded solve
//!
//! [`super::solve_structured`] is built for the full graph of 2n − 3 links: its windows,
//! its reflector lengths and its split assume that link column c pivots at row c of Aᵀ,
//! which holds only when no link is missing. Without the braces (1, 3) and (n − 2, n) the
//! released system is still banded with a border of two rows (SPEC §5: every link row
//! touches agents i and i+1 or i+2, the cone row is dense, the open end couples 1 and n),
//! but its columns sit one or two rows lower than the full graph's. This module factors
//! such a system with a plain banded Householder QR: shorter to argue, a few times slower
//! per column than the tuned solve, and O(n) instead of the SVD's O(n³).
//!
//! # The method (as [`super::solve_structured`], module documentation)
//!
//! Rows of A are normalised (SPEC §5). Aᵀ's columns are ordered [links, cone, open end],
//! the links by their first agent, chain before brace — the full graph's column index
//! c = 2i + δ − 1 of link (i, i + δ), with the absent links left out, so link k of this
//! order has c ≥ k. Its rows are the unknowns in U's own order. Householder QR of this Aᵀ,
//! Aᵀ = Q R, then Rᵀ z = Y (forward substitution) and U = Q z, the minimum-norm solution
//! (U lies in the range of Aᵀ, and A U = Rᵀ Qᵀ Q z = Y). Aᵀ is factored, never A Aᵀ.
//!
//! # The band
//!
//! Link column k (agents i, i + δ) holds its non-zeros in rows 2i … 2i + 2δ + 1, and
//! 2i ≥ c − 1 ≥ k − 1. Let hᵢ be the envelope, the largest row holding a non-zero in any
//! link column ≤ k. Column k's reflector acts on rows k … h_k; the solve requires
//! h_k ≤ k + [`L`] − 1 (checked; for the released graph h_k − k ≤ 5, the full graph's ≤ 4)
//! and takes every reflector [`L`] = 6 long, the entries past h_k being zeros (which change
//! nothing). By induction, reflectors 0 … k touch only link columns ≤ k + [`L`]: a later
//! column's first non-zero row, ≥ its index − 1, lies below reflector k's last row. So
//! column q's non-zeros after the factorisation lie in rows q − [`L`] … q + [`L`] − 1, a
//! window of 2[`L`] + 1 rows kept per column; the two border columns are kept dense. After
//! the m link columns the border's rows m … 2n − 1 form a small dense (2n − m) × 2 block
//! (3 × 2 for the full graph, 5 × 2 released), factored last. Cost O(n L²).
//!
//! # What is kept from the SVD path
//!
//! The rank test on R's diagonal (|R_kk| ≤ [`RELATIVE_CUTOFF`] × max |R_kk| is rank
//! deficiency, reported with the same fields as the SVD's), the residual check on the
//! unscaled rows, one step of refinement with the same factors when the first residual is
//! above [`REFINE_ABOVE`] ‖Y‖, and the SVD's order of errors (non-finite input first, then
//! the first zero row in the dense order: cone, links in graph order, open end). A graph
//! that does not fit the band is [`SolveError::NotBanded`]; the caller may then take the
//! SVD. No allocation once the workspace has grown.

use super::{BorderedSystem, REFINE_ABOVE, pair_norm2};
use crate::guidance::solver::{RELATIVE_CUTOFF, SolveError};

/// Entries of every reflector (rows k … k + L − 1), and the padding of every array.
pub const L: usize = 6;
/// Rows of the window kept per link column: rows q − L … q + L.
const WIN: usize = 2 * L + 1;
/// Index of row q (the diagonal) in column q's window.
const DIAG: usize = L;

/// y ← (I + d u uᵀ) y.
#[inline(always)]
fn apply(u: &[f64; L], d: f64, y: &mut [f64]) {
    let f = d * u.iter().zip(y.iter()).map(|(a, b)| a * b).sum::<f64>();
    y.iter_mut().zip(u).for_each(|(yi, ui)| *yi += f * ui);
}

/// The Householder reflector of x in the form H = I + d u uᵀ, u = x − β e₁, H x = β e₁:
/// returns (β, u₀, d); a zero x gives d = 0 (H = I). No hypot: the columns are
/// normalised, nothing can overflow.
#[inline(always)]
fn house(x: &[f64]) -> (f64, f64, f64) {
    let norm = x.iter().map(|v| v * v).sum::<f64>().sqrt();
    let beta = if x[0] >= 0.0 { -norm } else { norm };
    let u0 = x[0] - beta;
    let bu = beta * u0;
    (beta, u0, if bu != 0.0 { 1.0 / bu } else { 0.0 })
}

/// The buffers of [`solve_banded`], reused from step to step.
#[derive(Debug, Clone, Default)]
pub struct BandedWorkspace {
    /// The link in each full-graph column c = 2i + δ − 1 (usize::MAX where absent).
    by_column: Vec<usize>,
    /// The graph index of the link in each of the factorisation's columns.
    edge: Vec<usize>,
    /// The link columns as windows of rows q − L … q + L, then L zero columns; after the
    /// factorisation, R on and above the diagonal and the reflectors' tails below it.
    band: Vec<[f64; WIN]>,
    /// (u₀, d) of each link column's reflector.
    refl: Vec<[f64; 2]>,
    /// The cone and the open-end columns of Aᵀ, normalised, over 2n rows + L of padding.
    border: [Vec<f64>; 2],
    /// (u₀, d) of the final stage's two reflectors.
    fin_refl: [[f64; 2]; 2],
    /// Right sides in column order (links, cone, open end), normalised.
    rhs: Vec<f64>,
    /// 1 / the norm of each row, in column order.
    inv_norm: Vec<f64>,
    /// z, then U (2n + L of padding).
    w: Vec<f64>,
    /// A refinement's correction, 2n.
    corr: Vec<f64>,
}

impl BandedWorkspace {
    /// The minimum-norm w = Q R⁻ᵀ `rhs` into `out` (2n, U's order), with the factors.
    fn substitute(&mut self, rhs: &[f64], n: usize, out: &mut Vec<f64>) {
        let m = self.edge.len();
        let rows = 2 * n;
        self.w.clear();
        self.w.resize(rows + L, 0.0);
        let w = &mut self.w;
        // Rᵀ z = rhs over the link columns: R's column k holds rows k − L … k.
        for k in 0..m {
            let col = &self.band[k];
            let first = k.saturating_sub(L);
            let s: f64 = (first..k).map(|j| col[j + DIAG - k] * w[j]).sum();
            w[k] = (rhs[k] - s) / col[DIAG];
        }
        // The border's two rows of Rᵀ: dense over the link rows, then the final 2 × 2.
        let [cone, open] = &self.border;
        let z0 = (rhs[m] - cone[..m].iter().zip(&w[..m]).map(|(a, b)| a * b).sum::<f64>()) / cone[m];
        let s1 = open[..m].iter().zip(&w[..m]).map(|(a, b)| a * b).sum::<f64>() + open[m] * z0;
        w[m] = z0;
        w[m + 1] = (rhs[m + 1] - s1) / open[m + 1];
        // U = Q [z; 0]: the final stage's reflectors, then the link columns', in reverse.
        for (b, col) in [(1, open), (0, cone)] {
            let [u0, d] = self.fin_refl[b];
            let tail = &col[m + b + 1..rows];
            let y = &mut w[m + b..rows];
            let f = d * (u0 * y[0] + tail.iter().zip(&y[1..]).map(|(a, b)| a * b).sum::<f64>());
            y[0] += f * u0;
            y[1..].iter_mut().zip(tail).for_each(|(yi, ui)| *yi += f * ui);
        }
        for k in (0..m).rev() {
            let [u0, d] = self.refl[k];
            let b = &self.band[k];
            let u = [u0, b[DIAG + 1], b[DIAG + 2], b[DIAG + 3], b[DIAG + 4], b[DIAG + 5]];
            apply(&u, d, &mut w[k..k + L]);
        }
        out.clear();
        out.extend_from_slice(&w[..rows]);
    }

    /// The residuals of U: into `rhs` the normalised ones (column order); returns
    /// ‖A U − Y‖² and ‖Y‖² on the unscaled rows.
    fn residual(&mut self, sys: &BorderedSystem, u: &[f64]) -> (f64, f64) {
        super::bordered_residual(sys, u, &self.edge, &self.inv_norm, &mut self.rhs)
    }
}

/// Solves the caging system for the minimum-norm U by the banded Householder QR of the
/// row-normalised Aᵀ (module documentation), for any link graph of pairs (i, i+1) and
/// (i, i+2) that fits the band. `u` gets 2n entries. Errors as [`super::solve_structured`]'s:
/// non-finite input, a zero row, rank deficiency (from R's diagonal), a residual check that
/// fails, and [`SolveError::NotBanded`] for a link not over (i, i+1) or (i, i+2), a link
/// given twice, more than 2n − 3 links, or a graph too sparse for the band.
pub fn solve_banded(
    sys: &BorderedSystem,
    ws: &mut super::StructuredWorkspace,
    u: &mut Vec<f64>,
) -> Result<(), SolveError> {
    let ws = &mut ws.banded;
    let n = sys.n_agents();
    let rows = 2 * n;
    let links = sys.links.len();
    if n < 2 || links + 3 > rows || sys.cone.len() != rows {
        return Err(SolveError::NotBanded { row: 0 });
    }
    if !sys.all_finite() {
        return Err(SolveError::NonFinite);
    }
    // The SVD's order of zero rows: cone, links in graph order, open end.
    let tiny2 = f64::MIN_POSITIVE;
    let cone2: f64 = sys.cone.iter().map(|v| v * v).sum();
    if cone2 <= tiny2 {
        return Err(SolveError::ZeroRow { row: 0 });
    }
    if let Some(e) = sys.links.iter().position(|p| pair_norm2(p).0 <= tiny2) {
        return Err(SolveError::ZeroRow { row: 1 + e });
    }
    let open2 = pair_norm2(&sys.open_end).0;
    if open2 <= tiny2 {
        return Err(SolveError::ZeroRow { row: links + 1 });
    }
    // The columns: links in the full graph's column order, absent ones left out.
    ws.by_column.clear();
    ws.by_column.resize(rows - 3, usize::MAX);
    for (e, p) in sys.links.iter().enumerate() {
        let (i, j) = (p.i.min(p.j), p.i.max(p.j));
        let delta = j - i;
        if j >= n || !(delta == 1 || delta == 2) || ws.by_column[2 * i + delta - 1] != usize::MAX {
            return Err(SolveError::NotBanded { row: 1 + e });
        }
        ws.by_column[2 * i + delta - 1] = e;
    }
    ws.edge.clear();
    ws.edge.extend(ws.by_column.iter().copied().filter(|&e| e != usize::MAX));
    let m = links;
    // The envelope (module documentation, "The band").
    let mut hi = 0;
    for (k, &e) in ws.edge.iter().enumerate() {
        let p = &sys.links[e];
        hi = hi.max(2 * p.i.max(p.j) + 1);
        if hi > k + L - 1 {
            return Err(SolveError::NotBanded { row: 1 + e });
        }
    }
    // The normalised columns of Aᵀ.
    ws.rhs.resize(m + 2, 0.0);
    ws.inv_norm.resize(m + 2, 0.0);
    ws.band.clear();
    ws.band.resize(m + L, [0.0; WIN]);
    for (k, &e) in ws.edge.iter().enumerate() {
        let p = &sys.links[e];
        let inv = 1.0 / pair_norm2(p).0.sqrt();
        let col = &mut ws.band[k];
        for (agent, coef) in [(p.i, p.coef_i), (p.j, p.coef_j)] {
            // Row r of column k at window index r + DIAG − k (r ≥ k − 1, r ≤ k + L − 1).
            col[2 * agent + DIAG - k] = coef[0] * inv;
            col[2 * agent + 1 + DIAG - k] = coef[1] * inv;
        }
        ws.rhs[k] = p.rhs * inv;
        ws.inv_norm[k] = inv;
    }
    let (cone_inv, open_inv) = (1.0 / cone2.sqrt(), 1.0 / open2.sqrt());
    ws.rhs[m] = sys.cone_rhs * cone_inv;
    ws.rhs[m + 1] = sys.open_end.rhs * open_inv;
    ws.inv_norm[m] = cone_inv;
    ws.inv_norm[m + 1] = open_inv;
    let [cone, open] = &mut ws.border;
    cone.clear();
    cone.extend(sys.cone.iter().map(|v| v * cone_inv));
    cone.resize(rows + L, 0.0);
    open.clear();
    open.resize(rows + L, 0.0);
    let o = &sys.open_end;
    for (agent, coef) in [(o.i, o.coef_i), (o.j, o.coef_j)] {
        open[2 * agent] += coef[0] * open_inv;
        open[2 * agent + 1] += coef[1] * open_inv;
    }
    // The link columns' Householder QR: reflector k on rows k … k + L − 1, applied to the
    // link columns k + 1 … k + L and to the border.
    ws.refl.resize(m, [0.0; 2]);
    let (mut d_min, mut d_max) = (f64::INFINITY, 0.0f64);
    for k in 0..m {
        let (beta, u0, d) = house(&ws.band[k][DIAG..DIAG + L]);
        let col = &mut ws.band[k];
        col[DIAG] = beta;
        ws.refl[k] = [u0, d];
        (d_min, d_max) = (d_min.min(beta.abs()), d_max.max(beta.abs()));
        let u = [u0, col[DIAG + 1], col[DIAG + 2], col[DIAG + 3], col[DIAG + 4], col[DIAG + 5]];
        for (s, later) in ws.band[k + 1..(k + L + 1).min(m)].iter_mut().enumerate() {
            let top = DIAG - 1 - s;
            apply(&u, d, &mut later[top..top + L]);
        }
        for col in &mut ws.border {
            apply(&u, d, &mut col[k..k + L]);
        }
    }
    // The final stage: the border's rows m … 2n − 1, a dense (2n − m) × 2 QR.
    let [cone, open] = &mut ws.border;
    let (beta0, u00, d0) = house(&cone[m..rows]);
    cone[m] = beta0;
    let f = d0
        * (u00 * open[m] + cone[m + 1..rows].iter().zip(&open[m + 1..rows]).map(|(a, b)| a * b).sum::<f64>());
    open[m] += f * u00;
    open[m + 1..rows].iter_mut().zip(&cone[m + 1..rows]).for_each(|(y, u)| *y += f * u);
    let (beta1, u01, d1) = house(&open[m + 1..rows]);
    open[m + 1] = beta1;
    ws.fin_refl = [[u00, d0], [u01, d1]];
    for beta in [beta0, beta1] {
        (d_min, d_max) = (d_min.min(beta.abs()), d_max.max(beta.abs()));
    }
    // Rank test on R's diagonal.
    if d_max.is_nan() || d_min.is_nan() {
        return Err(SolveError::NonFinite);
    }
    let cutoff = RELATIVE_CUTOFF * d_max;
    if d_min <= cutoff {
        let above = |d: f64| usize::from(d.abs() > cutoff);
        let rank =
            ws.band[..m].iter().map(|col| above(col[DIAG])).sum::<usize>() + above(beta0) + above(beta1);
        return Err(SolveError::RankDeficient { rank, rows: m + 2, sigma_ratio: d_min / d_max });
    }
    let rhs = std::mem::take(&mut ws.rhs);
    ws.substitute(&rhs, n, u);
    ws.rhs = rhs;
    let (mut res2, y2) = ws.residual(sys, u);
    if res2 > REFINE_ABOVE * REFINE_ABOVE * y2 {
        let r = std::mem::take(&mut ws.rhs);
        let mut corr = std::mem::take(&mut ws.corr);
        ws.substitute(&r, n, &mut corr);
        ws.rhs = r;
        u.iter_mut().zip(&corr).for_each(|(ui, di)| *ui += di);
        ws.corr = corr;
        res2 = ws.residual(sys, u).0;
    }
    super::accept(res2, y2, u)
}
