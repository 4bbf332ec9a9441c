//! Obstacles in the world (SPEC §13, issue 14): the scenario keys, the referee's
//! `obstacle_collision` and `min_obstacle_clearance_m`. The guidance does not avoid them yet
//! (issue 14 item 4), so an obstacle on an agent's path ends the run at the obstacle.

use lasso_core::Vec2;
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
    s.obstacles.push(ObstacleSpec {
        position_m: [mid.x, mid.y - 60.0],
        radius_m: 0.5,
        velocity_mps: [0.0, 30.0],
    });
    let r = run(&s);
    assert_eq!(r.outcome, "obstacle_collision", "{r:?}");
    assert!(r.outcome_detail.as_deref().unwrap().contains("link (2, 3)"), "{r:?}");
}
