//! Obstacles (SPEC §13, issue 14): the scenario keys, the referee's `obstacle_collision` and
//! `min_obstacle_clearance_m` (with the avoidance switched off, so that an obstacle on an
//! agent's path ends the run there), and the guidance's avoidance on the shipped obstacle
//! scenarios, each against the same file with the avoidance off.

mod common;

use lasso_core::Vec2;
use lasso_core::messages::command_flags;
use lasso_core::scenario::{ObstacleSpec, Scenario};
use lasso_world::{Engine, RunSummary};

fn run(s: &Scenario) -> RunSummary {
    s.validate().unwrap();
    Engine::new(s, 0).run(|_| {})
}

/// Where agent `id` (1-based) is at `t_s` in the free thesis engagement.
fn thesis_position(id: usize, t_s: f64) -> Vec2 {
    let mut at = None;
    Engine::new(&Scenario::default(), 0).run(|r| {
        if at.is_none() && r.t_s >= t_s {
            at = Some(r.states[id - 1].position());
        }
    });
    at.expect("the thesis runs past t_s")
}

#[test]
fn a_far_obstacle_leaves_the_engagement_as_it_was_and_reports_its_clearance() {
    let free = run(&Scenario::default());
    assert_eq!(free.min_obstacle_clearance_m, None);
    let mut s = Scenario::default();
    s.obstacles.push(ObstacleSpec { position_m: [-200.0, -200.0], radius_m: 4.0, velocity_mps: [0.0, 0.0] });
    let far = run(&s);
    assert_eq!((far.outcome.as_str(), far.t_contact_s), ("contact", free.t_contact_s));
    assert_eq!(far.trajectory_hash, free.trajectory_hash);
    let c = far.min_obstacle_clearance_m.expect("a clearance with an obstacle");
    // Agent 3 starts at (5, −8.6), the nearest the swarm comes to (−200, −200).
    let start = (Vec2::new(5.0, -8.6) - Vec2::new(-200.0, -200.0)).norm() - 4.0;
    assert!(c > 200.0 && c <= start + 1e-9, "clearance {c} m, start {start} m");
}

#[test]
fn an_obstacle_on_an_end_agents_path_ends_the_run_there_naming_both() {
    let mut s = Scenario::default();
    s.guidance.avoid_obstacles = false;
    let p = thesis_position(1, 3.0);
    s.obstacles.push(ObstacleSpec { position_m: [p.x, p.y], radius_m: 1.0, velocity_mps: [0.0, 0.0] });
    let r = run(&s);
    assert_eq!(r.outcome, "obstacle_collision", "{r:?}");
    let detail = r.outcome_detail.clone().unwrap();
    assert!(
        detail.contains("obstacle 1") && (detail.contains("agent 1") || detail.contains("link (1, 2)")),
        "{detail}"
    );
    assert!(r.t_end_s > 2.0 && r.t_end_s <= 3.0 + 1e-9, "{r:?}");
    assert!(r.min_obstacle_clearance_m.unwrap() <= 0.0, "{r:?}");
}

#[test]
fn a_moving_obstacle_that_sweeps_across_a_chain_link_is_a_collision_of_the_link() {
    // Midway between agents 2 (5, 8.6) and 3 (5, −8.6) at t = 2 s, where the link has moved
    // on: the obstacle crosses the x axis ahead of the swarm at speed, never near an agent.
    let mid = (thesis_position(2, 2.0) + thesis_position(3, 2.0)) * 0.5;
    let mut s = Scenario::default();
    s.guidance.avoid_obstacles = false;
    s.obstacles.push(ObstacleSpec {
        position_m: [mid.x, mid.y - 60.0],
        radius_m: 0.5,
        velocity_mps: [0.0, 30.0],
    });
    let r = run(&s);
    assert_eq!(r.outcome, "obstacle_collision", "{r:?}");
    assert!(r.outcome_detail.as_deref().unwrap().contains("link (2, 3)"), "{r:?}");
}

/// A shipped obstacle scenario's run, and the number of ticks the avoidance acted on.
fn run_counting_avoidance(s: &Scenario) -> (RunSummary, usize) {
    let mut avoided = 0;
    let summary = Engine::new(s, 0).run(|r| {
        avoided += usize::from(r.commands.iter().any(|c| c.flags & command_flags::AVOIDING != 0));
    });
    (summary, avoided)
}

