//! One whole in-process engagement of the built-in thesis scenario (perfect state,
//! dt = 10 ms, ~1370 steps to contact) and of thesis-lidar (closed loop), and one
//! thesis-lidar run exactly as `lasso campaign` runs it (`campaign::run_one`: the engine
//! plus a NEES per tick).
//!
//! Measured in CPU time of the benchmarking thread (CLOCK_THREAD_CPUTIME_ID), not wall
//! time: on a machine whose cores are shared, wall time also measures the other load
//! (issue 12: the same engagement read 53 ms in a campaign and 14 ms here, both wall time
//! at different loads). Criterion prints the CPU times with its usual units.

use criterion::measurement::WallTime;
use criterion::{Criterion, criterion_group, criterion_main};
use lasso_core::scenario::Scenario;
use lasso_world::Engine;
use std::hint::black_box;

#[path = "../../../fusion/benches/support/thread_cpu.rs"]
mod thread_cpu;
use thread_cpu::ThreadCpuTime;

fn engagement(c: &mut Criterion<ThreadCpuTime>) {
    let s = Scenario::default();
    let mut group = c.benchmark_group("engagement");
    group.sample_size(30);
    group.bench_function("thesis_perfect", |b| b.iter(|| black_box(Engine::new(&s, 0).run(|_| {}))));
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenarios/thesis-lidar.toml");
    let lidar = Scenario::load(Some(&path), &[]).expect("scenarios/thesis-lidar.toml loads");
    group.bench_function("thesis_lidar_closed_loop", |b| {
        b.iter(|| black_box(Engine::new(&lidar, 0).run(|_| {})))
    });
    group.bench_function("thesis_lidar_campaign_run", |b| {
        b.iter(|| black_box(lasso_lab::campaign::run_one(&lidar)))
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(ThreadCpuTime { wall: WallTime });
    targets = engagement
}
criterion_main!(benches);
