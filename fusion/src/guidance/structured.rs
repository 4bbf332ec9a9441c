//! The minimum-norm solution of the caging system A U = Y (SPEC §5) in O(n) time and
//! memory, exact for this A (not an approximation): a banded QR of Aᵀ with the two border
//! rows folded in.
//!
//! # The structure
//!
//! A is (2n − 1) × 2n. Its 2n − 3 rigid-link rows each touch two agents, i and i+1 (chain)
//! or i and i+2 (braces), so four columns of U. Ordered by their first agent, chain before
//! brace — (1,2), (1,3), (2,3), (2,4), … — the link rows form a block B whose transpose
//! Bᵀ (2n × (2n − 3)) is banded: column c = 2i (the chain link of agent i) has its
//! non-zeros in rows 2i … 2i+3, column c = 2i + 1 (the brace) in rows 2i, 2i+1, 2i+4,
//! 2i+5; every column c lives in rows c − 1 … c + 4. The cone row is dense (X is a weighted
//! mean of every agent) and the open-end row couples agents 1 and n: A is banded with a
//! border of two rows, Aᵀ = [Bᵀ | C] with C the two border columns.
//!
//! # The method
//!
//! U = A⁺ Y is the minimum-norm solution, and for a full-row-rank A it is
//! U = Q R⁻ᵀ Y where Aᵀ = Q R is the thin QR factorisation of Aᵀ: U = Q z with Rᵀ z = Y
//! lies in the range of Aᵀ (so it is orthogonal to the null space of A, hence minimum norm)
//! and A U = Rᵀ Qᵀ Q z = Rᵀ z = Y. Aᵀ itself is factored, never A Aᵀ: the normal equations
//! square the condition number, and the SVD's cut-off of 1e-10 σ_max would become 1e-20 on
//! the pivots of A Aᵀ, below f64's resolution. Householder QR is backward stable, so the
//! computed U is the exact minimum-norm solution of a system within a few ulps of A —
//! the same guarantee the SVD gives.
//!
//! The factorisation runs in two stages, and together they are the Householder QR of
//! Aᵀ P (P the row order above, links first, then cone, then open end):
//!
//! 1. Householder QR of the banded Bᵀ = Q₁ [R₁; 0]. The reflector of column c acts on rows
//!    c … c + 4 (below that, every later column is zero), so it has at most 5 entries and
//!    touches at most columns c … c + 5; fill-in stays above the diagonal within 5 rows,
//!    R₁ has upper bandwidth 5. Cost O(n), storage a window of 10 rows per column.
//! 2. The border, folded in by the same reflectors: Q₁ᵀ C = [C₁; C₂] with C₁ the top
//!    2n − 3 rows and C₂ the last 3 rows (O(n): each reflector touches 5 rows of each
//!    border column). A 3 × 2 Householder QR of C₂ = Q₂ R₂ finishes it:
//!    Aᵀ P = Q₁ diag(I, Q₂) [[R₁, C₁], [0, R₂], [0, 0]].
//!
//! Then Rᵀ z = P Y is a forward substitution (R₁ᵀ banded, then two dense border rows) and
//! U = Q₁ diag(I, Q₂) [z; 0] applies the reflectors in reverse order, both O(n).
//!
//! # What is kept from the SVD path
//!
//! - **Row normalisation** (SPEC §5): each row of A and its right side are scaled to unit
//!   norm first, which leaves the minimum-norm solution of a full-row-rank system unchanged
//!   (SPEC §5: the cone row's norm is about 1250 against 2–14 for the others at t = 0).
//! - **The rank test**, now on R's diagonal: |R_kk| ≤ [`RELATIVE_CUTOFF`] × max |R_kk| means
//!   rank deficiency, reported as [`SolveError::RankDeficient`] with rank = the number of
//!   diagonal entries above the cut-off and `sigma_ratio` = min |R_kk| / max |R_kk|. For the
//!   normalised A (unit columns of Aᵀ) min |R_kk| bounds σ_min from above and max |R_kk| ≤ 1
//!   ≤ σ_max, so an exactly dependent set of rows gives a diagonal entry at rounding level,
//!   as it gives the SVD a singular value at rounding level; the property tests check that
//!   both solvers reject the same systems.
//! - **The residual check**: ‖A U − Y‖ ≤ [`RESIDUAL_TOLERANCE`] ‖Y‖ (plus the same tiny
//!   absolute floor) on the unscaled rows, in O(n).
//!
//! Every buffer lives in a [`StructuredWorkspace`] that is reused from step to step: no
//! allocation once it has grown to the formation's size.
//!
//! # How it is made fast (issue 12: ≤ 1 µs at n = 4, ≤ 100 µs at n = 1024)
//!
//! - Every array is padded (5 zero rows and columns past the end, 5 in front of the
//!   solution), so every reflector is exactly 5 long and every loop has a fixed length:
//!   no bounds checks, no short tails, and the compiler unrolls them.
//! - A reflector is kept as H = I + d u uᵀ with u = x − β e₁ and d = 1 / (β u₀) (since
//!   uᵀu = −2 β u₀): u's tail is column c's own tail, left in place, and the factorisation's
//!   chain of dependent operations is one square root and one division per column.
//! - One pass assembles the windows, the norms and the finite check; the border columns
//!   are two plain arrays.
//! - Refinement ([`REFINE_ABOVE`]) runs only when the first solution's residual is above
//!   10⁻¹² ‖Y‖; the residual it computes is the check's.

