//! Random obstacle fields for campaigns (issue 14 item 5, `lasso campaign --obstacles N`):
//! N static discs placed, with keyed draws, in the corridor between the swarm and the part of
//! the target's path where the swarm meets it, never on the target's own path.
//!
//! The corridor: X₀ is the swarm's virtual point at t = 0 (SPEC §4) and I the point of the
//! target's path where a straight interception would meet it: the first t with
//! |p_B(t) − X₀| ≤ V̄ t, V̄ the agents' mean initial speed, p_B(t) the target's path under
//! its constant speed and turn rate (SPEC §1: β̇ = a_B / V_B), stepped at 0.05 s. A centre is
//! X₀ + s (I − X₀) + ℓ n̂, s uniform in [0.15, 0.85] along the corridor, ℓ uniform in
//! [−W, W] across it (n̂ ⟂ I − X₀, W the formation's largest distance from X₀ plus the radius).
//! A draw is kept when it lies at least R_B + R + [`PATH_CLEARANCE_M`] from the target's
//! path over the whole run, at least [`START_CLEARANCE_M`] beyond R from every agent and
//! chain link at t = 0, and at least [`GAP_M`] from the other obstacles' edges; otherwise it is
//! drawn again, up to [`OBSTACLE_ATTEMPTS`] times. The scenario with the field passes
//! [`Scenario::validate`].

use crate::formation::keyed_unit;
use crate::geometry::Vec2;
use crate::obstacle::segment_point_distance_m;
use crate::scenario::{MAX_OBSTACLES, ObstacleSpec, Scenario, ScenarioError};

/// The least gap between a drawn obstacle and the target's path (beyond both radii), m.
pub const PATH_CLEARANCE_M: f64 = 2.0;
/// The least gap between a drawn obstacle and the swarm (agents and chain links) at t = 0, m:
/// about 2 s at the swarm's 10 m/s, the time the avoidance's capped rows need to turn an
/// agent or the formation (5 m until issue 14's formation rows: fields drawn 5–10 m off the
/// swarm's first hard turn were collisions no law could avoid; with 20 m the thesis's
/// 3-obstacle campaign went from 18.5 % to 22.0 % contact on the same seeds).
pub const START_CLEARANCE_M: f64 = 20.0;
/// The least gap between two drawn obstacles' edges, m (so that a field stays passable).
pub const GAP_M: f64 = 4.0;
/// Draws per obstacle before the field counts as invalid.
pub const OBSTACLE_ATTEMPTS: u64 = 64;

/// N random static obstacles of one radius.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RandomObstacles {
    /// How many.
    pub count: usize,
    /// Their radius R, m.
    pub radius_m: f64,
}

fn invalid(key: &str, reason: String) -> ScenarioError {
    ScenarioError::Invalid { key: key.into(), reason }
}

/// The target's centre every 0.05 s over the run (constant speed, constant turn rate).
fn target_path(s: &Scenario) -> Vec<Vec2> {
    let t = &s.target;
    let dt = 0.05;
    let steps = (s.scenario.t_max_s / dt).ceil() as usize;
    let mut p = Vec2::from(t.position_m);
    let mut beta = t.heading_deg.to_radians();
    let rate = if t.speed_mps > 0.0 { t.lateral_accel_mps2 / t.speed_mps } else { 0.0 };
    let mut path = Vec::with_capacity(steps + 1);
    path.push(p);
    for _ in 0..steps {
        // The midpoint heading over the step: exact for the arc's chord direction.
        let mid = beta + 0.5 * rate * dt;
        p += Vec2::from_angle(mid) * (t.speed_mps * dt);
        beta += rate * dt;
        path.push(p);
    }
    path
}

impl RandomObstacles {
    /// Checks the parameters: 1 ≤ N ≤ MAX_OBSTACLES, R finite > 0.
    pub fn check(&self) -> Result<(), ScenarioError> {
        if !(1..=MAX_OBSTACLES).contains(&self.count) {
            return Err(invalid("obstacles", format!("must be 1 ..= {MAX_OBSTACLES}, got {}", self.count)));
        }
        if !(self.radius_m.is_finite() && self.radius_m > 0.0) {
            return Err(invalid(
                "obstacle_radius_m",
                format!("must be finite and > 0, got {}", self.radius_m),
            ));
        }
        Ok(())
    }

