//! The target process (lockstep): publishes its truth, waits until fusion has finished
//! the tick, steps ([`crate::step`]), and publishes again.

use lasso_core::latency::Meter;
use lasso_core::messages::validate::check;
use lasso_core::messages::{FUSION_ID, Header, LatencyReport, Resume, ResumeRole, SUPERVISOR_ID, TARGET_ID};
use lasso_core::messages::{TargetTruth, TickDone};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{
    ControlInbox, Delivery, LOCKSTEP_WINDOW, RunContext, TransportError, Waiter, Wakers, monotonic_ns, names,
    publisher, publisher_with, send, subscriber, wait_resume,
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

/// Runs the target of `scenario` in run `ctx` until the supervisor says Stop. A replacement
/// (`resume`) continues from the last truth its predecessor published.
pub fn run_lockstep(
    ctx: &RunContext,
    scenario: &Scenario,
    spin: Duration,
    resume: bool,
) -> Result<(), TransportError> {
    let node = ctx.node("target")?;
    let truth_pub = publisher::<TargetTruth>(&node, ctx, names::TRUTH)?;
    let tick_sub = subscriber::<TickDone>(&node, ctx, names::TICK)?;
    let control = ControlInbox::new(&node, ctx)?;
    let waiter = Waiter::new(&node, ctx, "target", spin)?;
    let wakers = Wakers::new(&node, ctx, &truth_readers(scenario))?;
    let judged_sub = subscriber::<TickDone>(&node, ctx, names::JUDGED)?;
    let dt = scenario.scenario.dt_s;
    let mut truth = crate::initial_truth(&scenario.target, ctx.run_id);
    // The newest tick-done of fusion, and the newest tick the supervisor has judged.
    let mut done_upto: Option<u64> = None;
    let mut judged: Option<u64> = None;
    // A replacement: the truth its predecessor published last (not published again).
    let mut resumed_at: Option<u64> = None;
    if resume {
        let sub = subscriber::<Resume>(&node, ctx, &names::resume("target"))?;
        let Some(r) = wait_resume(&sub, ctx, &waiter, &control, ResumeRole::Target, None)? else {
            return Ok(());
        };
        truth = r.truth;
        done_upto = (r.tick_done_upto != u64::MAX).then_some(r.tick_done_upto);
        judged = (r.judged_tick != u64::MAX).then_some(r.judged_tick);
        resumed_at = Some(truth.header.tick);
    } else if control.wait_start(&waiter, PATIENCE).is_none() {
        return Ok(());
    }
    let drain = |done_upto: &mut Option<u64>, judged: &mut Option<u64>| {
        while let Ok(Some(t)) = tick_sub.receive() {
            if check(&*t, ctx.run_id, FUSION_ID, None).is_ok() {
                *done_upto = Some(done_upto.map_or(t.header.tick, |d| d.max(t.header.tick)));
            }
        }
        while let Ok(Some(j)) = judged_sub.receive() {
            if check(&*j, ctx.run_id, SUPERVISOR_ID, None).is_ok() {
                *judged = Some(judged.map_or(j.header.tick, |d| d.max(j.header.tick)));
            }
        }
    };
    loop {
        let k = truth.header.tick;
        if resumed_at != Some(k) {
            // Stay within LOCKSTEP_WINDOW ticks of the supervisor.
            if k >= LOCKSTEP_WINDOW {
                let got = waiter.wait(PATIENCE, || {
                    if control.stopped() {
                        return Some(false);
                    }
                    drain(&mut done_upto, &mut judged);
                    judged.is_some_and(|j| j + LOCKSTEP_WINDOW >= k).then_some(true)
                });
                match got {
                    Some(true) => {}
                    Some(false) => return Ok(()),
                    None => {
                        return Err(TransportError::timed_out(format!(
                            "target: the supervisor did not judge tick {}",
                            k - LOCKSTEP_WINDOW
                        )));
                    }
                }
            }
            send(&truth_pub, truth)?;
            wakers.wake();
        }
        let got = waiter.wait(PATIENCE, || {
            if control.stopped() {
                return Some(false);
            }
            // Across hosts: the supervisor asks again for what a link lost; the truth of
            // this tick again (readers drop an exact duplicate).
            if control.take_resend(TARGET_ID).is_some() {
                let _ = send(&truth_pub, truth);
                wakers.wake();
            }
            drain(&mut done_upto, &mut judged);
            done_upto.is_some_and(|d| d >= k).then_some(true)
        });
        match got {
            Some(true) => truth = crate::step(&truth, dt, monotonic_ns()),
            Some(false) => return Ok(()),
            None => return Err(TransportError::timed_out(format!("target: no tick-done for tick {k}"))),
        }
    }
}

/// Runs the target in real time: one step every dt on the monotonic clock from the
/// Start's `start_mono_ns`, its truth published after each. A replacement (`resume`) steps
/// its predecessor's last truth on to the current period (the target kept moving).
pub fn run_realtime(
    ctx: &RunContext,
    scenario: &Scenario,
    spin: Duration,
    resume: bool,
    fifo: bool,
) -> Result<(), TransportError> {
    let node = ctx.node("target")?;
    let truth_pub = publisher_with::<TargetTruth>(&node, ctx, names::TRUTH, Delivery::NeverBlock)?;
    let report_pub = publisher_with::<LatencyReport>(&node, ctx, names::REPORT, Delivery::NeverBlock)?;
    let control = ControlInbox::new(&node, ctx)?;
    let mut waiter = Waiter::new(&node, ctx, "target", spin)?;
    waiter.set_fifo(fifo);
    // The supervisor reads the truth half a period later, off the critical moments.
    let readers: Vec<String> = truth_readers(scenario).into_iter().filter(|r| r != "supervisor").collect();
    let wakers = Wakers::new(&node, ctx, &readers)?;
    let dt = scenario.scenario.dt_s;
    let dt_ns = (dt * 1e9).round() as u64;
    let mut truth = crate::initial_truth(&scenario.target, ctx.run_id);
    let t0 = if resume {
        let sub = subscriber::<Resume>(&node, ctx, &names::resume("target"))?;
        let Some(r) = wait_resume(&sub, ctx, &waiter, &control, ResumeRole::Target, None)? else {
            return Ok(());
        };
        truth = r.truth;
        let now_tick = monotonic_ns().saturating_sub(r.start_mono_ns) / dt_ns.max(1) + 1;
        while truth.header.tick < now_tick {
            truth = crate::step(&truth, dt, 0);
        }
        r.start_mono_ns
    } else {
        let Some(t0) = control.wait_start(&waiter, PATIENCE) else { return Ok(()) };
        t0
    };
    let mut meter = Meter::new(scenario.max_steps() + 1, dt_ns)
        .map_err(|e| TransportError { what: "latency histogram".into(), detail: e })?;
    let allocations_before = lasso_core::alloc_count::thread_allocations();
    loop {
        let tick = truth.header.tick;
        let deadline = t0 + tick * dt_ns;
        let stop = waiter.wait_until(deadline, || control.stopped().then_some(()));
        if stop.is_some() {
            break;
        }
        truth.header.stamp_ns = monotonic_ns();
        meter.lateness(tick, truth.header.stamp_ns.saturating_sub(deadline));
        send(&truth_pub, truth)?;
        meter.sent(1);
        wakers.wake();
        truth = crate::step(&truth, dt, 0);
    }
    let allocations = lasso_core::alloc_count::thread_allocations()
        .zip(allocations_before)
        .map(|(after, before)| after - before);
    let header = Header::new(TARGET_ID, ctx.run_id, truth.header.tick, monotonic_ns());
    lasso_core::transport::send_report(
        &node,
        ctx,
        &waiter,
        &report_pub,
        meter.report(header, true, allocations),
    )
}