fn avoids_and_grips(file: &str) {
    let s = common::scenario_file(file);
    let (r, avoided) = run_counting_avoidance(&s);
    assert_eq!(r.outcome, "contact", "{file}: {r:?}");
    assert_eq!(r.contact_by_end_agent, Some(true), "{file}: {r:?}");
    let clearance = r.min_obstacle_clearance_m.expect("a clearance with obstacles");
    assert!(clearance > 0.0, "{file}: clearance {clearance} m");
    assert!(avoided > 0, "{file}: the avoidance never acted");
    // The same world without the avoidance meets an obstacle: the test is not trivial.
    let mut off = s.clone();
    off.guidance.avoid_obstacles = false;
    let (r, avoided) = run_counting_avoidance(&off);
    assert_eq!(r.outcome, "obstacle_collision", "{file} without avoidance: {r:?}");
    assert_eq!(avoided, 0);
}

#[test]
fn the_swarm_steers_round_a_static_obstacle_on_an_end_agents_path_and_grips() {
    avoids_and_grips("obstacle-static.toml");
}

#[test]
fn the_swarm_lets_an_obstacle_cross_the_formation_and_grips() {
    avoids_and_grips("obstacle-crossing.toml");
}

#[test]
fn the_swarm_threads_a_field_of_five_obstacles_and_grips() {
    avoids_and_grips("obstacle-field.toml");
}

#[test]
fn obstacles_that_never_threaten_leave_the_trajectory_as_it_was_to_the_bit() {
    // The avoidance is wired in, but its rows enter only on a threat (SPEC §13).
    let free = run(&Scenario::default());
    let mut s = Scenario::default();
    s.obstacles.push(ObstacleSpec { position_m: [-60.0, 80.0], radius_m: 3.0, velocity_mps: [0.0, -1.0] });
    s.obstacles.push(ObstacleSpec { position_m: [200.0, 20.0], radius_m: 2.0, velocity_mps: [0.0, 0.0] });
    let (r, avoided) = run_counting_avoidance(&s);
    assert_eq!(avoided, 0);
    assert_eq!(r.trajectory_hash, free.trajectory_hash);
}

/// The obstacle file with thesis-lidar's sensing and estimation (closed loop: the laws fly
/// on the EKF from 6 s, the obstacles are fusion's tracks, SPEC §13) and `clutter` false
/// returns per scan.
fn in_lidar_closed_loop(file: &str, clutter: u32) -> Scenario {
    let lidar = common::scenario_file("thesis-lidar.toml");
    let mut s = common::scenario_file(file);
    s.sensing = lidar.sensing.clone();
    s.sensing.clutter_per_scan = clutter;
    s.estimation = lidar.estimation.clone();
    s.guidance.t_grip_s = lidar.guidance.t_grip_s;
    s.validate().unwrap();
    s
}

fn avoids_and_grips_with_lidar(file: &str) {
    for clutter in [0, 50] {
        let s = in_lidar_closed_loop(file, clutter);
        let (r, avoided) = run_counting_avoidance(&s);
        assert_eq!(r.outcome, "contact", "{file}, lidar, {clutter} clutter: {r:?}");
        assert_eq!(r.contact_by_end_agent, Some(true), "{file}, lidar, {clutter} clutter: {r:?}");
        assert!(r.min_obstacle_clearance_m.is_some_and(|c| c > 0.0), "{r:?}");
        assert!(avoided > 0, "{file}: the avoidance never acted on the tracks");
        assert!(r.fixes.is_some_and(|f| f > 200), "{file}: {r:?}");
        let mut off = s.clone();
        off.guidance.avoid_obstacles = false;
        assert_eq!(run_counting_avoidance(&off).0.outcome, "obstacle_collision", "{file} without avoidance");
    }
}

#[test]
fn with_lidar_in_closed_loop_and_clutter_the_swarm_steers_round_the_static_obstacle_and_grips() {
    avoids_and_grips_with_lidar("obstacle-static.toml");
}

#[test]
fn with_lidar_in_closed_loop_and_clutter_the_swarm_lets_the_obstacle_cross_and_grips() {
    avoids_and_grips_with_lidar("obstacle-crossing.toml");
}

