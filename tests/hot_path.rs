//! A hot path that only computes and waits (issue 10): with the counting allocator the
//! `lasso` binary installs, the calls a control period makes — publish, receive, wake,
//! wait, the clock, the step functions — allocate nothing once warm. The real-time swarm
//! test (`tests/swarm.rs`) checks the same of the running processes' reports.

mod common;

use lasso_core::alloc_count::{CountingAllocator, thread_allocations as allocations};
use lasso_core::messages::{AgentState, Command};
use lasso_core::transport::{RunContext, Waiter, Wakers, monotonic_ns, publisher_with, subscriber};
use std::time::Duration;

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

/// Allocations made by `f`, run `times` times after one warm-up call.
fn allocations_of(times: usize, mut f: impl FnMut()) -> u64 {
    f();
    let before = allocations().expect("the counting allocator is installed");
    for _ in 0..times {
        f();
    }
    allocations().unwrap() - before
}

#[test]
fn the_counting_allocator_counts() {
    let n = allocations_of(10, || drop(std::hint::black_box(vec![1u8; 64])));
    assert_eq!(n, 10);
}

#[test]
fn a_period_s_transport_calls_allocate_nothing() {
    let dir = common::TempDir::new("hot-path");
    let run_id = lasso_processes::launch::new_run_id();
    let ctx = RunContext::new(run_id, &dir.0).unwrap();
    let node = ctx.node("hot-path").unwrap();
    let publ = publisher_with::<AgentState>(
        &node,
        &ctx,
        "agent/1/state",
        lasso_core::transport::Delivery::NeverBlock,
    )
    .unwrap();
    let sub = subscriber::<AgentState>(&node, &ctx, "agent/1/state").unwrap();
    let waiter = Waiter::new(&node, &ctx, "fusion", Duration::ZERO).unwrap();
    let wakers = Wakers::new(&node, &ctx, &["fusion".to_string()]).unwrap();
    let state = AgentState::default();
    let loan = allocations_of(200, || drop(publ.loan_uninit().unwrap()));
    let send = allocations_of(200, || lasso_core::transport::send(&publ, state).unwrap());
    let recv = allocations_of(200, || {
        lasso_core::transport::send(&publ, state).unwrap();
        while let Ok(Some(_)) = sub.receive() {}
    });
    let empty = allocations_of(200, || while let Ok(Some(_)) = sub.receive() {});
    // iceoryx2 0.10 allocates one shared state per loaned sample (`ChunkMutSharedState`):
    // the reports subtract exactly that, so it is pinned here; receiving allocates nothing.
    assert_eq!((loan, send, recv, empty), (200, 200, 200, 0), "loan, send, send + receive, empty receive");
    // Few enough wake-ups that the listener's socket never fills (a full socket sends
    // iceoryx2 down an error path that formats a message, and allocates).
    assert_eq!(allocations_of(20, || wakers.wake()), 0, "wake");
    assert_eq!(
        allocations_of(200, || {
            let _ = waiter.wait_until(monotonic_ns() + 20_000, || None::<()>);
        }),
        0,
        "wait"
    );
    let _ = Command::default();
    drop((publ, sub, waiter, wakers, node));
    lasso_processes::launch::remove_run_files(run_id, &dir.0);
}

#[test]
fn the_agent_and_target_steps_and_the_lidar_scan_allocate_nothing() {
    // The clutter file: 50 false returns per scan and an obstacle in view.
    let s = common::scenario_file("clutter.toml");
    let obstacles = s.obstacles();
    let limits = lasso_agent::AgentLimits::from(&s.limits);
    let cfg = lasso_agent::lidar_config(&s).unwrap();
    let mut state = lasso_agent::initial_state(1, &s.agents[0], 1);
    let mut truth = lasso_target::initial_truth(&s.target, 1);
    let cmd = Command { agent_id: 1, u_alpha_radps: 0.01, u_v_mps2: 0.1, ..Command::default() };
    let mut scan = Box::new(lasso_core::messages::LidarScan::default());
    let n = allocations_of(500, || {
        let _ = lasso_agent::scan_target(&cfg, &state, &truth, &obstacles, s.scenario.dt_s, 0, &mut scan);
        state = lasso_agent::step(&state, &cmd, s.scenario.dt_s, &limits, 0);
        truth = lasso_target::step(&truth, s.scenario.dt_s, 0);
    });
    assert_eq!(n, 0);
    assert!(scan.n_points > 0, "the scan saw the target");
}

