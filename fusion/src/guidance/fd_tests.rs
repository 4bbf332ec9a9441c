//! Every row of the guidance systems checked against a finite difference of the rate it
//! constrains (SPEC §5, §6), over random geometries, and shown to catch a wrong sign.

use super::rows::{cone_coef, cone_target_term};
use super::*;
use lasso_core::kinematics::{RelativeState, unicycle_accel, weighted_sum};
use proptest::prelude::*;

const H: f64 = 1e-5;

/// A world: agents with controls, a target with its lateral acceleration.
#[derive(Debug, Clone)]
struct World {
    agents: Vec<AgentKin>,
    u: Vec<[f64; 2]>,
    target: TargetView,
    lambda: Vec<f64>,
}

impl World {
    /// Positions and velocities at time t under constant accelerations (exact to O(t³),
    /// enough for a central difference of first derivatives at t = 0).
    fn at(&self, t: f64) -> (Vec<(Vec2, Vec2)>, (Vec2, Vec2)) {
        let ag = self
            .agents
            .iter()
            .zip(&self.u)
            .map(|(a, u)| {
                let acc = unicycle_accel(a.speed_mps, a.heading_rad, u[0], u[1]);
                (a.position + a.velocity() * t + acc * (0.5 * t * t), a.velocity() + acc * t)
            })
            .collect();
        let tv = self.target.velocity;
        let normal = Vec2::new(-tv.y, tv.x) * (1.0 / tv.norm());
        let acc = normal * self.target.lateral_accel_mps2;
        let tg = (self.target.position + tv * t + acc * (0.5 * t * t), tv + acc * t);
        (ag, tg)
    }

    fn rel_x(&self, t: f64) -> RelativeState {
        let (ag, (pt, vt)) = self.at(t);
        let px = weighted_sum(&self.lambda, ag.iter().map(|a| a.0));
        let vx = weighted_sum(&self.lambda, ag.iter().map(|a| a.1));
        RelativeState::between(px, vx, pt, vt)
    }

    fn rel_pair(&self, i: usize, j: usize, t: f64) -> RelativeState {
        let (ag, _) = self.at(t);
        RelativeState::between(ag[i].0, ag[i].1, ag[j].0, ag[j].1)
    }

    fn rel_agent_target(&self, k: usize, t: f64) -> RelativeState {
        let (ag, (pt, vt)) = self.at(t);
        RelativeState::between(ag[k].0, ag[k].1, pt, vt)
    }

    /// End agent k's signed miss distance d_k = q × w / |w| of the target at time t
    /// (`guidance.grip_outer_side`, grip.rs module documentation), from the positions.
    fn signed_miss(&self, k: usize, t: f64) -> f64 {
        let (ag, (pt, vt)) = self.at(t);
        let (q, w) = (ag[k].0 - pt, ag[k].1 - vt);
        q.cross(w) / w.norm()
    }

    fn u_flat(&self) -> Vec<f64> {
        self.u.iter().flat_map(|u| u.iter().copied()).collect()
    }
}

/// Central difference with one Richardson step (error O(h⁴)): the grip law far from the
/// target commands turn rates of 100 rad/s and more, where a plain central difference is off
/// by (a h / V)².
fn fd(f: impl Fn(f64) -> f64) -> f64 {
    let d = |h: f64| (f(h) - f(-h)) / (2.0 * h);
    (4.0 * d(H / 2.0) - d(H)) / 3.0
}