#[test]
fn with_lidar_in_closed_loop_each_obstacle_of_the_field_has_one_track_within_centimetres_and_so_has_the_target()
 {
    // Without `guidance.grip_outer_side` (the file sets it now), `obstacle-field.toml` with
    // lidar does not grip (end agents 1 and 4 meet at 13.53 s), and the cause is not
    // perception: what the laws fly on here is within centimetres of the truth. Fed the true
    // obstacles instead of the tracks (an experiment, not a key), that run fails the same way
    // at 16.91 s, and in perfect state t_grip = 7 s (thesis-lidar's) fails too: the graze
    // row's side (fusion `guidance/grip.rs`). Checked here, with the file's key, to the end of
    // the run whatever its outcome: one track per obstacle (no duplicate of an obstacle seen
    // as two arcs, no clutter track), every obstacle tracked from 1 s on with its centre and
    // radius (no bias of the far ones), and the target estimate while gripping.
    let s = in_lidar_closed_loop("obstacle-field.toml", 0);
    let obstacles = s.obstacles();
    let (mut most_tracks, mut centre_m, mut radius_m, mut untracked, mut target_m) =
        (0, 0.0f64, 0.0f64, 0, 0.0f64);
    let r = Engine::new(&s, 0).run(|r| {
        most_tracks = most_tracks.max(r.tracks.len());
        if r.t_s >= 1.0 {
            for o in &obstacles {
                match lasso_core::obstacle::TrackSnapshot::of_obstacle(r.tracks, o, r.t_s) {
                    Some(t) if t.confirmed => {
                        centre_m = centre_m.max((t.centre() - o.centre_at(r.t_s)).norm());
                        radius_m = radius_m.max((t.radius_m - o.radius_m).abs());
                    }
                    _ => untracked += 1,
                }
            }
        }
        if let Some(e) =
            r.estimate.filter(|e| e.valid == 1 && r.phase == lasso_core::messages::Phase::Gripping)
        {
            let (truth, m) = (&r.diag.rel_x, e.mean);
            let at = |r_m: f64, theta: f64| Vec2::from_angle(theta) * r_m;
            target_m = target_m.max((at(m[0], m[1]) - at(truth.r_m, truth.theta_rad)).norm());
        }
    });
    assert!(r.t_end_s > s.guidance.t_grip_s + 1.0, "{r:?}");
    assert_eq!((most_tracks, untracked), (obstacles.len(), 0), "{r:?}");
    // Seen on range-noise seeds 1-10 (`scenario.seed`): centres within 0.048 m, radii within
    // 0.013 m, the target within 0.019 m.
    assert!(centre_m < 0.1 && radius_m < 0.05, "track errors: centre {centre_m} m, radius {radius_m} m");
    assert!(target_m > 0.0 && target_m < 0.1, "the target estimate was {target_m} m off while gripping");
}

#[test]
fn obstacle_field_in_lidar_closed_loop() {
    // The file sets `guidance.grip_outer_side` (fusion `guidance/grip.rs`): with it, end-agent
    // contact and no obstacle collision, with 0 and 50 clutter returns per scan.
    assert!(common::scenario_file("obstacle-field.toml").guidance.grip_outer_side);
    avoids_and_grips_with_lidar("obstacle-field.toml");
    // Without it the end agents, turned inward by the avoidance, each hold the inner tangent
    // of SPEC §6's graze row, and they meet.
    for clutter in [0, 50] {
        let mut s = in_lidar_closed_loop("obstacle-field.toml", clutter);
        s.guidance.grip_outer_side = false;
        let r = run(&s);
        assert_eq!(r.outcome, "agent_collision", "{clutter} clutter, cone row: {r:?}");
    }
}

#[test]
fn on_the_field_with_lidar_the_outer_side_grips_for_most_range_noise_seeds_and_the_cone_row_does_not() {
    // Robustness, not one lucky run: the lidar's range-noise seeds 1..=20, 0 clutter. Seen
    // (end-agent contact, outer side / cone row): 15 / 8 of 20 with the EKF's covariance by
    // RK4, 14 / 9 with it by Heun's method (stop 25); the first ten seeds alone read 8 / 3
    // and 7 / 3, too few to bound a chaotic field's share.
    let grips = |outer: bool| {
        (1..=20u64)
            .filter(|&seed| {
                let mut s = in_lidar_closed_loop("obstacle-field.toml", 0);
                s.scenario.seed = seed;
                s.guidance.grip_outer_side = outer;
                let r = run(&s);
                r.outcome == "contact" && r.contact_by_end_agent == Some(true)
            })
            .count()
    };
    let (outer, cone) = (grips(true), grips(false));
    assert!(outer >= 13, "outer side: {outer} of 20 seeds grip");
    assert!(cone <= 10, "cone row: {cone} of 20 seeds grip");
    assert!(outer >= cone + 4, "outer side {outer}, cone row {cone} of 20 seeds");
}

