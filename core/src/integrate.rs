//! The classical fourth-order Runge–Kutta step with inputs held over the step (SPEC §10),
//! shared by the agents' and the target's motion so both integrate the same way.

/// One RK4 step of ẋ = f(x) over `dt_s`.
pub fn rk4<const N: usize>(s0: [f64; N], dt_s: f64, f: impl Fn([f64; N]) -> [f64; N]) -> [f64; N] {
    let add = |s: [f64; N], k: [f64; N], h: f64| std::array::from_fn(|i| s[i] + h * k[i]);
    let k1 = f(s0);
    let k2 = f(add(s0, k1, dt_s / 2.0));
    let k3 = f(add(s0, k2, dt_s / 2.0));
    let k4 = f(add(s0, k3, dt_s));
    std::array::from_fn(|i| s0[i] + dt_s / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]))
}

#[cfg(test)]
mod tests {
    use super::*;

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
