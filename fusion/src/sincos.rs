//! Sine and cosine of the agents' headings in formations above the heading memo's slots
//! (`lasso_core::geometry::HEADING_MEMO_SLOTS`, 16), two headings at a time in the two
//! lanes of one SSE2 register on x86-64 ([`sin_cos_pair`]).
//!
//! # Why not libm
//!
//! The guidance needs one unit vector (cos α, sin α) per agent and tick (SPEC §1, §4: v_X,
//! a_X, the caging rows' frames). Up to 16 agents the memo shares libm's values with the
//! in-process engine's integrator and referee; above it every heading is new at every
//! tick, and libm's `sincos` (one call per agent, ≈ 14 ns, a call the loop cannot overlap)
//! was 10 % of a guidance step at n = 1024 (README, "Guidance step, seventh round").
//! Here both headings of a pair are reduced and evaluated side by side, branch-free.
//!
//! # The method (fdlibm's, without its large-argument path)
//!
//! - Reduction: k = round(x · 2/π) by the 1.5 · 2⁵² trick (round to nearest, exact for
//!   |x · 2/π| < 2⁵¹; the quadrant k mod 4 is the low two bits of the sum's mantissa),
//!   r = ((x − k p₁) − k p₂) − k p₂ₜ with π/2 = p₁ + p₂ + p₂ₜ to ≈ 2⁻¹²⁰, p₁ and p₂ of
//!   33 bits: k p₁ and k p₂ are exact for |k| < 2²⁰ and x − k p₁ is exact (fdlibm's
//!   `__ieee754_rem_pio2`, medium case), so r is within an ulp of x mod π/2 for every
//!   |x| ≤ [`MAX_ABS`]. Outside that range, and for ±∞ and NaN, libm's `sin_cos`. Unlike
//!   fdlibm, r's rounding tail is not carried into the kernels: where r and sin r (or
//!   cos r) lie in different binades, r's half ulp is a whole ulp of the result.
//! - Kernels on |r| ≤ π/4 (slightly more when x · 2/π rounds across a half): fdlibm's
//!   `__kernel_sin` and `__kernel_cos` (their minimax coefficients, error below 1 ulp),
//!   the sine returning r itself below 2⁻²⁷ (so sin(±0) = ±0), the cosine as
//!   w + (((1 − w) − z/2) + z p(z)) with w = 1 − z/2.
//! - Quadrant: q odd swaps sine and cosine; the sine is negated for q = 2, 3 and the
//!   cosine for q = 1, 2 (sign-bit flips, exact).
//!
//! Measured against libm (glibc 2.36's `sincos`): over 1.6 · 10⁷ random headings in ±8 rad
//! and ±10⁴ rad and ±3 ulps around every multiple of π/4 up to 2000 π/4 (a standalone
//! loop of this module's code, README), libm's bits for 83.7 %, one ulp apart for 16.3 %,
//! two ulps for 361 values (0.002 %), never more; |sin| and |cos| at most 1. The tests below
//! check the 2-ulp bound on 4 · 10⁵ of them. Not libm's bits: above 16 agents the guidance's
//! frames differ from libm's in the last bit now and then, which moves the trajectories of
//! formations above 16 agents by rounding (README); formations of at most 16 agents (every
//! shipped scenario) keep libm's values through the memo.
//!
//! # The same bits on every target
//!
//! [`sin_cos`] is the scalar reference and the portable path; the two-lane path runs its
//! operations lane by lane in the same order and parenthesisation (packed IEEE operations
//! are correctly rounded lane by lane, nothing is fused), its branches as masks, so each
//! lane gives [`sin_cos`]'s bits whatever the other lane holds (a test compares them).

// fdlibm's constants are kept as fdlibm prints them (more digits than an f64 holds; each
// parses to the same double as its shortest form), so that they can be checked against it.
#![allow(clippy::excessive_precision)]

use lasso_core::geometry::Vec2;

