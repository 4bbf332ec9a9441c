//! Lidar scan cost (SPEC §7): the windowed scan at the thesis start geometry and near
//! contact, and the brute-force scan of all 1083 beams for comparison; and the scan of
//! `scenarios/clutter.toml`'s world (issue 14): 50 clutter returns and one obstacle.

use criterion::{Criterion, criterion_group, criterion_main};
use lasso_agent::lidar::{Disc, LidarConfig, scan, scan_all_beams, scan_world};
use lasso_core::Vec2;
use lasso_core::messages::LidarScan;
use lasso_core::obstacle::Obstacle;
use std::hint::black_box;

const R: f64 = 5.0;

fn lidar(c: &mut Criterion) {
    let cfg = LidarConfig::thesis(2026);
    let agent = Vec2::new(13.6, 13.6);
    let start_centre = Vec2::new(150.0, 150.0); // SPEC §10: ~193 m away, ~9 beams hit
    // Near contact: the centre 6 m away (1 m from the surface), ~340 beams hit.
    let near_centre = agent + Vec2::from_angle(0.7) * 6.0;
    let mut out = LidarScan::default();
    let cases = [("start_193m", start_centre), ("near_contact_6m", near_centre)];
    for (name, centre) in cases {
        c.bench_function(&format!("scan_windowed_{name}"), |b| {
            b.iter(|| {
                scan(&cfg, 1, black_box(100), agent, black_box(centre), R, &mut out).map(|s| s.n_points)
            })
        });
        let clutter = LidarConfig { clutter_per_scan: 50, ..cfg };
        let obstacles =
            [Obstacle { position_m: Vec2::new(60.0, -20.0), velocity_mps: Vec2::ZERO, radius_m: 3.0 }];
        c.bench_function(&format!("scan_world_clutter50_obstacle_{name}"), |b| {
            b.iter(|| {
                scan_world(
                    &clutter,
                    1,
                    black_box(100),
                    agent,
                    Disc::new(black_box(centre), R),
                    &obstacles,
                    0.0,
                    &mut out,
                )
                .map(|s| s.n_points)
            })
        });
        c.bench_function(&format!("scan_all_beams_{name}"), |b| {
            b.iter(|| {
                scan_all_beams(&cfg, 1, black_box(100), agent, black_box(centre), R, &mut out)
                    .map(|s| s.n_points)
            })
        });
    }
}

criterion_group!(benches, lidar);
criterion_main!(benches);
