//! # lasso-target
//!
//! The target's motion, pure: a circle moving at constant speed V_B and turning with lateral
//! acceleration a_B, β̇ = a_B / V_B (SPEC §1), integrated with RK4 (SPEC §10). The target
//! process and the in-process engine both call [`step`].

pub mod process;

use lasso_core::integrate::HeadingStages;
use lasso_core::messages::{Header, TARGET_ID, TargetTruth};
use lasso_core::scenario::TargetSpec;

/// The truth at tick 0.
pub fn initial_truth(spec: &TargetSpec, run_id: u64) -> TargetTruth {
    TargetTruth {
        header: Header::new(TARGET_ID, run_id, 0, 0),
        position_m: spec.position_m,
        speed_mps: spec.speed_mps,
        heading_rad: spec.heading_deg.to_radians(),
        lateral_accel_mps2: spec.lateral_accel_mps2,
        radius_m: spec.radius_m,
    }
}

/// d/dt of (x, y, β) at RK4 stage `stage`; the heading's (sin, cos) from `stages` (the
/// turn rate is held, so the stage headings are its own).
#[inline]
fn deriv(stage: usize, speed: f64, turn_rate: f64, stages: &HeadingStages) -> [f64; 3] {
    let (sb, cb) = stages.at_stage(stage);
    [speed * cb, speed * sb, turn_rate]
}

/// The truth one step of `dt_s` later, stamped tick + 1 and `stamp_ns`.
pub fn step(truth: &TargetTruth, dt_s: f64, stamp_ns: u64) -> TargetTruth {
    let v = truth.speed_mps;
    let turn = if v > 0.0 { truth.lateral_accel_mps2 / v } else { 0.0 };
    let s0 = [truth.position_m[0], truth.position_m[1], truth.heading_rad];
    // One sin_cos for RK4's four stages (the turn rate is held; `HeadingStages`).
    let stages = HeadingStages::new(truth.heading_rad, turn, dt_s);
    let s1 = lasso_core::integrate::rk4_staged(s0, dt_s, |k, _| deriv(k, v, turn, &stages));
    TargetTruth {
        header: Header::new(TARGET_ID, truth.header.run_id, truth.header.tick + 1, stamp_ns),
        position_m: [s1[0], s1[1]],
        heading_rad: s1[2],
        ..*truth
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_turning_target_follows_its_circle_and_turns_left_for_positive_accel() {
        // V_B = 5, a_B = 0.5: turn radius 50 m, β̇ = 0.1 rad/s, counter-clockwise.
        let spec = TargetSpec { position_m: [0.0, 0.0], heading_deg: 0.0, ..TargetSpec::default() };
        let mut t = initial_truth(&spec, 1);
        for _ in 0..1000 {
            t = step(&t, 0.01, 0);
        }
        let (x, y) = (50.0 * 1f64.sin(), 50.0 * (1.0 - 1f64.cos()));
        assert!((t.position_m[0] - x).abs() < 1e-8 && (t.position_m[1] - y).abs() < 1e-8);
        assert!((t.heading_rad - 1.0).abs() < 1e-12);
        assert!(y > 0.0);
    }

    #[test]
    fn a_target_at_rest_stays_put() {
        let spec = TargetSpec { speed_mps: 0.0, lateral_accel_mps2: 0.0, ..TargetSpec::default() };
        let t0 = initial_truth(&spec, 1);
        let t1 = step(&t0, 0.01, 0);
        assert_eq!(t0.position_m, t1.position_m);
    }
}
