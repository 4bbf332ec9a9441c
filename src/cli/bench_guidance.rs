//! `lasso bench guidance`: one guidance step (assemble A U = Y, solve, both grip laws) with
//! the structured solver and with the SVD, over a few hundred random formations per n.
//!
//! A formation is the generated arc (`lasso_core::formation`) bent into a zigzag (agent i
//! moved ±0.35 of the spacing along the radius, alternately, then by up to 0.1 of the
//! spacing at random) flying together (65° ± 0.25 rad, 10 ± 3 m/s) against the thesis's
//! target; the zigzag keeps every triangle well shaped (a smooth arc of many agents is
//! locally straight and its caging system nearly rank-deficient). The step is tick 700 of the
//! thesis timing, in the gripping phase. Each formation's time is the mean of a batch of
//! steps long enough (≥ 20 µs) for the clock; the figures are the median and p99 over the
//! formations (for the SVD above n = 64, over the first 30 formations: it takes a third of a
//! second per step at n = 256). The relative difference is ‖U_s − U_svd‖∞ / ‖U_svd‖∞ of
//! the caging solution, over the formations both solved.

use lasso_core::Vec2;
use lasso_core::formation::{ARC_CENTRE_M, FormationKind, FormationSpec, formation_agents};
use lasso_core::messages::{AgentState, Header};
use lasso_core::scenario::{Scenario, SolverKind};
use lasso_fusion::guidance::{AgentKin, CagingSystem, RigidGraph, TargetView};
use lasso_fusion::{Fusion, FusionConfig};
use std::time::Instant;

/// Random formations per n.
pub const FORMATIONS: usize = 300;
/// Above this n the SVD (O(n³)) is skipped.
pub const SVD_MAX_AGENTS: usize = 256;
/// Above n = 64 the SVD (a third of a second per step at n = 256) runs on the first this
/// many formations only.
pub const SVD_FORMATIONS_LARGE: usize = 30;
/// The tick of every measured step (gripping phase at the thesis's timing).
const TICK: u64 = 700;

/// splitmix64: a keyed, reproducible draw in [0, 1).
fn draw(key: u64) -> f64 {
    let mut z = key.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
}

/// Formation `index` of n agents: the scenario (for fusion's configuration) and the states.
fn formation(n: usize, index: usize) -> (Scenario, Vec<AgentState>) {
    let arc = formation_agents(&FormationSpec::new(FormationKind::Arc, n)).expect("n was checked");
    let centre = Vec2::from(ARC_CENTRE_M);
    let key = |i: usize, k: u64| draw(((n as u64) << 48) ^ ((index as u64) << 24) ^ ((i as u64) << 3) ^ k);
    let states: Vec<AgentState> = arc
        .agents
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let p = Vec2::from(a.position_m);
            let zig = if i % 2 == 0 { 0.35 } else { -0.35 } * arc.spacing_m / arc.radius_m;
            let jitter = Vec2::new(key(i, 0) - 0.5, key(i, 1) - 0.5) * (0.2 * arc.spacing_m);
            let q = p + (p - centre) * zig + jitter;
            AgentState {
                header: Header::new((i + 1) as u32, 0, TICK, 0),
                position_m: [q.x, q.y],
                speed_mps: 10.0 + 6.0 * (key(i, 2) - 0.5),
                heading_rad: 65f64.to_radians() + 0.5 * (key(i, 3) - 0.5),
                ..AgentState::default()
            }
        })
        .collect();
    let mut s = Scenario { agents: arc.agents, ..Scenario::default() };
    for (a, st) in s.agents.iter_mut().zip(&states) {
        a.position_m = st.position_m;
    }
    (s, states)
}

fn view() -> TargetView {
    TargetView {
        position: Vec2::new(150.0, 150.0),
        velocity: Vec2::new(-5.0, 0.0),
        lateral_accel_mps2: 0.5,
        radius_m: 5.0,
    }
}

