//! The estimator with clutter and obstacles (issue 14 item 3): the target's cluster is
//! gated out of clutter, a hidden target is a missed fix, obstacles become tracks.

use super::*;
use lasso_agent::lidar::{Disc, LidarConfig, scan_world};
use lasso_core::obstacle::Obstacle;

const R: f64 = 5.0;

fn config() -> EstimatorConfig {
    let mut s = Scenario::default();
    s.sensing.clutter_per_scan = 50;
    s.sensing.mode = lasso_core::scenario::SensingMode::Lidar;
    EstimatorConfig::from_scenario(&s)
}

fn agents() -> [Vec2; 4] {
    [Vec2::new(13.6, 13.6), Vec2::new(5.0, 8.6), Vec2::new(5.0, -8.6), Vec2::new(13.6, -13.6)]
}

/// Every agent's scan at `tick` of the target at `target` among `obstacles`, with clutter.
fn scans(tick: u64, agents: &[Vec2], target: Vec2, obstacles: &[Obstacle], clutter: u32) -> Vec<LidarScan> {
    let cfg = LidarConfig { clutter_per_scan: clutter, ..LidarConfig::thesis(3) };
    agents
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut s = LidarScan::default();
            scan_world(&cfg, i as u32 + 1, tick, *p, Disc::new(target, R), obstacles, 0.0, &mut s).unwrap();
            s
        })
        .collect()
}

fn centroid(a: &[Vec2]) -> Vec2 {
    a.iter().fold(Vec2::ZERO, |s, p| s + *p) * (1.0 / a.len() as f64)
}

fn disc(x: f64, y: f64, r: f64) -> Obstacle {
    Obstacle { position_m: Vec2::new(x, y), velocity_mps: Vec2::ZERO, radius_m: r }
}

#[test]
fn gating_picks_the_target_among_clutter_and_an_obstacle() {
    let agents = agents();
    let x = centroid(&agents);
    let target = Vec2::new(70.0, 45.0);
    // An obstacle of radius 2 eight metres off the target, and 50 clutter returns per lidar.
    let obstacles = [disc(64.0, 38.0, 2.0)];
    let mut e = Estimator::new(config());
    let truth_rel = target - x;
    for tick in 0..40u64 {
        let sc = scans(tick * 5, &agents, target, &obstacles, 50);
        let refs: Vec<&LidarScan> = sc.iter().collect();
        if tick > 0 {
            e.predict(0.05, Vec2::ZERO, Vec2::ZERO, None);
        }
        match e.observe(&refs, x, Vec2::ZERO) {
            Observation::Fix(z) => {
                assert!(
                    (z.r_m - truth_rel.norm()).abs() < 0.1,
                    "scan {tick}: r {} vs {}",
                    z.r_m,
                    truth_rel.norm()
                );
                assert!((z.theta_rad - truth_rel.angle()).abs() < 2e-3, "scan {tick}");
            }
            Observation::Missed => panic!("scan {tick} missed: {:?}", e.cluster_counters()),
        }
    }
    let c = e.cluster_counters();
    assert_eq!((e.fixes, e.missed_fixes, c.target_not_found), (40, 0, 0));
    // Clutter made many clusters, rejected for too few points; the obstacle is a track.
    assert!(c.too_few_points > 40 * 50, "{c:?}");
    assert_eq!(c.obstacle_fixes, 40, "{c:?}");
    let views = e.obstacle_views();
    assert_eq!(views.len(), 1);
    assert!((views[0].position - Vec2::new(64.0, 38.0)).norm() < 0.1, "{views:?}");
    assert!(views[0].radius_m > 2.0 && views[0].radius_m < 2.6, "{views:?}");
}

