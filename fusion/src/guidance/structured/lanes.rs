//! The split factorisation's two halves in the two lanes of one SSE2 register (x86-64):
//! lane 0 the left half, lane 1 the right half, column c of both in one pass
//! (`factor_halves`; module documentation of [`super`], "How it is made fast").
//!
//! # Why the same bits
//!
//! Each lane runs exactly the operations of the scalar [`super::Half::reflect`],
//! [`super::Half::next`] and [`super::Half::rest`] on its half, in the same order, with the
//! same parenthesisation: packed `addpd`, `subpd`, `mulpd`, `divpd` and `sqrtpd` are IEEE
//! 754 operations, correctly rounded lane by lane as their scalar forms are, and nothing is
//! contracted into a fused multiply-add (Rust never contracts; the intrinsics are separate
//! instructions). The two branches of the scalar code become masks:
//! - β = −‖x‖ if x₀ ≥ 0 else ‖x‖: `cmpgepd` (ordered, false for a NaN, as `>=` is) selects
//!   between the two (a sign flip is an exact xor of the sign bit, as `-` is);
//! - d = 1 / (β u₀) if β u₀ ≠ 0 else 0: `cmpneqpd` (true for a NaN, as `!=` is) masks the
//!   quotient, and a masked-out lane is +0.0, the scalar's `0.0`;
//! - the parity of c (chain link or brace) is the same in both lanes: a branch.
//!
//! The link columns' window entries are loaded from the two halves' arrays into one
//! register and stored back lane by lane; the border (cone, open end) is already a pair per
//! row in each half, so there a row is one 16-byte load and store, the half's reflector
//! broadcast to both lanes (the same operations on each column as [`super::apply5_pair`]).
//!
//! The extremes of |R_kk| for the rank test: `minpd(|β|, m)` and `maxpd(|β|, m)` return
//! their second operand when either is a NaN, as `m.min(|β|)` and `m.max(|β|)` do for an m
//! that is not a NaN (m starts at +∞ and 0 and only ever takes the value of an operand
//! that is not a NaN). So the factors, the diagonal's extremes and every later step are
//! those of the scalar path to the bit; `tests.rs` checks it on random formations (both
//! paths, U's bits and the errors compared).
//!
//! The scalar path stays the reference and the portable one (other targets, the unsplit
//! factorisation, the right half's extra columns when n is odd).

use super::{DIAG, Half, REFLECTOR, WINDOW, apply_lanes, house_lanes};
use crate::simd::F2;

/// The two lanes' masked operations as [`super::house_lanes`] takes them: `F2`'s own.
impl super::Lanes for F2 {
    #[inline(always)]
    fn sqrt(self) -> Self {
        F2::sqrt(self)
    }
    #[inline(always)]
    fn negated_where_nonneg(self, x: Self) -> Self {
        F2::negated_where_nonneg(self, x)
    }
    #[inline(always)]
    fn recip_or_zero(self) -> Self {
        F2::recip_or_zero(self)
    }
}

/// Columns c … c + 4 of one half's band: the columns one step of `factor_halves` reads
/// and writes, taken once per step as a fixed-size array (one bounds check per half and
/// step; every index into it is then a constant the compiler checks at compile time).
type Cols<'a> = &'a mut [[f64; WINDOW]; REFLECTOR];

/// Columns c … c + 4 of `half`'s band ([`Cols`]).
#[inline(always)]
fn cols(half: &mut Half, c: usize) -> Cols<'_> {
    (&mut half.band[c..c + REFLECTOR]).try_into().expect("5 columns")
}

/// Entry `k` of column c + `j`'s window in both halves.
#[inline(always)]
fn load(left: &Cols<'_>, right: &Cols<'_>, j: usize, k: usize) -> F2 {
    F2::new(left[j][k], right[j][k])
}

