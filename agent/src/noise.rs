//! Keyed, portable Gaussian noise for the lidar (SPEC §7, §12).
//!
//! Every range-noise draw is a pure function of its key (scenario seed, agent id, tick, beam
//! index), never a position in a stream, so a windowed scan and a brute-force scan of all
//! beams draw the same noise for the same beam, and a restarted agent draws what it would
//! have drawn.
//!
//! # How a key becomes a number
//!
//! 1. **Mixing.** The key is folded into a 64-bit state with the SplitMix64 finaliser
//!    (Steele, Lea & Flood 2014), one round per key word: `h = mix(seed + γ)`,
//!    `h = mix(h ^ (agent << 32 | beam) + γ)`, `h = mix(h ^ tick + γ)`. `mix` is a
//!    bijection of u64 and so is each round in its key word, so changing any one field
//!    always changes `h`. Integer arithmetic only: identical everywhere.
//! 2. **Uniform.** The top 52 bits k of `h` give u = (k + ½)·2⁻⁵² ∈ (0, 1), exactly
//!    representable (k + ½ < 2⁵² needs 53 significant bits), never 0 or 1.
//! 3. **Gaussian.** z = Φ⁻¹(u) by Wichura's algorithm AS 241 (PPND16, Appl. Statist. 37(3),
//!    1988; relative error about 1e-16), evaluated with `+ − × ÷` and `sqrt` only (all
//!    correctly rounded by IEEE 754, hence bit-identical on every conforming platform) and
//!    with a logarithm of our own (`portable_ln`) built from the same operations.
//!
//! Why neither `rand_distr::StandardNormal` nor Box–Muller: the Ziggurat draws a variable
//! number of words and, on its wedge and tail draws, calls `exp`/`ln` — from the pure-Rust
//! `libm` crate by default, but from the platform's libm as soon as any crate in the graph
//! enables `rand_distr/std_math` — and rand only promises value stability within a patch
//! series. Box–Muller needs `ln`, `sin` and `cos` from the platform's libm, whose last bits
//! differ between glibc, musl, macOS and MSVC. The inverse CDF needs one uniform per key,
//! no rejection loop, and nothing outside this file.

/// A standard-normal N(0, 1) value that depends only on its key (SPEC §7): the scenario
/// `seed`, the `agent_id`, the simulation `tick` and the lidar `beam` index.
///
/// Bit-identical on every platform and build (see the module docs for the construction).
/// Its magnitude never exceeds about 8.2 (the quantile of the smallest uniform, 2⁻⁵³).
pub fn keyed_standard_normal(seed: u64, agent_id: u32, tick: u64, beam: u32) -> f64 {
    KeyedNormal::new(seed).sample(agent_id, tick, beam)
}

/// [`keyed_standard_normal`] for one seed, its first mixing round done once (a scan draws
/// hundreds of values with the same seed). The same bits as [`keyed_standard_normal`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KeyedNormal {
    /// The state after the seed's round, `mix(seed + γ)`.
    seeded: u64,
}

impl KeyedNormal {
    /// The generator of `seed`.
    pub fn new(seed: u64) -> KeyedNormal {
        KeyedNormal { seeded: mix64(seed.wrapping_add(GAMMA)) }
    }

    /// The value of key (seed, `agent_id`, `tick`, `beam`).
    pub fn sample(&self, agent_id: u32, tick: u64, beam: u32) -> f64 {
        inverse_normal_cdf(open_uniform(self.finish_key(agent_id, tick, beam)))
    }

    /// The values of keys (seed, `agent_id`, `tick`, `first_beam + j`) into `out[j]`: the
    /// bits of [`KeyedNormal::sample`], at a fraction of its cost per value.
    ///
    /// The same operations in the same order as `sample`, in passes with no branch on the
    /// region: every key's uniform; AS 241's central rational function of every uniform (a
    /// value outside the central region is computed and thrown away); the indices of the
    /// tails (|u − ½| > 0.425, about 15 %); their values by the tail formula. The
    /// iterations overlap in the CPU (the central pass runs on vector lanes) instead of
    /// waiting one by one on the polynomials' chains behind a mispredicted branch.
    pub fn fill(&self, agent_id: u32, tick: u64, first_beam: u32, out: &mut [f64]) {
        let mut p = [0.0f64; FILL_CHUNK];
        for (j0, chunk) in (0u32..).step_by(FILL_CHUNK).zip(out.chunks_mut(FILL_CHUNK)) {
            let p = &mut p[..chunk.len()];
            for (j, pj) in (j0..).zip(p.iter_mut()) {
                *pj = open_uniform(self.finish_key(agent_id, tick, first_beam + j));
            }
            // Element by element, IEEE operations only: the compiler may run it on vector
            // lanes, each lane's bits those of the scalar code.
            for (o, &pj) in chunk.iter_mut().zip(p.iter()) {
                *o = central_quantile(pj);
            }
            // The tails' indices gathered without a branch, then their values: no
            // mispredicted branch per draw on which region a uniform fell in.
            let mut tails = [0u8; FILL_CHUNK];
            let mut n_tails = 0;
            for (j, &pj) in p.iter().enumerate() {
                tails[n_tails] = j as u8;
                n_tails += usize::from((pj - 0.5).abs() > CENTRAL);
            }
            for &j in &tails[..n_tails] {
                chunk[usize::from(j)] = tail_quantile(p[usize::from(j)]);
            }
        }
    }

