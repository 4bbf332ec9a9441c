//! The minimum-norm solution of the caging system A U = Y (SPEC §5) in O(n) time and
//! memory, exact for this A (not an approximation): a banded QR of Aᵀ in two independent
//! halves, with the separator and the two border rows folded in by a small dense QR.
//!
//! # The structure
//!
//! A is (2n − 1) × 2n (SPEC §5: one cone row, 2n − 3 rigid-link rows, one open-end row).
//! Its rigid-link rows each touch two agents, i and i+1 (chain) or i and i+2 (braces),
//! so four columns of U. Ordered by their first agent, chain before brace — (1,2), (1,3),
//! (2,3), (2,4), … — the link rows form a block B whose transpose Bᵀ (2n × (2n − 3)) is
//! banded: column c = 2i (the chain link of agent i) has its non-zeros in rows 2i … 2i+3,
//! column c = 2i + 1 (the brace) in rows 2i, 2i+1, 2i+4, 2i+5; every column c lives in rows
//! c − 1 … c + 4. The cone row is dense (X is a weighted mean of every agent, SPEC §4) and
//! the open-end row couples agents 1 and n: A is banded with a border of two rows.
//!
//! # The method
//!
//! U = A⁺ Y is the minimum-norm solution (SPEC §5), and for a full-row-rank A it is
//! U = Q R⁻ᵀ Y where Aᵀ = Q R is the thin QR factorisation of Aᵀ: U = Q z with Rᵀ z = Y
//! lies in the range of Aᵀ (so it is orthogonal to the null space of A, hence minimum norm)
//! and A U = Rᵀ Qᵀ Q z = Rᵀ z = Y. The same holds for the QR of Π Aᵀ P, for any
//! permutation Π of U's entries and P of A's rows: renumbering the rows of A U = Y and the
//! unknowns does not change the minimum-norm solution, only where its entries are kept, so
//! U = Πᵀ Q z with Rᵀ z = Pᵀ Y. Aᵀ itself is factored, never A Aᵀ: the
//! normal equations square the condition number, and the SVD's cut-off of 1e-10 σ_max
//! would become 1e-20 on the pivots of A Aᵀ, below f64's resolution. Householder QR is
//! backward stable, so the computed U is the exact minimum-norm solution of a system within
//! a few ulps of A — the same guarantee the SVD gives.
//!
//! ## The split (n ≥ [`SPLIT_FROM`])
//!
//! A sequential Householder QR of the band is a chain of 2n − 3 dependent columns (each
//! reflector needs the previous one's update of its column: a sum of squares, a square
//! root, a division, a dot product), about 60 cycles each; at n = 1024 that chain alone was
//! half the step. So the link block is cut at a separator: with m = ⌊n/2⌋, the links among
//! agents 1 … m (2m − 3 of them) touch only those agents' 2m unknowns, the links among
//! agents m + 1 … n (2(n − m) − 3) only theirs, and exactly three links cross the cut:
//! (m−1, m+1), (m, m+1), (m, m+2) (1-based). Order Aᵀ's columns as [left links, right links,
//! the three separators, cone, open end] and its rows as [the left agents' unknowns, the
//! right agents' unknowns numbered from agent n backwards]. Then
//!
//! ```text
//! Π Aᵀ P = [ B_L   0    S_L  C_L ]      B_L: 2m × (2m − 3),  B_R: 2(n−m) × (2(n−m) − 3),
//!          [ 0    B_R   S_R  C_R ]      S: the separators, C: cone and open end.
//! ```
//!
//! B_L and B_R are each the band of a chain with braces (the right one read from agent n,
//! which is again one: link (j, j+δ) becomes (j', j'+δ) with j' = n − 1 − j − δ), so
//!
//! 1. Householder QR of each half, B_L = Q_L [R_L; 0] and B_R = Q_R [R_R; 0], with Q_Lᵀ
//!    applied to [S_L C_L] and Q_Rᵀ to [S_R C_R]. The two halves share no row: they are two
//!    independent dependency chains, and the loop runs them side by side, one column of
//!    each per iteration, so the CPU overlaps their latencies. In a half's local numbering
//!    the separators are the links to the two agents beyond the cut (truncated to the
//!    half's rows): they have the band's shape, are stored as three more band columns and
//!    updated by the same reflectors (only the last few touch them). The reflector of
//!    column c acts on rows c … c + 4 (below that, every later column is zero), so it has
//!    at most 5 entries and touches at most columns c … c + 5; fill-in stays above the
//!    diagonal within 5 rows. Cost O(n), storage a window of 10 rows per column.
//! 2. Each half has 2a rows and 2a − 3 pivots: 3 rows are left over in each, and on them
//!    the five remaining columns (three separators, cone, open end) form a 6 × 5 matrix M.
//!    Its dense Householder QR M = Q₂ [R₂; 0] finishes the factorisation:
//!    Π Aᵀ P = diag(Q_L, Q_R) Q₂ [[R_L, 0, S₁ᴸ, C₁ᴸ], [0, R_R, S₁ᴿ, C₁ᴿ], [0, 0, R₂], [0, 0, 0]]
//!    (Q₂ acting on the leftover rows; S₁, C₁ the rows of Q_Lᵀ S_L … above them).
//!
//! Then Rᵀ z = P Y is a forward substitution (R_Lᵀ and R_Rᵀ, banded, again two independent
//! chains side by side; then the five dense rows) and U = Πᵀ diag(Q_L, Q_R) Q₂ [z; 0]
//! applies the reflectors in reverse order, the two halves side by side, all O(n).
//!
//! From [`BLOCKS_FROM`] agents the link block is cut into eight blocks instead of two, all
//! numbered forwards, factored side by side in the eight lanes of one vector (`blocks`:
//! each left cut's separators filled in as dense columns beside the cone and the open end,
//! a 24 × 23 final stage); at n = 1024 it takes the step from ≈ 95 to ≈ 62 µs on an
//! AVX-512 machine (README, "Guidance step, eighth round").
//!
//! Below [`SPLIT_FROM`] agents the link block is one band (one "half" of all n agents, no
//! separator) and the final stage is the 3 × 2 QR of the border's leftover rows: the same
//! code with one chain, the stage 2 of the unsplit factorisation.
//!
//! # What is kept from the SVD path
//!
//! - **Row normalisation** (SPEC §5): each row of A and its right side are scaled to unit
//!   norm first, which leaves the minimum-norm solution of a full-row-rank system unchanged
//!   (SPEC §5: the cone row's norm is about 1250 against 2–14 for the others at t = 0).
//! - **The rank test**, on R's diagonal (both halves' and R₂'s): |R_kk| ≤
//!   [`RELATIVE_CUTOFF`] × max |R_kk| means rank deficiency, reported as
//!   [`SolveError::RankDeficient`] with rank = the number of diagonal entries above the
//!   cut-off and `sigma_ratio` = min |R_kk| / max |R_kk|. For the normalised A (unit
//!   columns of Aᵀ) min |R_kk| bounds σ_min from above and max |R_kk| ≤ 1 ≤ σ_max, whatever
//!   the column order, so an exactly dependent set of rows gives a diagonal entry at
//!   rounding level, as it gives the SVD a singular value at rounding level; the property
//!   tests check that both solvers reject the same systems.
//! - **The residual check** (SPEC §5): ‖A U − Y‖ ≤ [`RESIDUAL_TOLERANCE`] ‖Y‖ (plus the
//!   same tiny absolute floor) on the unscaled rows, in O(n): one streaming pass over the
//!   rows in their own order (`residual_norms`), nothing written; the normalised residuals
//!   in the factor's order are formed only when a refinement step runs. Summed in that
//!   order instead of the factor's, ‖A U − Y‖² differs by rounding only, and a verdict
//!   (refine, accept) could move only for a residual within a few ulps of its threshold.
//!
//! Every buffer lives in a [`StructuredWorkspace`] that is reused from step to step: no
//! allocation once it has grown to the formation's size.
//!
//! # How it is made fast (issue 12: ≤ 1 µs at n = 4, ≤ 100 µs at n = 1024)
//!
//! - The split above: two dependency chains instead of one in the factorisation, the
//!   forward substitution and the application of Q.
//!   Measured at n = 1024 (README, "Guidance step: how many chains"): one chain 171–176
//!   µs a step, two 164–169 µs; the two-chain loop is held by its instructions per column
//!   (the reorder window), not by the chains' latency, so more chains (a second level of
//!   separators) would not buy much more.
//! - On x86-64 the split factorisation's two halves run in the two lanes of one SSE2
//!   register (`lanes`): column c of both halves in one pass, the square roots and the
//!   divisions of both chains in one instruction each, about half the arithmetic
//!   instructions per column (the loop's limit, above). Each lane runs the scalar
//!   operations in the scalar order (packed IEEE operations are correctly rounded lane by
//!   lane; the two branches become masks), so the bits are the scalar path's: it stays the
//!   reference, the portable path (other targets), the unsplit factorisation's and the
//!   right half's two extra columns when n is odd; a property test compares both paths'
//!   U to the bit and their errors. The substitution and the back pass in two lanes were
//!   tried and not kept: their loads from two arrays into one register cost what the
//!   halved arithmetic saved (the same time in the same session).
//! - Every array is padded (5 zero rows and columns past the end, 5 in front of the
//!   solution), so every reflector is exactly 5 long and every loop has a fixed length:
//!   no bounds checks, no short tails, and the compiler unrolls them.
//! - A reflector is kept as H = I + d u uᵀ with u = x − β e₁ and d = 1 / (β u₀) (since
//!   uᵀu = −2 β u₀): u's tail is column c's own tail, left in place, and the factorisation's
//!   chain of dependent operations is one square root and one division per column.
//! - Zeros known from the structure are skipped, to the bit: a chain link's reflector has 4
//!   entries and reaches 3 later columns, a brace's has 5 and reaches 4 (`Half::factor`).
//! - The link rows' norms and the finite check are one pass before the windows
//!   (`link_norms`): on x86-64 two links at a time in the two lanes of one SSE2 register
//!   (`crate::simd::F2`; Σ v² in the scalar order, `sqrtpd`, `divpd`, so the same bits;
//!   the finite check as one accumulator of v · 0, which is 0 exactly when every v is
//!   finite). Then one pass assembles the windows.
//! - The cone and open-end columns, which every reflector updates, are one array of pairs
//!   (`Half::border`, [cone, open end] row by row): one two-lane pass per reflector
//!   (`apply5_pair`), the same operations lane by lane as two passes, so the same bits.
//! - The final dense stage has fixed bounds (3 × 2 unsplit, 6 × 5 split, const generics):
//!   the same loops, unrolled (its runtime-sized loops were a fixed cost at n = 4).
//! - The back substitution applies the reflectors through their precomputed overlaps (one
//!   multiply-add per column on the chain).
//! - Refinement ([`REFINE_ABOVE`]) runs only when the first solution's residual is above
//!   10⁻¹² ‖Y‖; the residual it computes is the check's.
//! - Independent sums share a loop instead of a pass each, every sum in its own order (so
//!   the same bits; only their chains of additions run side by side): the cone row's Σ v²
//!   in the link-norm pass, the border columns' dot products with z in the forward
//!   substitution, the cone's dot product with U in the residual check's loop over the
//!   links, the reflectors' overlaps of columns 0 … own − 5 in the two-lane
//!   factorisation's loop (`lanes::overlaps_at`, lane by lane).
//! - A link of one half gets its window built in registers and stored whole
//!   (`link_window`); `finish_back` carries rows c … c + 4 in registers instead of
//!   updating overlapping windows in place (whose stores each next column loaded back); the
//!   two-lane factorisation takes each step's five columns once as fixed-size arrays (no
//!   bounds check per entry), and β's sign is one `xorpd` after the square root.
//!   Each of these has its earlier form kept as the reference path
//!   (`StructuredWorkspace::scalar`), which the bit-equality property tests compare with.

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

