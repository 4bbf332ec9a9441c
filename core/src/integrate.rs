//! The classical fourth-order Runge–Kutta step with inputs held over the step (SPEC §10),
//! shared by the agents' and the target's motion so both integrate the same way.

/// One RK4 step of ẋ = f(x) over `dt_s`.
pub fn rk4<const N: usize>(s0: [f64; N], dt_s: f64, f: impl Fn([f64; N]) -> [f64; N]) -> [f64; N] {
    rk4_staged(s0, dt_s, |_, s| f(s))
}

/// [`rk4`] with the stage passed to `f` as well: `f(stage, x)` with stage 0 for k1 (at
/// x₀), 1 for k2 and k3 (at the half step) and 2 for k4 (at the full step), the index of
/// [`HeadingStages`]' headings. The same operations in the same order as [`rk4`], so the
/// same bits for an `f` that ignores the stage.
#[inline]
pub fn rk4_staged<const N: usize>(
    s0: [f64; N],
    dt_s: f64,
    f: impl Fn(usize, [f64; N]) -> [f64; N],
) -> [f64; N] {
    // dt/6 first: a division (about 15 cycles), whose quotient the last line waits for when
    // it is issued there; here it runs while the stages are evaluated (the same value).
    let sixth = dt_s / 6.0;
    let add = |s: [f64; N], k: [f64; N], h: f64| std::array::from_fn(|i| s[i] + h * k[i]);
    let k1 = f(0, s0);
    let k2 = f(1, add(s0, k1, dt_s / 2.0));
    let k3 = f(1, add(s0, k2, dt_s / 2.0));
    let k4 = f(2, add(s0, k3, dt_s));
    std::array::from_fn(|i| s0[i] + sixth * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

/// The (sin, cos) of a heading at RK4's stages when it turns at a rate held over the step
/// (SPEC §1 and §10: α̇ = u_α, β̇ = a_B / V_B), from one `sin_cos` instead of three.
///
/// With the rate ω held, [`rk4`] evaluates the heading at α (stage 1), α + ω dt/2 (stages 2
/// and 3, the same bits) and α + ω dt (stage 4). The last two are α rotated once and twice
/// by δ = ω dt/2, by the exact angle-addition formulas sin(α + δ) = sin α cos δ + cos α sin δ,
/// cos(α + δ) = cos α cos δ − sin α sin δ, with sin δ and cos δ from their Taylor series
/// ([`small_sin_cos`]). Each rotation adds about an ulp, so the values are within a few
/// 1e-16 of `sin_cos` of the stage's heading. A stage heading other than these three (or
/// |δ| too large for the series) falls back to `sin_cos`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadingStages {
    /// The stage headings α, α + ω dt/2, α + ω dt as [`rk4`] computes them, rad.
    angles_rad: [f64; 3],
    /// Their (sin, cos).
    trig: [(f64, f64); 3],
}

impl HeadingStages {
    /// The stages of one RK4 step of `dt_s` from `heading_rad` at `rate_radps`.
    pub fn new(heading_rad: f64, rate_radps: f64, dt_s: f64) -> HeadingStages {
        let half = dt_s / 2.0;
        // The stage headings exactly as `rk4` forms them: s + h k with k = ω.
        let angles_rad = [heading_rad, heading_rad + half * rate_radps, heading_rad + dt_s * rate_radps];
        // The step's first heading is the state's: its sin_cos is usually in the memo already
        // (fusion and the referee took it for the same state; the same bits).
        let (s0, c0) = crate::geometry::heading_sin_cos(heading_rad);
        let trig = match small_sin_cos(half * rate_radps) {
            Some((sd, cd)) => {
                let rotate = |(s, c): (f64, f64)| (s * cd + c * sd, c * cd - s * sd);
                let t1 = rotate((s0, c0));
                [(s0, c0), t1, rotate(t1)]
            }
            None => [(s0, c0), angles_rad[1].sin_cos(), angles_rad[2].sin_cos()],
        };
        HeadingStages { angles_rad, trig }
    }

    /// (sin, cos) of stage `stage` of [`rk4_staged`] (0: α, 1: α + ω dt/2, 2: α + ω dt).
    ///
    /// Where the heading's derivative is the held ω (so `rk4_staged` forms the stage
    /// headings exactly as [`HeadingStages::new`] does), this is
    /// `self.sin_cos(heading at that stage)` without comparing the heading's bits.
    #[inline]
    pub fn at_stage(&self, stage: usize) -> (f64, f64) {
        self.trig[stage]
    }

    /// (sin, cos) of the stage heading `heading_rad`.
    #[inline]
    pub fn sin_cos(&self, heading_rad: f64) -> (f64, f64) {
        let bits = heading_rad.to_bits();
        match self.angles_rad.iter().position(|a| a.to_bits() == bits) {
            Some(i) => self.trig[i],
            None => heading_rad.sin_cos(),
        }
    }
}

/// Largest |δ| that [`small_sin_cos`] takes, rad.
pub const SMALL_ANGLE_RAD: f64 = 0.05;

/// (sin δ, cos δ) for |δ| ≤ [`SMALL_ANGLE_RAD`] by their Taylor series, with `+ − ×` only:
/// sin to δ⁹ and cos to δ⁸, whose first omitted terms (δ¹¹/11!, δ¹⁰/10!) are below 3e-20
/// of the value there, far below an ulp. `None` for a larger or non-finite δ.
#[inline]
pub fn small_sin_cos(delta_rad: f64) -> Option<(f64, f64)> {
    // A NaN or a larger angle: no series.
    if delta_rad.is_nan() || delta_rad.abs() > SMALL_ANGLE_RAD {
        return None;
    }
    // Horner in t = δ² with the coefficients ±1/k! (multiplications only; each rounded
    // coefficient errs by 1e-16 of a term that is at most δ²/6 of the value).
    const S: [f64; 4] = [-1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362_880.0];
    const C: [f64; 4] = [-1.0 / 2.0, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40_320.0];
    let t = delta_rad * delta_rad;
    let sin = delta_rad + delta_rad * t * (S[0] + t * (S[1] + t * (S[2] + t * S[3])));
    let cos = 1.0 + t * (C[0] + t * (C[1] + t * (C[2] + t * C[3])));
    Some((sin, cos))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_sin_cos_agrees_with_sin_cos_to_an_ulp_and_refuses_large_angles() {
        let mut worst: f64 = 0.0;
        for k in -5000..=5000 {
            let d = SMALL_ANGLE_RAD * f64::from(k) / 5000.0;
            let (s, c) = small_sin_cos(d).unwrap();
            let (s_ref, c_ref) = d.sin_cos();
            worst = worst.max((s - s_ref).abs().max((c - c_ref).abs()));
        }
        assert!(worst <= 2.3e-16, "{worst:e}");
        assert_eq!(small_sin_cos(0.0), Some((0.0, 1.0)));
        assert!(small_sin_cos(SMALL_ANGLE_RAD * 1.001).is_none());
        assert!(small_sin_cos(f64::NAN).is_none());
    }

    #[test]
    fn heading_stages_give_the_sin_cos_of_every_stage_within_a_few_ulp() {
        for k in 0..2000 {
            let alpha = -7.0 + 0.007 * f64::from(k);
            let rate = 3.0 * (0.37 * f64::from(k)).sin();
            let st = HeadingStages::new(alpha, rate, 0.01);
            let seen = std::cell::Cell::new(0);
            let _ = rk4([alpha], 0.01, |s| {
                let (sn, cs) = st.sin_cos(s[0]);
                let (s_ref, c_ref) = s[0].sin_cos();
                assert!((sn - s_ref).abs() <= 6e-16 && (cs - c_ref).abs() <= 6e-16, "{alpha} {rate}");
                assert!(st.angles_rad.iter().any(|a| a.to_bits() == s[0].to_bits()));
                seen.set(seen.get() + 1);
                [rate]
            });
            assert_eq!(seen.get(), 4);
        }
        // A heading that is no stage's, and a turn too fast for the series: sin_cos itself.
        let st = HeadingStages::new(1.0, 30.0, 0.01);
        assert_eq!(st.sin_cos(2.0), 2f64.sin_cos());
        assert_eq!(st.sin_cos(1.0 + 0.005 * 30.0), (1.0 + 0.005 * 30.0f64).sin_cos());
    }

    #[test]
    fn the_stage_index_names_the_heading_rk4_forms_at_that_stage() {
        // With α̇ = ω held, rk4_staged's stage-k heading has the bits of HeadingStages'
        // heading k, so `at_stage(k)` is `sin_cos(heading)` bit for bit (fast turns too).
        for k in 0..2000 {
            let alpha = -7.0 + 0.007 * f64::from(k);
            let rate = 40.0 * (0.37 * f64::from(k)).sin();
            let st = HeadingStages::new(alpha, rate, 0.01);
            let seen = std::cell::Cell::new(0);
            let _ = rk4_staged([alpha, 1.0], 0.01, |stage, s| {
                assert_eq!(s[0].to_bits(), st.angles_rad[stage].to_bits(), "{alpha} {rate} {stage}");
                let (a, b) = (st.at_stage(stage), st.sin_cos(s[0]));
                assert_eq!((a.0.to_bits(), a.1.to_bits()), (b.0.to_bits(), b.1.to_bits()));
                seen.set(seen.get() + 1);
                [rate, -s[1]]
            });
            assert_eq!(seen.get(), 4);
        }
    }

    #[test]
    fn rk4_staged_gives_the_bits_of_rk4() {
        let f = |s: [f64; 3]| [s[1].sin(), -s[0] * s[2], 0.3 * s[0] - s[1]];
        let mut a = [0.3, -1.2, 2.5];
        let mut b = a;
        for _ in 0..500 {
            a = rk4(a, 0.013, f);
            b = rk4_staged(b, 0.013, |_, s| f(s));
            assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits));
        }
    }

    #[test]
    fn rk4_integrates_exponential_decay_to_fourth_order() {
        // ẋ = −x from 1 over 1 s in 100 steps: error ~ h⁴.
        let mut x = [1.0];
        for _ in 0..100 {
            x = rk4(x, 0.01, |s| [-s[0]]);
        }
        assert!((x[0] - (-1f64).exp()).abs() < 1e-9);
    }
}
