//! How a run ends (SPEC §11), and the checks of the world that decide it.

use lasso_core::geometry::point_in_polygon;
use lasso_core::messages::{AgentState, Command, TargetTruth};
use lasso_core::obstacle::{Near, Obstacle};
use serde::Serialize;

pub use lasso_core::DIVERGENCE_ACCEL_MPS2;

/// The end of a run. All are results; none is a crash.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum Outcome {
    /// An agent came within R + reach of the target centre.
    Contact {
        /// 1-based agent id (lowest wins a tie).
        agent: u32,
        /// Agent 1 or n (a gripper) made it.
        by_end_agent: bool,
        /// The target centre was inside the agents' polygon.
        caged: bool,
    },
    /// `t_max_s` passed without contact.
    Timeout,
    /// Two agents came closer than `min_separation_m`.
    AgentCollision {
        /// 1-based ids.
        agents: [u32; 2],
        /// Their distance, m.
        distance_m: f64,
    },
    /// An agent came within R_o of an obstacle's centre, or a chain link (which carries the
    /// rope) crossed an obstacle's disc (SPEC §13).
    ObstacleCollision {
        /// `agent 3` or `link (2, 3)`, 1-based ids.
        what: String,
        /// 1-based index of the obstacle in the scenario's `[[obstacles]]`.
        obstacle: usize,
        /// How far inside the disc, m (≥ 0).
        depth_m: f64,
    },
    /// A non-finite value, a speed at or below zero, or an acceleration beyond 1e3 m/s².
    Diverged {
        /// What diverged.
        reason: String,
    },
    /// A process died or stopped answering and the policy was to abort.
    Aborted {
        /// What happened.
        reason: String,
    },
    /// Ctrl-C.
    Interrupted,
    /// The run could not start: its scenario is invalid (a campaign draw, say).
    Invalid {
        /// Why.
        reason: String,
    },
}

impl Outcome {
    /// The JSON name: `contact`, `timeout`, `agent_collision`, `diverged`.
    pub fn name(&self) -> &'static str {
        match self {
            Outcome::Contact { .. } => "contact",
            Outcome::Timeout => "timeout",
            Outcome::AgentCollision { .. } => "agent_collision",
            Outcome::ObstacleCollision { .. } => "obstacle_collision",
            Outcome::Diverged { .. } => "diverged",
            Outcome::Aborted { .. } => "aborted",
            Outcome::Interrupted => "interrupted",
            Outcome::Invalid { .. } => "invalid",
        }
    }
}

/// Checks the commands of one tick against the states they act on: non-finite values and
/// accelerations beyond [`DIVERGENCE_ACCEL_MPS2`].
pub fn check_commands(states: &[AgentState], commands: &[Command]) -> Option<Outcome> {
    for (s, c) in states.iter().zip(commands) {
        let (u_v, u_n) = (c.u_v_mps2, s.speed_mps * c.u_alpha_radps);
        // The same verdict without `hypot` for every ordinary command: |u_v| + |u_n| ≤ D/2
        // (D = DIVERGENCE_ACCEL_MPS2; a NaN or ∞ fails the test) means both are finite and
        // √(u_v² + u_n²) ≤ |u_v| + |u_n| ≤ D/2 (1 + ε) for the sum's rounding, so `hypot`
        // (within an ulp) returns a finite a ≤ D/2 (1 + ε)² < D: neither branch below fires.
        if u_v.abs() + u_n.abs() <= 0.5 * DIVERGENCE_ACCEL_MPS2 {
            continue;
        }
        let a = u_v.hypot(u_n);
        if !a.is_finite() {
            return Some(Outcome::Diverged { reason: format!("agent {}: non-finite command", c.agent_id) });
        }
        if a > DIVERGENCE_ACCEL_MPS2 {
            return Some(Outcome::Diverged {
                reason: format!(
                    "agent {}: commanded acceleration {a:.3e} m/s² beyond {DIVERGENCE_ACCEL_MPS2:e}",
                    c.agent_id
                ),
            });
        }
    }
    None
}