/// The link rows' squared norms ([`pair_norm2`]) and 1 / their norms into `norm2` and
/// `inv` (graph order), and the cone row's Σ v² (in index order): returns whether every
/// link coefficient and right side is finite, the cone's Σ v², and whether every cone
/// coefficient is finite. On x86-64 (unless `scalar`) two links at a time in the two lanes
/// of one SSE2 register, two cone entries beside each pair ([`link_norms_lanes`], the
/// same bits); elsewhere one at a time, the cone after.
fn link_norms(
    links: &[PairRow],
    cone: &[f64],
    norm2: &mut Vec<f64>,
    inv: &mut Vec<f64>,
    scalar: bool,
) -> (bool, f64, bool) {
    // Every entry is written below before any read: resized only.
    norm2.resize(links.len(), 0.0);
    inv.resize(links.len(), 0.0);
    #[cfg(target_arch = "x86_64")]
    if !scalar {
        return link_norms_lanes(links, cone, norm2, inv);
    }
    let _ = scalar;
    let mut finite = true;
    for ((p, n2), iv) in links.iter().zip(norm2.iter_mut()).zip(inv.iter_mut()) {
        let (v, finite_row) = pair_norm2(p);
        finite &= finite_row;
        (*n2, *iv) = (v, 1.0 / v.sqrt());
    }
    let (mut cone2, mut cone_finite) = (0.0, true);
    for v in cone {
        (cone2, cone_finite) = (cone2 + v * v, cone_finite & v.is_finite());
    }
    (finite, cone2, cone_finite)
}

/// [`link_norms`] two links at a time, lane by lane: each lane's Σ v² is [`pair_norm2`]'s
/// sum in its order, its square root and reciprocal are `sqrtpd` and `divpd` (the bits of
/// `sqrt` and `1.0 / x`). The finite check is one accumulator of v · 0 over every
/// coefficient and right side: each product is ±0 for a finite v and a NaN for ±∞ or a
/// NaN, a sum of ±0 stays ±0 and a NaN stays a NaN, so the sum is 0 exactly when every
/// value is finite (the conjunction of `is_finite`, as the scalar path takes it). The
/// last link of an odd count runs the scalar code. The cone's Σ v² is the scalar sum in
/// index order, two entries per pair of links (its chain of additions, 3 cycles an entry,
/// hidden under the pairs' square roots and divisions), the rest after.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn link_norms_lanes(
    links: &[PairRow],
    cone: &[f64],
    norm2: &mut [f64],
    inv: &mut [f64],
) -> (bool, f64, bool) {
    use crate::simd::F2;
    let zero = F2::splat(0.0);
    let mut nonfinite = zero;
    let mut pairs = links.chunks_exact(2);
    let mut out = norm2.chunks_exact_mut(2).zip(inv.chunks_exact_mut(2));
    let mut cone_pairs = cone.chunks_exact(2);
    let (mut cone2, mut cone_finite) = (0.0, true);
    let mut add_cone = |v: &[f64]| {
        for &v in v {
            (cone2, cone_finite) = (cone2 + v * v, cone_finite & v.is_finite());
        }
    };
    for (pq, (n2, iv)) in (&mut pairs).zip(&mut out) {
        if let Some(v) = cone_pairs.next() {
            add_cone(v);
        }
        let (p, q) = (&pq[0], &pq[1]);
        let a = F2::new(p.coef_i[0], q.coef_i[0]);
        let b = F2::new(p.coef_i[1], q.coef_i[1]);
        let c = F2::new(p.coef_j[0], q.coef_j[0]);
        let d = F2::new(p.coef_j[1], q.coef_j[1]);
        let r = F2::new(p.rhs, q.rhs);
        let v = a * a + b * b + c * c + d * d;
        nonfinite = nonfinite + ((a * zero + b * zero) + (c * zero + d * zero) + r * zero);
        let w = v.sqrt().recip();
        [n2[0], n2[1]] = v.to_array();
        [iv[0], iv[1]] = w.to_array();
    }
    let mut finite = nonfinite.to_array() == [0.0, 0.0];
    if let [p] = pairs.remainder() {
        let (v, finite_row) = pair_norm2(p);
        finite &= finite_row;
        let last = links.len() - 1;
        (norm2[last], inv[last]) = (v, 1.0 / v.sqrt());
    }
    for v in &mut cone_pairs {
        add_cone(v);
    }
    add_cone(cone_pairs.remainder());
    (finite, cone2, cone_finite)
}

/// y ← (I + d u uᵀ) y for the link block's 5-entry reflectors, the u₀-free sums first: the
/// tail's dot product (u's tail is the column's own, known before β) is summed as a tree
/// and only u₀ y₀ waits for the square root, which shortens the factorisation's chain of
/// dependent operations (the next column's reflector waits on this one's update).
#[inline(always)]
fn apply5(u: &[f64; REFLECTOR], d: f64, y: &mut [f64; REFLECTOR]) {
    let tail = (u[1] * y[1] + u[2] * y[2]) + (u[3] * y[3] + u[4] * y[4]);
    let f = d * (u[0] * y[0] + tail);
    y.iter_mut().zip(u).for_each(|(yi, ui)| *yi += f * ui);
}