/// The campaign field of run seed `seed` (`lasso campaign --obstacles 3`: 3 obstacles of
/// 2 m) on the shipped file `base`.
fn campaign_field(base: &str, seed: u64) -> Scenario {
    let field = lasso_core::obstacle_field::RandomObstacles { count: 3, radius_m: 2.0 };
    field.draw(&common::scenario_file(base), seed).unwrap()
}

/// Ticks where every agent carries `AVOIDING` (what a formation row that entered sets).
fn run_counting_whole_formation_avoiding(s: &Scenario) -> (RunSummary, usize) {
    let mut whole = 0;
    let summary = Engine::new(s, 0).run(|r| {
        whole += usize::from(r.commands.iter().all(|c| c.flags & command_flags::AVOIDING != 0));
    });
    (summary, whole)
}

#[test]
fn the_formation_rows_take_the_swarm_round_a_field_that_the_agent_rows_alone_do_not_pass() {
    // A field of the 3-obstacle campaign (run seed from `campaign.json`) where the agent and
    // link rows alone do not get the swarm through (a timeout with `thesis-obstacles.toml`'s
    // other keys; agent 4 meets obstacle 3 with the thesis's).
    let seed = 6_171_588_188_964_279_465;
    let mut s = campaign_field("thesis-obstacles.toml", seed);
    // The comparison this test was written for, before the closing row and the open-end
    // floor (which get this field through without the formation rows too).
    (s.guidance.obstacle_closing_speed_mps, s.guidance.grip_mouth_min_m) = (0.0, 0.0);
    assert!(s.guidance.obstacle_formation_horizon_s > 0.0);
    let (r, whole) = run_counting_whole_formation_avoiding(&s);
    assert_eq!(r.outcome, "contact", "{r:?}");
    assert_eq!(r.contact_by_end_agent, Some(true), "{r:?}");
    assert!(r.min_obstacle_clearance_m.is_some_and(|c| c > 0.0), "{r:?}");
    assert!(whole > 0, "no formation row entered");
    let mut off = s.clone();
    off.guidance.obstacle_formation_horizon_s = 0.0;
    let r = run(&off);
    assert_ne!(r.outcome, "contact", "without the formation rows: {r:?}");
}

#[test]
fn the_campaign_bases_grip_in_the_empty_world_by_an_end_agent() {
    for file in ["thesis-obstacles.toml", "thesis-lidar-obstacles.toml"] {
        let r = run(&common::scenario_file(file));
        assert_eq!(r.outcome, "contact", "{file}: {r:?}");
        assert_eq!(r.contact_by_end_agent, Some(true), "{file}: {r:?}");
    }
}

/// The first tick of the gripping phase and X's distance to the target's centre there, m.
fn grip_start(s: &Scenario) -> (f64, f64, f64) {
    let lambda = s.lambda_weights();
    let (mut start, mut prev_range) = (None, f64::NAN);
    Engine::new(s, 0).run(|r| {
        let x = lasso_core::kinematics::weighted_sum(&lambda, r.states.iter().map(|a| a.position()));
        let range = (r.truth.position() - x).norm();
        if start.is_none() && r.phase == lasso_core::messages::Phase::Gripping {
            start = Some((r.t_s, range, prev_range));
        }
        prev_range = range;
    });
    start.expect("the gripping phase starts")
}

#[test]
fn with_a_grip_range_the_gripping_law_waits_for_the_formation_to_come_within_it() {
    let free = Scenario::default();
    let (t0, _, _) = grip_start(&free);
    assert!((t0 - free.guidance.t_grip_s).abs() < 1e-9, "without a range the clock decides: {t0}");
    let mut s = Scenario::default();
    s.guidance.grip_range_m = 80.0;
    let (t, range, before) = grip_start(&s);
    assert!(t > s.guidance.t_grip_s, "X is beyond 80 m at t_grip: the start waits ({t} s)");
    assert!(range <= 80.0 && before > 80.0, "it starts on the tick X comes within 80 m: {before} → {range}");
    let r = run(&s);
    assert_eq!((r.outcome.as_str(), r.contact_by_end_agent), ("contact", Some(true)), "{r:?}");
}