/// Issue 12: the in-process engine's tick (scans, fusion, the agents' and target's steps,
/// the referee with its diagnostics, NEES and summary) allocates nothing once warm, on
/// scan ticks and between them, caging and gripping, with and without obstacles (the
/// campaign's loop). Counted between consecutive calls of the observer, from tick 50 on.
#[test]
fn an_engine_tick_allocates_nothing_once_warm() {
    for file in ["thesis-lidar.toml", "thesis-lidar-obstacles.toml", "clutter.toml", "thesis.toml"] {
        let s = common::scenario_file(file);
        let grip_tick = s.tick_at(s.guidance.t_grip_s);
        let mut last: Option<u64> = None;
        let mut counted = 0u64;
        let mut allocated = Vec::new();
        let summary = lasso_world::Engine::new(&s, 1).run(|r| {
            let now = allocations().unwrap();
            if r.tick > 50
                && let Some(before) = last
            {
                counted += 1;
                if now != before {
                    allocated.push((r.tick, now - before));
                }
            }
            // The count after the observer's own work (none), for the next tick.
            last = Some(allocations().unwrap());
        });
        assert!(counted > grip_tick.saturating_sub(50), "{file}: {counted} ticks counted");
        assert_eq!(summary.outcome, "contact", "{file}");
        assert!(allocated.is_empty(), "{file}: (tick, allocations) {allocated:?}");
    }
}

/// Issue 10 item 3: the real-time fusion process calls `Fusion::step_into` with one output
/// reused every period; once warm (the first step sizes every workspace and sets the rest
/// lengths, the first scan tick initialises the filter) a step allocates nothing — on scan
/// ticks (merge, fit, EKF update, guidance) and between them (EKF predict, guidance), in
/// the caging and the gripping phase.
#[test]
fn a_fusion_step_allocates_nothing_once_warm() {
    fusion_steps_allocate_nothing("thesis-lidar.toml");
}

/// Issue 14: the same with clustering, gating and obstacle tracks on every scan tick (50
/// clutter returns per agent and scan, one obstacle in view).
#[test]
fn a_fusion_step_with_clutter_and_an_obstacle_allocates_nothing_once_warm() {
    let fusion = fusion_steps_allocate_nothing("clutter.toml");
    let c = fusion.estimator().cluster_counters();
    assert!(c.clusters > c.scans && c.too_few_points > 0 && c.obstacle_fixes > 0, "{c:?}");
}

fn fusion_steps_allocate_nothing(file: &str) -> lasso_fusion::Fusion {
    let s = common::scenario_file(file);
    let obstacles = s.obstacles();
    let mut fusion = lasso_fusion::Fusion::new(lasso_fusion::FusionConfig::from_scenario(&s, 1));
    let cfg = lasso_agent::lidar_config(&s).unwrap();
    let mut states: Vec<AgentState> =
        s.agents.iter().enumerate().map(|(i, a)| lasso_agent::initial_state(i as u32 + 1, a, 1)).collect();
    let mut truth = lasso_target::initial_truth(&s.target, 1);
    let mut scans = vec![lasso_core::messages::LidarScan::default(); states.len()];
    let mut out = lasso_fusion::FusionOutput::empty();
    let (period, grip_tick) = (s.scan_period_ticks(), s.tick_at(s.guidance.t_grip_s));
    let limits = lasso_agent::AgentLimits::from(&s.limits);
    let ticks = std::cell::Cell::new(0u64);
    let mut step = || {
        let tick = ticks.get();
        let scanning = tick.is_multiple_of(period);
        if scanning {
            for (st, sc) in states.iter().zip(scans.iter_mut()) {
                let _ = lasso_agent::scan_target(&cfg, st, &truth, &obstacles, s.scenario.dt_s, 0, sc);
            }
        }
        let refs: [&lasso_core::messages::LidarScan; 4] = std::array::from_fn(|i| &scans[i]);
        let input = lasso_fusion::FusionInput {
            tick,
            states: &states,
            truth: &truth,
            scans: if scanning { &refs } else { &[] },
            stamp_ns: 0,
        };
        fusion.step_into(&input, &mut out).unwrap();
        for (st, c) in states.iter_mut().zip(&out.commands) {
            *st = lasso_agent::step(st, c, s.scenario.dt_s, &limits, 0);
        }
        truth = lasso_target::step(&truth, s.scenario.dt_s, 0);
        ticks.set(tick + 1);
    };
    // Warm up over two scan periods, then a second of caging, then into the grip phase.
    allocations_of(2 * period as usize, &mut step);
    let caging = allocations_of(100, &mut step);
    assert_eq!(caging, 0, "{file}, caging: {caging} allocations in 100 fusion steps");
    while ticks.get() + 1 < grip_tick {
        step();
    }
    let gripping = allocations_of(100, &mut step);
    assert_eq!(gripping, 0, "{file}, gripping: {gripping} allocations in 100 fusion steps");
    assert!(out.estimate.is_some_and(|e| e.valid == 1 && e.fixes > 0), "the filter ran on fixes");
    assert_eq!(out.phase, lasso_core::messages::Phase::Gripping);
    fusion
}

