//! Unicycle kinematics (SPEC §1) integrated with RK4 over one step with the controls held
//! (SPEC §10), after the agent's local limits (SPEC §11).

use lasso_core::integrate::HeadingStages;
use lasso_core::messages::{AgentState, Command, Header, limit_flags};
use lasso_core::scenario::{AgentSpec, LimitsSpec};

/// The agent's local limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentLimits {
    /// m/s.
    pub min_speed_mps: f64,
    /// m/s.
    pub max_speed_mps: f64,
    /// Largest |a|, m/s².
    pub max_accel_mps2: f64,
}

impl From<&LimitsSpec> for AgentLimits {
    fn from(l: &LimitsSpec) -> Self {
        AgentLimits {
            min_speed_mps: l.min_speed_mps,
            max_speed_mps: l.max_speed_mps,
            max_accel_mps2: l.max_accel_mps2,
        }
    }
}

/// The state at tick 0 of agent `id` (1-based) from its scenario table.
pub fn initial_state(id: u32, spec: &AgentSpec, run_id: u64) -> AgentState {
    AgentState {
        header: Header::new(id, run_id, 0, 0),
        position_m: spec.position_m,
        speed_mps: spec.speed_mps,
        heading_rad: spec.heading_deg.to_radians(),
        ..AgentState::default()
    }
}

/// Applies the limits to a command at the current speed: scales the acceleration vector to
/// `max_accel_mps2`, then cuts u_V so that the speed after `dt_s` stays within bounds.
/// Returns (u_α, u_V) and the [`limit_flags`] that acted.
pub fn limit_command(
    speed_mps: f64,
    u_alpha: f64,
    u_v: f64,
    dt_s: f64,
    lim: &AgentLimits,
) -> (f64, f64, u32) {
    if !(u_alpha.is_finite() && u_v.is_finite()) {
        return (0.0, 0.0, limit_flags::NON_FINITE_COMMAND);
    }
    let (mut ua, mut uv, mut flags) = (u_alpha, u_v, 0);
    let a2 = lasso_core::Vec2::new(uv, speed_mps * ua).norm_sq();
    // √a2 > max only if a2 > max² (√ is correctly rounded and monotone, and max ≥ 0 is a
    // double): when a2 is below the rounded max² (1 − 4ε) — itself below max², as
    // (1 + ε)² (1 − 4ε) < 1 — then √a2 ≤ max, the limit cannot act and the square root is
    // not needed (the same verdict and the same bits). A NaN or infinite a2, or a negative
    // max, fails the test and takes the old path.
    let m = lim.max_accel_mps2;
    if !(m >= 0.0 && a2 < m * m * (1.0 - 4.0 * f64::EPSILON)) {
        let a = a2.sqrt();
        if a > lim.max_accel_mps2 {
            let k = lim.max_accel_mps2 / a;
            ua *= k;
            uv *= k;
            flags |= limit_flags::ACCEL;
        }
    }
    let (uv, flags) = limit_speed(speed_mps, uv, dt_s, lim, flags);
    (ua, uv, flags)
}

/// [`limit_command`]'s second part: cuts u_V so that the speed after `dt_s` stays within
/// `[min_speed_mps, max_speed_mps]`, adding the flag that acted to `flags`.
fn limit_speed(speed_mps: f64, mut uv: f64, dt_s: f64, lim: &AgentLimits, mut flags: u32) -> (f64, u32) {
    let v_next = speed_mps + uv * dt_s;
    if v_next > lim.max_speed_mps {
        uv = ((lim.max_speed_mps - speed_mps) / dt_s).min(uv);
        flags |= limit_flags::MAX_SPEED;
    } else if v_next < lim.min_speed_mps {
        uv = ((lim.min_speed_mps - speed_mps) / dt_s).max(uv);
        flags |= limit_flags::MIN_SPEED;
    }
    (uv, flags)
}

