//! One guidance step (assemble A U = Y, minimum-norm solve, grip laws) on the generated arc
//! (`lasso scenario --formation arc --agents N`) facing the thesis's target, with the
//! structured solver (n = 4 … 4096) and with the SVD (n = 4 … 64; it is O(n³)); the same
//! step in the thesis engagement's own geometry at t = 10 s (n = 4); and one
//! whole fusion step in lidar closed loop at a scan tick (merge of every agent's scan,
//! circle fit, EKF predict and update, guidance) for n = 4, 64 and 1024 (issue 12: at
//! n = 1024 it must fit well inside the 10 ms period, goal ≤ 2 ms).
//!
//! `guidance_step_structured/N` and `guidance_step_thesis/…` run the same states every
//! iteration, so the per-thread `sin_cos` memo of the headings (`lasso_core::geometry::
//! heading_sin_cos`, 16 slots) hits: in the generated arc every agent has the same
//! heading (one slot serves all n), in the thesis geometry four headings fit. In an
//! engagement every heading differs and changes every tick, and the memo misses.
//! `guidance_step_structured_memo_miss/N` and `guidance_step_thesis_memo_miss/…` cycle
//! through copies of the same states in which every agent's heading is moved by a distinct
//! multiple of [`MEMO_CYCLE_STEP_RAD`] (distinct bits, the same geometry to 1e-5 rad at
//! most), so that every step takes one `sin_cos` per agent as an engagement's does.
//!
//! Measured in CPU time of the benchmarking thread (CLOCK_THREAD_CPUTIME_ID), as the
//! engagement bench is: the machine's cores are shared, and wall time would also measure
//! the other load. Criterion prints the CPU times with its usual units.

use criterion::measurement::WallTime;
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use lasso_agent::lidar::{LidarConfig, scan};
use lasso_core::Vec2;
use lasso_core::formation::{ARC_CENTRE_M, FormationKind, FormationSpec, formation_scenario};
use lasso_core::messages::{AgentState, Header, LidarScan, TARGET_ID, TargetTruth};
use lasso_core::scenario::{Scenario, SensingMode, SolverKind};
use lasso_fusion::guidance::TargetView;
use lasso_fusion::{Fusion, FusionConfig, FusionInput, FusionOutput};
use std::hint::black_box;

/// Tick 700 is in the gripping phase: caging solve plus both grip laws; and a scan tick.
const TICK: u64 = 700;

#[path = "support/thread_cpu.rs"]
mod thread_cpu;
use thread_cpu::ThreadCpuTime;

/// Heading offset between the `…_memo_miss` benches' agents and copies, rad: far above
/// the ulp of any heading (so that every heading of every copy has bits of its own), far
/// below anything that moves the step's branches.
const MEMO_CYCLE_STEP_RAD: f64 = 1e-9;

/// Copies of `states` for the `…_memo_miss` benches, agent i of copy j with its heading
/// moved by (j n + i) × [`MEMO_CYCLE_STEP_RAD`]. Enough copies that between two visits of
/// a copy at least 124 other headings pass through the memo's 16 slots, so that a
/// heading's slot has been overwritten by then (but for (15/16)¹²⁴ ≈ 3e-4 of them), and at
/// least two.
fn memo_cycle(states: &[AgentState]) -> Vec<Vec<AgentState>> {
    let n = states.len();
    let copies = (128usize.div_ceil(n)).clamp(2, 32);
    (0..copies)
        .map(|j| {
            let mut copy = states.to_vec();
            for (i, s) in copy.iter_mut().enumerate() {
                s.heading_rad += (j * n + i) as f64 * MEMO_CYCLE_STEP_RAD;
            }
            copy
        })
        .collect()
}

/// The generated arc of n agents and their states at [`TICK`].
fn arc(n: usize) -> (Scenario, Vec<AgentState>) {
    let (s, _) = formation_scenario(&FormationSpec::new(FormationKind::Arc, n)).unwrap();
    let states = s
        .agents
        .iter()
        .enumerate()
        .map(|(i, a)| AgentState {
            header: Header::new((i + 1) as u32, 0, TICK, 0),
            position_m: a.position_m,
            speed_mps: a.speed_mps,
            heading_rad: a.heading_deg.to_radians(),
            ..AgentState::default()
        })
        .collect();
    (s, states)
}