/// At the first gripping tick: t, and y_X − w (SPEC §3–§5) there and at the tick before.
fn grip_start_cone(s: &Scenario) -> (f64, f64, f64) {
    let lambda = s.lambda_weights();
    let (mut start, mut prev) = (None, f64::NAN);
    Engine::new(s, 0).run(|r| {
        let x = lasso_core::kinematics::weighted_sum(&lambda, r.states.iter().map(|a| a.position()));
        let v_x = lasso_core::kinematics::weighted_sum(&lambda, r.states.iter().map(|a| a.velocity()));
        let rel =
            lasso_core::kinematics::RelativeState::between(x, v_x, r.truth.position(), r.truth.velocity());
        let e = lasso_core::cone::Cone::evaluate(&rel, r.truth.radius_m).unwrap().y_m2 - s.guidance.w;
        if start.is_none() && r.phase == lasso_core::messages::Phase::Gripping {
            start = Some((r.t_s, e, prev));
        }
        prev = e;
    });
    start.expect("the gripping phase starts")
}

#[test]
fn with_a_cone_gate_the_gripping_law_waits_for_the_cage_and_the_end_agents_no_longer_meet() {
    // A field of the 3-obstacle campaign (issue 14's replay seed) where the formation rows
    // hold the cone row back: at the 80 m grip range X is still far off its cone
    // (y_X − w ≈ 110 m²), and the grip closed the open end short of the target, end agents 1
    // and 4 meeting 20 m from it.
    let mut s = campaign_field("thesis-obstacles.toml", 7_048_330_478_196_480_187);
    // Without the open-end floor, which keeps these end agents apart without the gate too.
    s.guidance.grip_mouth_min_m = 0.0;
    let gate = s.guidance.grip_cone_gate_m2;
    assert!(gate.is_finite());
    let (t, e, before) = grip_start_cone(&s);
    assert!(e <= gate && before > gate, "it starts on the tick the cage forms: {before} → {e} m² at {t} s");
    let r = run(&s);
    assert_eq!(r.outcome, "contact", "{r:?}");
    let mut off = s.clone();
    off.guidance.grip_cone_gate_m2 = f64::INFINITY;
    let (t_off, e_off, _) = grip_start_cone(&off);
    assert!(t_off < t && e_off > gate, "without the gate it starts at {t_off} s with y_X − w = {e_off} m²");
    let r = run(&off);
    assert_eq!(r.outcome, "agent_collision", "without the gate: {r:?}");
}

#[test]
fn the_closing_row_gives_back_the_speed_a_detour_cost_and_the_swarm_grips() {
    // A field of the 3-obstacle campaign (run seed from `campaign.json`) where the swarm
    // braked to 3–4 m/s among the obstacles and, without the closing row, trailed the
    // target at its own speed to the timeout (X's V_r from −1 to +1 m/s for the last 18 s).
    let seed = 9_011_209_950_440_093_829;
    let mut s = campaign_field("thesis-obstacles.toml", seed);
    // The comparison this test was written for, before the one-sided rows and the links'
    // stopping gain (with which this field also reaches contact without the closing row,
    // at 29.21 s against 25.93 s with it).
    (s.guidance.obstacle_rows_one_sided, s.guidance.obstacle_link_stop) = (false, 0.0);
    // And before the formation rows' common side (§3b), with which it reaches contact at
    // 14.44 s without the closing row.
    s.guidance.obstacle_formation_common_side = false;
    assert!(s.guidance.obstacle_closing_speed_mps > 0.0);
    let r = run(&s);
    assert_eq!(r.outcome, "contact", "{r:?}");
    assert_eq!(r.contact_by_end_agent, Some(true), "{r:?}");
    assert!(r.min_obstacle_clearance_m.is_some_and(|c| c > 0.0), "{r:?}");
    let mut off = s.clone();
    off.guidance.obstacle_closing_speed_mps = 0.0;
    let r = run(&off);
    assert_eq!(r.outcome, "timeout", "without the closing row: {r:?}");
}

