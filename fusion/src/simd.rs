//! Two f64 lanes in one SSE2 register (x86-64 only; SSE2 is in the x86-64 baseline, no
//! target feature is added): [`F2`], the packed IEEE 754 operations the two-lane paths use.
//!
//! Packed `addpd`, `subpd`, `mulpd`, `divpd` and `sqrtpd` are correctly rounded lane by
//! lane, as their scalar forms are, and nothing here is fused (no FMA): a computation
//! written lane by lane in the scalar code's order and parenthesisation gives the scalar
//! code's bits in each lane. The comparisons used as masks keep the scalar comparisons'
//! NaN behaviour (each method says which). Users: the structured solve's two-lane
//! factorisation (`guidance::structured::lanes`) and its link-norm pass, and the circle
//! fit's `evaluate` (its two-lane pass, with `roots_f2`: a packed square root and a masked reciprocal),
//! and the headings' sine and cosine above 16 agents (`crate::sincos`).

use core::arch::x86_64::{
    __m128d, _mm_add_pd, _mm_and_pd, _mm_andnot_pd, _mm_cmpge_pd, _mm_cmpgt_pd, _mm_cmpneq_pd, _mm_cvtsd_f64,
    _mm_div_pd, _mm_loadu_pd, _mm_max_pd, _mm_min_pd, _mm_mul_pd, _mm_set_pd, _mm_set1_pd, _mm_setzero_pd,
    _mm_sqrt_pd, _mm_storeu_pd, _mm_sub_pd, _mm_unpackhi_pd, _mm_unpacklo_pd, _mm_xor_pd,
};
use core::ops::{Add, Mul, Neg, Sub};

/// Two f64 lanes in one SSE2 register: lane 0 ("left"), lane 1 ("right").
#[derive(Clone, Copy)]
pub(crate) struct F2(__m128d);

// SAFETY (every `unsafe` block below): the intrinsics are SSE2 instructions on values in
// registers (no memory access, but for the two noted), and SSE2 is part of the x86-64 baseline, so every x86-64
// CPU has it: their only precondition, the target feature, always holds.
impl F2 {
    #[inline(always)]
    pub(crate) fn new(left: f64, right: f64) -> Self {
        F2(unsafe { _mm_set_pd(right, left) })
    }
    #[inline(always)]
    pub(crate) fn left(self) -> f64 {
        unsafe { _mm_cvtsd_f64(self.0) }
    }
    #[inline(always)]
    pub(crate) fn right(self) -> f64 {
        unsafe { _mm_cvtsd_f64(_mm_unpackhi_pd(self.0, self.0)) }
    }
    /// A [f64; 2] in memory, lane 0 first (one 16-byte load).
    #[inline(always)]
    pub(crate) fn from_pair(pair: &[f64; 2]) -> Self {
        // SAFETY: `pair` is 16 valid bytes (unaligned load); SSE2 as above.
        F2(unsafe { _mm_loadu_pd(pair.as_ptr()) })
    }
    /// Into a [f64; 2] in memory, lane 0 first (one 16-byte store).
    #[inline(always)]
    pub(crate) fn store_pair(self, pair: &mut [f64; 2]) {
        // SAFETY: `pair` is 16 valid, writable bytes (unaligned store); SSE2 as above.
        unsafe { _mm_storeu_pd(pair.as_mut_ptr(), self.0) }
    }
    /// The left lane in both lanes.
    #[inline(always)]
    pub(crate) fn splat_left(self) -> Self {
        F2(unsafe { _mm_unpacklo_pd(self.0, self.0) })
    }
    /// The right lane in both lanes.
    #[inline(always)]
    pub(crate) fn splat_right(self) -> Self {
        F2(unsafe { _mm_unpackhi_pd(self.0, self.0) })
    }
    #[inline(always)]
    pub(crate) fn sqrt(self) -> Self {
        F2(unsafe { _mm_sqrt_pd(self.0) })
    }
    /// −self where `x` ≥ 0 (ordered: false for a NaN, as `>=`), self elsewhere: the sign
    /// bit flipped by one `xorpd` with a mask made from `x` alone (the sign bit where `x` ≥
    /// 0, zero elsewhere), so one operation after `self` is known (the two-lane
    /// factorisation's chain: β = ∓‖x‖ right after the square root). Negation is exactly
    /// the sign flip, as `-` is.
    #[inline(always)]
    pub(crate) fn negated_where_nonneg(self, x: F2) -> Self {
        F2(unsafe {
            let nonneg = _mm_cmpge_pd(x.0, _mm_setzero_pd());
            _mm_xor_pd(self.0, _mm_and_pd(nonneg, _mm_set1_pd(-0.0)))
        })
    }
    /// 1 / self where self ≠ 0 (true for a NaN, as `!=`), +0.0 elsewhere.
    #[inline(always)]
    pub(crate) fn recip_or_zero(self) -> Self {
        F2(unsafe {
            let nonzero = _mm_cmpneq_pd(self.0, _mm_setzero_pd());
            _mm_and_pd(nonzero, _mm_div_pd(_mm_set1_pd(1.0), self.0))
        })
    }
    /// |self| (the sign bit cleared, as `f64::abs`).
    #[inline(always)]
    pub(crate) fn abs(self) -> Self {
        F2(unsafe { _mm_andnot_pd(_mm_set1_pd(-0.0), self.0) })
    }
    /// `m.min(self)` lane by lane for an `m` that is not a NaN (module documentation).
    #[inline(always)]
    pub(crate) fn min_into(self, m: F2) -> Self {
        F2(unsafe { _mm_min_pd(self.0, m.0) })
    }
    /// `m.max(self)` lane by lane for an `m` that is not a NaN (module documentation).
    #[inline(always)]
    pub(crate) fn max_into(self, m: F2) -> Self {
        F2(unsafe { _mm_max_pd(self.0, m.0) })
    }
}