/// The swarm's nearest approach to the obstacles at `t_s` (agents, and the chain links
/// between consecutive agents of `states`, survivors in degrade mode): clearance in m, what
/// and which obstacle. None without obstacles.
pub fn obstacle_clearance(
    states: &[AgentState],
    obstacles: &[Obstacle],
    t_s: f64,
) -> Option<(f64, String, usize)> {
    nearest_obstacle(states, obstacles, t_s).map(|(c, near, o)| (c, near_name(states, near), o))
}

/// [`obstacle_clearance`] with what is nearest as a [`Near`] (no name formatted, nothing
/// allocated for a formation of up to [`INLINE_AGENTS`] agents: the referee asks twice a
/// tick).
fn nearest_obstacle(states: &[AgentState], obstacles: &[Obstacle], t_s: f64) -> Option<(f64, Near, usize)> {
    if obstacles.is_empty() {
        return None;
    }
    if states.len() <= INLINE_AGENTS {
        let mut positions = [lasso_core::Vec2::default(); INLINE_AGENTS];
        for (p, s) in positions.iter_mut().zip(states) {
            *p = s.position();
        }
        lasso_core::obstacle::nearest(&positions[..states.len()], obstacles, t_s)
    } else {
        let positions: Vec<_> = states.iter().map(|s| s.position()).collect();
        lasso_core::obstacle::nearest(&positions, obstacles, t_s)
    }
}

/// Formations up to this size take their positions on the stack.
const INLINE_AGENTS: usize = 16;

/// `agent 3` or `link (2, 3)`, by the agents' ids.
fn near_name(states: &[AgentState], near: Near) -> String {
    match near {
        Near::Agent(i) => format!("agent {}", states[i - 1].agent_id()),
        Near::Link(i) => format!("link ({}, {})", states[i - 1].agent_id(), states[i].agent_id()),
    }
}

/// The smallest clearance to an obstacle at `t_s` ([`obstacle_clearance`]'s first value),
/// m; None without obstacles.
pub fn min_obstacle_clearance(states: &[AgentState], obstacles: &[Obstacle], t_s: f64) -> Option<f64> {
    nearest_obstacle(states, obstacles, t_s).map(|(c, _, _)| c)
}

/// A bound such that `x >= bound` implies `√x > limit` for the correctly rounded square
/// root, so that a caller comparing √x with `limit` can skip the root. `bound` = limit²
/// (1 + 8ε) rounded is at least limit² (1 + 5ε), so √x ≥ limit (1 + 2.5ε), above limit
/// by more than half an ulp of it: √x rounds above limit. NaN (no x passes) where that
/// argument needs care: a limit below 1e-150 (limit² may underflow) or not finite, or a
/// bound that overflows.
fn square_bound(limit: f64) -> f64 {
    let bound = limit * limit * (1.0 + 8.0 * f64::EPSILON);
    if limit >= 1e-150 && bound.is_finite() { bound } else { f64::NAN }
}