/// (predicted rate from the row, finite-difference rate, scale) for every row of the caging
/// system: ẏ_X = a_B term − A₀·U; V̇_r,ij = V_θ²/r + A_e·U; θ̈_1n = (A·U − 2 V_θ V_r / r) / r.
fn caging_checks(w: &World, a: &nalgebra::DMatrix<f64>, graph: &RigidGraph) -> Vec<(f64, f64)> {
    let u = nalgebra::DVector::from_vec(w.u_flat());
    let au = a * &u;
    let mut out = Vec::new();
    let rel = w.rel_x(0.0);
    let cone = lasso_core::cone::Cone::evaluate(&rel, w.target.radius_m).unwrap();
    let radius = w.target.radius_m;
    let y_dot = fd(|t| lasso_core::cone::Cone::evaluate(&w.rel_x(t), radius).unwrap().y_m2);
    out.push((cone_target_term(&cone, &w.target, rel.theta_rad) - au[0], y_dot));
    for (e, &(i, j)) in graph.edges.iter().enumerate() {
        let r = w.rel_pair(i, j, 0.0);
        let vr_dot = fd(|t| w.rel_pair(i, j, t).v_r_mps);
        out.push((r.v_theta_mps * r.v_theta_mps / r.r_m + au[1 + e], vr_dot));
    }
    let n = w.agents.len();
    let r = w.rel_pair(0, n - 1, 0.0);
    let theta_ddot = fd(|t| w.rel_pair(0, n - 1, t).theta_rate());
    out.push(((au[a.nrows() - 1] - 2.0 * r.v_theta_mps * r.v_r_mps / r.r_m) / r.r_m, theta_ddot));
    out
}

fn close(pred: f64, fd: f64) -> bool {
    (pred - fd).abs() <= 1e-5 * (1.0 + pred.abs().max(fd.abs()))
}

fn world_strategy(n: usize) -> impl Strategy<Value = World> {
    (
        proptest::collection::vec(
            (-30.0f64..30.0, -30.0f64..30.0, 3.0f64..15.0, -3.2f64..3.2, -1.0f64..1.0, -1.0f64..1.0),
            n,
        ),
        (40.0f64..200.0, -3.2f64..3.2, 1.0f64..8.0, -3.2f64..3.2, -1.0f64..1.0, 1.0f64..8.0),
    )
        .prop_map(move |(ags, (range, bearing, vb, beta, ab, radius))| World {
            agents: ags
                .iter()
                .map(|&(x, y, v, h, _, _)| AgentKin {
                    position: Vec2::new(x, y),
                    speed_mps: v,
                    heading_rad: h,
                })
                .collect(),
            u: ags.iter().map(|&(.., ua, uv)| [ua, uv]).collect(),
            target: TargetView {
                position: Vec2::from_angle(bearing) * range,
                velocity: Vec2::from_angle(beta) * vb,
                lateral_accel_mps2: ab,
                radius_m: radius,
            },
            lambda: vec![1.0 / n as f64; n],
        })
}

fn params(w: &World) -> CagingParams {
    CagingParams {
        lambda: w.lambda.clone(),
        w: -0.5 * w.target.radius_m * w.target.radius_m,
        k_cone: 1.0,
        open_end: rows::OpenEndGains { k1: 1.0, k2: 0.25, desired_rad: -0.2, desired_rate_radps: 0.0 },
        link_kp: 1.0,
        link_kd: 2.0,
    }
}

