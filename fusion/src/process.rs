//! The fusion process (lockstep): gathers every agent's state (and scan) and the target's
//! truth of tick k, calls [`crate::Fusion::step`], and publishes every agent's command, the
//! estimate and tick-done. Inputs are ordered by agent id, never by arrival (SPEC §12).

use crate::{Fusion, FusionConfig, FusionInput};
use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::sample::Sample;
use lasso_core::messages::TARGET_ID;
use lasso_core::messages::validate::{RejectCounts, check, count};
use lasso_core::messages::{AgentState, Command, Estimate, LidarScan, TargetTruth, TickDone};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{
    ControlInbox, Delivery, Ipc, RunContext, TransportError, Waiter, Wakers, monotonic_ns, names, publisher,
    publisher_with, send, subscriber,
};
use std::time::Duration;

/// How long fusion waits for the inputs of one tick before it gives up.
pub const PATIENCE: Duration = Duration::from_secs(30);

type ScanSample = Sample<Ipc, LidarScan, ()>;

/// Fusion's ports, the same in both modes but for the delivery of what it publishes and
/// tick-done (lockstep only).
struct Ports {
    state_subs: Vec<Subscriber<Ipc, AgentState, ()>>,
    scan_subs: Vec<Subscriber<Ipc, LidarScan, ()>>,
    truth_sub: Subscriber<Ipc, TargetTruth, ()>,
    control: ControlInbox,
    cmd_pubs: Vec<Publisher<Ipc, Command, ()>>,
    est_pub: Option<Publisher<Ipc, Estimate, ()>>,
    tick_pub: Option<Publisher<Ipc, TickDone, ()>>,
    waiter: Waiter,
    wakers: Wakers,
    // Declared last: dropped after every port.
    _node: Node<Ipc>,
}

impl Ports {
    fn open(
        ctx: &RunContext,
        scenario: &Scenario,
        spin: Duration,
        lockstep: bool,
    ) -> Result<Ports, TransportError> {
        let node = ctx.node("fusion")?;
        let ids: Vec<u32> = (1..=scenario.n_agents() as u32).collect();
        let lidar = scenario.sensing.mode == SensingMode::Lidar;
        let delivery = if lockstep { Delivery::Lossless } else { Delivery::NeverBlock };
        let state_subs = ids
            .iter()
            .map(|&i| subscriber::<AgentState>(&node, ctx, &names::state(i)))
            .collect::<Result<_, _>>()?;
        let scan_subs = if lidar {
            ids.iter()
                .map(|&i| subscriber::<LidarScan>(&node, ctx, &names::scan(i)))
                .collect::<Result<_, _>>()?
        } else {
            Vec::new()
        };
        let cmd_pubs = ids
            .iter()
            .map(|&i| publisher_with::<Command>(&node, ctx, &names::command(i), delivery))
            .collect::<Result<_, _>>()?;
        let est_pub = if lidar {
            Some(publisher_with::<Estimate>(&node, ctx, names::ESTIMATE, delivery)?)
        } else {
            None
        };
        let tick_pub = if lockstep { Some(publisher::<TickDone>(&node, ctx, names::TICK)?) } else { None };
        let mut roles: Vec<String> = ids.iter().map(|i| format!("agent/{i}")).collect();
        if lockstep {
            roles.push("target".to_string());
        }
        roles.push("supervisor".to_string());
        Ok(Ports {
            state_subs,
            scan_subs,
            truth_sub: subscriber::<TargetTruth>(&node, ctx, names::TRUTH)?,
            control: ControlInbox::new(&node, ctx)?,
            cmd_pubs,
            est_pub,
            tick_pub,
            waiter: Waiter::new(&node, ctx, "fusion", spin)?,
            wakers: Wakers::new(&node, ctx, &roles)?,
            _node: node,
        })
    }
}