    /// `base` (validated) with a random field keyed by `seed` in place of its obstacles.
    pub fn draw(&self, base: &Scenario, seed: u64) -> Result<Scenario, ScenarioError> {
        self.check()?;
        let lambda = base.lambda_weights();
        let agents: Vec<Vec2> = base.agents.iter().map(|a| Vec2::from(a.position_m)).collect();
        let x0 = lambda.iter().zip(&agents).fold(Vec2::ZERO, |acc, (w, p)| acc + *p * *w);
        let speed = base.agents.iter().map(|a| a.speed_mps).sum::<f64>() / agents.len() as f64;
        let path = target_path(base);
        let dt = 0.05;
        let meet = path
            .iter()
            .enumerate()
            .find(|(k, p)| (**p - x0).norm() <= speed * dt * *k as f64)
            .map_or(*path.last().expect("a path"), |(_, p)| *p);
        let axis = meet - x0;
        let len = axis.norm();
        if len == 0.0 {
            return Err(invalid("obstacles", "the swarm starts where it meets the target".into()));
        }
        let n_hat = Vec2::new(-axis.y, axis.x) * (1.0 / len);
        let r = self.radius_m;
        let half_width = agents.iter().map(|p| (*p - x0).norm()).fold(0.0, f64::max) + r;
        let target_r = base.target.radius_m;
        let mut s = base.clone();
        s.obstacles.clear();
        let mut key = 0x0b57_ac1e_u64 << 20;
        for k in 0..self.count {
            let mut placed = false;
            for _ in 0..OBSTACLE_ATTEMPTS {
                let (u, v) = (keyed_unit(seed, key), keyed_unit(seed, key + 1));
                key += 2;
                let c = x0 + axis * (0.15 + 0.7 * u) + n_hat * (half_width * (2.0 * v - 1.0));
                let off_path = path
                    .windows(2)
                    .all(|w| segment_point_distance_m(w[0], w[1], c) >= target_r + r + PATH_CLEARANCE_M);
                let off_swarm = agents.iter().all(|p| (*p - c).norm() >= r + START_CLEARANCE_M)
                    && agents
                        .windows(2)
                        .all(|w| segment_point_distance_m(w[0], w[1], c) >= r + START_CLEARANCE_M);
                let apart = s
                    .obstacles
                    .iter()
                    .all(|o| (Vec2::from(o.position_m) - c).norm() >= o.radius_m + r + GAP_M);
                if off_path && off_swarm && apart {
                    s.obstacles.push(ObstacleSpec {
                        position_m: [c.x, c.y],
                        radius_m: r,
                        velocity_mps: [0.0, 0.0],
                    });
                    placed = true;
                    break;
                }
            }
            if !placed {
                return Err(invalid(
                    "obstacles",
                    format!(
                        "obstacle {} of {}: no valid place in {OBSTACLE_ATTEMPTS} draws",
                        k + 1,
                        self.count
                    ),
                ));
            }
        }
        s.validate()?;
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_field_is_keyed_valid_and_off_the_targets_path() {
        let field = RandomObstacles { count: 3, radius_m: 2.0 };
        let base = Scenario::default();
        let path = target_path(&base);
        for seed in 0..200 {
            let s = field.draw(&base, seed).unwrap();
            assert_eq!(s, field.draw(&base, seed).unwrap(), "seed {seed}: not reproducible");
            assert_eq!(s.obstacles.len(), 3);
            for o in &s.obstacles {
                let c = Vec2::from(o.position_m);
                let d = path
                    .windows(2)
                    .map(|w| segment_point_distance_m(w[0], w[1], c))
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    d >= base.target.radius_m + 2.0 + PATH_CLEARANCE_M,
                    "seed {seed}: {d} m from the path"
                );
            }
        }
        assert_ne!(field.draw(&base, 1).unwrap(), field.draw(&base, 2).unwrap());
    }

    #[test]
    fn bad_parameters_name_the_option() {
        let e = RandomObstacles { count: 0, radius_m: 2.0 }.draw(&Scenario::default(), 1).unwrap_err();
        assert!(e.to_string().contains("obstacles"), "{e}");
        let e = RandomObstacles { count: 3, radius_m: -1.0 }.draw(&Scenario::default(), 1).unwrap_err();
        assert!(e.to_string().contains("obstacle_radius_m"), "{e}");
    }
}