/// The target as [`guidance_step`] sees it: 200 m off the arc while gripping (tick 700).
fn gripping_view() -> TargetView {
    TargetView {
        position: Vec2::new(150.0, 150.0),
        velocity: Vec2::new(-5.0, 0.0),
        lateral_accel_mps2: 0.5,
        radius_m: 5.0,
    }
}

/// A fusion step of scenario `s` with `solver`.
fn fusion_with(s: &Scenario, solver: SolverKind) -> Fusion {
    let mut cfg = FusionConfig::from_scenario(s, 0);
    cfg.solver = solver;
    Fusion::new(cfg)
}

fn guidance_step(c: &mut Criterion<ThreadCpuTime>) {
    for (solver, name, sizes) in [
        (SolverKind::Structured, "guidance_step_structured", &[4usize, 16, 64, 256, 1024, 4096][..]),
        (SolverKind::Svd, "guidance_step_svd", &[4usize, 16, 64][..]),
    ] {
        let mut group = c.benchmark_group(name);
        for &n in sizes {
            let (s, states) = arc(n);
            let view = gripping_view();
            let mut fusion = fusion_with(&s, solver);
            let mut out = FusionOutput::empty();
            group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
                b.iter(|| {
                    fusion.step_with_view_into(TICK, black_box(&states), Some(&view), 0, &mut out).unwrap();
                    black_box(&out);
                })
            });
        }
        group.finish();
    }
    // The structured step with the heading memo defeated (module documentation).
    let mut group = c.benchmark_group("guidance_step_structured_memo_miss");
    for n in [4usize, 16, 64, 256, 1024, 4096] {
        let (s, states) = arc(n);
        let cycle = memo_cycle(&states);
        let view = gripping_view();
        let mut fusion = fusion_with(&s, SolverKind::Structured);
        let mut out = FusionOutput::empty();
        let mut k = 0;
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                k = (k + 1) % cycle.len();
                fusion.step_with_view_into(TICK, black_box(&cycle[k]), Some(&view), 0, &mut out).unwrap();
                black_box(&out);
            })
        });
    }
    group.finish();
}

/// The thesis engagement's state at t = 10 s (tick 1000, gripping since t = 6 s), from
/// `lasso sim --scenario scenarios/thesis.toml --csv DIR` (agents: x, y, heading, speed;
/// the target: x, y, heading; its speed 5 m/s, a_B 0.5 m/s², R 5 m from the scenario).
/// Unlike [`guidance_step`]'s geometry (the target 200 m off while gripping), it runs the
/// bare grip law of SPEC §6, as every tick of the thesis engagements does.
const THESIS_T10: [[f64; 4]; 4] = [
    [56.85521854101368, 87.40743377114006, 35.6953362866537, 10.856170726716373],
    [55.502396470639724, 77.56036139096891, 41.36175858714066, 9.879351186131142],
    [72.30302519942761, 73.90383167821857, 42.71153612302731, 10.205809723742028],
    [77.81653575571659, 82.18195243936987, 47.519734227683884, 10.036804151690658],
];
const THESIS_T10_TARGET: [f64; 3] = [107.92645075960371, 127.01511529340857, 237.29577951307962];