/// Checks the world at the end of a step (time `t_s`), in this order: divergence of a
/// state, a collision between agents, a collision with an obstacle (SPEC §13), contact with
/// the target (SPEC §6, §11). No interpolation within the step.
pub fn check_world(
    states: &[AgentState],
    truth: &TargetTruth,
    reach_m: f64,
    min_separation_m: f64,
    obstacles: &[Obstacle],
    t_s: f64,
) -> Option<Outcome> {
    for s in states {
        let finite = s.position_m.iter().all(|v| v.is_finite())
            && s.speed_mps.is_finite()
            && s.heading_rad.is_finite();
        if !finite {
            return Some(Outcome::Diverged { reason: format!("agent {}: non-finite state", s.agent_id()) });
        }
        if s.speed_mps <= 0.0 {
            return Some(Outcome::Diverged {
                reason: format!("agent {}: speed {} m/s at or below zero", s.agent_id(), s.speed_mps),
            });
        }
    }
    if !truth.position_m.iter().all(|v| v.is_finite()) {
        return Some(Outcome::Diverged { reason: "target: non-finite state".into() });
    }
    // A pair or an agent far beyond the distance that decides needs no square root: its
    // squared distance at or above `square_bound` of that distance means the verdict is
    // "no" ([`square_bound`]); otherwise the plain test, with the same bits, decides.
    let sep2 = square_bound(min_separation_m);
    for (i, a) in states.iter().enumerate() {
        for b in &states[i + 1..] {
            let d2 = (b.position() - a.position()).norm_sq();
            if d2 >= sep2 {
                continue;
            }
            let d = d2.sqrt();
            if d < min_separation_m {
                return Some(Outcome::AgentCollision { agents: [a.agent_id(), b.agent_id()], distance_m: d });
            }
        }
    }
    if let Some((c, near, obstacle)) = nearest_obstacle(states, obstacles, t_s)
        && c <= 0.0
    {
        return Some(Outcome::ObstacleCollision { what: near_name(states, near), obstacle, depth_m: -c });
    }
    let centre = truth.position();
    // The formation's ends: agents 1 and n, or the first and last survivor (degrade mode).
    let ends = [states.first(), states.last()].map(|s| s.map(|s| s.agent_id()));
    let touch_m = truth.radius_m + reach_m;
    let touch2 = square_bound(touch_m);
    let touches = |s: &&AgentState| {
        let d2 = (s.position() - centre).norm_sq();
        let beyond = d2 >= touch2;
        !beyond && d2.sqrt() <= touch_m
    };
    states.iter().find(touches).map(|s| {
        let poly: Vec<_> = states.iter().map(|s| s.position()).collect();
        Outcome::Contact {
            agent: s.agent_id(),
            by_end_agent: ends.contains(&Some(s.agent_id())),
            caged: point_in_polygon(centre, &poly),
        }
    })
}

#[cfg(test)]
mod check_commands_tests {
    use super::*;

    /// The verdict as it was computed before the `hypot`-free test: whether the command is
    /// refused, and why.
    fn verdict_with_hypot(speed: f64, u_alpha: f64, u_v: f64) -> Option<bool> {
        let a = u_v.hypot(speed * u_alpha);
        if !a.is_finite() {
            Some(false)
        } else if a > DIVERGENCE_ACCEL_MPS2 {
            Some(true)
        } else {
            None
        }
    }

    #[test]
    fn the_hypot_free_test_gives_the_verdict_of_hypot_on_ordinary_edge_and_special_commands() {
        let d = DIVERGENCE_ACCEL_MPS2;
        let near = |x: f64| [x, f64::from_bits(x.to_bits() - 1), f64::from_bits(x.to_bits() + 1)];
        let mut values = vec![0.0, -0.0, 1.0, -3.5, 0.5 * d, d, 0.7 * d, 2.0 * d, 1e300, f64::MIN_POSITIVE];
        values.extend(near(0.5 * d));
        values.extend(near(d));
        values.extend(near(d / 2f64.sqrt()));
        values.extend([f64::INFINITY, f64::NEG_INFINITY, f64::NAN]);
        let values: Vec<f64> = values.iter().flat_map(|&v| [v, -v]).collect();
        let mut state = AgentState::default();
        let mut command = Command::default();
        let mut refused = [0; 2];
        for &speed in &[0.0, 1.0, 10.0, f64::INFINITY] {
            for &u_alpha in &values {
                for &u_v in &values {
                    state.speed_mps = speed;
                    (command.u_alpha_radps, command.u_v_mps2) = (u_alpha, u_v);
                    let got = check_commands(std::slice::from_ref(&state), std::slice::from_ref(&command));
                    let got = got.map(|o| match o {
                        Outcome::Diverged { reason } => !reason.contains("non-finite"),
                        other => panic!("{other:?}"),
                    });
                    let want = verdict_with_hypot(speed, u_alpha, u_v);
                    assert_eq!(got, want, "speed {speed}, u_alpha {u_alpha}, u_v {u_v}");
                    if let Some(w) = want {
                        refused[usize::from(w)] += 1;
                    }
                }
            }
        }
        // Both refusals occur, so the test sees each branch.
        assert!(refused[0] > 0 && refused[1] > 0, "{refused:?}");
    }
}

