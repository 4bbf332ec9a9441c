//! A rogue process for the bad-input tests (issue 5): it joins a live lockstep run and
//! publishes every kind of bad message into it — a non-finite field, a wrong protocol
//! version, a foreign run id, an unknown sender, a stale tick, a scan over capacity. Every
//! one must be rejected and counted, and the trajectory must not change.

use lasso_core::messages::{
    AgentState, Command, FUSION_ID, Header, LidarScan, MAX_SCAN_POINTS, TARGET_ID, TargetTruth, TickDone,
};
use lasso_core::transport::{
    RunContext, TransportError, Waiter, Wakers, names, publisher, send, send_in_place, subscriber,
};
use std::time::Duration;

/// Runs the rogue in run `ctx` (n agents; `lidar` adds over-capacity scans): waits until
/// the run has passed tick 20, sends `rounds` rounds of bad messages, then waits for Stop.
pub fn run_rogue(ctx: &RunContext, n: usize, lidar: bool, rounds: usize) -> Result<(), TransportError> {
    let node = ctx.node("rogue")?;
    let state_pub = publisher::<AgentState>(&node, ctx, &names::state(1))?;
    let cmd_pub = publisher::<Command>(&node, ctx, &names::command(1))?;
    let truth_pub = publisher::<TargetTruth>(&node, ctx, names::TRUTH)?;
    let scan_pub = if lidar { Some(publisher::<LidarScan>(&node, ctx, &names::scan(1))?) } else { None };
    let tick_sub = subscriber::<TickDone>(&node, ctx, names::TICK)?;
    let control = lasso_core::transport::ControlInbox::new(&node, ctx)?;
    let waiter = Waiter::new(&node, ctx, "rogue", Duration::ZERO)?;
    let mut roles = vec!["fusion".to_string()];
    roles.extend((1..=n).map(|i| format!("agent/{i}")));
    let wakers = Wakers::new(&node, ctx, &roles)?;
    let mut latest = 0u64;
    let mut stopped = false;
    let poll = |latest: &mut u64, stopped: &mut bool| {
        while let Ok(Some(t)) = tick_sub.receive() {
            *latest = (*latest).max(t.header.tick);
        }
        *stopped |= control.stopped();
    };
    while latest < 20 && !stopped {
        std::thread::sleep(Duration::from_millis(1));
        poll(&mut latest, &mut stopped);
    }
    let run = ctx.run_id;
    for _ in 0..rounds {
        if stopped {
            break;
        }
        let tick = latest + 1;
        let good_state =
            AgentState { header: Header::new(1, run, tick, 0), speed_mps: 10.0, ..AgentState::default() };
        let mut nan = good_state;
        nan.speed_mps = f64::NAN;
        let mut version = good_state;
        version.header.protocol_version += 1;
        let mut foreign = good_state;
        foreign.header.run_id = run ^ 1;
        let mut sender = good_state;
        sender.header.sender_id = 99;
        // Tick 0 is long judged by every reader when the rogue starts (after tick 20).
        let mut stale = good_state;
        stale.header.tick = 0;
        for m in [nan, version, foreign, sender, stale] {
            send(&state_pub, m)?;
        }
        let truth = TargetTruth {
            header: Header::new(TARGET_ID, run, tick, 0),
            position_m: [f64::INFINITY, 0.0],
            radius_m: 5.0,
            ..TargetTruth::default()
        };
        send(&truth_pub, truth)?;
        send(&truth_pub, TargetTruth { header: Header::new(TARGET_ID, run ^ 1, tick, 0), ..truth })?;
        let cmd = Command {
            header: Header::new(FUSION_ID, run, tick, 0),
            agent_id: 1,
            u_alpha_radps: f64::NAN,
            ..Command::default()
        };
        send(&cmd_pub, cmd)?;
        send(&cmd_pub, Command { header: Header::new(FUSION_ID, run, 0, 0), u_alpha_radps: 0.1, ..cmd })?;
        if let Some(p) = &scan_pub {
            send_in_place(p, |s: &mut LidarScan| {
                s.header = Header::new(1, run, tick, 0);
                s.n_points = (MAX_SCAN_POINTS + 100) as u32;
            })?;
        }
        wakers.wake();
        poll(&mut latest, &mut stopped);
    }
    // Stay until Stop: a sample whose publisher is gone cannot be received.
    while !stopped {
        waiter.wait(Duration::from_millis(50), || None::<()>);
        poll(&mut latest, &mut stopped);
    }
    Ok(())
}