/// A vector of lanes, each the scalar computation of one chain: the two-lane
/// ([`crate::simd::F2`]) and eight-block (`blocks`) factorisations' types, with the masked
/// operations of [`house5`] (each as its scalar branch, lane by lane).
pub(super) trait Lanes:
    Copy + core::ops::Add<Output = Self> + core::ops::Sub<Output = Self> + core::ops::Mul<Output = Self>
{
    /// √ lane by lane.
    fn sqrt(self) -> Self;
    /// −self where `x` ≥ 0 (false for a NaN), self elsewhere.
    fn negated_where_nonneg(self, x: Self) -> Self;
    /// 1 / self where self ≠ 0 (true for a NaN), 0 elsewhere.
    fn recip_or_zero(self) -> Self;
}

/// [`house5`] (`FIVE`) or [`house4`] lane by lane: (β, u₀, d) of each lane's x.
#[inline(always)]
pub(super) fn house_lanes<T: Lanes, const FIVE: bool>(x: &[T; 5]) -> (T, T, T) {
    let norm2 = if FIVE {
        (x[0] * x[0] + x[1] * x[1]) + ((x[2] * x[2] + x[3] * x[3]) + x[4] * x[4])
    } else {
        (x[0] * x[0] + x[1] * x[1]) + (x[2] * x[2] + x[3] * x[3])
    };
    let beta = norm2.sqrt().negated_where_nonneg(x[0]);
    let u0 = x[0] - beta;
    (beta, u0, (beta * u0).recip_or_zero())
}

/// [`apply5`] (`FIVE`) or [`apply4`] on values in registers, lane by lane, for the lane
/// types of the two-lane (`lanes`, [`crate::simd::F2`]) and eight-block (`blocks`) paths:
/// the same operations in the same order as the scalar forms, so each lane gets their bits.
#[inline(always)]
pub(super) fn apply_lanes<T, const FIVE: bool>(u: &[T; 5], d: T, mut y: [T; 5]) -> [T; 5]
where
    T: Copy + core::ops::Add<Output = T> + core::ops::Mul<Output = T>,
{
    let tail = if FIVE {
        (u[1] * y[1] + u[2] * y[2]) + (u[3] * y[3] + u[4] * y[4])
    } else {
        (u[1] * y[1] + u[2] * y[2]) + u[3] * y[3]
    };
    let f = d * (u[0] * y[0] + tail);
    for (yi, &ui) in y.iter_mut().zip(u).take(if FIVE { 5 } else { 4 }) {
        *yi = *yi + f * ui;
    }
    y
}

/// The Householder reflector of a dense column x (x₀ the pivot, the rest the rows below
/// it that can be non-zero) in the form H = I + d u uᵀ, u = x − β e₁: returns (β, u₀, d),
/// d = 0 for a zero x. The final stages' QR (`householder_qr`, `blocks::final_qr`) and the
/// small solve's (`small.rs`).
#[inline(always)]
pub(super) fn dense_reflector(x: &[f64]) -> (f64, f64, f64) {
    let norm = x.iter().map(|v| v * v).sum::<f64>().sqrt();
    let beta = if x[0] >= 0.0 { -norm } else { norm };
    let u0 = x[0] - beta;
    let bu = beta * u0;
    (beta, u0, if bu != 0.0 { 1.0 / bu } else { 0.0 })
}