    /// The key's uniform u ∈ (0, 1) (step 2 of the module docs; never 0 or 1): the clutter's
    /// draws (issue 14), keyed as the range noise is.
    pub fn uniform(&self, agent_id: u32, tick: u64, key: u32) -> f64 {
        open_uniform(self.finish_key(agent_id, tick, key))
    }

    #[inline]
    fn finish_key(&self, agent_id: u32, tick: u64, beam: u32) -> u64 {
        let agent_beam = (u64::from(agent_id) << 32) | u64::from(beam);
        let h = mix64((self.seeded ^ agent_beam).wrapping_add(GAMMA));
        mix64((h ^ tick).wrapping_add(GAMMA))
    }
}

/// Values per pass of [`KeyedNormal::fill`] (its uniforms live on the stack).
const FILL_CHUNK: usize = 64;

/// The Weyl increment of SplitMix64 (2⁶⁴/φ, odd).
const GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// The SplitMix64 output finaliser: a bijection of u64 with full avalanche.
#[inline]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The key's uniform u ∈ [2⁻⁵³, 1 − 2⁻⁵³], an odd multiple of 2⁻⁵³.
#[cfg(test)]
fn keyed_open_uniform(seed: u64, agent_id: u32, tick: u64, beam: u32) -> f64 {
    let agent_beam = (u64::from(agent_id) << 32) | u64::from(beam);
    let mut h = mix64(seed.wrapping_add(GAMMA));
    h = mix64((h ^ agent_beam).wrapping_add(GAMMA));
    h = mix64((h ^ tick).wrapping_add(GAMMA));
    open_uniform(h)
}

/// (k + ½)·2⁻⁵² for the top 52 bits k of `h`. k < 2⁵², so k + ½ and the product are exact
/// in f64. (With 53 bits, k + ½ would round, and k = 2⁵³ − 1 would give u = 1.)
#[inline]
fn open_uniform(h: u64) -> f64 {
    ((h >> 12) as f64 + 0.5) * (1.0 / (1u64 << 52) as f64)
}

/// Evaluates Σ c_i t^i by Horner's rule (coefficients lowest order first).
#[inline]
fn horner(c: &[f64], t: f64) -> f64 {
    c.iter().rev().fold(0.0, |acc, &ci| acc * t + ci)
}

/// AS 241 (PPND16) coefficients, lowest order first, with the paper's digits (more than an
/// f64 holds) so they can be checked against the publication by eye.
#[allow(clippy::excessive_precision)]
mod as241 {
    pub(super) const A: [f64; 8] = [
        3.387_132_872_796_366_608,
        133.141_667_891_784_377_45,
        1_971.590_950_306_551_442_7,
        13_731.693_765_509_461_125,
        45_921.953_931_549_871_457,
        67_265.770_927_008_700_853,
        33_430.575_583_588_128_105,
        2_509.080_928_730_122_672_7,
    ];
    pub(super) const B: [f64; 8] = [
        1.0,
        42.313_330_701_600_911_252,
        687.187_007_492_057_908_3,
        5_394.196_021_424_751_107_7,
        21_213.794_301_586_595_867,
        39_307.895_800_092_710_61,
        28_729.085_735_721_942_674,
        5_226.495_278_852_854_561,
    ];
    pub(super) const C: [f64; 8] = [
        1.423_437_110_749_683_577_34,
        4.630_337_846_156_545_295_9,
        5.769_497_221_460_691_405_5,
        3.647_848_324_763_204_605_04,
        1.270_458_252_452_368_382_58,
        0.241_780_725_177_450_611_77,
        0.022_723_844_989_269_184_583_3,
        7.745_450_142_783_414_076_4e-4,
    ];
    pub(super) const D: [f64; 8] = [
        1.0,
        2.053_191_626_637_758_821_87,
        1.676_384_830_183_803_849_4,
        0.689_767_334_985_100_004_55,
        0.148_103_976_427_480_074_59,
        0.015_198_666_563_616_457_196_6,
        5.475_938_084_995_344_946e-4,
        1.050_750_071_644_416_843_24e-9,
    ];
    pub(super) const E: [f64; 8] = [
        6.657_904_643_501_103_777_2,
        5.463_784_911_164_114_369_9,
        1.784_826_539_917_291_335_8,
        0.296_560_571_828_504_891_23,
        0.026_532_189_526_576_123_093,
        0.001_242_660_947_388_078_438_6,
        2.711_555_568_743_487_578_15e-5,
        2.010_334_399_292_288_132_65e-7,
    ];
    pub(super) const F: [f64; 8] = [
        1.0,
        0.599_832_206_555_887_937_69,
        0.136_929_880_922_735_805_31,
        0.014_875_361_290_850_614_852_5,
        7.868_691_311_456_132_591e-4,
        1.846_318_317_510_054_681_8e-5,
        1.421_511_758_316_445_888_7e-7,
        2.044_263_103_389_939_785_64e-15,
    ];
}
use as241::{A, B, C, D, E, F};