/// Stores `v` into entry `k` of column c + `j`'s window of both halves.
#[inline(always)]
fn store(left: &mut Cols<'_>, right: &mut Cols<'_>, j: usize, k: usize, v: F2) {
    left[j][k] = v.left();
    right[j][k] = v.right();
}

/// y ← (I + d u uᵀ) y on window entries `top … top + 5` of column c + `j`, both halves:
/// [`super::apply5`] (`FIVE`) or [`super::apply4`] (not `FIVE`) lane by lane.
#[inline(always)]
fn apply_col<const FIVE: bool>(
    left: &mut Cols<'_>,
    right: &mut Cols<'_>,
    j: usize,
    top: usize,
    u: &[F2; 5],
    d: F2,
) {
    let y: [F2; 5] = core::array::from_fn(|k| load(left, right, j, top + k));
    let y = apply_lanes::<F2, FIVE>(u, d, y);
    for (k, &v) in y.iter().enumerate().take(if FIVE { 5 } else { 4 }) {
        store(left, right, j, top + k, v);
    }
}

/// [`super::apply5_pair`] / [`super::apply4_pair`] on each half's border rows c … c + 4:
/// a row's [cone, open end] pair is one register (one load, one store), the half's
/// reflector entries broadcast to both lanes.
#[inline(always)]
fn apply_border<const FIVE: bool>(left: &mut Half, right: &mut Half, c: usize, u: &[F2; 5], d: F2) {
    border_half::<FIVE>(left, c, u.map(F2::splat_left), d.splat_left());
    border_half::<FIVE>(right, c, u.map(F2::splat_right), d.splat_right());
}

/// [`apply_border`] on one half, its reflector's entries in both lanes.
#[inline(always)]
fn border_half<const FIVE: bool>(half: &mut Half, c: usize, u: [F2; 5], d: F2) {
    let rows: &mut [[f64; 2]; 5] = super::five_pairs(&mut half.border, c);
    let y: [F2; 5] = core::array::from_fn(|k| F2::from_pair(&rows[k]));
    let y = apply_lanes::<F2, FIVE>(&u, d, y);
    for (row, v) in rows.iter_mut().zip(y).take(if FIVE { 5 } else { 4 }) {
        v.store_pair(row);
    }
}

/// Column c of both halves ([`super::Half::factor`] lane by lane): the reflector of `x`
/// (rows c … c + 4 as the previous step left them), applied to the later columns and the
/// border; returns column c + 1's rows c + 1 … c + 5, the next `x`.
#[inline(always)]
fn step<const FIVE: bool>(
    left: &mut Half,
    right: &mut Half,
    c: usize,
    x: [F2; 5],
    extremes: &mut (F2, F2),
) -> [F2; 5] {
    let (beta, u0, d) = house_lanes::<F2, FIVE>(&x);
    left.refl[c] = [u0.left(), d.left()];
    right.refl[c] = [u0.right(), d.right()];
    let inv = u0 * d;
    left.inv_diag[c] = inv.left();
    right.inv_diag[c] = inv.right();
    let abs = beta.abs();
    *extremes = (abs.min_into(extremes.0), abs.max_into(extremes.1));
    let u = [u0, x[1], x[2], x[3], x[4]];
    let (mut lc, mut rc) = (cols(left, c), cols(right, c));
    store(&mut lc, &mut rc, 0, DIAG, beta);
    // Column c + 1 (Half::next), its rows c + 1 … c + 5 kept for the next step.
    let y: [F2; 5] = core::array::from_fn(|k| load(&lc, &rc, 1, DIAG - 1 + k));
    let y = apply_lanes::<F2, FIVE>(&u, d, y);
    for (k, &v) in y.iter().enumerate().take(if FIVE { 5 } else { 4 }) {
        store(&mut lc, &mut rc, 1, DIAG - 1 + k, v);
    }
    let next = [y[1], y[2], y[3], y[4], load(&lc, &rc, 1, DIAG + 4)];
    // The other columns with non-zeros in its rows, and the border (Half::rest).
    for k in 0..if FIVE { 3 } else { 2 } {
        apply_col::<FIVE>(&mut lc, &mut rc, 2 + k, DIAG - 2 - k, &u, d);
    }
    apply_border::<FIVE>(left, right, c, &u, d);
    next
}