/// The Householder reflector of x (x₀ first) in the form H = I + d u uᵀ, u = x − β e₁:
/// returns (β, u₀, d) with H x = β e₁; u's tail is x's. A zero x gives d = 0 (H = I). The
/// sum of squares is a tree; no hypot: the columns are normalised (entries at most 1),
/// nothing can overflow.
#[inline(always)]
pub(super) fn house5(x: &[f64; REFLECTOR]) -> (f64, f64, f64) {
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

/// [`apply5`] for a reflector whose last entry is zero (a chain link's): the same
/// arithmetic with the zero products left out, so the same result to the bit.
#[inline(always)]
fn apply4(u: &[f64; REFLECTOR], d: f64, y: &mut [f64; REFLECTOR]) {
    let tail = (u[1] * y[1] + u[2] * y[2]) + u[3] * y[3];
    let f = d * (u[0] * y[0] + tail);
    y[..4].iter_mut().zip(u).for_each(|(yi, ui)| *yi += f * ui);
}

/// The 5 rows `start..start + 5` of the border pairs `v` as an array.
#[inline(always)]
pub(super) fn five_pairs(v: &mut [[f64; 2]], start: usize) -> &mut [[f64; 2]; REFLECTOR] {
    (&mut v[start..start + REFLECTOR]).try_into().expect("5 rows")
}

/// [`apply5`] on both border columns at once, lane by lane: the same operations in the
/// same order on each column, so the same bits as two calls (two-lane packed arithmetic).
#[inline(always)]
pub(super) fn apply5_pair(u: &[f64; REFLECTOR], d: f64, y: &mut [[f64; 2]; REFLECTOR]) {
    let m = |k: usize| [u[k] * y[k][0], u[k] * y[k][1]];
    let add = |a: [f64; 2], b: [f64; 2]| [a[0] + b[0], a[1] + b[1]];
    let tail = add(add(m(1), m(2)), add(m(3), m(4)));
    let s = add(m(0), tail);
    let f = [d * s[0], d * s[1]];
    y.iter_mut().zip(u).for_each(|(yi, &ui)| *yi = [yi[0] + f[0] * ui, yi[1] + f[1] * ui]);
}

/// [`apply4`] on both border columns at once ([`apply5_pair`]).
#[inline(always)]
pub(super) fn apply4_pair(u: &[f64; REFLECTOR], d: f64, y: &mut [[f64; 2]; REFLECTOR]) {
    let m = |k: usize| [u[k] * y[k][0], u[k] * y[k][1]];
    let add = |a: [f64; 2], b: [f64; 2]| [a[0] + b[0], a[1] + b[1]];
    let tail = add(add(m(1), m(2)), m(3));
    let s = add(m(0), tail);
    let f = [d * s[0], d * s[1]];
    y[..4].iter_mut().zip(u).for_each(|(yi, &ui)| *yi = [yi[0] + f[0] * ui, yi[1] + f[1] * ui]);
}

/// [`house5`] for an x whose last entry is zero, to the bit.
#[inline(always)]
pub(super) fn house4(x: &[f64; REFLECTOR]) -> (f64, f64, f64) {
    let norm2 = (x[0] * x[0] + x[1] * x[1]) + (x[2] * x[2] + x[3] * x[3]);
    let norm = norm2.sqrt();
    let beta = if x[0] >= 0.0 { -norm } else { norm };
    let u0 = x[0] - beta;
    let bu = beta * u0;
    (beta, u0, if bu != 0.0 { 1.0 / bu } else { 0.0 })
}

/// Formations of at least this many agents are factored in two halves (module
/// documentation, "The split"); below it the link block is one chain.
pub const SPLIT_FROM: usize = 16;

/// Rows left below a half's factor: a agents give 2a rows and 2a − 3 pivots.
const LEFTOVER: usize = 3;
/// Separator links of the split: (m−1, m+1), (m, m+1), (m, m+2) in 1-based agents.
const SEPARATORS: usize = 3;
/// The final dense stage's largest size: 3 rows per half; the separators and the border.
const FINAL_ROWS: usize = 2 * LEFTOVER;
const FINAL_COLS: usize = SEPARATORS + 2;

/// One half of the link block (or all of it when unsplit): the chain-with-braces of its
/// a agents in local order (the right half numbered from agent n backwards), its own
/// 2a − 3 links factored here, the separators' and the border's parts carried along.
#[derive(Debug, Clone, Default)]
struct Half {
    /// a, this half's agents.
    agents: usize,
    /// 2a − 3, the link columns factored in this half.
    own: usize,
    /// The half's columns as windows of rows c − 5 … c + 4: its own links, then (split) the
    /// separators' parts, then 5 zero columns of padding; after the factorisation, R above
    /// and on the diagonal and the reflectors' tails below it.
    band: Vec<[f64; WINDOW]>,
    /// (u₀, d) of each reflector.
    refl: Vec<[f64; 2]>,
    /// 1 / R_kk of each own column.
    inv_diag: Vec<f64>,
    /// The border columns of Aᵀ, normalised, as pairs row by row: [cone, open end], over
    /// the half's 2a rows (+ 5 rows of padding). Kept side by side, both are updated by
    /// one pass of each reflector, lane by lane (the same arithmetic as two passes).
    border: Vec<[f64; 2]>,
    /// G_{c,k}, the overlaps of reflector c with reflectors c + 1 … c + 4.
    overlap: Vec<[f64; 4]>,
    /// The multipliers f_c of the reflectors in `back` (5 zeros of padding).
    f: Vec<f64>,
    /// 5 zeros, then z (own pivots) and the 3 leftover rows, which `back` turns into the
    /// half's part of U (2a), then 5 zeros.
    w: Vec<f64>,
    /// Smallest and largest |R_kk| of the own columns.
    d_min: f64,
    d_max: f64,
}

impl Half {
    fn reset(&mut self, agents: usize, separators: usize) {
        let own = 2 * agents - 3;
        self.agents = agents;
        self.own = own;
        // Every own and separator column is written whole by the assembly (each holds one
        // link); only the padding needs clearing.
        self.band.resize(own + separators + REFLECTOR, [0.0; WINDOW]);
        self.band[own + separators..].fill([0.0; WINDOW]);
        // Written whole by the factorisation (every own column) before any read: resized
        // only, no clearing (a memset per array per step at n = 1024).
        self.refl.resize(own, [0.0; 2]);
        self.inv_diag.resize(own, 0.0);
        // Written whole by `overlaps` (and the two-lane factorisation) before any read.
        self.overlap.resize(own, [0.0; 4]);
        // The border's 2a rows are written whole by the assembly (the cone's value, the open
        // end's zero, then its two agents' entries); its padding is cleared.
        self.border.resize(2 * agents + REFLECTOR, [0.0; 2]);
        self.border[2 * agents..].fill([0.0; 2]);
        (self.d_min, self.d_max) = (f64::INFINITY, 0.0);
    }

    /// Householder step of own column c, in three parts (so that the loop can put the two
    /// halves' square roots and divisions next to each other: the CPU's reorder window
    /// holds both chains only if their dependent operations are close in program order).
    /// [`Half::reflect`] makes column c's reflector from `x`, its rows c … c + 4 as the
    /// previous step left them; [`Half::next`] applies it to column c + 1 and returns that
    /// column's rows c + 1 … c + 5, the next `x` (passed in registers: stored and loaded
    /// back at a one-row shift they would make a store-forwarding stall on the chain);
    /// [`Half::rest`] applies it to the other columns that hold non-zeros in its rows and
    /// to the border. The band's pattern decides which (zeros skipped, so the same result
    /// to the bit as the full 5 × 5 update): a chain link (even c = 2i, rows 2i … 2i+3
    /// before its step; row 2i + 4 is first filled by the brace after it) has a 4-entry
    /// reflector, and of the columns c + 1 … c + 5 only c + 1 … c + 3 have non-zeros in its
    /// rows; a brace (odd c) has 5 entries and reaches c + 1 … c + 4 (column c + 5 starts
    /// below row c + 4).
    #[inline(always)]
    fn reflect(&mut self, c: usize, x: [f64; REFLECTOR]) -> ([f64; REFLECTOR], f64) {
        let (beta, u0, d) = if c.is_multiple_of(2) { house4(&x) } else { house5(&x) };
        self.band[c][DIAG] = beta;
        self.refl[c] = [u0, d];
        // 1 / β = u₀ d (d = 1 / (β u₀)): no second division on the divider, which the
        // square roots and the other division keep busy.
        self.inv_diag[c] = u0 * d;
        (self.d_min, self.d_max) = (self.d_min.min(beta.abs()), self.d_max.max(beta.abs()));
        ([u0, x[1], x[2], x[3], x[4]], d)
    }

    /// Reflector c on column c + 1; returns its rows c + 1 … c + 5 ([`Half::reflect`]).
    #[inline(always)]
    fn next(&mut self, c: usize, u: &[f64; REFLECTOR], d: f64) -> [f64; REFLECTOR] {
        let col = &mut self.band[c + 1];
        let y = five(col, DIAG - 1);
        if c.is_multiple_of(2) {
            apply4(u, d, y)
        } else {
            apply5(u, d, y)
        }
        [y[1], y[2], y[3], y[4], col[DIAG + 4]]
    }

    /// Reflector c on columns c + 2 … c + 3 (chain) or c + 4 (brace) and the border
    /// ([`Half::reflect`]).
    #[inline(always)]
    fn rest(&mut self, c: usize, u: &[f64; REFLECTOR], d: f64) {
        let later = &mut self.band[c + 2..c + REFLECTOR];
        if c.is_multiple_of(2) {
            for (k, col) in later[..2].iter_mut().enumerate() {
                apply4(u, d, five(col, DIAG - 2 - k));
            }
            apply4_pair(u, d, five_pairs(&mut self.border, c));
        } else {
            for (k, col) in later[..3].iter_mut().enumerate() {
                apply5(u, d, five(col, DIAG - 2 - k));
            }
            apply5_pair(u, d, five_pairs(&mut self.border, c));
        }
    }

    /// The whole step of column c ([`Half::reflect`]).
    #[inline(always)]
    fn factor(&mut self, c: usize, x: [f64; REFLECTOR]) -> [f64; REFLECTOR] {
        let (u, d) = self.reflect(c, x);
        let next = self.next(c, &u, d);
        self.rest(c, &u, d);
        next
    }

    /// Column 0's rows 0 … 4, the first `x` of [`Half::factor`].
    fn first(&self) -> [f64; REFLECTOR] {
        self.band[0][DIAG..].try_into().expect("5 entries")
    }

    /// Row k of Rᵀ z = rhs (the own columns): R's column k, rows k − 5 … k, is band[k][0..=5].
    /// `prev` is z's entries k − 5 … k − 1, carried in registers (as [`Half::factor`]'s
    /// column); returns entries k − 4 … k.
    #[inline(always)]
    fn forward(&mut self, k: usize, y: f64, prev: [f64; 5]) -> [f64; 5] {
        let col = &self.band[k];
        let acc = y
            - (col[0] * prev[0] + col[1] * prev[1] + col[2] * prev[2] + col[3] * prev[3])
            - col[4] * prev[4];
        let z = acc * self.inv_diag[k];
        self.w[REFLECTOR + k] = z;
        [prev[1], prev[2], prev[3], prev[4], z]
    }

    /// R's column `c` (a separator's) times z over the own rows: window entries 0 … `top`
    /// (rows c − 5 … c − 5 + top − 1, all below `own`).
    fn column_dot(&self, c: usize, top: usize) -> f64 {
        self.band[c][..top].iter().zip(&self.w[c..c + top]).map(|(a, b)| a * b).sum()
    }

    /// The border columns (cone, open end) times z over the own rows, both in one pass,
    /// each summed in order from −0.0 as `Iterator::sum` does (the same bits).
    fn border_dot(&self) -> [f64; 2] {
        let mut s = [-0.0f64; 2];
        for (b, &z) in self.border[..self.own].iter().zip(&self.w[REFLECTOR..REFLECTOR + self.own]) {
            s = [s[0] + b[0] * z, s[1] + b[1] * z];
        }
        s
    }

    /// Reflector c applied in `back`'s order. f_c = d_c u_c · w, with w as reflectors
    /// c + 1 … c + 4 left it; written out, f_c = d_c (u_c · w⁰ + Σ_k f_{c+k} G_{c,k}) with w⁰
    /// the vector before any of them and G the overlaps (`overlaps`): the chain of
    /// dependent operations is one multiply-add per column instead of a dot product.
    /// `fs` is f_{c+1} … f_{c+4}, carried in registers; returns f_c … f_{c+3}.
    #[inline(always)]
    fn back(&mut self, c: usize, fs: [f64; 4]) -> [f64; 4] {
        let b = &self.band[c];
        let [u0, d] = self.refl[c];
        let y: &[f64; 5] = self.w[REFLECTOR + c..REFLECTOR + c + 5].try_into().expect("5 entries");
        let g = &self.overlap[c];
        let dot = (u0 * y[0] + b[DIAG + 1] * y[1])
            + (b[DIAG + 2] * y[2] + (b[DIAG + 3] * y[3] + b[DIAG + 4] * y[4]));
        let early = d * (dot + (g[1] * fs[1] + (g[2] * fs[2] + g[3] * fs[3])));
        let fc = early + (d * g[0]) * fs[0];
        self.f[c] = fc;
        [fc, fs[0], fs[1], fs[2]]
    }

    /// [`Half::finish_back`], or its reference [`Half::finish_back_in_place`] if `reference`.
    #[inline(always)]
    fn finish_back_of(&mut self, reference: bool) {
        if reference { self.finish_back_in_place() } else { self.finish_back() }
    }

    /// Sizes the multipliers of `back` (each written by `back` before `finish_back` reads it).
    fn start_back(&mut self) {
        self.f.resize(self.own + REFLECTOR, 0.0);
    }

    /// w⁰ + Σ f_c u_c in one pass, after `back` has run for every own column. Rows c … c + 4
    /// of w are carried in registers from column to column (row c is final after column c,
    /// which the later columns do not reach; row c + 5 is loaded untouched): each row gets
    /// the same additions in the same order (c ascending) as in place, so the same bits,
    /// without the store-to-load chain through memory of updating overlapping windows in
    /// place (the reference: [`Half::finish_back_in_place`]).
    fn finish_back(&mut self) {
        let own = self.own;
        let (band, refl, f) = (&self.band[..own], &self.refl[..own], &self.f[..own]);
        let w = &mut self.w[REFLECTOR..REFLECTOR + own + REFLECTOR];
        let mut y: [f64; REFLECTOR] = w[..REFLECTOR].try_into().expect("5 entries");
        for (c, ((b, r), &fc)) in band.iter().zip(refl).zip(f).enumerate() {
            y[0] += fc * r[0];
            y[1..].iter_mut().zip(&b[DIAG + 1..]).for_each(|(yi, ui)| *yi += fc * ui);
            w[c] = y[0];
            y = [y[1], y[2], y[3], y[4], w[c + REFLECTOR]];
        }
        w[own..own + REFLECTOR - 1].copy_from_slice(&y[..REFLECTOR - 1]);
    }

    /// [`Half::finish_back`] updating w in place, window by window: the reference path
    /// (`StructuredWorkspace::scalar`), for the tests that compare the two to the bit.
    fn finish_back_in_place(&mut self) {
        let w = &mut self.w[..];
        for (c, ((b, r), &fc)) in self.band.iter().zip(&self.refl).zip(self.f.iter()).enumerate() {
            let y = five(w, REFLECTOR + c);
            y[0] += fc * r[0];
            y[1..].iter_mut().zip(&b[DIAG + 1..]).for_each(|(yi, ui)| *yi += fc * ui);
        }
    }

    /// G_{c,k} = u_c[k..] · u_{c+k}[..5 − k] for k = 1 … 4: the overlaps of reflector c with
    /// the next four (zero past the last), for `back`.
    /// Columns `first` … own − 1 only: the two-lane factorisation computes the ones before
    /// (`lanes::overlaps_at`, the same bits).
    fn overlaps(&mut self, first: usize) {
        let own = self.own;
        // u_c = (u₀, the tail) read in place (no copy of the reflectors); past the last own
        // column, zero.
        let (band, refl) = (&self.band, &self.refl);
        let u = |c: usize| -> [f64; REFLECTOR] {
            if c < own {
                let b = &band[c];
                [refl[c][0], b[DIAG + 1], b[DIAG + 2], b[DIAG + 3], b[DIAG + 4]]
            } else {
                [0.0; REFLECTOR]
            }
        };
        let g = |a: &[f64; REFLECTOR],
                 b1: &[f64; REFLECTOR],
                 b2: &[f64; REFLECTOR],
                 b3: &[f64; REFLECTOR],
                 b4: &[f64; REFLECTOR]| {
            [
                (a[1] * b1[0] + a[2] * b1[1]) + (a[3] * b1[2] + a[4] * b1[3]),
                (a[2] * b2[0] + a[3] * b2[1]) + a[4] * b2[2],
                a[3] * b3[0] + a[4] * b3[1],
                a[4] * b4[0],
            ]
        };
        self.overlap.resize(own, [0.0; 4]);
        // u_c … u_{c+4} carried along, one new one read per column.
        let mut w = [u(first), u(first + 1), u(first + 2), u(first + 3), u(first + 4)];
        for (c, o) in self.overlap.iter_mut().enumerate().skip(first) {
            *o = g(&w[0], &w[1], &w[2], &w[3], &w[4]);
            w = [w[1], w[2], w[3], w[4], u(c + 5)];
        }
    }
}

/// Stage 1 of the split factorisation for the left half's own columns of both halves
/// (the right one may have two more, left to the caller); returns the right half's next
/// `x`. On x86-64 the two halves run in the two lanes of one SSE2 register (`lanes`, the
/// same bits), unless `scalar`; elsewhere, and when `scalar`, the scalar path: the two
/// chains interleaved column by column.
fn factor_halves(left: &mut Half, right: &mut Half, scalar: bool) -> ([f64; REFLECTOR], usize) {
    #[cfg(target_arch = "x86_64")]
    if !scalar {
        return (lanes::factor_halves(left, right), left.own - 4);
    }
    let _ = scalar;
    let (mut xl, mut xr) = (left.first(), right.first());
    for c in 0..left.own {
        let (ul, dl) = left.reflect(c, xl);
        let (ur, dr) = right.reflect(c, xr);
        xl = left.next(c, &ul, dl);
        xr = right.next(c, &ur, dr);
        left.rest(c, &ul, dl);
        right.rest(c, &ur, dr);
    }
    (xr, 0)
}

/// Dense Householder QR of the first `ROWS` rows of the first `COLS` columns of `fin`
/// (column by column, of storage R × C), the reflectors' (u₀, d) into `refl`, R on and
/// above the diagonal and the reflectors' tails below: the final stage of the halves (3 × 2,
/// 6 × 5; the eight blocks' 24 × 23 is banded and has its own, `blocks::final_qr`). Returns
/// the smallest and largest |R_kk|.
#[inline(always)]
pub(super) fn householder_qr<const ROWS: usize, const COLS: usize, const R: usize, const C: usize>(
    fin: &mut [[f64; R]; C],
    fin_refl: &mut [[f64; 2]; C],
) -> (f64, f64) {
    let (rows, cols) = (ROWS, COLS);
    let (mut d_min, mut d_max) = (f64::INFINITY, 0.0f64);
    for j in 0..cols {
        let (beta, u0, d) = dense_reflector(&fin[j][j..rows]);
        fin_refl[j] = [u0, d];
        fin[j][j] = beta;
        (d_min, d_max) = (d_min.min(beta.abs()), d_max.max(beta.abs()));
        let (done, later) = fin.split_at_mut(j + 1);
        let tail = &done[j][j + 1..rows];
        for y in later[..cols - j - 1].iter_mut() {
            let f = d * (u0 * y[j] + tail.iter().zip(&y[j + 1..rows]).map(|(a, b)| a * b).sum::<f64>());
            y[j] += f * u0;
            y[j + 1..rows].iter_mut().zip(tail).for_each(|(yi, ui)| *yi += f * ui);
        }
    }
    (d_min, d_max)
}

/// The final stage of [`StructuredWorkspace::substitute`] for a final stage of `ROWS` ×
/// `COLS` (3 × 2 unsplit, 6 × 5 split; fixed bounds, unrolled): its rows of Rᵀ z = rhs,
/// then its reflectors on [z; 0]; returns the halves' leftover rows (left's, then right's).
#[inline(always)]
fn final_stage<const ROWS: usize, const COLS: usize>(
    fin: &[[f64; FINAL_ROWS]; FINAL_COLS],
    fin_refl: &[[f64; 2]; FINAL_COLS],
    rhs: &[f64],
    left: &Half,
    right: &Half,
    split: bool,
    borders: [[f64; 2]; 2],
) -> [f64; FINAL_ROWS] {
    // The final stage's rows of Rᵀ: each column's R entries in the halves' own rows,
    // then R₂ᵀ, lower triangular.
    let (rows, cols) = (ROWS, COLS);
    let own_l = left.own;
    let first = rhs.len() - cols;
    let seps = cols - 2;
    let mut z = [0.0; FINAL_ROWS];
    let [border_l, border_r] = borders;
    for j in 0..cols {
        let mut s = rhs[first + j];
        if j < seps {
            s -= left.column_dot(own_l + j, DIAG - j) + right.column_dot(right.own + 2 - j, DIAG - 2 + j);
        } else {
            let b = j - seps;
            s -= border_l[b] + if split { border_r[b] } else { 0.0 };
        }
        s -= (0..j).map(|i| fin[j][i] * z[i]).sum::<f64>();
        z[j] = s / fin[j][j];
    }
    // The final stage's reflectors in reverse order, on [z; 0].
    for j in (0..cols).rev() {
        let [u0, d] = fin_refl[j];
        let tail = &fin[j][j + 1..rows];
        let f = d * (u0 * z[j] + tail.iter().zip(&z[j + 1..rows]).map(|(a, b)| a * b).sum::<f64>());
        z[j] += f * u0;
        z[j + 1..rows].iter_mut().zip(tail).for_each(|(zi, ui)| *zi += f * ui);
    }
    z
}

/// The window of a link column (rows c − 5 … c + 4) of one half, for the link between
/// local agents a and a + δ (δ = `delta`, 1 or 2; c = 2a + δ − 1) with coefficients `lo`
/// (agent a) and `hi` (agent a + δ), scaled by `inv`: row 2a + k at window index 2a + k +
/// [`DIAG`] − c, zeros elsewhere. The values the general assembly loop of
/// [`solve_structured`] stores one by one into a cleared window (the reference path).
#[inline(always)]
fn link_window(delta: usize, lo: [f64; 2], hi: [f64; 2], inv: f64) -> [f64; WINDOW] {
    let (a0, a1, b0, b1) = (lo[0] * inv, lo[1] * inv, hi[0] * inv, hi[1] * inv);
    if delta == 1 {
        // c = 2a: rows 2a … 2a + 3 at DIAG … DIAG + 3.
        [0.0, 0.0, 0.0, 0.0, 0.0, a0, a1, b0, b1, 0.0]
    } else {
        // c = 2a + 1: rows 2a, 2a + 1 at DIAG − 1, DIAG; rows 2a + 4, 2a + 5 at DIAG + 3, DIAG + 4.
        [0.0, 0.0, 0.0, 0.0, a0, a1, 0.0, 0.0, b0, b1]
    }
}

/// The local row of the right half that holds global unknown `g` (and back: the map is its
/// own inverse): agent j is local agent n − 1 − j, its (u_α, u_V) order kept.
#[inline(always)]
fn mirrored(n: usize, g: usize) -> usize {
    2 * n - 1 - (g ^ 1)
}

/// The buffers of [`solve_structured`], reused from step to step.
#[derive(Debug, Clone, Default)]
pub struct StructuredWorkspace {
    /// The left half (agents 1 … m; all of them when unsplit) and the right one
    /// (agents n … m + 1, numbered from agent n).
    halves: [Half; 2],
    /// Whether this solve is split.
    split: bool,
    /// Right sides in the factorisation's order of A's rows ("slots"): the left half's own
    /// links, the right half's, the separators, the cone, the open end.
    rhs: Vec<f64>,
    /// 1 / the norm of each row, in slot order.
    inv_norm: Vec<f64>,
    /// The graph index of the link in each slot.
    edge: Vec<usize>,
    /// The final dense stage, column by column (separators, cone, open end) over the
    /// halves' leftover rows; after its QR, R₂ on and above the diagonal and the reflectors'
    /// tails below.
    fin: [[f64; FINAL_ROWS]; FINAL_COLS],
    /// (u₀, d) of the final stage's reflectors.
    fin_refl: [[f64; 2]; FINAL_COLS],
    /// A refinement's correction, 2n.
    corr: Vec<f64>,
    /// Σ v² of each link row, in graph order.
    link_norm2: Vec<f64>,
    /// 1 / the norm of each link row, in graph order.
    link_inv: Vec<f64>,
    /// The buffers of [`solve_banded`] (the released graph's solve).
    banded: BandedWorkspace,
    /// Take the reference path where a faster one exists (the scalar path where the
    /// two-lane one exists, `lanes`; the in-place `finish_back`, the separate residual
    /// loops): for the tests that compare the two to the bit. Implies `halves`.
    scalar: bool,
    /// The buffers of the eight-block solve (`blocks`, n ≥ [`BLOCKS_FROM`]).
    blocks: blocks::Blocks,
    /// Solve with the two halves at every size (tests: the halves' own checks above
    /// [`BLOCKS_FROM`], and the blocks compared with them).
    halves_only: bool,
}

impl StructuredWorkspace {
    /// Dense Householder QR of the final stage; returns its smallest and largest |R_kk|.
    fn factor_final(&mut self) -> (f64, f64) {
        if self.split {
            self.factor_final_of::<FINAL_ROWS, FINAL_COLS>()
        } else {
            self.factor_final_of::<LEFTOVER, 2>()
        }
    }

    /// [`StructuredWorkspace::factor_final`] for a final stage of `ROWS` × `COLS` (3 × 2
    /// unsplit, 6 × 5 split): [`householder_qr`] with fixed bounds, which the compiler unrolls.
    #[inline(always)]
    fn factor_final_of<const ROWS: usize, const COLS: usize>(&mut self) -> (f64, f64) {
        householder_qr::<ROWS, COLS, FINAL_ROWS, FINAL_COLS>(&mut self.fin, &mut self.fin_refl)
    }

    /// The halves' w = Q R⁻ᵀ rhs (the minimum-norm solution for the normalised rows, in the
    /// halves' local rows; `gather` puts it in U's order).
    fn substitute(&mut self, rhs: &[f64]) {
        let p = REFLECTOR;
        let halves = if self.split { 2 } else { 1 };
        for h in &mut self.halves[..halves] {
            // Rows p … p + 2a are all written below (z by the forward substitution, the
            // leftover rows from the final stage); only the padding is cleared.
            let rows = 2 * h.agents;
            h.w.resize(p + rows + p, 0.0);
            h.w[..p].fill(0.0);
            h.w[p + rows..].fill(0.0);
        }
        let [left, right] = &mut self.halves;
        let own_l = left.own;
        // Rᵀ z = rhs on each half's own columns: two independent chains, interleaved. The
        // border columns' dot products with z over the own rows (`Half::border_dot`) ride
        // along: each half's two sums in row order from −0.0, z_k as it is made, so the
        // same bits as the separate pass (which the reference path takes).
        let add = |s: [f64; 2], b: [f64; 2], z: f64| [s[0] + b[0] * z, s[1] + b[1] * z];
        let (mut sl, mut sr) = ([-0.0f64; 2], [-0.0f64; 2]);
        if self.split {
            let own_r = right.own;
            let (rhs_l, rhs_r) = (&rhs[..own_l], &rhs[own_l..own_l + own_r]);
            let (mut zl, mut zr) = ([0.0; 5], [0.0; 5]);
            for (k, (&yl, &yr)) in rhs_l.iter().zip(rhs_r).enumerate() {
                zl = left.forward(k, yl, zl);
                zr = right.forward(k, yr, zr);
                sl = add(sl, left.border[k], zl[4]);
                sr = add(sr, right.border[k], zr[4]);
            }
            for (k, &yr) in rhs_r.iter().enumerate().skip(own_l) {
                zr = right.forward(k, yr, zr);
                sr = add(sr, right.border[k], zr[4]);
            }
        } else {
            let mut z = [0.0; 5];
            for (k, &y) in rhs[..own_l].iter().enumerate() {
                z = left.forward(k, y, z);
                sl = add(sl, left.border[k], z[4]);
            }
        }
        let borders = if self.scalar {
            [left.border_dot(), if self.split { right.border_dot() } else { [0.0; 2] }]
        } else {
            [sl, if self.split { sr } else { [0.0; 2] }]
        };
        let z = if self.split {
            final_stage::<FINAL_ROWS, FINAL_COLS>(&self.fin, &self.fin_refl, rhs, left, right, true, borders)
        } else {
            final_stage::<LEFTOVER, 2>(&self.fin, &self.fin_refl, rhs, left, right, false, borders)
        };
        left.w[p + own_l..p + own_l + LEFTOVER].copy_from_slice(&z[..LEFTOVER]);
        // Then each half's reflectors in reverse order: interleaved too.
        left.start_back();
        if self.split {
            let own_r = right.own;
            right.w[p + own_r..p + own_r + LEFTOVER].copy_from_slice(&z[LEFTOVER..2 * LEFTOVER]);
            right.start_back();
            let (mut fl, mut fr) = ([0.0; 4], [0.0; 4]);
            for c in (own_l..own_r).rev() {
                fr = right.back(c, fr);
            }
            for c in (0..own_l).rev() {
                fl = left.back(c, fl);
                fr = right.back(c, fr);
            }
            right.finish_back_of(self.scalar);
        } else {
            let mut f = [0.0; 4];
            for c in (0..own_l).rev() {
                f = left.back(c, f);
            }
        }
        left.finish_back_of(self.scalar);
    }

    /// The halves' solution in U's order, into `out` (2n).
    fn gather(&self, n: usize, out: &mut Vec<f64>) {
        let p = REFLECTOR;
        let left = &self.halves[0];
        out.clear();
        out.extend_from_slice(&left.w[p..p + 2 * left.agents]);
        if self.split {
            let right = &self.halves[1];
            out.resize(2 * n, 0.0);
            for (r, &v) in right.w[p..p + 2 * right.agents].iter().enumerate() {
                out[mirrored(n, r)] = v;
            }
        }
    }

    /// The residuals of U: into `rhs` the normalised ones (slot order); returns
    /// ‖A U − Y‖² and ‖Y‖² on the unscaled rows.
    fn residual(&mut self, sys: &BorderedSystem, u: &[f64]) -> (f64, f64) {
        bordered_residual(sys, u, &self.edge, &self.inv_norm, &mut self.rhs)
    }
}

/// The residuals of U for the link rows `edge` (indices into `sys.links`, in the order of
/// the factor's rows) followed by the cone and the open end: into `rhs` each scaled by its
/// `inv_norm` (the row normalisation); returns ‖A U − Y‖² and ‖Y‖² on the unscaled rows.
/// The refinement step of both structured solves (this one and `banded`'s).
pub(super) fn bordered_residual(
    sys: &BorderedSystem,
    u: &[f64],
    edge: &[usize],
    inv_norm: &[f64],
    rhs: &mut [f64],
) -> (f64, f64) {
    let m = edge.len();
    let (mut res2, mut y2) = (0.0, 0.0);
    for ((r, &e), &inv) in rhs[..m].iter_mut().zip(edge).zip(inv_norm) {
        let p = &sys.links[e];
        let res = p.rhs - pair_dot(p, u);
        (res2, y2) = (res2 + res * res, y2 + p.rhs * p.rhs);
        *r = res * inv;
    }
    let cone = sys.cone_rhs - sys.cone.iter().zip(u).map(|(a, b)| a * b).sum::<f64>();
    let open = sys.open_end.rhs - pair_dot(&sys.open_end, u);
    rhs[m] = cone * inv_norm[m];
    rhs[m + 1] = open * inv_norm[m + 1];
    let rhs2 = sys.cone_rhs * sys.cone_rhs + sys.open_end.rhs * sys.open_end.rhs;
    (res2 + cone * cone + open * open, y2 + rhs2)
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
    if n < 2 || links + 3 != cols {
        return Err(SolveError::NotBanded { row: 0 });
    }
    // A structural error is reported after the finite check, as the SVD path orders them.
    let fail =
        |sys: &BorderedSystem, e: SolveError| Err(if sys.all_finite() { e } else { SolveError::NonFinite });
    let tiny2 = f64::MIN_POSITIVE;
    // The link rows' squared norms and 1 / their norms in a pass of their own, two links
    // at a time on x86-64 (`link_norms`), the cone's Σ v² and finite check in it: in the
    // assembly loop below, a square root and a division per link on the way to its
    // window's stores held that loop up. (The compiler did not vectorise the earlier
    // separate loop: scalar `sqrtsd` and `divsd`.)
    let (links_finite, cone2, cone_finite) =
        link_norms(&sys.links, &sys.cone, &mut ws.link_norm2, &mut ws.link_inv, ws.scalar);
    let mut finite = sys.cone_rhs.is_finite() & cone_finite;
    if !finite {
        return Err(SolveError::NonFinite);
    }
    if cone2 <= tiny2 {
        return fail(sys, SolveError::ZeroRow { row: 0 });
    }
    // From `BLOCKS_FROM` agents, eight blocks side by side (`blocks`).
    if n >= BLOCKS_FROM && !ws.scalar && !ws.halves_only {
        return blocks::solve(sys, &mut ws.blocks, &ws.link_norm2, &ws.link_inv, links_finite, cone2, u);
    }
    // The split: agents 0 … m − 1 on the left, m … n − 1 on the right (numbered from n − 1).
    let split = n >= SPLIT_FROM;
    ws.split = split;
    let m = if split { n / 2 } else { n };
    let seps = if split { SEPARATORS } else { 0 };
    ws.halves[0].reset(m, seps);
    if split {
        ws.halves[1].reset(n - m, seps);
    }
    let own_l = ws.halves[0].own;
    let own_r = if split { ws.halves[1].own } else { 0 };
    // Every slot of `rhs` and `inv_norm` is written below before any read (a link's slot
    // once, as `edge` checks, then the cone's and the open end's): resized only.
    ws.rhs.resize(rows, 0.0);
    ws.inv_norm.resize(rows, 0.0);
    ws.edge.clear();
    ws.edge.resize(links, usize::MAX);
    finite &= links_finite;
    // One pass over the link rows: norms, the finite check, the windows. Link (i, j),
    // i < j = i + δ, is column 2i + δ − 1 of the left half if i < m (with agent i's
    // coefficients, and j's if j < m too), and column 2j' + δ − 1 of the right half, j' =
    // n − 1 − j, if j ≥ m; a link with both parts is a separator.
    let reference = ws.scalar;
    let [left, right] = &mut ws.halves;
    for (e, p) in sys.links.iter().enumerate() {
        let (i, j) = (p.i.min(p.j), p.i.max(p.j));
        let delta = j - i;
        if j >= n || !(delta == 1 || delta == 2) {
            return fail(sys, SolveError::NotBanded { row: 1 + e });
        }
        if ws.link_norm2[e] <= tiny2 {
            return fail(sys, SolveError::ZeroRow { row: 1 + e });
        }
        let inv = ws.link_inv[e];
        let slot = if !reference && (j < m || i >= m) {
            // A link of one half (every link but the separators): its window built in
            // registers and stored whole, the same values as the general path below
            // writes (`link_window`).
            let (ci, cj) = if p.i < p.j { (p.coef_i, p.coef_j) } else { (p.coef_j, p.coef_i) };
            if j < m {
                let c = 2 * i + delta - 1;
                left.band[c] = link_window(delta, ci, cj, inv);
                c
            } else {
                let c = 2 * (n - 1 - j) + delta - 1;
                right.band[c] = link_window(delta, cj, ci, inv);
                own_l + c
            }
        } else {
            let (mut c_left, mut c_right) = (usize::MAX, usize::MAX);
            if i < m {
                let c = 2 * i + delta - 1;
                // Cleared and written in place (a window built aside and copied would be read
                // back by wide loads from narrow stores: a store-forwarding stall per link).
                let col = &mut left.band[c];
                *col = [0.0; WINDOW];
                // Row 2·agent + k of column c sits at window index 2·agent + k + DIAG − c.
                for (agent, coef) in [(p.i, p.coef_i), (p.j, p.coef_j)] {
                    if agent < m {
                        col[2 * agent + DIAG - c] = coef[0] * inv;
                        col[2 * agent + 1 + DIAG - c] = coef[1] * inv;
                    }
                }
                c_left = c;
            }
            if j >= m {
                let c = 2 * (n - 1 - j) + delta - 1;
                let col = &mut right.band[c];
                *col = [0.0; WINDOW];
                for (agent, coef) in [(p.i, p.coef_i), (p.j, p.coef_j)] {
                    if agent >= m {
                        let r = mirrored(n, 2 * agent);
                        col[r + DIAG - c] = coef[0] * inv;
                        col[r + 1 + DIAG - c] = coef[1] * inv;
                    }
                }
                c_right = c;
            }
            match (c_left != usize::MAX, c_right != usize::MAX) {
                (true, true) => own_l + own_r + (c_left - own_l),
                (true, false) => c_left,
                _ => own_l + c_right,
            }
        };
        if ws.edge[slot] != usize::MAX {
            return fail(sys, SolveError::NotBanded { row: 1 + e });
        }
        ws.rhs[slot] = p.rhs * inv;
        ws.inv_norm[slot] = inv;
        ws.edge[slot] = e;
    }
    let (cone_inv, open_inv) = border_scales(sys, finite, cone2)?;
    ws.rhs[links] = sys.cone_rhs * cone_inv;
    ws.rhs[links + 1] = sys.open_end.rhs * open_inv;
    ws.inv_norm[links] = cone_inv;
    ws.inv_norm[links + 1] = open_inv;
    left.border[..2 * m].iter_mut().zip(&sys.cone).for_each(|(b, v)| *b = [v * cone_inv, 0.0]);
    if split {
        for (r, b) in right.border[..2 * (n - m)].iter_mut().enumerate() {
            *b = [sys.cone[mirrored(n, r)] * cone_inv, 0.0];
        }
    }
    let o = &sys.open_end;
    for (agent, coef) in [(o.i, o.coef_i), (o.j, o.coef_j)] {
        if agent < m {
            left.border[2 * agent][1] += coef[0] * open_inv;
            left.border[2 * agent + 1][1] += coef[1] * open_inv;
        } else {
            let r = mirrored(n, 2 * agent);
            right.border[r][1] += coef[0] * open_inv;
            right.border[r + 1][1] += coef[1] * open_inv;
        }
    }
    // Stage 1: Householder QR of each half's own links, the separators and the border
    // carried along; the two halves' chains are independent, and interleaved.
    // The first column whose overlaps (`Half::overlaps`) are still to be computed.
    let mut overlaps_done = 0;
    if split {
        let (mut xr, done) = factor_halves(left, right, ws.scalar);
        overlaps_done = done;
        for c in own_l..own_r {
            xr = right.factor(c, xr);
        }
    } else {
        let mut x = left.first();
        for c in 0..own_l {
            x = left.factor(c, x);
        }
    }
    // Stage 2: the halves' leftover rows of the separators and the border, a dense QR.
    let fin_cols = seps + 2;
    ws.fin = [[0.0; FINAL_ROWS]; FINAL_COLS];
    for t in 0..LEFTOVER {
        for s in 0..seps {
            // Separator s is left column own_l + s and right column own_r + 2 − s.
            ws.fin[s][t] = left.band[own_l + s][DIAG + t - s];
            ws.fin[s][LEFTOVER + t] = right.band[own_r + 2 - s][DIAG + t + s - 2];
        }
        [ws.fin[seps][t], ws.fin[seps + 1][t]] = left.border[own_l + t];
        if split {
            [ws.fin[seps][LEFTOVER + t], ws.fin[seps + 1][LEFTOVER + t]] = right.border[own_r + t];
        }
    }
    let (f_min, f_max) = ws.factor_final();
    // Rank test on R's diagonal.
    let halves = &ws.halves[..1 + usize::from(split)];
    let d_min = halves.iter().fold(f_min, |a, h| a.min(h.d_min));
    let d_max = halves.iter().fold(f_max, |a, h| a.max(h.d_max));
    if d_max.is_nan() || d_min.is_nan() {
        return Err(SolveError::NonFinite);
    }
    let cutoff = RELATIVE_CUTOFF * d_max;
    if d_min <= cutoff {
        let above = |d: f64| usize::from(d.abs() > cutoff);
        let rank = halves.iter().flat_map(|h| &h.band[..h.own]).map(|col| above(col[DIAG])).sum::<usize>()
            + (0..fin_cols).map(|j| above(ws.fin[j][j])).sum::<usize>();
        return Err(SolveError::RankDeficient { rank, rows, sigma_ratio: d_min / d_max });
    }
    for h in &mut ws.halves[..1 + usize::from(split)] {
        h.overlaps(overlaps_done);
    }
    // Rᵀ z = P Y by forward substitution, U = Q z (StructuredWorkspace::substitute).
    let rhs = std::mem::take(&mut ws.rhs);
    ws.substitute(&rhs);
    ws.rhs = rhs;
    ws.gather(n, u);
    let (mut res2, y2) = residual_norms(sys, u, ws.scalar);
    // Iterative refinement with the same factors, as the SVD path does, where the first
    // solution needs it: the residual of the normalised rows (in slot order, computed only
    // here), solved again, added.
    if res2 > REFINE_ABOVE * REFINE_ABOVE * y2 {
        ws.residual(sys, u);
        let r = std::mem::take(&mut ws.rhs);
        ws.substitute(&r);
        ws.rhs = r;
        let mut corr = std::mem::take(&mut ws.corr);
        ws.gather(n, &mut corr);
        u.iter_mut().zip(&corr).for_each(|(ui, di)| *ui += di);
        ws.corr = corr;
        res2 = residual_norms(sys, u, ws.scalar).0;
    }
    accept(res2, y2, u)
}

/// The last checks before the factorisation of both structured solves (the halves' and
/// the eight blocks'): every link finite (`links_finite`) and the open-end row finite, the
/// open-end row not zero (the last row); then 1 / the norms of the cone row (its Σ v²
/// `cone2`) and of the open-end row, for the row normalisation.
pub(super) fn border_scales(
    sys: &BorderedSystem,
    links_finite: bool,
    cone2: f64,
) -> Result<(f64, f64), SolveError> {
    let (open2, finite_open) = pair_norm2(&sys.open_end);
    if !(links_finite & finite_open) {
        return Err(SolveError::NonFinite);
    }
    if open2 <= f64::MIN_POSITIVE {
        return Err(SolveError::ZeroRow { row: sys.rows() - 1 });
    }
    Ok((1.0 / cone2.sqrt(), 1.0 / open2.sqrt()))
}

/// ‖A U − Y‖² and ‖Y‖² on the unscaled rows, in one streaming pass over the rows in their
/// own order (links in graph order, cone, open end) and nothing written: the residual
/// check's and the refinement test's figures. [`bordered_residual`] sums the same squares
/// in the factor's slot order; the two sums differ by rounding only (a few ulps of a sum
/// of squares), which can move a verdict only for a residual within rounding of
/// [`REFINE_ABOVE`] or [`RESIDUAL_TOLERANCE`] — thresholds that are decades apart from
/// rounding level for every system either accepts.
///
/// The cone row's dot product runs in the links' loop (its entries 0 … 2n − 4 beside link
/// 0 … 2n − 4, the last three after): each of the three sums keeps its order (links in
/// graph order, the cone's entries in index order from −0.0 as `Iterator::sum`), only the
/// chains of additions are interleaved, so the same bits as the separate loops
/// ([`residual_norms_separate`], the reference path).
fn residual_norms(sys: &BorderedSystem, u: &[f64], reference: bool) -> (f64, f64) {
    if reference {
        return residual_norms_separate(sys, u);
    }
    let m = sys.links.len().min(sys.cone.len()).min(u.len());
    let (mut res2, mut y2, mut dot) = (0.0, 0.0, -0.0);
    for (p, (a, b)) in sys.links.iter().zip(sys.cone[..m].iter().zip(&u[..m])) {
        let res = p.rhs - pair_dot(p, u);
        (res2, y2) = (res2 + res * res, y2 + p.rhs * p.rhs);
        dot += a * b;
    }
    for p in &sys.links[m..] {
        let res = p.rhs - pair_dot(p, u);
        (res2, y2) = (res2 + res * res, y2 + p.rhs * p.rhs);
    }
    for (a, b) in sys.cone[m..].iter().zip(&u[m..]) {
        dot += a * b;
    }
    let cone = sys.cone_rhs - dot;
    let open = sys.open_end.rhs - pair_dot(&sys.open_end, u);
    let rhs2 = sys.cone_rhs * sys.cone_rhs + sys.open_end.rhs * sys.open_end.rhs;
    (res2 + cone * cone + open * open, y2 + rhs2)
}

/// [`residual_norms`] as separate loops, the links' then the cone's (the reference path).
fn residual_norms_separate(sys: &BorderedSystem, u: &[f64]) -> (f64, f64) {
    let (mut res2, mut y2) = (0.0, 0.0);
    for p in &sys.links {
        let res = p.rhs - pair_dot(p, u);
        (res2, y2) = (res2 + res * res, y2 + p.rhs * p.rhs);
    }
    let cone = sys.cone_rhs - sys.cone.iter().zip(u).map(|(a, b)| a * b).sum::<f64>();
    let open = sys.open_end.rhs - pair_dot(&sys.open_end, u);
    let rhs2 = sys.cone_rhs * sys.cone_rhs + sys.open_end.rhs * sys.open_end.rhs;
    (res2 + cone * cone + open * open, y2 + rhs2)
}

/// The last checks of a structured solve (this one and `banded`'s): the residual on the
/// unscaled rows (SPEC §5), ‖A U − Y‖² = `res2` against ‖Y‖² = `y2`, within
/// [`RESIDUAL_TOLERANCE`], and a finite U.
pub(super) fn accept(res2: f64, y2: f64, u: &[f64]) -> Result<(), SolveError> {
    let (residual, scale) = (res2.sqrt(), y2.sqrt());
    if residual.is_nan() || (residual > RESIDUAL_TOLERANCE * scale && residual > 1e-12) {
        return Err(SolveError::Residual { relative: residual / scale.max(f64::MIN_POSITIVE) });
    }
    if u.iter().any(|v| !v.is_finite()) {
        return Err(SolveError::NonFinite);
    }
    Ok(())
}

mod banded;
mod blocks;
#[cfg(target_arch = "x86_64")]
mod lanes;
pub use banded::{BandedWorkspace, solve_banded};
pub use blocks::BLOCKS_FROM;

#[cfg(test)]
mod tests;