/// Issue 14: with obstacles the guidance's avoidance rows enter a prioritised solve at the
/// ticks they threaten (perfect state: the obstacles are the scenario's truth); once warm
/// those ticks allocate nothing either, caging and gripping.
#[test]
fn a_fusion_step_avoiding_obstacles_allocates_nothing_once_warm() {
    avoiding_allocates_nothing_once_warm(&common::scenario_file("obstacle-field.toml"), 1350);
}

/// The same with the formation rows (`fusion/src/guidance/avoid.rs` §3), the line-of-sight
/// open end and the grip range of `thesis-obstacles.toml`, on a 3-obstacle campaign field
/// where the formation rows enter (contact at 14.00 s; 13.57 s before the grip cone gate).
#[test]
fn a_fusion_step_with_formation_rows_allocates_nothing_once_warm() {
    let field = lasso_core::obstacle_field::RandomObstacles { count: 3, radius_m: 2.0 };
    let s = field.draw(&common::scenario_file("thesis-obstacles.toml"), 6_171_588_188_964_279_465).unwrap();
    avoiding_allocates_nothing_once_warm(&s, 1350);
}

/// Steps fusion and the agents in-process up to `until_tick` and counts the allocations
/// once the first avoiding ticks have passed.
fn avoiding_allocates_nothing_once_warm(s: &lasso_core::scenario::Scenario, until_tick: u64) {
    let mut fusion = lasso_fusion::Fusion::new(lasso_fusion::FusionConfig::from_scenario(s, 1));
    let mut states: Vec<AgentState> =
        s.agents.iter().enumerate().map(|(i, a)| lasso_agent::initial_state(i as u32 + 1, a, 1)).collect();
    let mut truth = lasso_target::initial_truth(&s.target, 1);
    let mut out = lasso_fusion::FusionOutput::empty();
    let limits = lasso_agent::AgentLimits::from(&s.limits);
    let ticks = std::cell::Cell::new(0u64);
    let avoided = std::cell::Cell::new(0u64);
    let mut step = || {
        let tick = ticks.get();
        let input =
            lasso_fusion::FusionInput { tick, states: &states, truth: &truth, scans: &[], stamp_ns: 0 };
        fusion.step_into(&input, &mut out).unwrap();
        let flag = lasso_core::messages::command_flags::AVOIDING;
        avoided.set(avoided.get() + u64::from(out.flags & flag != 0));
        for (st, c) in states.iter_mut().zip(&out.commands) {
            *st = lasso_agent::step(st, c, s.scenario.dt_s, &limits, 0);
        }
        truth = lasso_target::step(&truth, s.scenario.dt_s, 0);
        ticks.set(tick + 1);
    };
    // Warm: the first ticks size every buffer, the first avoiding ticks the prioritised
    // solve's. Then the whole rest of the engagement up to contact (13.5 s), in windows.
    while avoided.get() < 5 {
        step();
    }
    let (mut total, mut windows, before) = (0, 0, avoided.get());
    while ticks.get() + 100 < until_tick {
        total += allocations_of(100, &mut step);
        windows += 1;
    }
    assert_eq!(total, 0, "{total} allocations in {windows} windows of 100 fusion steps");
    assert!(avoided.get() > before + 20, "the guidance avoided on {} ticks only", avoided.get() - before);
    assert_eq!(out.phase, lasso_core::messages::Phase::Gripping);
}

