//! The agent process (lockstep): a thin loop around [`crate::step`] and
//! [`crate::scan_target`] over iceoryx2. It publishes its state (and, on scan ticks, its
//! scan, written in place in shared memory), then waits for its command of that tick.

use crate::{AgentLimits, initial_state, lidar_config, scan_target, step};
use lasso_core::messages::{AgentState, Command, Control, ControlKind, LidarScan, PROTOCOL_VERSION, TargetTruth};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{
    RunContext, TransportError, Waiter, Wakers, monotonic_ns, names, publisher, send, send_in_place, subscriber,
};
use std::time::Duration;

/// How long an agent waits for any one message before it gives up.
pub const PATIENCE: Duration = Duration::from_secs(30);

/// Why the agent process ended.
#[derive(Debug, PartialEq, Eq)]
pub enum AgentExit {
    /// The supervisor said Stop.
    Stopped,
}

fn error(what: String) -> TransportError {
    TransportError { what, detail: "timed out".into() }
}

/// Runs agent `id` of `scenario` in run `ctx` until the supervisor says Stop.
pub fn run_lockstep(ctx: &RunContext, scenario: &Scenario, id: u32, spin: Duration) -> Result<AgentExit, TransportError> {
    let node = ctx.node(&format!("agent-{id}"))?;
    let lidar = scenario.sensing.mode == SensingMode::Lidar;
    let state_pub = publisher::<AgentState>(&node, ctx, &names::state(id))?;
    let scan_pub = if lidar { Some(publisher::<LidarScan>(&node, ctx, &names::scan(id))?) } else { None };
    let cmd_sub = subscriber::<Command>(&node, ctx, &names::command(id))?;
    let truth_sub = if lidar { Some(subscriber::<TargetTruth>(&node, ctx, names::TRUTH)?) } else { None };
    let control = subscriber::<Control>(&node, ctx, names::CONTROL)?;
    let waiter = Waiter::new(&node, ctx, &format!("agent/{id}"), spin)?;
    let wakers = Wakers::new(&node, ctx, &["fusion".to_string(), "supervisor".to_string()])?;
    let stop = || -> bool {
        while let Ok(Some(c)) = control.receive() {
            if c.header.run_id == ctx.run_id && c.kind() == Some(ControlKind::Stop) {
                return true;
            }
        }
        false
    };
    // Start (the control service keeps its last sample for late subscribers).
    let started = waiter.wait(PATIENCE, || {
        while let Ok(Some(c)) = control.receive() {
            if c.header.run_id == ctx.run_id {
                return Some(c.kind() == Some(ControlKind::Start));
            }
        }
        None
    });
    if started != Some(true) {
        return Ok(AgentExit::Stopped);
    }
    let spec = &scenario.agents[(id - 1) as usize];
    let limits = AgentLimits::from(&scenario.limits);
    let lidar_cfg = lidar_config(scenario).ok();
    let period = scenario.scan_period_ticks();
    let dt = scenario.scenario.dt_s;
    let mut state = initial_state(id, spec, ctx.run_id);
    let mut truth: Option<TargetTruth> = None;
    loop {
        if let (Some(pubr), Some(sub), Some(cfg)) = (&scan_pub, &truth_sub, &lidar_cfg)
            && state.header.tick.is_multiple_of(period)
        {
            let want = state.header.tick;
            let got = waiter.wait(PATIENCE, || {
                while let Ok(Some(t)) = sub.receive() {
                    if t.header.run_id == ctx.run_id && t.header.protocol_version == PROTOCOL_VERSION {
                        truth = Some(*t);
                    }
                }
                if stop() {
                    return Some(None);
                }
                truth.filter(|t| t.header.tick == want).map(Some)
            });
            let Some(Some(t)) = got else {
                return match got {
                    Some(None) => Ok(AgentExit::Stopped),
                    _ => Err(error(format!("agent {id}: no target truth for tick {want}"))),
                };
            };
            let now = monotonic_ns();
            send_in_place(pubr, |scan: &mut LidarScan| {
                // An empty scan is a valid message: fusion counts it as a missed fix.
                let _ = scan_target(cfg, &state, &t, now, scan);
            })?;
        }
        send(&state_pub, state)?;
        wakers.wake();
        let want = state.header.tick;
        let got = waiter.wait(PATIENCE, || {
            if stop() {
                return Some(None);
            }
            while let Ok(Some(c)) = cmd_sub.receive() {
                if c.header.run_id == ctx.run_id && c.agent_id == id && c.header.tick == want {
                    return Some(Some(*c));
                }
            }
            None
        });
        match got {
            Some(Some(cmd)) => state = step(&state, &cmd, dt, &limits, monotonic_ns()),
            Some(None) => return Ok(AgentExit::Stopped),
            None => return Err(error(format!("agent {id}: no command for tick {want}"))),
        }
    }
}
