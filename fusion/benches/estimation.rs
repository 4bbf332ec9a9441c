//! Estimation cost (SPEC §7–§9): one circle fit on the merged cloud of the four thesis
//! agents, and one EKF cycle (predict 50 ms + update); and a scan tick's whole observation
//! (`Estimator::observe`: merge, fit, EKF update) of the plain thesis-lidar world against
//! `scenarios/clutter.toml`'s (issue 14: 50 clutter returns per lidar, one obstacle, so
//! clustering, circle fits per cluster, gating and the obstacle tracks).

use criterion::{Criterion, criterion_group, criterion_main};
use lasso_agent::lidar::{Disc, LidarConfig, scan, scan_world};
use lasso_core::Vec2;
use lasso_core::messages::LidarScan;
use lasso_core::obstacle::Obstacle;
use lasso_core::scenario::Scenario;
use lasso_fusion::circle_fit::fit_circle;
use lasso_fusion::ekf::{Ekf, EkfConfig, InitSigmas};
use lasso_fusion::estimator::{Estimator, EstimatorConfig};
use lasso_fusion::merge::merge_into;
use std::hint::black_box;

const R: f64 = 5.0;
const SIGMA: f64 = 0.05;

/// The merged cloud (relative to X) of the four thesis agents (SPEC §10) looking at a
/// target centre `centre`.
fn merged_cloud(centre: Vec2) -> Vec<Vec2> {
    let agents = [(13.6, 13.6), (5.0, 8.6), (5.0, -8.6), (13.6, -13.6)].map(|(x, y)| Vec2::new(x, y));
    let x = agents.iter().fold(Vec2::ZERO, |a, p| a + *p) * 0.25;
    let cfg = LidarConfig::thesis(2026);
    let mut scans = [LidarScan::default(); 4];
    for (id, (p, s)) in agents.iter().zip(scans.iter_mut()).enumerate() {
        scan(&cfg, id as u32 + 1, 0, *p, centre, R, s).expect("agents start outside the target");
    }
    let refs: Vec<&LidarScan> = scans.iter().collect();
    let mut cloud = Vec::new();
    merge_into(&refs, x, &mut cloud);
    cloud
}

/// The four thesis agents' scans of `centre` in `clutter.toml`'s world (or the empty one).
fn world_scans(centre: Vec2, cluttered: bool) -> ([LidarScan; 4], Vec2) {
    let agents = [(13.6, 13.6), (5.0, 8.6), (5.0, -8.6), (13.6, -13.6)].map(|(x, y)| Vec2::new(x, y));
    let x = agents.iter().fold(Vec2::ZERO, |a, p| a + *p) * 0.25;
    let cfg = LidarConfig { clutter_per_scan: if cluttered { 50 } else { 0 }, ..LidarConfig::thesis(2026) };
    let obstacles =
        [Obstacle { position_m: Vec2::new(60.0, -20.0), velocity_mps: Vec2::ZERO, radius_m: 3.0 }];
    let obstacles: &[Obstacle] = if cluttered { &obstacles } else { &[] };
    let mut scans = [LidarScan::default(); 4];
    for (id, (p, s)) in agents.iter().zip(scans.iter_mut()).enumerate() {
        scan_world(&cfg, id as u32 + 1, 0, *p, Disc::new(centre, R), obstacles, 0.0, s)
            .expect("agents start outside the target");
    }
    (scans, x)
}

fn observe(c: &mut Criterion) {
    for (name, centre) in [("start_205m", Vec2::new(150.0, 150.0)), ("mid_40m", Vec2::new(40.0, 30.0))] {
        for cluttered in [false, true] {
            let mut s = Scenario::default();
            s.sensing.mode = lasso_core::scenario::SensingMode::Lidar;
            if cluttered {
                s.sensing.clutter_per_scan = 50;
            }
            let mut cfg = EstimatorConfig::from_scenario(&s);
            cfg.clustering = cluttered;
            let (scans, x) = world_scans(centre, cluttered);
            let refs: Vec<&LidarScan> = scans.iter().collect();
            // Warm: the filter started and the obstacle track confirmed.
            let mut warm = Estimator::new(cfg);
            for _ in 0..4 {
                warm.observe(&refs, x, Vec2::ZERO);
            }
            let label = if cluttered { "clutter50_obstacle" } else { "plain" };
            c.bench_function(&format!("observe_{label}_{name}"), |b| {
                b.iter_batched_ref(
                    || warm.clone(),
                    |e| e.observe(black_box(&refs), x, Vec2::ZERO),
                    criterion::BatchSize::SmallInput,
                )
            });
        }
    }
}

fn estimation(c: &mut Criterion) {
    for (name, centre) in [("start_205m", Vec2::new(150.0, 150.0)), ("mid_40m", Vec2::new(40.0, 30.0))] {
        let cloud = merged_cloud(centre);
        c.bench_function(&format!("circle_fit_{name}_{}pts", cloud.len()), |b| {
            b.iter(|| fit_circle(black_box(&cloud), R, SIGMA).map(|f| f.centre))
        });
    }

    let cloud = merged_cloud(Vec2::new(150.0, 150.0));
    let fix = fit_circle(&cloud, R, SIGMA)
        .expect("the thesis start cloud fits")
        .range_bearing()
        .expect("the centre is away from X");
    let v_x = Vec2::from_angle(65f64.to_radians()) * 10.0;
    let init = Ekf::from_first_fix(&fix, v_x, &InitSigmas::default(), EkfConfig::default())
        .expect("a valid first fix");
    let a_x = Vec2::new(0.2, -0.1);
    c.bench_function("ekf_cycle_predict_50ms_update", |b| {
        b.iter_batched_ref(
            || init.clone(),
            |ekf| {
                let p = ekf.predict(black_box(0.05), a_x, None);
                (p, ekf.update(black_box(&fix)).map(|i| i.nis))
            },
            criterion::BatchSize::SmallInput,
        )
    });
}

criterion_group!(benches, estimation, observe);
criterion_main!(benches);
