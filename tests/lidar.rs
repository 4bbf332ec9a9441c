//! End-to-end: lidar, circle fit and EKF in the loop (the thesis's chapters 4.2 and 4.3,
//! SPEC §7–9), run by the in-process engine.

mod common;
use common::scenario_file;
use lasso_lab::campaign::{report, run_campaign};
use lasso_world::Engine;

#[test]
fn closed_loop_thesis_grips_with_an_end_agent_near_the_reported_time() {
    let s = Engine::new(&scenario_file("thesis-lidar.toml"), 0).run(|_| {});
    assert_eq!(s.outcome, "contact", "{s:?}");
    assert_eq!(s.contact_by_end_agent, Some(true), "{s:?}");
    let t = s.t_contact_s.unwrap();
    assert!((t - 13.95).abs() <= 0.75, "contact at {t} s");
    assert!(s.fixes.unwrap() > 200 && s.missed_fixes == Some(0), "{s:?}");
    assert!(s.rmse_range_m.unwrap() < 0.05 && s.rmse_bearing_deg.unwrap() < 0.1, "{s:?}");
}

#[test]
fn closed_loop_grips_in_at_least_95_percent_of_fifty_seeds() {
    let scenario = scenario_file("thesis-lidar.toml");
    let rep = report(&scenario, 1, &run_campaign(&scenario, 1, 50, 2, &|_| {}));
    assert!(rep.contact_rate >= 0.95, "{rep:?}");
}

#[test]
fn the_ekf_is_consistent_over_fifty_seeds_of_the_open_loop_case() {
    let scenario = scenario_file("thesis-lidar-open-loop.toml");
    let rep = report(&scenario, 1, &run_campaign(&scenario, 1, 50, 2, &|_| {}));
    let band = rep.nees_band.unwrap();
    assert!((band[0] - 3.25).abs() < 0.01 && (band[1] - 4.82).abs() < 0.01);
    let frac = rep.nees_in_band_fraction.unwrap();
    assert!(rep.nees_ticks.unwrap() > 1000, "{rep:?}");
    assert!(frac >= 0.90, "average NEES in band at only {:.1} % of ticks: {rep:?}", 100.0 * frac);
}

#[test]
fn the_covariance_stays_symmetric_positive_definite_throughout_a_closed_loop_run() {
    let mut checked = 0;
    let mut bad = Vec::new();
    Engine::new(&scenario_file("thesis-lidar.toml"), 0).run(|r| {
        if let Some(e) = r.estimate.filter(|e| e.valid == 1) {
            checked += 1;
            let p = &e.covariance;
            let symmetric = (0..4).all(|i| (0..4).all(|j| p[i][j] == p[j][i]));
            // NEES is a Cholesky solve: it exists only for a positive definite P.
            let pd = lasso_core::nees::nees(&e.mean, p, &r.diag.rel_x).is_some();
            if !(symmetric && pd) {
                bad.push(r.tick);
            }
        }
    });
    assert!(checked > 1000);
    assert!(bad.is_empty(), "not SPD at ticks {bad:?}");
}

#[test]
fn a_target_out_of_range_at_the_start_is_gripped_once_it_comes_into_range() {
    let s = Engine::new(&scenario_file("thesis-lidar-far.toml"), 0).run(|_| {});
    assert!(s.r_x_initial_m > 300.0);
    assert_eq!(s.outcome, "contact", "{s:?}");
    assert!(s.missed_fixes.unwrap() > 0, "{s:?}");
    assert!(s.hold_course_steps > 0, "the swarm must hold course until the first fix: {s:?}");
}

#[test]
fn a_lidar_run_is_deterministic_and_its_hash_covers_the_estimate() {
    let sc = scenario_file("thesis-lidar-open-loop.toml");
    let a = Engine::new(&sc, 0).run(|_| {});
    let b = Engine::new(&sc, 0).run(|_| {});
    assert_eq!(a.trajectory_hash, b.trajectory_hash);
    // Open loop: the truth drives, so another seed changes only the estimate — and the hash.
    let mut other = sc.clone();
    other.scenario.seed += 1;
    let c = Engine::new(&other, 0).run(|_| {});
    assert_eq!(a.t_contact_s, c.t_contact_s);
    assert_ne!(a.trajectory_hash, c.trajectory_hash);
}