/// Runs fusion for `scenario` in run `ctx` until the supervisor says Stop.
pub fn run_lockstep(ctx: &RunContext, scenario: &Scenario, spin: Duration) -> Result<(), TransportError> {
    let n = scenario.n_agents();
    let lidar = scenario.sensing.mode == SensingMode::Lidar;
    let ports = Ports::open(ctx, scenario, spin, true)?;
    let Ports {
        state_subs, scan_subs, truth_sub, control, cmd_pubs, est_pub, tick_pub, waiter, wakers, ..
    } = &ports;
    if control.wait_start(waiter, PATIENCE).is_none() {
        return Ok(());
    }
    let mut fusion = Fusion::new(FusionConfig::from_scenario(scenario, ctx.run_id));
    let period = scenario.scan_period_ticks();
    let mut states: Vec<Option<AgentState>> = vec![None; n];
    let mut scans: Vec<Option<ScanSample>> = (0..n).map(|_| None).collect();
    let mut truth: Option<TargetTruth> = None;
    let mut rejected = RejectCounts::default();
    for tick in 0..scenario.max_steps() {
        let scanning = lidar && tick.is_multiple_of(period);
        let ready = waiter.wait(PATIENCE, || {
            if control.stopped() {
                return Some(false);
            }
            // Every message is checked before it is used; a rejected one is counted.
            for (i, sub) in state_subs.iter().enumerate() {
                while let Ok(Some(s)) = sub.receive() {
                    match check(&*s, ctx.run_id, i as u32 + 1, Some(tick)) {
                        Ok(()) => states[i] = Some(*s),
                        Err(r) => count(&mut rejected, r),
                    }
                }
            }
            for (i, sub) in scan_subs.iter().enumerate() {
                while let Ok(Some(s)) = sub.receive() {
                    match check(&*s, ctx.run_id, i as u32 + 1, Some(tick)) {
                        Ok(()) if scanning => scans[i] = Some(s),
                        Ok(()) => count(&mut rejected, lasso_core::messages::validate::Reject::StaleTick),
                        Err(r) => count(&mut rejected, r),
                    }
                }
            }
            while let Ok(Some(t)) = truth_sub.receive() {
                match check(&*t, ctx.run_id, TARGET_ID, Some(tick)) {
                    Ok(()) => truth = Some(*t),
                    Err(r) => count(&mut rejected, r),
                }
            }
            let have_states = states.iter().all(|s| s.is_some_and(|s| s.header.tick == tick));
            let have_scans =
                !scanning || scans.iter().all(|s| s.as_ref().is_some_and(|s| s.header.tick == tick));
            let have_truth = truth.is_some_and(|t| t.header.tick == tick);
            (have_states && have_scans && have_truth).then_some(true)
        });
        match ready {
            Some(true) => {}
            Some(false) => return Ok(()),
            None => {
                return Err(TransportError::timed_out(format!("fusion: inputs of tick {tick} incomplete")));
            }
        }
        let st: Vec<AgentState> = states.iter().flatten().copied().collect();
        let sc: Vec<&LidarScan> =
            if scanning { scans.iter().flatten().map(|s| &**s).collect() } else { Vec::new() };
        let Some(t) = truth else { continue };
        let input = FusionInput { tick, states: &st, truth: &t, scans: &sc, stamp_ns: monotonic_ns() };
        let out = fusion
            .step(&input)
            .map_err(|e| TransportError { what: "fusion step".into(), detail: e.to_string() })?;
        for (p, c) in cmd_pubs.iter().zip(&out.commands) {
            send(p, *c)?;
        }
        if let (Some(p), Some(e)) = (est_pub, out.estimate) {
            send(p, e)?;
        }
        let done =
            TickDone { header: out.commands[0].header, phase: out.phase as u32, flags: out.flags, rejected };
        if let Some(p) = tick_pub {
            send(p, done)?;
        }
        wakers.wake();
        scans.iter_mut().for_each(|s| *s = None);
    }
    // t_max reached: wait for Stop.
    waiter.wait(PATIENCE, || control.stopped().then_some(()));
    Ok(())
}