use super::rows::PairRow;
use super::solver::{RELATIVE_CUTOFF, RESIDUAL_TOLERANCE, SolveError};

/// One step of iterative refinement (with the same factors) runs when the first solution's
/// residual exceeds this × ‖Y‖ (a thousandth of [`RESIDUAL_TOLERANCE`]). Householder QR is
/// backward stable, so well-conditioned systems stop at rounding level and skip it; for
/// large ill-conditioned formations the step takes the residual down to rounding level.
pub const REFINE_ABOVE: f64 = 1e-12;

/// Rows of the window kept per column of the link block: rows c − 5 … c + 4.
const WINDOW: usize = 10;
/// Index of row c (the diagonal) in column c's window.
const DIAG: usize = 5;
/// Entries of a link-block reflector: rows c … c + 4; also the padding of every array.
const REFLECTOR: usize = 5;

/// The caging system in its structured form: the dense cone row, the link rows, the
/// open-end row, each with its right side (SPEC §5).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BorderedSystem {
    /// Coefficients of the cone row, 2n: (u_α,i, u_V,i) of every agent i.
    pub cone: Vec<f64>,
    /// Right side of the cone row.
    pub cone_rhs: f64,
    /// The rigid-link rows, one per edge, each over agents (i, i+1) or (i, i+2), in the
    /// graph's order (chain, then braces).
    pub links: Vec<PairRow>,
    /// The open-end row, over agents 1 and n.
    pub open_end: PairRow,
}

impl BorderedSystem {
    /// Number of agents n.
    pub fn n_agents(&self) -> usize {
        self.cone.len() / 2
    }

    /// Number of rows, 2n − 1.
    pub fn rows(&self) -> usize {
        self.links.len() + 2
    }

    /// (A U)_row for the dense row order of [`super::CagingSystem`]: cone, links in graph
    /// order, open end.
    pub fn times(&self, u: &[f64], mut out: impl FnMut(usize, f64, f64)) {
        let cone: f64 = self.cone.iter().zip(u).map(|(a, b)| a * b).sum();
        out(0, cone, self.cone_rhs);
        for (e, p) in self.links.iter().enumerate() {
            out(1 + e, pair_dot(p, u), p.rhs);
        }
        out(self.links.len() + 1, pair_dot(&self.open_end, u), self.open_end.rhs);
    }

    /// Whether every coefficient and right side is finite.
    fn all_finite(&self) -> bool {
        let pair = |p: &PairRow| p.coef_i.iter().chain(&p.coef_j).chain([&p.rhs]).all(|v| v.is_finite());
        self.cone.iter().chain([&self.cone_rhs]).all(|v| v.is_finite())
            && self.links.iter().all(pair)
            && pair(&self.open_end)
    }
}