#[test]
fn the_open_end_floor_keeps_the_end_agents_apart_until_the_target_comes_in() {
    // A field of the 3-obstacle campaign (run seed from `campaign.json`): the formation
    // brakes for an obstacle while gripping and, without the floor, end agents 1 and 4 close
    // the open end and meet with the target still about 20 m off.
    let seed = 5_237_994_294_074_320_934;
    let mut s = campaign_field("thesis-obstacles.toml", seed);
    assert!(s.guidance.grip_mouth_min_m > 0.0);
    // Written before the bases had the grip keys (stop 22): with them, the run without the
    // floor ends in contact by inner agent 2 at 17.65 s instead of the end agents meeting,
    // so the mechanism is tested with them off, as it was found.
    (s.guidance.grip_link_exact, s.guidance.grip_chain_stabilise) = (false, false);
    let r = run(&s);
    assert_eq!(r.outcome, "contact", "{r:?}");
    assert!(r.min_obstacle_clearance_m.is_some_and(|c| c > 0.0), "{r:?}");
    let mut off = s.clone();
    off.guidance.grip_mouth_min_m = 0.0;
    let r = run(&off);
    assert_eq!(r.outcome, "agent_collision", "without the floor: {r:?}");
    assert!(r.outcome_detail.as_deref().is_some_and(|d| d.contains("agents 1 and 4")), "{r:?}");
}

#[test]
fn one_sided_rows_let_the_most_demanding_turn_through_and_the_agent_misses_the_obstacle() {
    // A field of the 3-obstacle campaign (`--seed 8`, run seed from `campaign.json`): agent 1
    // runs head-on at 12 m/s into obstacle 3 while another obstacle's row also asks it to
    // turn; both miss rows set only u_α, and as equalities the less demanding one, met first,
    // held the turn (`step/avoid.rs`, one-sided rows).
    let seed = 6_204_663_063_227_959_517;
    let mut s = campaign_field("thesis-obstacles.toml", seed);
    assert!(s.guidance.obstacle_rows_one_sided);
    // The comparison this test was written for, before the formation rows' common side
    // (§3b), with which the rows as equalities reach contact too (14.85 s).
    s.guidance.obstacle_formation_common_side = false;
    let r = run(&s);
    assert_eq!(r.outcome, "contact", "{r:?}");
    assert!(r.min_obstacle_clearance_m.is_some_and(|c| c > 0.0), "{r:?}");
    let mut off = s.clone();
    off.guidance.obstacle_rows_one_sided = false;
    let r = run(&off);
    assert_eq!(r.outcome, "obstacle_collision", "as equalities: {r:?}");
    assert!(r.outcome_detail.as_deref().is_some_and(|d| d.starts_with("agent 1 and obstacle 3")), "{r:?}");
}

#[test]
fn the_stopping_gain_keeps_a_link_that_sweeps_onto_an_obstacle_out_of_its_disc() {
    // A field of the 3-obstacle campaign (`--seed 3`, run seed from `campaign.json`): the
    // foot of link (3, 4) slides in from beyond agent 4 at 7.44 s, 0.47 m from the margin
    // and closing at 3.6 m/s; §2's fixed gain (K₂ = 1) overshoots by 1 m into the obstacle
    // (`guidance/avoid.rs` §7). Compared with the rows as equalities, as before the keys.
    let seed = 6_214_589_042_339_750_664;
    let mut s = campaign_field("thesis-obstacles.toml", seed);
    assert_eq!(s.guidance.obstacle_link_stop, 1.0);
    s.guidance.obstacle_rows_one_sided = false;
    // And before the formation rows' common side (§3b), with which the fixed gain reaches
    // contact too (27.41 s, 0.69 m the smallest clearance).
    s.guidance.obstacle_formation_common_side = false;
    let r = run(&s);
    assert_eq!(r.outcome, "contact", "{r:?}");
    assert!(r.min_obstacle_clearance_m.is_some_and(|c| c > 0.0), "{r:?}");
    let mut off = s.clone();
    off.guidance.obstacle_link_stop = 0.0;
    let r = run(&off);
    assert_eq!(r.outcome, "obstacle_collision", "with the fixed gain: {r:?}");
    assert!(r.outcome_detail.as_deref().is_some_and(|d| d.starts_with("link (3, 4)")), "{r:?}");
}