/// d/dt of (x, y, V, α) at RK4 stage `stage` with the controls held; the heading's
/// (sin, cos) from `stages`, one `sin_cos` per step for RK4's four stages
/// (`HeadingStages`, SPEC §1: α̇ = u_α held, so the stage headings are its own).
#[inline]
fn deriv(stage: usize, s: [f64; 4], u_alpha: f64, u_v: f64, stages: &HeadingStages) -> [f64; 4] {
    let (sa, ca) = stages.at_stage(stage);
    [s[2] * ca, s[2] * sa, u_v, u_alpha]
}

/// One step of agent `state` under `cmd` (whose agent id must match; a foreign command is
/// ignored and zero is applied): limits, then RK4 over `dt_s`. The new state carries tick
/// + 1, `stamp_ns`, the applied controls and the limit flags.
pub fn step(state: &AgentState, cmd: &Command, dt_s: f64, lim: &AgentLimits, stamp_ns: u64) -> AgentState {
    let mut next = AgentState::default();
    step_into(state, cmd, dt_s, lim, stamp_ns, &mut next);
    next
}

/// [`step`] written into `next` (every field), so that a caller stepping a formation into
/// a buffer copies no state.
pub fn step_into(
    state: &AgentState,
    cmd: &Command,
    dt_s: f64,
    lim: &AgentLimits,
    stamp_ns: u64,
    next: &mut AgentState,
) {
    let (ua_raw, uv_raw) =
        if cmd.agent_id == state.agent_id() { (cmd.u_alpha_radps, cmd.u_v_mps2) } else { (0.0, 0.0) };
    let (ua, uv, flags) = limit_command(state.speed_mps, ua_raw, uv_raw, dt_s, lim);
    let s0 = [state.position_m[0], state.position_m[1], state.speed_mps, state.heading_rad];
    let stages = HeadingStages::new(state.heading_rad, ua, dt_s);
    let s1 = lasso_core::integrate::rk4_staged(s0, dt_s, |k, s| deriv(k, s, ua, uv, &stages));
    next.header = Header::new(state.agent_id(), state.header.run_id, state.header.tick + 1, stamp_ns);
    next.position_m = [s1[0], s1[1]];
    next.speed_mps = s1[2];
    next.heading_rad = s1[3];
    next.applied_u_alpha_radps = ua;
    next.applied_u_v_mps2 = uv;
    next.limit_flags = flags;
    next.reserved = 0;
    next.rejected = state.rejected;
}

#[cfg(test)]
mod tests {
    use super::*;

    const LOOSE: AgentLimits = AgentLimits { min_speed_mps: 0.0, max_speed_mps: 1e9, max_accel_mps2: 1e9 };

    fn agent(speed: f64, heading: f64) -> AgentState {
        AgentState {
            header: Header::new(1, 7, 0, 0),
            speed_mps: speed,
            heading_rad: heading,
            ..Default::default()
        }
    }

    fn cmd(ua: f64, uv: f64) -> Command {
        Command { agent_id: 1, u_alpha_radps: ua, u_v_mps2: uv, ..Default::default() }
    }

    #[test]
    fn a_constant_turn_follows_the_exact_circular_arc() {
        // V = 10, u_α = 0.5: a circle of radius 20 m; after 1 s the exact position is known.
        let mut s = agent(10.0, 0.0);
        for _ in 0..100 {
            s = step(&s, &cmd(0.5, 0.0), 0.01, &LOOSE, 0);
        }
        let (x, y) = (20.0 * 0.5f64.sin(), 20.0 * (1.0 - 0.5f64.cos()));
        assert!((s.position_m[0] - x).abs() < 1e-9 && (s.position_m[1] - y).abs() < 1e-9);
        assert!((s.heading_rad - 0.5).abs() < 1e-12);
        assert_eq!(s.header.tick, 100);
    }

    #[test]
    fn acceleration_limit_scales_the_command_and_is_flagged() {
        let lim = AgentLimits { max_accel_mps2: 5.0, ..LOOSE };
        let (ua, uv, f) = limit_command(10.0, 1.0, 0.0, 0.01, &lim);
        assert!((uv.hypot(10.0 * ua) - 5.0).abs() < 1e-12);
        assert_eq!(f, limit_flags::ACCEL);
    }