/// The row `p` times U.
#[inline]
fn pair_dot(p: &PairRow, u: &[f64]) -> f64 {
    p.coef_i[0] * u[2 * p.i]
        + p.coef_i[1] * u[2 * p.i + 1]
        + p.coef_j[0] * u[2 * p.j]
        + p.coef_j[1] * u[2 * p.j + 1]
}

/// Σ v² of a pair row's coefficients, and whether they and the right side are all finite
/// (no branch: `&` on the flags).
#[inline]
fn pair_norm2(p: &PairRow) -> (f64, bool) {
    let [a, b] = p.coef_i;
    let [c, d] = p.coef_j;
    let finite = a.is_finite() & b.is_finite() & c.is_finite() & d.is_finite() & p.rhs.is_finite();
    (a * a + b * b + c * c + d * d, finite)
}

/// The Householder reflector of x (x₀ first) in the form H = I + d u uᵀ, u = x − β e₁:
/// returns (β, u₀, d) with H x = β e₁; u's tail is x's. A zero x gives d = 0 (H = I).
#[inline(always)]
fn house<const N: usize>(x: &[f64; N]) -> (f64, f64, f64) {
    let norm = x.iter().map(|v| v * v).sum::<f64>().sqrt();
    // No hypot: the columns are normalised (entries at most 1), nothing can overflow.
    let beta = if x[0] >= 0.0 { -norm } else { norm };
    let u0 = x[0] - beta;
    let bu = beta * u0;
    (beta, u0, if bu != 0.0 { 1.0 / bu } else { 0.0 })
}

/// y ← (I + d u uᵀ) y.
#[inline(always)]
fn apply<const N: usize>(u: &[f64; N], d: f64, y: &mut [f64; N]) {
    let f = d * u.iter().zip(y.iter()).map(|(a, b)| a * b).sum::<f64>();
    y.iter_mut().zip(u).for_each(|(yi, ui)| *yi += f * ui);
}

/// [`apply`] for the link block's 5-entry reflectors, the u₀-free sums first: the
/// tail's dot product (u's tail is the column's own, known before β) is summed as a tree
/// and only u₀ y₀ waits for the square root, which shortens the factorisation's chain of
/// dependent operations (the next column's reflector waits on this one's update).
#[inline(always)]
fn apply5(u: &[f64; REFLECTOR], d: f64, y: &mut [f64; REFLECTOR]) {
    let tail = (u[1] * y[1] + u[2] * y[2]) + (u[3] * y[3] + u[4] * y[4]);
    let f = d * (u[0] * y[0] + tail);
    y.iter_mut().zip(u).for_each(|(yi, ui)| *yi += f * ui);
}

/// [`house`] for 5 entries, the sum of squares as a tree.
#[inline(always)]
fn house5(x: &[f64; REFLECTOR]) -> (f64, f64, f64) {
    let norm2 = (x[0] * x[0] + x[1] * x[1]) + ((x[2] * x[2] + x[3] * x[3]) + x[4] * x[4]);
    let norm = norm2.sqrt();
    let beta = if x[0] >= 0.0 { -norm } else { norm };
    let u0 = x[0] - beta;
    let bu = beta * u0;
    (beta, u0, if bu != 0.0 { 1.0 / bu } else { 0.0 })
}

/// The 5-entry window `start..start + 5` of `v` as an array.
#[inline(always)]
fn five(v: &mut [f64], start: usize) -> &mut [f64; REFLECTOR] {
    (&mut v[start..start + REFLECTOR]).try_into().expect("5 entries")
}