#[test]
fn obstacles_the_formation_cannot_pass_between_are_passed_on_one_side() {
    // A field of the 3-obstacle campaign (`--seed 8`, run seed from `campaign.json`):
    // obstacles 2 and 3, their enlarged discs 9 m apart, lie on either side of X's path with
    // the formation 27 m wide; each formation row on its own side asks a_X the other way,
    // the two win on alternate ticks and agent 4 drives on into obstacle 2 at 7 m/s
    // (`guidance/avoid.rs` §3b). With one side for both, the run grips.
    let seed = 3_024_104_289_975_408_929;
    let s = campaign_field("thesis-obstacles.toml", seed);
    assert!(s.guidance.obstacle_formation_common_side);
    let r = run(&s);
    assert_eq!(r.outcome, "contact", "{r:?}");
    assert_eq!(r.contact_by_end_agent, Some(true), "{r:?}");
    assert!(r.min_obstacle_clearance_m.is_some_and(|c| c > 0.0), "{r:?}");
    let mut off = s.clone();
    off.guidance.obstacle_formation_common_side = false;
    let r = run(&off);
    assert_eq!(r.outcome, "obstacle_collision", "each on its own side: {r:?}");
    assert!(r.outcome_detail.as_deref().is_some_and(|d| d.starts_with("agent 4 and obstacle 2")), "{r:?}");
}

/// The largest |r − r₀| of chain link (i, i+1) (0-based i) over the gripping phase, m, and
/// the run's summary.
fn chain_stretch_while_gripping(s: &Scenario, i: usize) -> (f64, RunSummary) {
    let (mut rest, mut worst) = (None, 0.0f64);
    let summary = Engine::new(s, 0).run(|r| {
        let len = (r.states[i + 1].position() - r.states[i].position()).norm();
        let r0 = *rest.get_or_insert(len);
        if r.phase == lasso_core::messages::Phase::Gripping {
            worst = worst.max((len - r0).abs());
        }
    });
    (worst, summary)
}

#[test]
fn with_the_link_exact_and_the_chain_stabilised_the_grip_keeps_the_rope_link_rigid() {
    // A field of the 3-obstacle campaign (`--seed 8`, run seed from `campaign.json`): agents
    // braking to the 0.1 m/s speed floor at 8.7 s and agent 1's damped grip solve (9.19 to
    // 9.63 s) leave link (1, 2) a rate V_r that no row corrects while gripping (SPEC §5:
    // no stabiliser); held at 1.757 m/s from 10 s, the link stretches from 10 m to 32 m and
    // sweeps into obstacle 3 at 15.59 s.
    let seed = 2_126_407_748_628_490_604;
    let mut s = campaign_field("thesis-obstacles.toml", seed);
    // The campaign bases ship both keys on (stop 22); the run without them switches them off.
    assert!(s.guidance.grip_link_exact && s.guidance.grip_chain_stabilise);
    (s.guidance.grip_link_exact, s.guidance.grip_chain_stabilise) = (false, false);
    let (stretch, r) = chain_stretch_while_gripping(&s, 0);
    assert_eq!(r.outcome, "obstacle_collision", "{r:?}");
    assert!(stretch > 15.0, "without the keys link (1, 2) stretches {stretch} m");
    let mut on = s.clone();
    (on.guidance.grip_link_exact, on.guidance.grip_chain_stabilise) = (true, true);
    let (stretch, r) = chain_stretch_while_gripping(&on, 0);
    assert_eq!(r.outcome, "contact", "{r:?}");
    assert!(stretch < 1.2, "with them it stays within {stretch} m of its rest length");
    // Each alone is not enough on this field: the exact link leaves the speed floor's rate,
    // the stabiliser alone lets the link stretch by 3 m.
    let mut exact = s.clone();
    exact.guidance.grip_link_exact = true;
    assert!(chain_stretch_while_gripping(&exact, 0).0 > 10.0);
    let mut stab = s.clone();
    stab.guidance.grip_chain_stabilise = true;
    assert!(chain_stretch_while_gripping(&stab, 0).0 > 2.0);
}