#[cfg(test)]
mod check_world_tests {
    use super::*;
    use lasso_core::messages::Header;

    /// The verdicts as they were computed before the square-root-free tests: collision
    /// distance by `norm` (< the separation), contact by `norm` (≤ R + reach).
    fn verdict_with_sqrt(
        states: &[AgentState],
        truth: &TargetTruth,
        reach: f64,
        sep: f64,
    ) -> Option<Outcome> {
        for (i, a) in states.iter().enumerate() {
            for b in &states[i + 1..] {
                let d = (b.position() - a.position()).norm();
                if d < sep {
                    return Some(Outcome::AgentCollision {
                        agents: [a.agent_id(), b.agent_id()],
                        distance_m: d,
                    });
                }
            }
        }
        let centre = truth.position();
        let ends = [states.first(), states.last()].map(|s| s.map(|s| s.agent_id()));
        states.iter().find(|s| (s.position() - centre).norm() <= truth.radius_m + reach).map(|s| {
            let poly: Vec<_> = states.iter().map(|s| s.position()).collect();
            Outcome::Contact {
                agent: s.agent_id(),
                by_end_agent: ends.contains(&Some(s.agent_id())),
                caged: point_in_polygon(centre, &poly),
            }
        })
    }

    #[test]
    fn the_square_root_free_checks_give_the_verdicts_of_the_plain_ones_at_their_edges() {
        let near = |x: f64| (-3i64..=3).map(move |k| f64::from_bits((x.to_bits() as i64 + k) as u64));
        let agent = |id: u32, x: f64, y: f64| AgentState {
            header: Header::new(id, 1, 0, 0),
            position_m: [x, y],
            speed_mps: 1.0,
            ..AgentState::default()
        };
        let mut seen = [0usize; 3];
        for &limit in
            &[0.0, 1e-200, 1e-150, 0.3, 1.0, 2.0, 2.5, 7.3, 1e100, 1e160, f64::INFINITY, -1.0, f64::NAN]
        {
            let mut distances: Vec<f64> = vec![0.0, 1e-200, 0.1, 1.0, 3.0, 1e200, f64::MAX];
            if limit.is_finite() && limit > 0.0 {
                for k in [1.0, 1.0 / 3.0, 0.6, 0.8, 2f64.sqrt() / 2.0] {
                    distances.extend(near(limit * k));
                    distances.extend(near(limit / k));
                }
            }
            for &d in &distances {
                for &(cx, cy) in &[(1.0, 0.0), (0.6, 0.8), (0.28, 0.96)] {
                    // Collisions: two agents d·(cx, cy) apart, the target far away.
                    let far = TargetTruth { position_m: [1e6, 1e6], radius_m: 1.0, ..TargetTruth::default() };
                    let pair = [agent(1, 0.0, 0.0), agent(2, d * cx, d * cy)];
                    let want = verdict_with_sqrt(&pair, &far, 0.0, limit);
                    assert_eq!(check_world(&pair, &far, 0.0, limit, &[], 0.0), want, "pair {d} {limit}");
                    seen[usize::from(want.is_some())] += 1;
                    // Contact: one agent d·(cx, cy) from a target of radius limit − 0.25.
                    let target = TargetTruth {
                        position_m: [0.0, 0.0],
                        radius_m: limit - 0.25,
                        ..TargetTruth::default()
                    };
                    let one = [agent(1, d * cx, d * cy)];
                    let want = verdict_with_sqrt(&one, &target, 0.25, 0.0);
                    assert_eq!(check_world(&one, &target, 0.25, 0.0, &[], 0.0), want, "touch {d} {limit}");
                    seen[2] += usize::from(want.is_some());
                }
            }
        }
        // Each verdict occurs, so both paths are seen.
        assert!(seen.iter().all(|&n| n > 0), "{seen:?}");
    }
}