/// Runs fusion in real time, on arrival: as soon as every agent has published a state
/// newer than the last one used, it computes and publishes every command, stamped with the
/// newest input it used (a complete scan set in lidar mode, else the newest state).
pub fn run_realtime(
    ctx: &RunContext,
    scenario: &Scenario,
    spin: Duration,
    spin_window: Duration,
) -> Result<(), TransportError> {
    let n = scenario.n_agents();
    let ports = Ports::open(ctx, scenario, spin, false)?;
    let Ports { state_subs, scan_subs, truth_sub, control, cmd_pubs, est_pub, waiter, wakers, .. } = &ports;
    let Some(t0) = control.wait_start(waiter, PATIENCE) else { return Ok(()) };
    let dt_ns = (scenario.scenario.dt_s * 1e9).round() as u64;
    let mut fusion = Fusion::new(FusionConfig::from_scenario(scenario, ctx.run_id));
    let mut states: Vec<Option<AgentState>> = vec![None; n];
    let mut truth: Option<TargetTruth> = None;
    let mut scans: Vec<Option<ScanSample>> = (0..n).map(|_| None).collect();
    let mut last_tick: Option<u64> = None;
    let mut last_scan_tick: Option<u64> = None;
    let mut rejected = RejectCounts::default();
    loop {
        // The agents publish right after each period boundary: block until just before the
        // next one, then spin (`spin_window`) so the states are taken the moment they land.
        let next = t0 + last_tick.map_or(0, |l| l + 1) * dt_ns;
        let wake_at = next.saturating_sub(spin_window.as_nanos() as u64 / 2);
        let stop = waiter.wait_until(wake_at, || control.stopped().then_some(()));
        if stop.is_some() {
            return Ok(());
        }
        let go = waiter.wait_with_spin(Duration::from_secs(3600), spin_window.max(spin), || {
            if control.stopped() {
                return Some(false);
            }
            for (i, sub) in state_subs.iter().enumerate() {
                while let Ok(Some(s)) = sub.receive() {
                    match check(&*s, ctx.run_id, i as u32 + 1, None) {
                        Ok(()) => states[i] = Some(*s),
                        Err(r) => count(&mut rejected, r),
                    }
                }
            }
            for (i, sub) in scan_subs.iter().enumerate() {
                while let Ok(Some(s)) = sub.receive() {
                    match check(&*s, ctx.run_id, i as u32 + 1, None) {
                        Ok(()) => scans[i] = Some(s),
                        Err(r) => count(&mut rejected, r),
                    }
                }
            }
            while let Ok(Some(t)) = truth_sub.receive() {
                match check(&*t, ctx.run_id, TARGET_ID, None) {
                    Ok(()) => truth = Some(*t),
                    Err(r) => count(&mut rejected, r),
                }
            }
            let fresh = states.iter().all(|s| s.is_some_and(|s| last_tick.is_none_or(|l| s.header.tick > l)));
            (fresh && truth.is_some()).then_some(true)
        });
        if go != Some(true) {
            return Ok(());
        }
        let st: Vec<AgentState> = states.iter().flatten().copied().collect();
        let tick = st.iter().map(|s| s.header.tick).min().unwrap_or(0);
        // A complete scan set of one tick, not used before.
        let scan_tick = scans.first().and_then(|s| s.as_ref().map(|s| s.header.tick));
        let complete = scan_tick.is_some_and(|k| {
            last_scan_tick.is_none_or(|l| k > l)
                && scans.iter().all(|s| s.as_ref().is_some_and(|s| s.header.tick == k))
        });
        let sc: Vec<&LidarScan> =
            if complete { scans.iter().flatten().map(|s| &**s).collect() } else { Vec::new() };
        let input_tick = if complete { scan_tick.unwrap_or(tick) } else { tick };
        let input_stamp = if complete {
            sc.iter().map(|s| s.header.stamp_ns).max().unwrap_or(0)
        } else {
            st.iter().map(|s| s.header.stamp_ns).max().unwrap_or(0)
        };
        let Some(t) = truth else { continue };
        let input =
            FusionInput { tick: input_tick, states: &st, truth: &t, scans: &sc, stamp_ns: monotonic_ns() };
        if let Ok(out) = fusion.step(&input) {
            for (p, c) in cmd_pubs.iter().zip(&out.commands) {
                send(p, Command { input_stamp_ns: input_stamp, ..*c })?;
            }
            if let (Some(p), Some(e)) = (est_pub, out.estimate) {
                send(p, e)?;
            }
            wakers.wake();
        }
        if complete {
            last_scan_tick = scan_tick;
        }
        last_tick = st.iter().map(|s| s.header.tick).max();
    }
}