/// One guidance step of the thesis scenario (n = 4) in its own geometry at t = 10 s.
fn guidance_step_thesis(c: &mut Criterion<ThreadCpuTime>) {
    let s = Scenario::from_toml_str(include_str!("../../scenarios/thesis.toml"), "scenarios/thesis.toml")
        .unwrap();
    let states: Vec<AgentState> = THESIS_T10
        .iter()
        .enumerate()
        .map(|(i, &[x, y, heading_deg, speed])| AgentState {
            header: Header::new((i + 1) as u32, 0, 1000, 0),
            position_m: [x, y],
            speed_mps: speed,
            heading_rad: heading_deg.to_radians(),
            ..AgentState::default()
        })
        .collect();
    let [x, y, heading_deg] = THESIS_T10_TARGET;
    let view = TargetView {
        position: Vec2::new(x, y),
        velocity: Vec2::from_angle(heading_deg.to_radians()) * s.target.speed_mps,
        lateral_accel_mps2: s.target.lateral_accel_mps2,
        radius_m: s.target.radius_m,
    };
    let mut group = c.benchmark_group("guidance_step_thesis");
    for solver in [SolverKind::Structured, SolverKind::Svd] {
        let mut fusion = fusion_with(&s, solver);
        let mut out = FusionOutput::empty();
        let name = if solver == SolverKind::Svd { "svd" } else { "structured" };
        group.bench_function(BenchmarkId::new(name, 4), |b| {
            b.iter(|| {
                fusion.step_with_view_into(1000, black_box(&states), Some(&view), 0, &mut out).unwrap();
                black_box(&out);
            })
        });
    }
    group.finish();
    // The structured step with the heading memo defeated (module documentation).
    let cycle = memo_cycle(&states);
    let mut group = c.benchmark_group("guidance_step_thesis_memo_miss");
    let mut fusion = fusion_with(&s, SolverKind::Structured);
    let mut out = FusionOutput::empty();
    let mut k = 0;
    group.bench_function(BenchmarkId::new("structured", 4), |b| {
        b.iter(|| {
            k = (k + 1) % cycle.len();
            fusion.step_with_view_into(1000, black_box(&cycle[k]), Some(&view), 0, &mut out).unwrap();
            black_box(&out);
        })
    });
    group.finish();
}

/// A whole fusion step in lidar closed loop (the thesis-lidar settings) at a scan tick: the
/// target 60 m inside the arc from its middle agent, so that the agents within lidar range
/// of it (all of them at n = 4 and 64, about a fifth at n = 1024) see it.
fn fusion_step(c: &mut Criterion<ThreadCpuTime>) {
    let mut group = c.benchmark_group("fusion_step_lidar");
    for n in [4usize, 64, 1024] {
        let (mut s, states) = arc(n);
        s.sensing.mode = SensingMode::Lidar;
        s.estimation.feedback = true;
        s.estimation.feedback_from_s = 1.0;
        s.estimation.estimate_target_accel = true;
        let mid = Vec2::from(s.agents[n / 2].position_m);
        let inward = Vec2::from(ARC_CENTRE_M) - mid;
        let centre = mid + inward * (60.0f64.min(0.5 * inward.norm()) / inward.norm());
        let truth = TargetTruth {
            header: Header::new(TARGET_ID, 0, TICK, 0),
            position_m: [centre.x, centre.y],
            speed_mps: 5.0,
            heading_rad: 1.0,
            lateral_accel_mps2: 0.0,
            radius_m: s.target.radius_m,
        };
        let lidar = LidarConfig::from_degrees(
            s.sensing.azimuth_step_deg,
            s.sensing.max_range_m,
            s.sensing.range_noise_m,
            s.scenario.seed,
        )
        .unwrap();
        let mut scans = vec![LidarScan::default(); n];
        for (st, out) in states.iter().zip(scans.iter_mut()) {
            out.header = Header::new(st.agent_id(), 0, TICK, 0);
            // An agent out of range leaves an empty scan, as in the engine.
            let _ = scan(&lidar, st.agent_id(), TICK, st.position(), centre, truth.radius_m, out);
        }
        let refs: Vec<&LidarScan> = scans.iter().collect();
        let mut fusion = Fusion::new(FusionConfig::from_scenario(&s, 0));
        let input = FusionInput { tick: TICK, states: &states, truth: &truth, scans: &refs, stamp_ns: 0 };
        let mut out = FusionOutput::empty();
        // Two steps first: the first fix initialises the filter, the second predicts.
        for _ in 0..2 {
            fusion.step_into(&input, &mut out).unwrap();
        }
        assert!(out.estimate.is_some_and(|e| e.valid == 1), "n = {n}: the filter runs");
        group.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| {
                fusion.step_into(black_box(&input), &mut out).unwrap();
                black_box(&out);
            })
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(ThreadCpuTime { wall: WallTime });
    targets = guidance_step, guidance_step_thesis, fusion_step
}
criterion_main!(benches);