impl Add for F2 {
    type Output = F2;
    #[inline(always)]
    fn add(self, o: F2) -> F2 {
        F2(unsafe { _mm_add_pd(self.0, o.0) })
    }
}
impl Sub for F2 {
    type Output = F2;
    #[inline(always)]
    fn sub(self, o: F2) -> F2 {
        F2(unsafe { _mm_sub_pd(self.0, o.0) })
    }
}
impl Mul for F2 {
    type Output = F2;
    #[inline(always)]
    fn mul(self, o: F2) -> F2 {
        F2(unsafe { _mm_mul_pd(self.0, o.0) })
    }
}

impl F2 {
    /// `v` in both lanes.
    #[inline(always)]
    pub(crate) fn splat(v: f64) -> Self {
        F2(unsafe { _mm_set1_pd(v) })
    }
    /// 1 / self lane by lane (`divpd`, the bits of `1.0 / x`).
    #[inline(always)]
    pub(crate) fn recip(self) -> Self {
        F2(unsafe { _mm_div_pd(_mm_set1_pd(1.0), self.0) })
    }
    /// 1 / self where self > 0 (ordered: false for a NaN, as `>`), +0.0 elsewhere (the
    /// circle fit's `roots2`: a point at the centre has no gradient).
    #[inline(always)]
    pub(crate) fn recip_where_positive(self) -> Self {
        F2(unsafe {
            let positive = _mm_cmpgt_pd(self.0, _mm_setzero_pd());
            _mm_and_pd(_mm_div_pd(_mm_set1_pd(1.0), self.0), positive)
        })
    }
    /// The register itself (for intrinsics this type does not wrap: `crate::sincos`).
    #[inline(always)]
    pub(crate) fn raw(self) -> __m128d {
        self.0
    }
    /// From a register.
    #[inline(always)]
    pub(crate) fn from_raw(v: __m128d) -> Self {
        F2(v)
    }
    /// Both lanes as [lane 0, lane 1].
    #[inline(always)]
    pub(crate) fn to_array(self) -> [f64; 2] {
        [self.left(), self.right()]
    }
    /// ((a₀, b₀), (a₁, b₁)) of a = (a₀, a₁) and b = (b₀, b₁): lane k of two values as one
    /// pair (`unpcklpd`, `unpckhpd`; moves, no arithmetic).
    #[inline(always)]
    pub(crate) fn interleave(a: F2, b: F2) -> (F2, F2) {
        unsafe { (F2(_mm_unpacklo_pd(a.0, b.0)), F2(_mm_unpackhi_pd(a.0, b.0))) }
    }
}

impl Neg for F2 {
    type Output = F2;
    /// −self lane by lane: the sign bit flipped, exact, as `-x` is.
    #[inline(always)]
    fn neg(self) -> F2 {
        F2(unsafe { _mm_xor_pd(self.0, _mm_set1_pd(-0.0)) })
    }
}

#[cfg(test)]
mod tests {
    use super::F2;

    /// `negated_where_nonneg` against the scalar `if x >= 0.0 { -v } else { v }` to the bit,
    /// lane by lane, on every pair of special and ordinary values (±0, ±1, ±∞, NaN, tiny).
    #[test]
    fn negated_where_nonneg_gives_the_scalar_select_s_bits() {
        let values = [0.0, -0.0, 1.0, -1.0, f64::INFINITY, f64::NEG_INFINITY, f64::NAN, 5e-324, -2.5e-300];
        for &v in &values {
            for &x in &values {
                for &(v2, x2) in &[(v, -x), (-v, x)] {
                    let got = F2::new(v, v2).negated_where_nonneg(F2::new(x, x2)).to_array();
                    let want = [if x >= 0.0 { -v } else { v }, if x2 >= 0.0 { -v2 } else { v2 }];
                    assert_eq!(got.map(f64::to_bits), want.map(f64::to_bits), "v = {v}, x = {x}");
                }
            }
        }
    }
}