#[test]
fn with_lidar_static_obstacles_shown_static_until_moving_the_default_field_is_passed() {
    // The default lidar campaign's (`--seed 1`) one obstacle collision, run seed from
    // `campaign.json`: every obstacle stands still, but at 1.65 s two agents see obstacle 3
    // as two arcs and the second starts a track of its own, whose first fixes give it
    // 1.4–1.5 m/s (σ_v starts at 10 m/s); shown to the guidance with that velocity (and
    // the others with their centimetres per second), the guidance speeds the whole swarm
    // up from 2.1 s (u_V of 18–25 m/s² on every agent, 12–18 m/s by 2.6 s, against 6–11
    // in perfect state) and link (1, 2) cuts obstacle 1 at 3.38 s. Shown static until its velocity is significant, the run grips.
    let seed = 8_006_167_913_676_198_587;
    let mut s = campaign_field("thesis-lidar-obstacles.toml", seed);
    s.scenario.seed = seed; // the lidar noise's seed, as the campaign runs it
    assert!(s.obstacles.iter().all(|o| o.velocity_mps == [0.0, 0.0]));
    assert!(!s.estimation.obstacle_static_until_moving, "the key is off in the campaign base");
    let mut fastest: f64 = 0.0;
    let r = Engine::new(&s, 0).run(|r| {
        for t in r.tracks.iter().filter(|t| t.confirmed) {
            fastest = fastest.max(Vec2::new(t.velocity_mps[0], t.velocity_mps[1]).norm());
        }
    });
    // On the build it was found on, link (1, 2) cut obstacle 1 (0.016 m inside); since the
    // fit's contraction stop (stop 22, fixes moved by under a micrometre) the run is just
    // past that knife edge: it loses 0.30 m of the 1 m margin and ends at 33.30 s in
    // contact by inner agent 3. Either way the margin is not kept.
    assert!(r.min_obstacle_clearance_m.unwrap() < 0.9, "{r:?}");
    assert!(fastest > 1.0, "a confirmed track of a static obstacle reached only {fastest} m/s");
    s.estimation.obstacle_static_until_moving = true;
    let r = run(&s);
    assert_eq!(r.outcome, "contact", "{r:?}");
    assert_eq!(r.contact_by_end_agent, Some(true), "{r:?}");
    assert!(r.min_obstacle_clearance_m.unwrap() > 0.9, "{r:?}");
}

#[test]
fn with_the_cone_held_inside_the_disc_x_passes_the_centre_and_an_end_agent_grips() {
    // A field of the 3-obstacle campaign (`--seed 5`, run seed from `campaign.json`): the
    // open-end floor keeps the mouth open while the target comes in, and X passes 1.5 m from
    // its centre with y_X − w = 1.5 m². As V_r,X → 0 (closest approach at 18.49 s) both
    // partials of y_X vanish (|∇y| 0.11 at 18.27 s, 0.02 at 18.4 s) while K (y_X − w) does
    // not: the cone row asks inner agent 3 (at 3 m/s) for u_α = −25 rad/s at 18.4 s, and
    // the run diverges at 18.99 s. With the row held inside the disc, agent 4 grips.
    let seed = 4_729_426_223_659_055_549;
    let mut s = campaign_field("thesis-obstacles.toml", seed);
    assert!(s.guidance.grip_cone_hold_inside, "the campaign bases ship the key on");
    s.guidance.grip_cone_hold_inside = false;
    let r = run(&s);
    assert_eq!(r.outcome, "diverged", "{r:?}");
    s.guidance.grip_cone_hold_inside = true;
    let r = run(&s);
    assert_eq!(r.outcome, "contact", "{r:?}");
    assert_eq!(r.contact_by_end_agent, Some(true), "{r:?}");
    // obstacle-field.toml with lidar in closed loop and the campaign bases' [guidance] keys:
    // X 1.18 m from the target's centre, V_r,X → 0 at 15.26 s, agent 1 beyond 1e3 m/s².
    let mut f = common::scenario_file("obstacle-field.toml");
    f.guidance = common::scenario_file("thesis-lidar-obstacles.toml").guidance.clone();
    let lidar = common::scenario_file("thesis-lidar-obstacles.toml");
    (f.sensing, f.estimation) = (lidar.sensing.clone(), lidar.estimation.clone());
    f.guidance.grip_cone_hold_inside = false;
    let r = run(&f);
    assert_eq!(r.outcome, "diverged", "{r:?}");
    f.guidance.grip_cone_hold_inside = true;
    let r = run(&f);
    assert_eq!(r.outcome, "contact", "{r:?}");
    assert_eq!(r.contact_by_end_agent, Some(true), "{r:?}");
}
