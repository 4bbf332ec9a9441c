//! Issue 14 item 3: fusion in a cluttered world with obstacles. The step functions wired by
//! hand (as the engine wires them), so the test can look into fusion's estimator.

mod common;

use lasso_core::messages::{AgentState, LidarScan};
use lasso_core::scenario::Scenario;
use lasso_fusion::{Fusion, FusionConfig, FusionInput, FusionOutput};

/// Runs `s` for `seconds` (no referee: the world as it moves), calling `each` after every
/// tick with the tick, fusion and the target's truth.
fn run(s: &Scenario, seconds: f64, mut each: impl FnMut(u64, &Fusion, &lasso_core::messages::TargetTruth)) {
    let obstacles = s.obstacles();
    let mut fusion = Fusion::new(FusionConfig::from_scenario(s, 1));
    let cfg = lasso_agent::lidar_config(s).unwrap();
    let mut states: Vec<AgentState> =
        s.agents.iter().enumerate().map(|(i, a)| lasso_agent::initial_state(i as u32 + 1, a, 1)).collect();
    let mut truth = lasso_target::initial_truth(&s.target, 1);
    let mut scans = vec![LidarScan::default(); states.len()];
    let mut out = FusionOutput::empty();
    let (period, dt) = (s.scan_period_ticks(), s.scenario.dt_s);
    let limits = lasso_agent::AgentLimits::from(&s.limits);
    for tick in 0..s.tick_at(seconds) {
        let scanning = tick.is_multiple_of(period);
        if scanning {
            for (st, sc) in states.iter().zip(scans.iter_mut()) {
                let _ = lasso_agent::scan_target(&cfg, st, &truth, &obstacles, dt, 0, sc);
            }
        }
        let refs: Vec<&LidarScan> = if scanning { scans.iter().collect() } else { Vec::new() };
        let input = FusionInput { tick, states: &states, truth: &truth, scans: &refs, stamp_ns: 0 };
        fusion.step_into(&input, &mut out).unwrap();
        each(tick, &fusion, &truth);
        for (st, c) in states.iter_mut().zip(&out.commands) {
            *st = lasso_agent::step(st, c, dt, &limits, 0);
        }
        truth = lasso_target::step(&truth, dt, 0);
    }
}

/// `scenarios/clutter.toml`: 50 clutter returns per agent and scan and an obstacle in view.
/// The target's estimate stays as good as in the empty world: almost every scan is a fix,
/// and the estimate's error and NEES stay within 1.5 times thesis-lidar's (the same world
/// without clutter and obstacle).
#[test]
fn fifty_clutter_returns_per_scan_keep_the_target_estimate_consistent() {
    let summary = |file: &str| {
        let s = common::scenario_file(file);
        lasso_world::engine::Engine::new(&s, 1).run(|_| {})
    };
    let (clean, cluttered) = (summary("thesis-lidar.toml"), summary("clutter.toml"));
    let (fixes, missed) = (cluttered.fixes.unwrap(), cluttered.missed_fixes.unwrap());
    eprintln!(
        "clutter: {fixes} fixes, {missed} missed, rmse range {:?} m, NEES {:?}; thesis-lidar: {:?} fixes, rmse {:?}, NEES {:?}",
        cluttered.rmse_range_m, cluttered.nees_mean, clean.fixes, clean.rmse_range_m, clean.nees_mean
    );
    assert!(missed * 50 <= fixes + missed, "{missed} of {} scans missed", fixes + missed);
    let (rmse, rmse0) = (cluttered.rmse_range_m.unwrap(), clean.rmse_range_m.unwrap());
    assert!(rmse <= 1.5 * rmse0, "range rmse {rmse} m against {rmse0} m");
    let (nees, nees0) = (cluttered.nees_mean.unwrap(), clean.nees_mean.unwrap());
    assert!(nees <= 1.5 * nees0 && nees <= 4.0, "NEES {nees} against {nees0} (χ²(4) mean 4)");
}

/// The obstacle of `clutter.toml`, made to move at (0.5, 1) m/s, is tracked among the clutter:
/// after 10 s its track's centre, radius and velocity are the truth's within 0.1 m, 0.1 m and
/// 0.1 m/s, the stated σ covers the error (within 4 σ), and the view's radius holds the true
/// disc but is less than 0.5 m wider.
#[test]
fn an_obstacle_track_converges_to_the_truth_among_clutter() {
    let mut s = common::scenario_file("clutter.toml");
    s.obstacles[0].velocity_mps = [0.5, 1.0];
    let truth = s.obstacles()[0];
    let mut checked = 0;
    run(&s, 12.0, |tick, f, _| {
        let t_s = tick as f64 * s.scenario.dt_s;
        if t_s < 10.0 || !tick.is_multiple_of(s.scan_period_ticks()) {
            return;
        }
        let est = f.estimator();
        let tracks = est.tracks().tracks();
        let tr = tracks
            .iter()
            .min_by(|a, b| {
                let d = |t: &&lasso_fusion::tracks::Track| (t.centre() - truth.centre_at(t_s)).norm();
                d(a).total_cmp(&d(b))
            })
            .expect("a track");
        let (dc, dr, dv) = (
            (tr.centre() - truth.centre_at(t_s)).norm(),
            (tr.radius_m() - truth.radius_m).abs(),
            (tr.velocity() - truth.velocity_mps).norm(),
        );
        let sg = tr.sigmas();
        if checked == 0 {
            eprintln!(
                "t {t_s:.2}: centre {dc:.4} m, radius {dr:.4} m, velocity {dv:.4} m/s; σ {sg:?}; {} tracks; {:?}",
                tracks.len(),
                est.cluster_counters()
            );
        }
        assert!(dc < 0.1 && dr < 0.1 && dv < 0.1, "t {t_s}: {dc} m, {dr} m, {dv} m/s");
        assert!(
            dc <= 4.0 * sg[0].hypot(sg[1]) && dr <= 4.0 * sg[4] && dv <= 4.0 * sg[2].hypot(sg[3]),
            "{sg:?}"
        );
        let v = est
            .obstacle_views()
            .iter()
            .find(|v| (v.position - tr.centre()).norm() < 1e-9)
            .expect("the track is confirmed");
        assert!(v.radius_m >= truth.radius_m + dc && v.radius_m < truth.radius_m + 0.5, "{v:?}");
        // Clutter made no other confirmed track.
        assert_eq!(est.obstacle_views().len(), 1, "{:?}", est.obstacle_views());
        checked += 1;
    });
    assert!(checked >= 30, "{checked} scans checked");
}
