//! The target process (lockstep): publishes its truth, waits until fusion has finished
//! the tick, steps ([`crate::step`]), and publishes again.

use lasso_core::messages::{TargetTruth, TickDone};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{
    ControlInbox, Delivery, RunContext, TransportError, Waiter, Wakers, monotonic_ns, names, publisher,
    publisher_with, send, subscriber,
};
use std::time::Duration;

/// How long the target waits for fusion's tick-done before it gives up.
pub const PATIENCE: Duration = Duration::from_secs(30);

/// The roles that read the truth and are woken when it is published.
fn truth_readers(scenario: &Scenario) -> Vec<String> {
    let mut roles = vec!["fusion".to_string(), "supervisor".to_string()];
    if scenario.sensing.mode == SensingMode::Lidar {
        roles.extend((1..=scenario.n_agents()).map(|i| format!("agent/{i}")));
    }
    roles
}

/// Runs the target of `scenario` in run `ctx` until the supervisor says Stop.
pub fn run_lockstep(ctx: &RunContext, scenario: &Scenario, spin: Duration) -> Result<(), TransportError> {
    let node = ctx.node("target")?;
    let truth_pub = publisher::<TargetTruth>(&node, ctx, names::TRUTH)?;
    let tick_sub = subscriber::<TickDone>(&node, ctx, names::TICK)?;
    let control = ControlInbox::new(&node, ctx)?;
    let waiter = Waiter::new(&node, ctx, "target", spin)?;
    let wakers = Wakers::new(&node, ctx, &truth_readers(scenario))?;
    if control.wait_start(&waiter, PATIENCE).is_none() {
        return Ok(());
    }
    let dt = scenario.scenario.dt_s;
    let mut truth = crate::initial_truth(&scenario.target, ctx.run_id);
    loop {
        send(&truth_pub, truth)?;
        wakers.wake();
        let want = truth.header.tick;
        let got = waiter.wait(PATIENCE, || {
            if control.stopped() {
                return Some(false);
            }
            while let Ok(Some(t)) = tick_sub.receive() {
                if t.header.run_id == ctx.run_id && t.header.tick == want {
                    return Some(true);
                }
            }
            None
        });
        match got {
            Some(true) => truth = crate::step(&truth, dt, monotonic_ns()),
            Some(false) => return Ok(()),
            None => return Err(TransportError::timed_out(format!("target: no tick-done for tick {want}"))),
        }
    }
}

/// Runs the target in real time: one step every dt on the monotonic clock from the
/// Start's `start_mono_ns`, its truth published after each.
pub fn run_realtime(ctx: &RunContext, scenario: &Scenario, spin: Duration) -> Result<(), TransportError> {
    let node = ctx.node("target")?;
    let truth_pub = publisher_with::<TargetTruth>(&node, ctx, names::TRUTH, Delivery::NeverBlock)?;
    let control = ControlInbox::new(&node, ctx)?;
    let waiter = Waiter::new(&node, ctx, "target", spin)?;
    let wakers = Wakers::new(&node, ctx, &truth_readers(scenario))?;
    let Some(t0) = control.wait_start(&waiter, PATIENCE) else { return Ok(()) };
    let dt = scenario.scenario.dt_s;
    let dt_ns = (dt * 1e9).round() as u64;
    let mut truth = crate::initial_truth(&scenario.target, ctx.run_id);
    loop {
        let deadline = t0 + truth.header.tick * dt_ns;
        let stop = waiter.wait_until(deadline, || control.stopped().then_some(()));
        if stop.is_some() {
            return Ok(());
        }
        truth.header.stamp_ns = monotonic_ns();
        send(&truth_pub, truth)?;
        wakers.wake();
        truth = crate::step(&truth, dt, 0);
    }
}