/// [`super::Half::overlaps`] of column c of both halves, lane by lane (the same
/// expression on the same values, so the same bits): G_{c,k} = u_c[k..] · u_{c+k}[..5 − k]
/// from the factors of columns c … c + 4, which must all be own columns of both halves,
/// already factored.
#[inline(always)]
fn overlaps_at(left: &mut Half, right: &mut Half, c: usize) {
    let (lb, rb): (&[[f64; WINDOW]; REFLECTOR], &[[f64; WINDOW]; REFLECTOR]) = (
        left.band[c..c + REFLECTOR].try_into().expect("5 columns"),
        right.band[c..c + REFLECTOR].try_into().expect("5 columns"),
    );
    let (lr, rr): (&[[f64; 2]; REFLECTOR], &[[f64; 2]; REFLECTOR]) = (
        left.refl[c..c + REFLECTOR].try_into().expect("5 reflectors"),
        right.refl[c..c + REFLECTOR].try_into().expect("5 reflectors"),
    );
    // Entry j of u_{c+k}: u₀ from the reflector, the tail in place.
    let u = |k: usize, j: usize| {
        if j == 0 { F2::new(lr[k][0], rr[k][0]) } else { F2::new(lb[k][DIAG + j], rb[k][DIAG + j]) }
    };
    let a = |j: usize| u(0, j);
    let g = [
        (a(1) * u(1, 0) + a(2) * u(1, 1)) + (a(3) * u(1, 2) + a(4) * u(1, 3)),
        (a(2) * u(2, 0) + a(3) * u(2, 1)) + a(4) * u(2, 2),
        a(3) * u(3, 0) + a(4) * u(3, 1),
        a(4) * u(4, 0),
    ];
    left.overlap[c] = g.map(F2::left);
    right.overlap[c] = g.map(F2::right);
}

/// Stage 1 of the split factorisation for the left half's own columns 0 … own_l − 1 of
/// both halves, side by side in the two lanes; returns the right half's next `x` (its
/// column own_l's rows, for its remaining columns on the scalar path). The halves' d_min
/// and d_max are updated as the scalar path updates them.
pub(super) fn factor_halves(left: &mut Half, right: &mut Half) -> [f64; REFLECTOR] {
    let own = left.own;
    debug_assert!(right.own >= own && own % 2 == 1 && own >= REFLECTOR);
    let (xl, xr) = (left.first(), right.first());
    let mut x: [F2; 5] = core::array::from_fn(|k| F2::new(xl[k], xr[k]));
    let mut extremes = (F2::new(left.d_min, right.d_min), F2::new(left.d_max, right.d_max));
    // Columns in pairs (chain link, then brace), the last one (own is odd, a chain link)
    // alone: the parity is then a constant in each step.
    // The overlaps of column c − 4 and c − 3 (`overlaps_at`) ride along in the loop, off
    // the chain of dependent operations, which leaves room for them.
    for c in (0..own - 1).step_by(2) {
        x = step::<false>(left, right, c, x, &mut extremes);
        x = step::<true>(left, right, c + 1, x, &mut extremes);
        if c >= 4 {
            overlaps_at(left, right, c - 4);
            overlaps_at(left, right, c - 3);
        }
    }
    x = step::<false>(left, right, own - 1, x, &mut extremes);
    overlaps_at(left, right, own - 5);
    (left.d_min, right.d_min) = (extremes.0.left(), extremes.0.right());
    (left.d_max, right.d_max) = (extremes.1.left(), extremes.1.right());
    core::array::from_fn(|k| x[k].right())
}