/// Mean time of one step of `fusion` over a batch of at least 20 µs, µs.
fn time_step(fusion: &mut Fusion, states: &[AgentState], view: &TargetView) -> anyhow::Result<f64> {
    // Warm up (the first step sizes the workspace and sets the rest lengths).
    fusion.step_with_view(TICK, states, Some(view), 0)?;
    let mut reps = 1usize;
    loop {
        let t0 = Instant::now();
        for _ in 0..reps {
            std::hint::black_box(fusion.step_with_view(TICK, std::hint::black_box(states), Some(view), 0)?);
        }
        let dt = t0.elapsed().as_secs_f64();
        if dt >= 20e-6 || reps >= 1 << 20 {
            return Ok(dt * 1e6 / reps as f64);
        }
        reps *= 4;
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// The figures of one n.
#[derive(Debug)]
struct Figures {
    structured: (f64, f64),
    svd: Option<(f64, f64)>,
    max_rel_diff: Option<f64>,
    failures: usize,
}

fn measure(n: usize) -> anyhow::Result<Figures> {
    let (mut t_s, mut t_svd) = (Vec::new(), Vec::new());
    let mut max_rel: Option<f64> = None;
    let mut failures = 0;
    let with_svd = n <= SVD_MAX_AGENTS;
    let svd_count = if n <= 64 { FORMATIONS } else { SVD_FORMATIONS_LARGE };
    for index in 0..FORMATIONS {
        let (s, states) = formation(n, index);
        let v = view();
        let svd_here = with_svd && index < svd_count;
        for solver in [SolverKind::Structured, SolverKind::Svd] {
            if solver == SolverKind::Svd && !svd_here {
                continue;
            }
            let mut cfg = FusionConfig::from_scenario(&s, 0);
            cfg.solver = solver;
            let t = time_step(&mut Fusion::new(cfg), &states, &v)?;
            if solver == SolverKind::Structured { t_s.push(t) } else { t_svd.push(t) }
        }
        if svd_here {
            let agents: Vec<AgentKin> = states
                .iter()
                .map(|st| AgentKin {
                    position: st.position(),
                    speed_mps: st.speed_mps,
                    heading_rad: st.heading_rad,
                })
                .collect();
            let graph = RigidGraph::chain_with_braces(n);
            let rest: Vec<f64> =
                graph.edges.iter().map(|&(i, j)| (agents[j].position - agents[i].position).norm()).collect();
            let cfg = FusionConfig::from_scenario(&s, 0);
            let sys = CagingSystem::assemble(&agents, &v, &graph, &rest, &cfg.caging, false)?;
            match (sys.solve(SolverKind::Structured), sys.solve(SolverKind::Svd)) {
                (Ok(us), Ok(ur)) => {
                    let d = (&us - &ur).amax() / ur.amax();
                    max_rel = Some(max_rel.map_or(d, |m: f64| m.max(d)));
                }
                (a, b) => {
                    failures += 1;
                    eprintln!(
                        "notice: n = {n}, formation {index}: structured {:?}, svd {:?}",
                        a.err(),
                        b.err()
                    );
                }
            }
        }
    }
    let stats = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (percentile(v, 0.5), percentile(v, 0.99))
    };
    Ok(Figures {
        structured: stats(&mut t_s),
        svd: with_svd.then(|| stats(&mut t_svd)),
        max_rel_diff: max_rel,
        failures,
    })
}

/// Runs the benchmark for every n and prints it (one JSON object with `json`).
pub fn run(agents: &[usize], json: bool) -> anyhow::Result<()> {
    let mut out = serde_json::Map::new();
    if !json {
        println!(
            "one guidance step (µs), {FORMATIONS} random formations per n (the SVD on {SVD_FORMATIONS_LARGE} of them above n = 64)"
        );
        println!(
            "{:>6} {:>12} {:>12} {:>12} {:>12} {:>14}",
            "n", "struct p50", "struct p99", "svd p50", "svd p99", "max rel diff"
        );
    }
    for &n in agents {
        anyhow::ensure!(
            (3..=lasso_core::scenario::MAX_SIM_AGENTS).contains(&n),
            "--agents {n}: must lie in 3..={}",
            lasso_core::scenario::MAX_SIM_AGENTS
        );
        if n > SVD_MAX_AGENTS {
            eprintln!("notice: n = {n}: SVD skipped above n = {SVD_MAX_AGENTS}");
        }
        eprintln!("measuring n = {n} …");
        let f = measure(n)?;
        if f.failures > 0 {
            eprintln!(
                "notice: n = {n}: {} formations where a solver failed, left out of max_rel_diff",
                f.failures
            );
        }
        let pair = |p: (f64, f64)| serde_json::json!({"p50": p.0, "p99": p.1});
        out.insert(
            n.to_string(),
            serde_json::json!({
                "structured_us": pair(f.structured),
                "svd_us": f.svd.map(pair),
                "max_rel_diff": f.max_rel_diff,
            }),
        );
        if !json {
            let opt = |v: Option<f64>, w: usize| v.map_or(format!("{:>w$}", "—"), |x| format!("{x:>w$.3}"));
            println!(
                "{n:>6} {:>12.3} {:>12.3} {} {} {:>14}",
                f.structured.0,
                f.structured.1,
                opt(f.svd.map(|p| p.0), 12),
                opt(f.svd.map(|p| p.1), 12),
                f.max_rel_diff.map_or("—".into(), |d| format!("{d:.1e}"))
            );
        }
    }
    if json {
        println!("{}", serde_json::Value::Object(out));
    }
    Ok(())
}