fn well_separated(w: &World) -> bool {
    let n = w.agents.len();
    (0..n).all(|i| (i + 1..n).all(|j| (w.agents[i].position - w.agents[j].position).norm() > 2.0))
        && w.rel_x(0.0).v_r_mps.hypot(w.rel_x(0.0).v_theta_mps) > 0.5
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn every_caging_row_matches_a_finite_difference_of_its_rate(w in (3usize..7).prop_flat_map(world_strategy)) {
        prop_assume!(well_separated(&w));
        let graph = RigidGraph::chain_with_braces(w.agents.len());
        let rest = vec![1.0; graph.edges.len()];
        let sys = CagingSystem::assemble(&w.agents, &w.target, &graph, &rest, &params(&w), true).unwrap();
        for (row, (pred, fdv)) in caging_checks(&w, &sys.dense().0, &graph).into_iter().enumerate() {
            prop_assert!(close(pred, fdv), "row {}: predicted {} vs finite difference {}", row, pred, fdv);
        }
    }

    #[test]
    fn the_held_cone_row_is_the_cone_row_with_k_zero_its_rate_checked_and_bounded_by_a_b(w in (3usize..7).prop_flat_map(world_strategy)) {
        // `CagingSystem::hold_cone` (`guidance.grip_cone_hold_inside`): the same A, the right
        // side of K = 0, to the bit; its ẏ_X by finite differences; |rhs| ≤ |a_B| |∇y|.
        prop_assume!(well_separated(&w));
        let graph = RigidGraph::chain_with_braces(w.agents.len());
        let rest = vec![1.0; graph.edges.len()];
        let p = params(&w);
        let mut held = CagingSystem::assemble(&w.agents, &w.target, &graph, &rest, &p, true).unwrap();
        let driven = held.rows.cone_rhs;
        held.hold_cone(&w.target);
        let zero = CagingParams { k_cone: 0.0, ..p.clone() };
        let k0 = CagingSystem::assemble(&w.agents, &w.target, &graph, &rest, &zero, true).unwrap();
        prop_assert_eq!(held.dense(), k0.dense());
        let e = held.cone_x.y_m2 - p.w;
        prop_assert!((driven - held.rows.cone_rhs - p.k_cone * e).abs() <= 1e-9 * (1.0 + driven.abs()));
        let (pred, fdv) = caging_checks(&w, &held.dense().0, &graph)[0];
        prop_assert!(close(pred, fdv), "held cone row: predicted {} vs finite difference {}", pred, fdv);
        let grad = held.cone_x.dy_dvtheta.hypot(held.cone_x.dy_dvr);
        prop_assert!(held.rows.cone_rhs.abs() <= w.target.lateral_accel_mps2.abs() * grad * (1.0 + 1e-12));
    }

    #[test]
    fn the_caging_solution_satisfies_every_row_where_a_has_full_row_rank(w in (3usize..9).prop_flat_map(world_strategy)) {
        prop_assume!(well_separated(&w));
        let graph = RigidGraph::chain_with_braces(w.agents.len());
        let rest = vec![1.0; graph.edges.len()];
        let sys = CagingSystem::assemble(&w.agents, &w.target, &graph, &rest, &params(&w), true).unwrap();
        // Conditioning of the row-normalised A, as the solver sees it.
        let (a, y) = sys.dense();
        let mut an = a.clone();
        for r in 0..an.nrows() {
            let norm = an.row(r).norm();
            an.row_mut(r).scale_mut(1.0 / norm);
        }
        let sv = an.svd(false, false).singular_values;
        let well_conditioned = sv.min() > 1e-6 * sv.max();
        match sys.solve(SolverKind::Structured) {
            Ok(u) => prop_assert!((&a * &u - &y).norm() <= 1e-9 * y.norm() + 1e-12),
            // Near-singular geometries must be reported, never returned as a wrong solution.
            Err(GuidanceError::Solve(SolveError::RankDeficient { .. } | SolveError::Residual { .. })) => {
                prop_assert!(!well_conditioned, "a well-conditioned A (σ ratio {}) was not solved", sv.min() / sv.max());
            }
            Err(e) => prop_assert!(false, "unexpected error {}", e),
        }
    }

    #[test]
    fn the_grip_law_drives_y_k_at_minus_k_g_y_k_and_holds_the_neighbour_link(
        w in world_strategy(4), end in 0usize..2,
    ) {
        prop_assume!(well_separated(&w));
        let (k, m) = if end == 0 { (0, 1) } else { (3, 2) };
        let g = GripParams::exact(1.3);
        let Ok(uk) = grip_end_agent(&w.agents, &w.target, k, m, w.u[m], &g) else { return Ok(()) };
        // Beyond 1e3 m/s² the engine declares divergence (SPEC §11) and never applies the law;
        // there the 2 × 2 system is near-singular and a finite difference says nothing.
        let a_k = uk[1].hypot(w.agents[k].speed_mps * uk[0]);
        prop_assume!(a_k < lasso_core::DIVERGENCE_ACCEL_MPS2);
        let mut w2 = w.clone();
        w2.u[k] = uk;
        let radius = w.target.radius_m;
        let y = lasso_core::cone::Cone::evaluate(&w2.rel_agent_target(k, 0.0), radius).unwrap().y_m2;
        let y_dot = fd(|t| lasso_core::cone::Cone::evaluate(&w2.rel_agent_target(k, t), radius).unwrap().y_m2);
        prop_assert!(close(-1.3 * y, y_dot), "ẏ_k = {} but −k_g y_k = {} (u_k = {:?})", y_dot, -1.3 * y, uk);
        let vr_dot = fd(|t| w2.rel_pair(k, m, t).v_r_mps);
        prop_assert!(vr_dot.abs() <= 1e-5 * (1.0 + w2.agents[k].speed_mps), "V̇_r,km = {}", vr_dot);
    }
}

