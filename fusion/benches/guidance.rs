//! One guidance step (assemble A U = Y, row-normalised SVD pseudoinverse, grip laws) for
//! n = 4, 16 and 64 agents on an arc facing the thesis's target.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use lasso_core::Vec2;
use lasso_core::messages::{AgentState, Header};
use lasso_core::scenario::Scenario;
use lasso_fusion::guidance::TargetView;
use lasso_fusion::{Fusion, FusionConfig};
use std::hint::black_box;

fn guidance_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("guidance_step");
    for n in [4usize, 16, 64] {
        let s = Scenario::arc(n);
        let states: Vec<AgentState> = s
            .agents
            .iter()
            .enumerate()
            .map(|(i, a)| AgentState {
                header: Header::new((i + 1) as u32, 0, 700, 0),
                position_m: a.position_m,
                speed_mps: a.speed_mps,
                heading_rad: a.heading_deg.to_radians(),
                ..AgentState::default()
            })
            .collect();
        let view = TargetView {
            position: Vec2::new(150.0, 150.0),
            velocity: Vec2::new(-5.0, 0.0),
            lateral_accel_mps2: 0.5,
            radius_m: 5.0,
        };
        // Tick 700 is in the gripping phase: caging solve plus both grip laws.
        let mut fusion = Fusion::new(FusionConfig::from_scenario(&s, 0));
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| black_box(fusion.step_with_view(700, black_box(&states), Some(&view), 0).unwrap()))
        });
    }
    group.finish();
}

criterion_group!(benches, guidance_step);
criterion_main!(benches);