    /// `limit_command`'s acceleration limit as it was before the square-root-free test.
    fn limit_with_sqrt(
        speed_mps: f64,
        u_alpha: f64,
        u_v: f64,
        dt_s: f64,
        lim: &AgentLimits,
    ) -> (f64, f64, u32) {
        if !(u_alpha.is_finite() && u_v.is_finite()) {
            return (0.0, 0.0, limit_flags::NON_FINITE_COMMAND);
        }
        let (mut ua, mut uv, mut flags) = (u_alpha, u_v, 0);
        let a = lasso_core::Vec2::new(uv, speed_mps * ua).norm();
        if a > lim.max_accel_mps2 {
            let k = lim.max_accel_mps2 / a;
            ua *= k;
            uv *= k;
            flags |= limit_flags::ACCEL;
        }
        // The speed limit did not change: the function's own second part.
        let (uv, flags) = limit_speed(speed_mps, uv, dt_s, lim, flags);
        (ua, uv, flags)
    }

    #[test]
    fn the_accel_limit_without_a_square_root_acts_exactly_where_it_did() {
        let near = |x: f64| [x, f64::from_bits(x.to_bits() - 1), f64::from_bits(x.to_bits() + 1)];
        let bits = |(a, v, f): (f64, f64, u32)| (a.to_bits(), v.to_bits(), f);
        let mut acted = [0; 2];
        for &max in &[0.0, 1.0, 3.0, 5.0, 1e-300, 1e200, f64::INFINITY, -1.0] {
            let mut values = vec![0.0, 1.0, -2.5, 4.0, 1e155, 1e300, f64::INFINITY, f64::NAN];
            if max.is_finite() && max > 0.0 {
                for k in [1.0, 0.5, 0.6, 0.8, 1.0 / 2f64.sqrt()] {
                    values.extend(near(max * k));
                }
            }
            let values: Vec<f64> = values.iter().flat_map(|&v| [v, -v]).collect();
            let lim = AgentLimits { min_speed_mps: 0.0, max_speed_mps: 50.0, max_accel_mps2: max };
            for &speed in &[0.0, 1.0, 10.0, f64::INFINITY] {
                for &ua in &values {
                    for &uv in &values {
                        let got = limit_command(speed, ua, uv, 0.01, &lim);
                        let want = limit_with_sqrt(speed, ua, uv, 0.01, &lim);
                        assert_eq!(bits(got), bits(want), "speed {speed} ua {ua} uv {uv} max {max}");
                        acted[usize::from(want.2 & limit_flags::ACCEL != 0)] += 1;
                    }
                }
            }
        }
        // The limit acts on some commands and not on others, so both paths are seen.
        assert!(acted[0] > 0 && acted[1] > 0, "{acted:?}");
    }

    #[test]
    fn speed_stays_within_its_bounds() {
        let lim = AgentLimits { min_speed_mps: 2.0, max_speed_mps: 12.0, max_accel_mps2: 1e9 };
        let mut s = agent(10.0, 0.0);
        for _ in 0..500 {
            s = step(&s, &cmd(0.0, 50.0), 0.01, &lim, 0);
            assert!(s.speed_mps <= 12.0 + 1e-12);
        }
        assert_ne!(s.limit_flags & limit_flags::MAX_SPEED, 0);
        for _ in 0..500 {
            s = step(&s, &cmd(0.0, -50.0), 0.01, &lim, 0);
            assert!(s.speed_mps >= 2.0 - 1e-12);
        }
        assert_ne!(s.limit_flags & limit_flags::MIN_SPEED, 0);
    }

    #[test]
    fn a_nan_command_is_replaced_by_zero_and_flagged() {
        let s = step(&agent(10.0, 0.3), &cmd(f64::NAN, 1.0), 0.01, &LOOSE, 0);
        assert_eq!(s.limit_flags, limit_flags::NON_FINITE_COMMAND);
        assert!(s.position_m.iter().all(|v| v.is_finite()));
        assert_eq!(s.speed_mps, 10.0);
    }
}