/// (ḋ_k predicted by the outer-side grip row, −k_g (d_k − s_k R); ḋ_k by finite
/// difference; V̇_r,km by finite difference) with end agent k's controls `uk` applied.
fn outer_grip_check(w: &World, k: usize, m: usize, uk: [f64; 2], k_g: f64) -> (f64, f64, f64) {
    let mut w2 = w.clone();
    w2.u[k] = uk;
    let side = super::grip::outer_side(&w.agents, w.target.position, k, m);
    let goal = -k_g * (w2.signed_miss(k, 0.0) - side * w.target.radius_m);
    (goal, fd(|t| w2.signed_miss(k, t)), fd(|t| w2.rel_pair(k, m, t).v_r_mps))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn the_outer_side_grip_law_drives_d_k_at_minus_k_g_d_k_minus_s_k_r_and_holds_the_link(
        w in world_strategy(4), end in 0usize..2,
    ) {
        prop_assume!(well_separated(&w));
        let (k, m) = if end == 0 { (0, 1) } else { (3, 2) };
        let g = GripParams { outer_side: true, ..GripParams::exact(1.3) };
        let Ok(uk) = grip_end_agent(&w.agents, &w.target, k, m, w.u[m], &g) else { return Ok(()) };
        let a_k = uk[1].hypot(w.agents[k].speed_mps * uk[0]);
        prop_assume!(a_k < lasso_core::DIVERGENCE_ACCEL_MPS2);
        let (goal, d_dot, vr_dot) = outer_grip_check(&w, k, m, uk, 1.3);
        prop_assert!(close(goal, d_dot), "ḋ_k = {} but −k_g (d_k − s_k R) = {} (u_k = {:?})", d_dot, goal, uk);
        prop_assert!(vr_dot.abs() <= 1e-5 * (1.0 + w.agents[k].speed_mps), "V̇_r,km = {}", vr_dot);
    }
}

#[test]
fn the_outer_side_grip_row_passes_on_the_generic_geometry_and_fails_with_a_wrong_sign() {
    let mut w = generic_world();
    let g = GripParams { outer_side: true, ..GripParams::exact(1.0) };
    // The target ahead of agent 1's heading and at its lateral acceleration: both the
    // agent's and the target's terms of the row matter.
    w.target.position = Vec2::new(60.0, 90.0);
    for (k, m) in [(0, 1), (3, 2)] {
        let (c, y) =
            super::grip::grip_rows_framed(&w.agents, None, &w.target, k, m, w.u[m], &g, None).unwrap();
        let uk = super::grip::solve_grip_2x2(w.agents[k].speed_mps, c, y, &g).unwrap();
        let (goal, d_dot, vr_dot) = outer_grip_check(&w, k, m, uk, 1.0);
        assert!(close(goal, d_dot), "agent {k}: {goal} vs {d_dot}");
        assert!(vr_dot.abs() < 1e-6, "agent {k}: V̇_r = {vr_dot}");
        // The two ends go round on opposite sides.
        let side = |k, m| super::grip::outer_side(&w.agents, w.target.position, k, m);
        assert_eq!(side(0, 1), -side(3, 2));
        // A wrong sign of the turn coefficient, of the speed coefficient, of the target
        // term, or the other side: the same check fails.
        let term = super::grip::outer_graze_row(
            &rows::AgentFrame::of(&w.agents[k]),
            &TargetView { lateral_accel_mps2: 0.0, ..w.target },
            side(k, m),
            1.0,
        )
        .unwrap()
        .1;
        let target_term = y[0] - term;
        assert!(target_term.abs() > 1e-3, "agent {k}: the target term {target_term} does not matter here");
        let wrongs = [
            ([[-c[0][0], c[0][1]], c[1]], y),
            ([[c[0][0], -c[0][1]], c[1]], y),
            (c, [y[0] - 2.0 * target_term, y[1]]),
            (c, [y[0] - 2.0 * side(k, m) * w.target.radius_m, y[1]]),
        ];
        for (i, (cw, yw)) in wrongs.into_iter().enumerate() {
            let uw = super::grip::solve_grip_2x2(w.agents[k].speed_mps, cw, yw, &g).unwrap();
            let (goal, d_dot, _) = outer_grip_check(&w, k, m, uw, 1.0);
            assert!(!close(goal, d_dot), "agent {k}, wrong row {i} still passed: {goal} vs {d_dot}");
        }
    }
}