/// Largest |x| reduced here; beyond it (and for ±∞, NaN) libm. k ≤ 6367 < 2²⁰.
pub(crate) const MAX_ABS: f64 = 1.0e4;
/// 1.5 · 2⁵²: x + MAGIC − MAGIC rounds x to the nearest integer (|x| < 2⁵¹).
const MAGIC: f64 = 6_755_399_441_055_744.0;
/// 2/π.
const INV_PIO2: f64 = core::f64::consts::FRAC_2_PI;
/// π/2's first 33 bits, the next 33, and the rest (fdlibm's pio2_1, pio2_2, pio2_2t).
const PIO2_1: f64 = 1.570_796_326_734_125_614_17e0;
const PIO2_2: f64 = 6.077_100_506_303_965_976_6e-11;
const PIO2_2T: f64 = 2.022_266_248_795_950_631_54e-21;
/// Below this |r|, sin r = r to the bit (r³/6 is below half an ulp of r).
const TINY: f64 = 7.450_580_596_923_828_125e-9;
/// fdlibm `__kernel_sin`'s coefficients.
const S1: f64 = -1.666_666_666_666_663_243_48e-1;
const S2: f64 = 8.333_333_333_322_489_461_24e-3;
const S3: f64 = -1.984_126_982_985_794_931_34e-4;
const S4: f64 = 2.755_731_370_707_006_767_89e-6;
const S5: f64 = -2.505_076_025_340_686_341_95e-8;
const S6: f64 = 1.589_690_995_211_550_102_21e-10;
/// fdlibm `__kernel_cos`'s coefficients.
const C1: f64 = 4.166_666_666_666_660_190_37e-2;
const C2: f64 = -1.388_888_888_887_410_957_49e-3;
const C3: f64 = 2.480_158_728_947_672_941_78e-5;
const C4: f64 = -2.755_731_435_139_066_330_35e-7;
const C5: f64 = 2.087_572_321_298_174_827_90e-9;
const C6: f64 = -1.135_964_755_778_819_482_65e-11;

/// (sin x, cos x): the scalar reference (module documentation), libm outside
/// |x| ≤ [`MAX_ABS`].
pub(crate) fn sin_cos(x: f64) -> (f64, f64) {
    // Out of range, ±∞ or NaN: libm.
    if x.is_nan() || x.abs() > MAX_ABS {
        return x.sin_cos();
    }
    let t = x * INV_PIO2 + MAGIC;
    let k = t - MAGIC;
    let q = t.to_bits();
    let r = ((x - k * PIO2_1) - k * PIO2_2) - k * PIO2_2T;
    let z = r * r;
    let v = z * r;
    let p = S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)));
    let s = if r.abs() < TINY { r } else { r + v * (S1 + z * p) };
    let pc = z * (C1 + z * (C2 + z * (C3 + z * (C4 + z * (C5 + z * C6)))));
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    let c = w + (((1.0 - w) - hz) + z * pc);
    let (s, c) = if q & 1 == 1 { (c, s) } else { (s, c) };
    let s = if q & 2 != 0 { -s } else { s };
    let c = if (q ^ (q >> 1)) & 1 != 0 { -c } else { c };
    (s, c)
}

/// [`sin_cos`] of two headings, lane by lane (the same bits): ((sin a, cos a), (sin b, cos b)).
/// On x86-64 in the two lanes of one SSE2 register when both are within [`MAX_ABS`];
/// elsewhere, and otherwise, one at a time.
#[inline]
pub(crate) fn sin_cos_pair(a: f64, b: f64) -> [(f64, f64); 2] {
    #[cfg(target_arch = "x86_64")]
    if let Some(v) = lanes::sin_cos_pair(a, b) {
        return v;
    }
    [sin_cos(a), sin_cos(b)]
}

/// The unit vectors (cos, sin) of two headings ([`sin_cos_pair`]).
#[inline]
pub(crate) fn tangents_pair(a: f64, b: f64) -> [Vec2; 2] {
    sin_cos_pair(a, b).map(|(s, c)| Vec2::new(c, s))
}

/// The unit vector (cos, sin) of one heading ([`sin_cos`]).
#[inline]
pub(crate) fn tangent(a: f64) -> Vec2 {
    let (s, c) = sin_cos(a);
    Vec2::new(c, s)
}