#[test]
fn a_target_hidden_behind_an_obstacle_is_a_missed_fix_not_a_wrong_one() {
    // One lidar: the target 60 m ahead, then a disc of radius 8 halfway hides it whole.
    let agent = [Vec2::ZERO];
    let target = Vec2::new(60.0, 0.0);
    let mut e = Estimator::new(config());
    for tick in 0..5u64 {
        let sc = scans(tick * 5, &agent, target, &[], 0);
        assert!(matches!(e.observe(&[&sc[0]], Vec2::ZERO, Vec2::ZERO), Observation::Fix(_)));
    }
    let before = e.ekf().unwrap().mean();
    let wall = [disc(30.0, 0.0, 8.0)];
    for tick in 5..10u64 {
        let sc = scans(tick * 5, &agent, target, &wall, 20);
        assert!(sc[0].points().iter().all(|p| (Vec2::from(*p) - target).norm() > R + 0.5), "hidden");
        assert_eq!(e.observe(&[&sc[0]], Vec2::ZERO, Vec2::ZERO), Observation::Missed);
    }
    assert_eq!(e.ekf().unwrap().mean(), before, "no fix reached the filter");
    let c = e.cluster_counters();
    assert_eq!((e.fixes, e.missed_fixes, c.target_not_found), (5, 5, 5), "{c:?}");
    assert_eq!(c.obstacle_fixes, 5, "the wall is an obstacle, not the target");
    // Half hidden, the target's visible part is still a fix.
    let half = [disc(30.0, 4.0, 3.0)];
    let sc = scans(50, &agent, target, &half, 20);
    assert!(sc[0].points().iter().any(|p| ((Vec2::from(*p) - target).norm() - R).abs() < 0.5));
    match e.observe(&[&sc[0]], Vec2::ZERO, Vec2::ZERO) {
        Observation::Fix(z) => assert!((z.r_m - 60.0).abs() < 0.2 && z.theta_rad.abs() < 3e-3, "{z:?}"),
        Observation::Missed => panic!("{:?}", e.cluster_counters()),
    }
}

#[test]
fn a_scan_with_a_non_finite_point_is_refused_and_counted() {
    let mut e = Estimator::new(config());
    let mut sc = scans(0, &[Vec2::ZERO], Vec2::new(40.0, 0.0), &[], 5).remove(0);
    sc.points_m[0] = [f64::NAN, 0.0];
    assert_eq!(e.observe(&[&sc], Vec2::ZERO, Vec2::ZERO), Observation::Missed);
    assert_eq!(e.cluster_counters().non_finite_scans, 1);
    assert!(e.ekf().is_none());
}

#[test]
fn without_clutter_and_obstacles_the_clustered_fit_is_the_plain_fit_bit_for_bit() {
    // The same scans through both paths: one cluster holding the whole cloud is the cloud.
    let agents = agents();
    let x = centroid(&agents);
    let plain_cfg = EstimatorConfig { clustering: false, ..config() };
    let (mut single, mut joined) = (0, 0);
    for (k, target) in
        [Vec2::new(150.0, 150.0), Vec2::new(60.0, 30.0), Vec2::new(25.0, 5.0)].into_iter().enumerate()
    {
        // Each a first fix (the filter would gate out a jump of the target).
        let (mut plain, mut clustered) = (Estimator::new(plain_cfg), Estimator::new(config()));
        let sc = scans(k as u64, &agents, target, &[], 0);
        let refs: Vec<&LidarScan> = sc.iter().collect();
        let (a, b) = (plain.observe(&refs, x, Vec2::ZERO), clustered.observe(&refs, x, Vec2::ZERO));
        // Split by clustering or not, every point rejoins the target (none is further than
        // the band): the fit sees the cloud in its order, so the fix is the same bits.
        assert_eq!(a, b, "target at {target:?}: {:?}", clustered.cluster_counters());
        assert!(matches!(b, Observation::Fix(_)));
        single += usize::from(clustered.clusters.clusters.len() == 1);
        joined += clustered.cluster_counters().joined_points;
    }
    assert!(single >= 1 && joined > 0, "{single} {joined}");
}
