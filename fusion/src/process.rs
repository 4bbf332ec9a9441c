//! The fusion process (lockstep): gathers every agent's state (and scan) and the target's
//! truth of tick k, calls [`crate::Fusion::step`], and publishes every agent's command, the
//! estimate and tick-done. Inputs are ordered by agent id, never by arrival (SPEC §12).

use crate::{Fusion, FusionConfig, FusionInput};
use iceoryx2::sample::Sample;
use lasso_core::messages::{
    AgentState, Command, Control, ControlKind, Estimate, LidarScan, PROTOCOL_VERSION, TargetTruth, TickDone,
};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{
    Ipc, RunContext, TransportError, Waiter, Wakers, monotonic_ns, names, publisher, send, subscriber,
};
use std::time::Duration;

/// How long fusion waits for the inputs of one tick before it gives up.
pub const PATIENCE: Duration = Duration::from_secs(30);

type ScanSample = Sample<Ipc, LidarScan, ()>;

/// Runs fusion for `scenario` in run `ctx` until the supervisor says Stop.
pub fn run_lockstep(ctx: &RunContext, scenario: &Scenario, spin: Duration) -> Result<(), TransportError> {
    let node = ctx.node("fusion")?;
    let n = scenario.n_agents();
    let ids: Vec<u32> = (1..=n as u32).collect();
    let lidar = scenario.sensing.mode == SensingMode::Lidar;
    let state_subs =
        ids.iter().map(|&i| subscriber::<AgentState>(&node, ctx, &names::state(i))).collect::<Result<Vec<_>, _>>()?;
    let scan_subs = if lidar {
        ids.iter().map(|&i| subscriber::<LidarScan>(&node, ctx, &names::scan(i))).collect::<Result<Vec<_>, _>>()?
    } else {
        Vec::new()
    };
    let truth_sub = subscriber::<TargetTruth>(&node, ctx, names::TRUTH)?;
    let control = subscriber::<Control>(&node, ctx, names::CONTROL)?;
    let cmd_pubs =
        ids.iter().map(|&i| publisher::<Command>(&node, ctx, &names::command(i))).collect::<Result<Vec<_>, _>>()?;
    let est_pub = if lidar { Some(publisher::<Estimate>(&node, ctx, names::ESTIMATE)?) } else { None };
    let tick_pub = publisher::<TickDone>(&node, ctx, names::TICK)?;
    let waiter = Waiter::new(&node, ctx, "fusion", spin)?;
    let mut roles: Vec<String> = ids.iter().map(|i| format!("agent/{i}")).collect();
    roles.extend(["target".to_string(), "supervisor".to_string()]);
    let wakers = Wakers::new(&node, ctx, &roles)?;
    let control_kind = || {
        let mut kind = None;
        while let Ok(Some(c)) = control.receive() {
            if c.header.run_id == ctx.run_id {
                kind = c.kind();
            }
        }
        kind
    };
    if waiter.wait(PATIENCE, control_kind) != Some(ControlKind::Start) {
        return Ok(());
    }
    let mut fusion = Fusion::new(FusionConfig::from_scenario(scenario, ctx.run_id));
    let period = scenario.scan_period_ticks();
    let mut states: Vec<Option<AgentState>> = vec![None; n];
    let mut scans: Vec<Option<ScanSample>> = (0..n).map(|_| None).collect();
    let mut truth: Option<TargetTruth> = None;
    let ours = |h: &lasso_core::messages::Header, tick: u64| {
        h.run_id == ctx.run_id && h.protocol_version == PROTOCOL_VERSION && h.tick == tick
    };
    for tick in 0..scenario.max_steps() {
        let scanning = lidar && tick.is_multiple_of(period);
        let ready = waiter.wait(PATIENCE, || {
            if control_kind() == Some(ControlKind::Stop) {
                return Some(false);
            }
            for (i, sub) in state_subs.iter().enumerate() {
                while let Ok(Some(s)) = sub.receive() {
                    if ours(&s.header, tick) && s.header.sender_id as usize == i + 1 {
                        states[i] = Some(*s);
                    }
                }
            }
            if scanning {
                for (i, sub) in scan_subs.iter().enumerate() {
                    while let Ok(Some(s)) = sub.receive() {
                        if ours(&s.header, tick) && s.header.sender_id as usize == i + 1 {
                            scans[i] = Some(s);
                        }
                    }
                }
            }
            while let Ok(Some(t)) = truth_sub.receive() {
                if ours(&t.header, tick) {
                    truth = Some(*t);
                }
            }
            let have_states = states.iter().all(|s| s.is_some_and(|s| s.header.tick == tick));
            let have_scans = !scanning || scans.iter().all(|s| s.as_ref().is_some_and(|s| s.header.tick == tick));
            let have_truth = truth.is_some_and(|t| t.header.tick == tick);
            (have_states && have_scans && have_truth).then_some(true)
        });
        match ready {
            Some(true) => {}
            Some(false) => return Ok(()),
            None => {
                return Err(TransportError {
                    what: format!("fusion: inputs of tick {tick} incomplete"),
                    detail: "timed out".into(),
                });
            }
        }
        let st: Vec<AgentState> = states.iter().flatten().copied().collect();
        let sc: Vec<&LidarScan> = if scanning { scans.iter().flatten().map(|s| &**s).collect() } else { Vec::new() };
        let Some(t) = truth else { continue };
        let input = FusionInput { tick, states: &st, truth: &t, scans: &sc, stamp_ns: monotonic_ns() };
        let out = fusion.step(&input).map_err(|e| TransportError { what: "fusion step".into(), detail: e.to_string() })?;
        for (p, c) in cmd_pubs.iter().zip(&out.commands) {
            send(p, *c)?;
        }
        if let (Some(p), Some(e)) = (&est_pub, out.estimate) {
            send(p, e)?;
        }
        let done = TickDone { header: out.commands[0].header, phase: out.phase as u32, flags: out.flags };
        send(&tick_pub, done)?;
        wakers.wake();
        scans.iter_mut().for_each(|s| *s = None);
    }
    // t_max reached: wait for Stop.
    waiter.wait(PATIENCE, || (control_kind() == Some(ControlKind::Stop)).then_some(()));
    Ok(())
}