/// A fixed, generic geometry for the wrong-sign checks.
fn generic_world() -> World {
    let agents =
        [(13.6, 13.6, 10.0, 1.1), (5.0, 8.6, 9.0, 1.2), (5.0, -8.6, 11.0, 1.0), (13.6, -13.6, 10.5, 1.3)]
            .iter()
            .map(|&(x, y, v, h)| AgentKin { position: Vec2::new(x, y), speed_mps: v, heading_rad: h })
            .collect();
    World {
        agents,
        u: vec![[0.3, -0.7], [-0.2, 0.5], [0.4, 0.9], [-0.5, -0.3]],
        target: TargetView {
            position: Vec2::new(150.0, 120.0),
            velocity: Vec2::new(-5.0, 1.0),
            lateral_accel_mps2: 0.5,
            radius_m: 5.0,
        },
        lambda: vec![0.25; 4],
    }
}

#[test]
fn the_finite_difference_check_passes_on_the_generic_geometry() {
    let w = generic_world();
    let graph = RigidGraph::chain_with_braces(4);
    let sys = CagingSystem::assemble(&w.agents, &w.target, &graph, &[1.0; 5], &params(&w), true).unwrap();
    for (row, (pred, fdv)) in caging_checks(&w, &sys.dense().0, &graph).into_iter().enumerate() {
        assert!(close(pred, fdv), "row {row}: {pred} vs {fdv}");
    }
}

#[test]
fn a_deliberately_wrong_sign_in_any_row_fails_the_same_check() {
    let w = generic_world();
    let graph = RigidGraph::chain_with_braces(4);
    let sys = CagingSystem::assemble(&w.agents, &w.target, &graph, &[1.0; 5], &params(&w), true).unwrap();
    // Cone row: flip the sign of the ∂y/∂V_r term (the garbled thesis form's kind of error).
    let rel = w.rel_x(0.0);
    let mut cone = lasso_core::cone::Cone::evaluate(&rel, 5.0).unwrap();
    cone.dy_dvr = -cone.dy_dvr;
    let mut wrong = sys.dense().0;
    for (i, a) in w.agents.iter().enumerate() {
        let c = cone_coef(&cone, a, rel.theta_rad, 0.25);
        wrong[(0, 2 * i)] = c[0];
        wrong[(0, 2 * i + 1)] = c[1];
    }
    // Each link and the open-end row: flip the sign of agent i's u_α coefficient.
    for r in 1..wrong.nrows() {
        let col = (0..wrong.ncols()).find(|&c| wrong[(r, c)] != 0.0).unwrap();
        wrong[(r, col)] = -wrong[(r, col)];
    }
    for (row, (pred, fdv)) in caging_checks(&w, &wrong, &graph).into_iter().enumerate() {
        assert!(!close(pred, fdv), "row {row} with a wrong sign still passed: {pred} vs {fdv}");
    }
}

#[test]
fn heading_straight_at_a_resting_target_makes_the_grip_system_singular() {
    let mut w = generic_world();
    w.target = TargetView {
        position: Vec2::new(13.6, 60.0),
        velocity: Vec2::new(0.0, 1e-12),
        lateral_accel_mps2: 0.0,
        radius_m: 5.0,
    };
    w.agents[0].heading_rad = std::f64::consts::FRAC_PI_2;
    let r = grip_end_agent(&w.agents, &w.target, 0, 1, [0.0; 2], &GripParams::exact(1.0));
    assert!(matches!(r, Err(GuidanceError::GripSingular { agent: 1, .. })), "{r:?}");
}