/// The buffers of [`solve_structured`], reused from step to step.
#[derive(Debug, Clone, Default)]
pub struct StructuredWorkspace {
    /// The link block Bᵀ column by column, as windows of rows c − 5 … c + 4 (5 zero columns
    /// of padding at the end); after the factorisation, R₁ above and on the diagonal and
    /// the reflectors' tails below it.
    band: Vec<[f64; WINDOW]>,
    /// (u₀, d) of each link-block reflector.
    refl: Vec<[f64; 2]>,
    /// 1 / R_kk of each link column.
    inv_diag: Vec<f64>,
    /// The cone column of Aᵀ, normalised, over all 2n rows (+ 5 rows of padding).
    cone: Vec<f64>,
    /// The open-end column of Aᵀ, likewise.
    open: Vec<f64>,
    /// Right sides in the factorisation's row order (links banded, cone, open end).
    rhs: Vec<f64>,
    /// 5 zeros, then z, then U (2n) and 5 zeros of padding; then each refinement's
    /// correction.
    w: Vec<f64>,
    /// The graph index of the link in each banded column.
    edge: Vec<usize>,
    /// 1 / the norm of each row, in the factorisation's row order.
    inv_norm: Vec<f64>,
    /// R₂ and the two stage-2 reflectors: r00, r01, r11, u₀ and d of the first (its tail
    /// is C₂'s first column's, kept in `c2_tail`), u₀, d and the tail of the second.
    stage2: [f64; 8],
    /// The tail of the first stage-2 reflector.
    c2_tail: [f64; 2],
    /// G_{c,k}, the overlaps of reflector c with reflectors c + 1 … c + 4.
    overlap: Vec<[f64; 4]>,
    /// Each link reflector's u (scratch of `overlaps`, 5 zero rows of padding).
    u: Vec<[f64; REFLECTOR]>,
    /// The multipliers f_c of the link reflectors in [`StructuredWorkspace::substitute`]
    /// (5 zeros of padding).
    f: Vec<f64>,
}

impl StructuredWorkspace {
    /// w[5..5 + 2n] = Q R⁻ᵀ rhs (the minimum-norm solution for the normalised rows).
    fn substitute(&mut self, rhs: &[f64]) {
        let links = self.refl.len();
        let cols = links + 3;
        let [r00, r01, r11, u0a, da, u0b, db, ub1] = self.stage2;
        let p = REFLECTOR;
        self.w.clear();
        self.w.resize(p + cols + p, 0.0);
        let w = &mut self.w[..];
        // Rᵀ z = rhs: row k of Rᵀ is R's column k, rows k − 5 … k in band[k][0..=5].
        for (k, (&y, col)) in rhs[..links].iter().zip(&self.band).enumerate() {
            let prev: &[f64; 5] = w[k..k + 5].try_into().expect("5 entries");
            let acc = y
                - (col[0] * prev[0] + col[1] * prev[1] + col[2] * prev[2] + col[3] * prev[3])
                - col[4] * prev[4];
            w[p + k] = acc * self.inv_diag[k];
        }
        let z = &w[p..p + links];
        let s0 = rhs[links] - self.cone[..links].iter().zip(z).map(|(a, b)| a * b).sum::<f64>();
        let s1 = rhs[links + 1] - self.open[..links].iter().zip(z).map(|(a, b)| a * b).sum::<f64>();
        let z0 = s0 / r00;
        w[p + links] = z0;
        w[p + links + 1] = (s1 - r01 * z0) / r11;
        // U = Q₁ diag(I, Q₂) [z; 0]: the reflectors in reverse order.
        let tail: &mut [f64; 2] = (&mut w[p + links + 1..p + links + 3]).try_into().expect("2");
        apply(&[u0b, ub1], db, tail);
        let [t1, t2] = self.c2_tail;
        let tail: &mut [f64; 3] = (&mut w[p + links..p + links + 3]).try_into().expect("3");
        apply(&[u0a, t1, t2], da, tail);
        // The link reflectors, c = L − 1 … 0, each w ← w + f_c u_c with
        // f_c = d_c u_c · w (w as reflectors c + 1 … c + 4 left it). Written out,
        // f_c = d_c (u_c · w⁰ + Σ_k f_{c+k} G_{c,k}) with w⁰ the vector before any of them
        // and G the reflectors' overlaps (`StructuredWorkspace::overlaps`): the chain of
        // dependent operations is one multiply-add per column instead of a dot product;
        // then w⁰ + Σ f_c u_c in one pass.
        let f = &mut self.f;
        f.clear();
        f.resize(links + REFLECTOR, 0.0);
        for c in (0..links).rev() {
            let b = &self.band[c];
            let [u0, d] = self.refl[c];
            let y: &[f64; 5] = w[p + c..p + c + 5].try_into().expect("5 entries");
            let g = &self.overlap[c];
            let dot = (u0 * y[0] + b[DIAG + 1] * y[1])
                + (b[DIAG + 2] * y[2] + (b[DIAG + 3] * y[3] + b[DIAG + 4] * y[4]));
            let early = d * (dot + (g[1] * f[c + 2] + (g[2] * f[c + 3] + g[3] * f[c + 4])));
            f[c] = early + (d * g[0]) * f[c + 1];
        }
        for (c, ((b, r), &fc)) in self.band.iter().zip(&self.refl).zip(f.iter()).enumerate() {
            let y = five(w, p + c);
            y[0] += fc * r[0];
            y[1..].iter_mut().zip(&b[DIAG + 1..]).for_each(|(yi, ui)| *yi += fc * ui);
        }
    }