/// Φ⁻¹(p) for p ∈ (0, 1) by AS 241 (PPND16). Callers pass p from [`open_uniform`],
/// which is never 0 or 1 (there `ln` would be −∞).
fn inverse_normal_cdf(p: f64) -> f64 {
    if (p - 0.5).abs() <= CENTRAL { central_quantile(p) } else { tail_quantile(p) }
}

/// AS 241's central region: |p − ½| ≤ 0.425.
const CENTRAL: f64 = 0.425;

/// AS 241's rational function of the central region (the quantile for |p − ½| ≤ 0.425;
/// outside it a finite value of no meaning).
#[inline]
fn central_quantile(p: f64) -> f64 {
    let q = p - 0.5;
    let r = 0.180_625 - q * q;
    q * horner(&A, r) / horner(&B, r)
}

/// AS 241's tails, |p − ½| > 0.425.
fn tail_quantile(p: f64) -> f64 {
    let q = p - 0.5;
    let tail = if q < 0.0 { p } else { 1.0 - p };
    let r = (-portable_ln(tail)).sqrt();
    let z = if r <= 5.0 {
        let t = r - 1.6;
        horner(&C, t) / horner(&D, t)
    } else {
        let t = r - 5.0;
        horner(&E, t) / horner(&F, t)
    };
    if q < 0.0 { -z } else { z }
}

/// ln 2 split so that `e · LN2_HI` is exact for |e| < 2¹¹ (fdlibm's split, given as bits).
const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);