#[cfg(target_arch = "x86_64")]
mod lanes {
    use super::*;
    use crate::simd::F2;
    use core::arch::x86_64::{
        __m128i, _mm_and_pd, _mm_and_si128, _mm_andnot_pd, _mm_castpd_si128, _mm_castsi128_pd, _mm_cmple_pd,
        _mm_cmplt_pd, _mm_movemask_pd, _mm_or_pd, _mm_set1_epi64x, _mm_shuffle_epi32, _mm_slli_epi64,
        _mm_srai_epi32, _mm_xor_pd, _mm_xor_si128,
    };

    /// `m` ? `a` : `b` lane by lane, `m` all ones or all zeros per lane.
    #[inline(always)]
    fn select(m: F2, a: F2, b: F2) -> F2 {
        // SAFETY: SSE2 (x86-64 baseline) on registers, no memory access.
        F2::from_raw(unsafe { _mm_or_pd(_mm_and_pd(m.raw(), a.raw()), _mm_andnot_pd(m.raw(), b.raw())) })
    }

    /// [`super::sin_cos`] of `a` and `b` in the two lanes of one register, when both are
    /// within [`MAX_ABS`] (ordered: false for a NaN, as `<=`); `None` otherwise.
    #[inline(always)]
    pub(super) fn sin_cos_pair(a: f64, b: f64) -> Option<[(f64, f64); 2]> {
        let x = F2::new(a, b);
        // SAFETY (every block below): SSE2 (x86-64 baseline) on registers, no memory access.
        let in_range = unsafe { _mm_movemask_pd(_mm_cmple_pd(x.abs().raw(), F2::splat(MAX_ABS).raw())) };
        if in_range != 0b11 {
            return None;
        }
        let magic = F2::splat(MAGIC);
        let t = x * F2::splat(INV_PIO2) + magic;
        let k = t - magic;
        let r = ((x - k * F2::splat(PIO2_1)) - k * F2::splat(PIO2_2)) - k * F2::splat(PIO2_2T);
        let z = r * r;
        let v = z * r;
        let sp = |c: f64| F2::splat(c);
        let p = sp(S2) + z * (sp(S3) + z * (sp(S4) + z * (sp(S5) + z * sp(S6))));
        let tiny = F2::from_raw(unsafe { _mm_cmplt_pd(r.abs().raw(), sp(TINY).raw()) });
        let s = select(tiny, r, r + v * (sp(S1) + z * p));
        let pc = z * (sp(C1) + z * (sp(C2) + z * (sp(C3) + z * (sp(C4) + z * (sp(C5) + z * sp(C6))))));
        let hz = sp(0.5) * z;
        let one = sp(1.0);
        let w = one - hz;
        let c = w + (((one - w) - hz) + z * pc);
        // The quadrant's bits: bit 0 of q to the sign position (swap), bit 1 (the sine's
        // sign), their xor (the cosine's).
        let q: __m128i = unsafe { _mm_castpd_si128(t.raw()) };
        let sign = unsafe { _mm_set1_epi64x(i64::MIN) };
        let (b0, b1) = unsafe { (_mm_slli_epi64(q, 63), _mm_slli_epi64(q, 62)) };
        // All ones in a lane whose q is odd: the sign bit spread over the high dword, then
        // the high dword copied to the low one.
        let swap = F2::from_raw(unsafe {
            _mm_castsi128_pd(_mm_shuffle_epi32(_mm_srai_epi32(b0, 31), 0b11_11_01_01))
        });
        let sin_sign = unsafe { _mm_castsi128_pd(_mm_and_si128(b1, sign)) };
        let cos_sign = unsafe { _mm_castsi128_pd(_mm_and_si128(_mm_xor_si128(b0, b1), sign)) };
        let (s, c) = (select(swap, c, s), select(swap, s, c));
        let (s, c) = unsafe {
            (F2::from_raw(_mm_xor_pd(s.raw(), sin_sign)), F2::from_raw(_mm_xor_pd(c.raw(), cos_sign)))
        };
        Some([(s.left(), c.left()), (s.right(), c.right())])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    /// Units in the last place of `a` against `b` (as integers on the same side of zero;
    /// ±0 count as equal).
    fn ulps(a: f64, b: f64) -> u64 {
        if a == b {
            return 0;
        }
        let key = |v: f64| {
            let bits = v.to_bits() as i64;
            if bits < 0 { i64::MIN - bits } else { bits }
        };
        key(a).abs_diff(key(b))
    }

    fn headings() -> Vec<f64> {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(7);
        let mut v: Vec<f64> = vec![
            0.0,
            -0.0,
            1e-300,
            -5e-324,
            TINY,
            -TINY,
            core::f64::consts::FRAC_PI_4,
            -core::f64::consts::FRAC_PI_4,
            core::f64::consts::FRAC_PI_2,
            core::f64::consts::PI,
            -core::f64::consts::PI,
            MAX_ABS,
            -MAX_ABS,
        ];
        for _ in 0..200_000 {
            v.push(rng.random_range(-8.0..8.0));
        }
        for _ in 0..100_000 {
            v.push(rng.random_range(-MAX_ABS..MAX_ABS));
        }
        // Near multiples of π/4 (the reduction's edges and the kernels' largest r).
        for k in -2000i32..2000 {
            let m = f64::from(k) * core::f64::consts::FRAC_PI_4;
            for d in [-3i64, -1, 0, 1, 3] {
                // (Below +0.0's bits is a NaN, not a heading: left out.)
                let x = f64::from_bits((m.to_bits() as i64 + d) as u64);
                if x.is_finite() {
                    v.push(x);
                }
            }
        }
        v
    }

    /// Within 2 ulps of libm (module documentation: r's rounding where r and the result
    /// lie in different binades), never above 1 in magnitude, over 4 · 10⁵ headings up to
    /// [`MAX_ABS`]; 1 ulp or better for most of them.
    #[test]
    fn sin_cos_is_within_two_ulps_of_libm() {
        let (mut worst, mut two) = (0, 0);
        for x in headings() {
            let (s, c) = sin_cos(x);
            let (ls, lc) = x.sin_cos();
            assert!(s.abs() <= 1.0 && c.abs() <= 1.0, "x = {x}");
            // Near a zero of sin or cos the reduction's absolute error (≈ 1e-32) is what counts.
            let (es, ec) = (ulps(s, ls), ulps(c, lc));
            let small = |v: f64, l: f64| (v - l).abs() <= 1e-30;
            assert!(es <= 2 || small(s, ls), "sin({x:e}) = {s:e} against {ls:e}");
            assert!(ec <= 2 || small(c, lc), "cos({x:e}) = {c:e} against {lc:e}");
            worst = worst.max(es.max(ec));
            two += usize::from(es.max(ec) == 2);
        }
        assert!(worst <= 2);
        // Two ulps are the exception (0.002 % of 1.6 · 10⁷ headings, module documentation).
        assert!(two < 100, "{two} headings two ulps from libm");
        assert_eq!(sin_cos(-0.0).0.to_bits(), (-0.0f64).to_bits());
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
    }

    /// Outside |x| ≤ MAX_ABS, ±∞ and NaN: libm's values.
    #[test]
    fn outside_the_range_is_libm() {
        for x in [MAX_ABS * 1.000001, -2e4, 1e300, f64::INFINITY, f64::NEG_INFINITY, f64::NAN] {
            let (s, c) = sin_cos(x);
            let (ls, lc) = x.sin_cos();
            assert_eq!((s.to_bits(), c.to_bits()), (ls.to_bits(), lc.to_bits()), "x = {x}");
        }
    }

    /// The pair path gives [`sin_cos`]'s bits in each lane, whatever the other lane holds
    /// (in range, out of range, NaN).
    #[test]
    fn the_pair_gives_the_scalar_bits() {
        let v = headings();
        let odd = [f64::NAN, f64::INFINITY, 3e4, -0.0, 0.5];
        let bits = |p: (f64, f64)| (p.0.to_bits(), p.1.to_bits());
        for (i, w) in v.windows(2).enumerate() {
            let b = if i % 97 == 0 { odd[i / 97 % odd.len()] } else { w[1] };
            let [p, q] = sin_cos_pair(w[0], b);
            assert_eq!(bits(p), bits(sin_cos(w[0])), "a = {:e}, b = {b:e}", w[0]);
            assert_eq!(bits(q), bits(sin_cos(b)), "a = {:e}, b = {b:e}", w[0]);
        }
    }
}