    /// G_{c,k} = u_c[k..] · u_{c+k}[..5 − k] for k = 1 … 4: the overlaps of reflector c with
    /// the next four (zero past the last), for [`StructuredWorkspace::substitute`].
    fn overlaps(&mut self) {
        let links = self.refl.len();
        // u_c in rows: (u₀, the tail); the padding columns are zero.
        let mut u = std::mem::take(&mut self.u);
        u.clear();
        u.extend(
            self.band
                .iter()
                .zip(&self.refl)
                .map(|(b, r)| [r[0], b[DIAG + 1], b[DIAG + 2], b[DIAG + 3], b[DIAG + 4]]),
        );
        u.resize(links + REFLECTOR, [0.0; REFLECTOR]);
        self.overlap.clear();
        self.overlap.resize(links, [0.0; 4]);
        for (c, g) in self.overlap.iter_mut().enumerate() {
            let (a, b1, b2, b3, b4) = (&u[c], &u[c + 1], &u[c + 2], &u[c + 3], &u[c + 4]);
            g[0] = (a[1] * b1[0] + a[2] * b1[1]) + (a[3] * b1[2] + a[4] * b1[3]);
            g[1] = (a[2] * b2[0] + a[3] * b2[1]) + a[4] * b2[2];
            g[2] = a[3] * b3[0] + a[4] * b3[1];
            g[3] = a[4] * b4[0];
        }
        self.u = u;
    }

    /// The residuals of U = w[5..5 + 2n]: into `rhs` the normalised ones (factorisation
    /// order); returns ‖A U − Y‖² and ‖Y‖² on the unscaled rows.
    fn residual(&mut self, sys: &BorderedSystem) -> (f64, f64) {
        let links = self.refl.len();
        let u = &self.w[REFLECTOR..REFLECTOR + links + 3];
        let (mut res2, mut y2) = (0.0, 0.0);
        for ((r, &e), &inv) in self.rhs[..links].iter_mut().zip(&self.edge).zip(&self.inv_norm) {
            let p = &sys.links[e];
            let res = p.rhs - pair_dot(p, u);
            (res2, y2) = (res2 + res * res, y2 + p.rhs * p.rhs);
            *r = res * inv;
        }
        let cone = sys.cone_rhs - sys.cone.iter().zip(u).map(|(a, b)| a * b).sum::<f64>();
        let open = sys.open_end.rhs - pair_dot(&sys.open_end, u);
        self.rhs[links] = cone * self.inv_norm[links];
        self.rhs[links + 1] = open * self.inv_norm[links + 1];
        let rhs2 = sys.cone_rhs * sys.cone_rhs + sys.open_end.rhs * sys.open_end.rhs;
        (res2 + cone * cone + open * open, y2 + rhs2)
    }
}

