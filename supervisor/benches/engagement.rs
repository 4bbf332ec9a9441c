//! One whole in-process engagement of the built-in thesis scenario (perfect state,
//! dt = 10 ms, ~1370 steps to contact).

use criterion::{Criterion, criterion_group, criterion_main};
use lasso_core::scenario::Scenario;
use lasso_supervisor::Engine;
use std::hint::black_box;

fn engagement(c: &mut Criterion) {
    let s = Scenario::default();
    let mut group = c.benchmark_group("engagement");
    group.sample_size(30);
    group.bench_function("thesis_perfect", |b| b.iter(|| black_box(Engine::new(&s, 0).run(|_| {}))));
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/thesis-lidar.toml");
    let lidar = Scenario::load(Some(&path), &[]).expect("scenarios/thesis-lidar.toml loads");
    group.bench_function("thesis_lidar_closed_loop", |b| {
        b.iter(|| black_box(Engine::new(&lidar, 0).run(|_| {})))
    });
    group.finish();
}

criterion_group!(benches, engagement);
criterion_main!(benches);