/// ln x for a positive normal x, from IEEE basic operations only (so bit-identical on every
/// platform, unlike `f64::ln`, which calls the platform's libm). x = m·2ᵉ with
/// m ∈ [√½, √2); ln m = 2 atanh t, t = (m − 1)/(m + 1), |t| ≤ 0.172, by its odd series to
/// t²³ (truncation below 1e-18 relative). Accurate to a few ulp; callers here pass
/// x ∈ [2⁻⁵³, 0.075].
fn portable_ln(x: f64) -> f64 {
    let bits = x.to_bits();
    let mut e = ((bits >> 52) & 0x7ff) as i64 - 1023;
    let mut m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    if m > std::f64::consts::SQRT_2 {
        m *= 0.5; // exact
        e += 1;
    }
    let t = (m - 1.0) / (m + 1.0);
    let s = t * t;
    // 1 + s/3 + s²/5 + … + s¹¹/23
    let mut series = 0.0;
    for k in (0..12).rev() {
        series = series * s + 1.0 / f64::from(2 * k + 1);
    }
    let ef = e as f64;
    ef * LN2_HI + (2.0 * t * series + ef * LN2_LO)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_seeded_generator_gives_the_bits_of_the_three_round_key() {
        for k in 0..5000u64 {
            let (seed, agent, tick, beam) =
                (k.wrapping_mul(0x9e37_79b9), (k % 7) as u32, k / 5, (k % 1083) as u32);
            let direct = inverse_normal_cdf(keyed_open_uniform(seed, agent, tick, beam));
            assert_eq!(KeyedNormal::new(seed).sample(agent, tick, beam).to_bits(), direct.to_bits());
        }
    }

    #[test]
    fn fill_gives_the_bits_of_sample_for_every_beam_of_a_run_of_keys() {
        let g = KeyedNormal::new(2026);
        // Long enough for several passes and a short last one, and every region of AS 241.
        let mut out = vec![0.0; 3 * FILL_CHUNK + 17];
        let (mut tails, mut far) = (0, 0);
        for tick in 0..40u64 {
            g.fill(3, tick, 100, &mut out);
            for (j, v) in out.iter().enumerate() {
                assert_eq!(v.to_bits(), g.sample(3, tick, 100 + j as u32).to_bits(), "tick {tick} beam {j}");
                tails += usize::from(v.abs() > 1.5);
                far += usize::from(v.abs() > 3.0);
            }
        }
        assert!(tails > 0 && far > 0, "{tails} {far}");
    }

    #[test]
    fn the_same_key_gives_the_same_bits() {
        for k in 0..1000u64 {
            let a = keyed_standard_normal(42, 3, k, (k % 1083) as u32);
            let b = keyed_standard_normal(42, 3, k, (k % 1083) as u32);
            assert_eq!(a.to_bits(), b.to_bits());
        }
    }

    #[test]
    fn a_change_in_any_key_field_changes_the_value() {
        for k in 0..2000u64 {
            let (seed, agent, tick, beam) = (k.wrapping_mul(7919), (k % 5) as u32, k / 3, (k % 1083) as u32);
            let base = keyed_standard_normal(seed, agent, tick, beam);
            assert_ne!(base, keyed_standard_normal(seed ^ 1, agent, tick, beam));
            assert_ne!(base, keyed_standard_normal(seed, agent + 1, tick, beam));
            assert_ne!(base, keyed_standard_normal(seed, agent, tick + 1, beam));
            assert_ne!(base, keyed_standard_normal(seed, agent, tick, beam + 1));
        }
    }

    #[test]
    fn values_over_100k_keys_have_zero_mean_unit_variance_and_normal_tails() {
        let n = 100_000u64;
        let (mut sum, mut sum_sq, mut sum_4, mut beyond_2) = (0.0, 0.0, 0.0, 0u64);
        for k in 0..n {
            let z = keyed_standard_normal(2026, (k % 4) as u32 + 1, k / 1083, (k % 1083) as u32);
            assert!(z.is_finite());
            sum += z;
            sum_sq += z * z;
            sum_4 += z * z * z * z;
            beyond_2 += u64::from(z.abs() > 2.0);
        }
        let nf = n as f64;
        let mean = sum / nf;
        let var = sum_sq / nf - mean * mean;
        // Standard errors: mean 1/√n = 0.0032; variance √(2/n) = 0.0045; E z⁴ = 3 with
        // s.e. √(96/n) = 0.031; P(|z| > 2) = 0.0455 with s.e. 0.00066. Bounds at ~5 s.e.
        assert!(mean.abs() < 0.016, "mean {mean}");
        assert!((var - 1.0).abs() < 0.023, "variance {var}");
        assert!((sum_4 / nf - 3.0).abs() < 0.16, "fourth moment {}", sum_4 / nf);
        assert!((beyond_2 as f64 / nf - 0.0455).abs() < 0.0033, "tail {beyond_2}");
    }

    #[test]
    #[allow(clippy::excessive_precision)] // reference digits as mpmath printed them
    fn inverse_cdf_matches_high_precision_quantiles_in_all_three_regions() {
        // Reference values from mpmath at 30 digits: √2 erfinv(2p − 1).
        let cases = [
            (0.3, -0.524_400_512_708_040_784),
            (0.975, 1.959_963_984_540_054_236),
            (0.02, -2.053_748_910_631_823_053),
            (0.001, -3.090_232_306_167_813_542),
            (1e-10, -6.361_340_902_404_056_205),
            (1e-12, -7.034_483_825_301_131_930),
            (1e-16, -8.222_082_216_130_435_615),
        ];
        for (p, z) in cases {
            let got = inverse_normal_cdf(p);
            assert!((got - z).abs() <= 4e-15 * z.abs(), "p {p}: {got} vs {z}");
        }
        assert_eq!(inverse_normal_cdf(0.5), 0.0);
    }

    #[test]
    fn portable_ln_agrees_with_the_platform_ln_to_a_few_ulp() {
        let mut x = 2f64.powi(-54);
        while x < 1.0 {
            let (ours, std) = (portable_ln(x), x.ln());
            assert!((ours - std).abs() <= 4.0 * f64::EPSILON * std.abs().max(1.0), "x {x}");
            x *= 1.013_7;
        }
    }

    #[test]
    fn keyed_uniform_is_strictly_inside_the_unit_interval() {
        for k in 0..10_000u64 {
            let u = keyed_open_uniform(k, 1, k, 7);
            assert!(u > 0.0 && u < 1.0);
        }
        // The extreme hashes map to the extreme odd multiples of 2⁻⁵³, not to 0 or 1.
        assert_eq!(open_uniform(u64::MAX), 1.0 - 2f64.powi(-53));
        assert_eq!(open_uniform(0), 2f64.powi(-53));
        let (lo, hi) = (inverse_normal_cdf(open_uniform(0)), inverse_normal_cdf(open_uniform(u64::MAX)));
        assert!(lo < -8.0 && lo > -8.5 && hi == -lo, "{lo} {hi}");
    }
}