/// Solves the caging system for the minimum-norm U by the banded QR of the row-normalised
/// Aᵀ (module documentation). `u` gets 2n entries. Errors as [`super::solve_min_norm`]'s:
/// non-finite input, a zero row, rank deficiency (from R's diagonal), a residual check
/// that fails; and [`SolveError::NotBanded`] when a link row is not over (i, i+1) or
/// (i, i+2).
pub fn solve_structured(
    sys: &BorderedSystem,
    ws: &mut StructuredWorkspace,
    u: &mut Vec<f64>,
) -> Result<(), SolveError> {
    let n = sys.n_agents();
    let cols = 2 * n;
    let links = sys.links.len();
    let rows = links + 2;
    let pad = REFLECTOR;
    if n < 2 || links + 3 != cols {
        return Err(SolveError::NotBanded { row: 0 });
    }
    // A structural error is reported after the finite check, as the SVD path orders them.
    let fail =
        |sys: &BorderedSystem, e: SolveError| Err(if sys.all_finite() { e } else { SolveError::NonFinite });
    let tiny2 = f64::MIN_POSITIVE;
    let (mut cone2, mut finite) = (0.0, sys.cone_rhs.is_finite());
    for v in &sys.cone {
        (cone2, finite) = (cone2 + v * v, finite & v.is_finite());
    }
    if !finite {
        return Err(SolveError::NonFinite);
    }
    if cone2 <= tiny2 {
        return fail(sys, SolveError::ZeroRow { row: 0 });
    }
    // One pass over the link rows: banded order (the chain link of agent i is column 2i,
    // its brace column 2i + 1), norms, the finite check, the windows.
    ws.band.clear();
    ws.band.resize(links + pad, [0.0; WINDOW]);
    ws.rhs.clear();
    ws.rhs.resize(rows, 0.0);
    ws.inv_norm.clear();
    ws.inv_norm.resize(rows, 0.0);
    ws.edge.clear();
    ws.edge.resize(links, usize::MAX);
    for (e, p) in sys.links.iter().enumerate() {
        let (i, j) = (p.i.min(p.j), p.i.max(p.j));
        let c = match j - i {
            1 => 2 * i,
            2 => 2 * i + 1,
            _ => usize::MAX,
        };
        if j >= n || c >= links || ws.edge[c] != usize::MAX {
            return fail(sys, SolveError::NotBanded { row: 1 + e });
        }
        let (norm2, finite_row) = pair_norm2(p);
        finite &= finite_row;
        if norm2 <= tiny2 {
            return fail(sys, SolveError::ZeroRow { row: 1 + e });
        }
        let inv = 1.0 / norm2.sqrt();
        let col = &mut ws.band[c];
        // Row 2·agent + k of column c sits at window index 2·agent + k + DIAG − c.
        for (agent, coef) in [(p.i, p.coef_i), (p.j, p.coef_j)] {
            col[2 * agent + DIAG - c] += coef[0] * inv;
            col[2 * agent + 1 + DIAG - c] += coef[1] * inv;
        }
        ws.rhs[c] = p.rhs * inv;
        ws.inv_norm[c] = inv;
        ws.edge[c] = e;
    }
    let (open2, finite_open) = pair_norm2(&sys.open_end);
    if !(finite & finite_open) {
        return Err(SolveError::NonFinite);
    }
    if open2 <= tiny2 {
        return Err(SolveError::ZeroRow { row: rows - 1 });
    }
    let (cone_inv, open_inv) = (1.0 / cone2.sqrt(), 1.0 / open2.sqrt());
    ws.rhs[links] = sys.cone_rhs * cone_inv;
    ws.rhs[links + 1] = sys.open_end.rhs * open_inv;
    ws.inv_norm[links] = cone_inv;
    ws.inv_norm[links + 1] = open_inv;
    ws.cone.clear();
    ws.cone.extend(sys.cone.iter().map(|v| v * cone_inv));
    ws.cone.resize(cols + pad, 0.0);
    ws.open.clear();
    ws.open.resize(cols + pad, 0.0);
    let o = &sys.open_end;
    for (agent, coef) in [(o.i, o.coef_i), (o.j, o.coef_j)] {
        ws.open[2 * agent] += coef[0] * open_inv;
        ws.open[2 * agent + 1] += coef[1] * open_inv;
    }
    // Stage 1: Householder QR of the banded link block, the border columns carried along.
    ws.refl.clear();
    ws.refl.resize(links, [0.0; 2]);
    ws.inv_diag.clear();
    ws.inv_diag.resize(links, 0.0);
    let (mut d_min, mut d_max) = (f64::INFINITY, 0.0f64);
    for c in 0..links {
        let x: [f64; REFLECTOR] = ws.band[c][DIAG..].try_into().expect("5 entries");
        let (beta, u0, d) = house5(&x);
        ws.band[c][DIAG] = beta;
        ws.refl[c] = [u0, d];
        ws.inv_diag[c] = 1.0 / beta;
        (d_min, d_max) = (d_min.min(beta.abs()), d_max.max(beta.abs()));
        let u = [u0, x[1], x[2], x[3], x[4]];
        // Later link columns whose window holds rows c … c + 4: c + 1 … c + 5 (padded).
        let later = &mut ws.band[c + 1..c + 1 + REFLECTOR];
        for (k, col) in later.iter_mut().enumerate() {
            apply5(&u, d, five(col, DIAG - 1 - k));
        }
        apply5(&u, d, five(&mut ws.cone, c));
        apply5(&u, d, five(&mut ws.open, c));
    }
    // Stage 2: QR of the last 3 rows of the border, C₂ = Q₂ R₂.
    let c0 = [ws.cone[links], ws.cone[links + 1], ws.cone[links + 2]];
    let (r00, u0a, da) = house(&c0);
    let mut c1 = [ws.open[links], ws.open[links + 1], ws.open[links + 2]];
    apply(&[u0a, c0[1], c0[2]], da, &mut c1);
    let (r11, u0b, db) = house(&[c1[1], c1[2]]);
    let r01 = c1[0];
    // Rank test on R's diagonal.
    for d in [r00.abs(), r11.abs()] {
        (d_min, d_max) = (d_min.min(d), d_max.max(d));
    }
    if d_max.is_nan() || d_min.is_nan() {
        return Err(SolveError::NonFinite);
    }
    let cutoff = RELATIVE_CUTOFF * d_max;
    if d_min <= cutoff {
        let above = |d: f64| usize::from(d > cutoff);
        let rank = ws.band[..links].iter().map(|col| above(col[DIAG].abs())).sum::<usize>()
            + above(r00.abs())
            + above(r11.abs());
        return Err(SolveError::RankDeficient { rank, rows, sigma_ratio: d_min / d_max });
    }
    ws.stage2 = [r00, r01, r11, u0a, da, u0b, db, c1[2]];
    ws.overlaps();
    ws.c2_tail = [c0[1], c0[2]];
    // Rᵀ z = P Y by forward substitution, U = Q z (StructuredWorkspace::substitute).
    let rhs = std::mem::take(&mut ws.rhs);
    ws.substitute(&rhs);
    ws.rhs = rhs;
    let (mut res2, y2) = ws.residual(sys);
    u.clear();
    u.extend_from_slice(&ws.w[pad..pad + cols]);
    // Iterative refinement with the same factors, as the SVD path does, where the first
    // solution needs it: the residual of the normalised rows, solved again, added.
    if res2 > REFINE_ABOVE * REFINE_ABOVE * y2 {
        let r = std::mem::take(&mut ws.rhs);
        ws.substitute(&r);
        ws.rhs = r;
        u.iter_mut().zip(&ws.w[pad..]).for_each(|(ui, di)| *ui += di);
        ws.w[pad..pad + cols].copy_from_slice(u);
        res2 = ws.residual(sys).0;
    }
    // The residual on the unscaled rows (SPEC §5).
    let (residual, scale) = (res2.sqrt(), y2.sqrt());
    if residual.is_nan() || (residual > RESIDUAL_TOLERANCE * scale && residual > 1e-12) {
        return Err(SolveError::Residual { relative: residual / scale.max(f64::MIN_POSITIVE) });
    }
    if u.iter().any(|v| !v.is_finite()) {
        return Err(SolveError::NonFinite);
    }
    Ok(())
}

#[cfg(test)]
mod tests;
