//! Φ⁻¹ by Wichura's AS 241 (PPND16, Appl. Statist. 37(3), 1988; relative error about
//! 1e-16), with `+ − × ÷`, `sqrt` and [`super::portable_ln`]: the keyed noise's sampler
//! before the ziggurat, kept as the tests' reference quantile function (the bins of the
//! chi-square test, the quantiles the Kolmogorov–Smirnov test inverts).

use super::portable_ln;

/// Evaluates Σ c_i t^i by Horner's rule (coefficients lowest order first).
#[inline]
fn horner(c: &[f64], t: f64) -> f64 {
    c.iter().rev().fold(0.0, |acc, &ci| acc * t + ci)
}

/// AS 241 (PPND16) coefficients, lowest order first, with the paper's digits (more than an
/// f64 holds) so they can be checked against the publication by eye.
#[allow(clippy::excessive_precision)]
mod coefficients {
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
use coefficients::{A, B, C, D, E, F};

/// Φ⁻¹(p) for p ∈ (0, 1) by AS 241 (PPND16). Callers pass p from [`super::open_uniform`],
/// which is never 0 or 1 (there `ln` would be −∞).
pub(super) fn inverse_normal_cdf(p: f64) -> f64 {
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