/// The cause of issue 10's real-time stalls: iceoryx2 0.10's `Listener::timed_wait` sets
/// `SO_RCVTIMEO` from the time-out truncated to whole microseconds, and a zero timeval
/// means "no time-out". A wait whose deadline was less than a microsecond away blocked
/// until somebody notified the process — for the real-time target nobody ever does, so it
/// stopped publishing its truth and the run stalled ("no world at tick 751 or later").
#[test]
fn iceoryx2_timed_wait_under_a_microsecond_blocks_until_notified() {
    let dir = common::TempDir::new("timed-wait");
    let run_id = lasso_processes::launch::new_run_id();
    let ctx = RunContext::new(run_id, &dir.0).unwrap();
    let node = ctx.node("timed-wait").unwrap();
    let name = ctx.service_name("wake/probe").unwrap();
    let svc = node.service_builder(&name).event().open_or_create().unwrap();
    let listener = svc.listener_builder().create().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    let path = dir.0.clone();
    let wake = std::thread::spawn(move || {
        let ctx = RunContext::new(run_id, &path).unwrap();
        let node = ctx.node("timed-wait-notifier").unwrap();
        let name = ctx.service_name("wake/probe").unwrap();
        let svc = node.service_builder(&name).event().open_or_create().unwrap();
        let notifier = svc.notifier_builder().create().unwrap();
        // Notify only if the wait has not returned within 300 ms by itself.
        if rx.recv_timeout(Duration::from_millis(300)).is_err() {
            notifier.notify().unwrap();
            true
        } else {
            false
        }
    });
    let _ = listener.timed_wait(|_| {}, Duration::from_nanos(500));
    let _ = tx.send(());
    assert!(wake.join().unwrap(), "a 500 ns timed_wait returned by itself (iceoryx2 fixed the truncation?)");
    drop((listener, svc, node));
    lasso_processes::launch::remove_run_files(run_id, &dir.0);
}

/// The fix: lasso's [`Waiter`] blocks in `ppoll` with a nanosecond time-out, so a
/// deadline under a microsecond away ends the wait (a watchdog thread reports a hang).
#[test]
fn a_deadline_under_a_microsecond_away_never_blocks_the_waiter() {
    let dir = common::TempDir::new("sub-us");
    let run_id = lasso_processes::launch::new_run_id();
    let ctx = RunContext::new(run_id, &dir.0).unwrap();
    let node = ctx.node("sub-us").unwrap();
    let waiter = Waiter::new(&node, &ctx, "probe", Duration::ZERO).unwrap();
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = done.clone();
    let watchdog = std::thread::spawn(move || {
        let start = std::time::Instant::now();
        while !flag.load(std::sync::atomic::Ordering::SeqCst) {
            assert!(start.elapsed() < Duration::from_secs(10), "watchdog: the waiter hung");
            std::thread::sleep(Duration::from_millis(5));
        }
    });
    for ns in [1, 300, 999, 1_500] {
        for _ in 0..50 {
            assert!(waiter.wait(Duration::from_nanos(ns), || None::<()>).is_none());
        }
    }
    done.store(true, std::sync::atomic::Ordering::SeqCst);
    watchdog.join().unwrap();
    drop((waiter, node));
    lasso_processes::launch::remove_run_files(run_id, &dir.0);
}

/// Issue 12: a guidance step of a large formation (a generated arc of 300 agents: the eight
/// blocks' structured solve, from `BLOCKS_FROM` = 128 agents, and the headings' two-lane
/// sine and cosine above 16) allocates nothing once warm, its headings new at every step
/// (two copies of the states in turn, their headings apart by 1e-9 rad) as in the fusion
/// process.
#[test]
fn a_guidance_step_of_three_hundred_agents_allocates_nothing_once_warm() {
    use lasso_core::formation::{FormationKind, FormationSpec, formation_scenario};
    use lasso_core::messages::Header;
    let n = 300;
    assert!(n >= lasso_fusion::guidance::BLOCKS_FROM);
    let (s, _) = formation_scenario(&FormationSpec::new(FormationKind::Arc, n)).unwrap();
    let tick = 700;
    let copies: Vec<Vec<AgentState>> = (0..2)
        .map(|k| {
            s.agents
                .iter()
                .enumerate()
                .map(|(i, a)| AgentState {
                    header: Header::new((i + 1) as u32, 0, tick, 0),
                    position_m: a.position_m,
                    speed_mps: a.speed_mps,
                    heading_rad: a.heading_deg.to_radians() + (k * n + i) as f64 * 1e-9,
                    ..AgentState::default()
                })
                .collect()
        })
        .collect();
    let view = lasso_fusion::guidance::TargetView {
        position: lasso_core::Vec2::new(150.0, 150.0),
        velocity: lasso_core::Vec2::new(-5.0, 0.0),
        lateral_accel_mps2: 0.5,
        radius_m: 5.0,
    };
    let mut fusion = lasso_fusion::Fusion::new(lasso_fusion::FusionConfig::from_scenario(&s, 0));
    let mut out = lasso_fusion::FusionOutput::empty();
    let mut k = 0;
    let allocated = allocations_of(20, || {
        k = (k + 1) % copies.len();
        fusion.step_with_view_into(tick, &copies[k], Some(&view), 0, &mut out).unwrap();
    });
    assert_eq!(out.commands.len(), n);
    assert!(out.commands.iter().all(|c| c.u_alpha_radps.is_finite() && c.u_v_mps2.is_finite()));
    assert_eq!(allocated, 0);
}
