//! One guidance step (assemble A U = Y, minimum-norm solve, grip laws) on the generated arc
//! (`lasso scenario --formation arc --agents N`) facing the thesis's target, with the
//! structured solver (n = 4 … 4096) and with the SVD (n = 4 … 64; it is O(n³)).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use lasso_core::Vec2;
use lasso_core::formation::{FormationKind, FormationSpec, formation_scenario};
use lasso_core::messages::{AgentState, Header};
use lasso_core::scenario::SolverKind;
use lasso_fusion::guidance::TargetView;
use lasso_fusion::{Fusion, FusionConfig};
use std::hint::black_box;

fn guidance_step(c: &mut Criterion) {
    for (solver, name, sizes) in [
        (SolverKind::Structured, "guidance_step_structured", &[4usize, 16, 64, 256, 1024, 4096][..]),
        (SolverKind::Svd, "guidance_step_svd", &[4usize, 16, 64][..]),
    ] {
        let mut group = c.benchmark_group(name);
        for &n in sizes {
            let (s, _) = formation_scenario(&FormationSpec::new(FormationKind::Arc, n)).unwrap();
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
            let mut cfg = FusionConfig::from_scenario(&s, 0);
            cfg.solver = solver;
            let mut fusion = Fusion::new(cfg);
            group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
                b.iter(|| black_box(fusion.step_with_view(700, black_box(&states), Some(&view), 0).unwrap()))
            });
        }
        group.finish();
    }
}

criterion_group!(benches, guidance_step);
criterion_main!(benches);
