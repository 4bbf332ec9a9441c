//! The agent process (lockstep): a thin loop around [`crate::step`] and
//! [`crate::scan_target`] over iceoryx2. It publishes its state (and, on scan ticks, its
//! scan, written in place in shared memory), then waits for its command of that tick.

use crate::{AgentLimits, initial_state, lidar_config, scan_target, step};
use lasso_core::latency::Meter;
use lasso_core::messages::validate::{Reject, RejectCounts, check, count};
use lasso_core::messages::{AgentState, Command, LidarScan, TargetTruth};
use lasso_core::messages::{FUSION_ID, Resume, ResumeRole, TARGET_ID, resume_flags};
use lasso_core::messages::{Header, LatencyReport};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{
    ControlInbox, Delivery, RunContext, TransportError, Waiter, Wakers, monotonic_ns, names, publisher,
    publisher_with, send, send_in_place, send_report, subscriber, wait_resume,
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

/// Runs agent `id` of `scenario` in run `ctx` until the supervisor says Stop. A replacement
/// (`resume`) continues from the last state its predecessor published, with the command for
/// it if that was already sent: it publishes exactly what the killed agent would have.
pub fn run_lockstep(
    ctx: &RunContext,
    scenario: &Scenario,
    id: u32,
    spin: Duration,
    resume: bool,
) -> Result<AgentExit, TransportError> {
    let node = ctx.node(&format!("agent-{id}"))?;
    let lidar = scenario.sensing.mode == SensingMode::Lidar;
    let state_pub = publisher::<AgentState>(&node, ctx, &names::state(id))?;
    let scan_pub = if lidar { Some(publisher::<LidarScan>(&node, ctx, &names::scan(id))?) } else { None };
    let cmd_sub = subscriber::<Command>(&node, ctx, &names::command(id))?;
    let truth_sub = if lidar { Some(subscriber::<TargetTruth>(&node, ctx, names::TRUTH)?) } else { None };
    let report_pub = publisher_with::<LatencyReport>(&node, ctx, names::REPORT, Delivery::NeverBlock)?;
    let control = ControlInbox::new(&node, ctx)?;
    let waiter = Waiter::new(&node, ctx, &format!("agent/{id}"), spin)?;
    let wakers = Wakers::new(&node, ctx, &["fusion".to_string(), "supervisor".to_string()])?;
    let stop = || control.stopped();
    // Lockstep latency (issue 11): publishing the state of tick k → receiving its command.
    let dt_ns = (scenario.scenario.dt_s * 1e9).round() as u64;
    let mut meter = Meter::new(scenario.max_steps() + 1, dt_ns).map_err(histogram_error)?;
    let mut sent_at: Option<u64> = None;
    let spec = &scenario.agents[(id - 1) as usize];
    let limits = AgentLimits::from(&scenario.limits);
    let lidar_cfg = lidar_config(scenario).ok();
    let obstacles = scenario.obstacles();
    let period = scenario.scan_period_ticks();
    let dt = scenario.scenario.dt_s;
    let mut state = initial_state(id, spec, ctx.run_id);
    let mut truth: Option<TargetTruth> = None;
    let mut rejected = RejectCounts::default();
    // A replacement: the commands the supervisor handed it (fusion sent them before the
    // replacement existed), and whether its first state is already published.
    let mut handed: Vec<Command> = Vec::new();
    let mut published = false;
    if resume {
        let sub = subscriber::<Resume>(&node, ctx, &names::resume(&format!("agent/{id}")))?;
        let Some(r) = wait_resume(&sub, ctx, &waiter, &control, ResumeRole::Agent, Some(id))? else {
            return Ok(AgentExit::Stopped);
        };
        state = r.agent_state;
        rejected = state.rejected;
        if r.has(resume_flags::HAS_TRUTH) {
            truth = Some(r.truth);
        }
        if r.has(resume_flags::HAS_COMMAND) {
            handed.push(r.command);
        }
        if r.has(resume_flags::HAS_NEXT_COMMAND) {
            handed.push(r.next_command);
        }
        published = true;
    } else if control.wait_start(&waiter, PATIENCE).is_none() {
        return Ok(AgentExit::Stopped);
    }
    // The last command applied: a duplicate of it (a restarted fusion re-sends what it
    // cannot know was delivered) is dropped silently.
    let mut last_cmd: Option<Command> = None;
    // The newest state published (what a Resend re-publishes while the next waits for truth).
    let mut last_sent = state;
    loop {
        if !published
            && let (Some(pubr), Some(sub), Some(cfg)) = (&scan_pub, &truth_sub, &lidar_cfg)
            && state.header.tick.is_multiple_of(period)
        {
            let want = state.header.tick;
            let got = waiter.wait(PATIENCE, || {
                while let Ok(Some(t)) = sub.receive() {
                    match check(&*t, ctx.run_id, TARGET_ID, None) {
                        // The newest: a truth re-sent across hosts may arrive late.
                        Ok(()) if truth.is_none_or(|u| t.header.tick >= u.header.tick) => truth = Some(*t),
                        Ok(()) => {}
                        Err(r) => count(&mut rejected, r),
                    }
                }
                if stop() {
                    return Some(None);
                }
                // Across hosts: the supervisor asks again for what a link lost. The newest
                // state published is re-published (readers drop an exact duplicate).
                if control.take_resend(id).is_some() && state.header.tick > 0 {
                    let _ = send(&state_pub, last_sent);
                    wakers.wake();
                }
                truth.filter(|t| t.header.tick == want).map(Some)
            });
            let Some(Some(t)) = got else {
                return match got {
                    Some(None) => {
                        let header = Header::new(id, ctx.run_id, state.header.tick, monotonic_ns());
                        send_report(&node, ctx, &waiter, &report_pub, meter.report(header, false, None))?;
                        Ok(AgentExit::Stopped)
                    }
                    _ => {
                        Err(TransportError::timed_out(format!("agent {id}: no target truth for tick {want}")))
                    }
                };
            };
            let now = monotonic_ns();
            send_in_place(pubr, |scan: &mut LidarScan| {
                // An empty scan is a valid message: fusion counts it as a missed fix.
                let _ = scan_target(cfg, &state, &t, &obstacles, dt, now, scan);
            })?;
        }
        if !std::mem::take(&mut published) {
            state.rejected = rejected;
            sent_at = Some(monotonic_ns());
            send(&state_pub, state)?;
            wakers.wake();
        }
        last_sent = state;
        let want = state.header.tick;
        let given = handed.iter().find(|c| c.header.tick == want).copied();
        let got = waiter.wait(PATIENCE, || {
            if let Some(c) = given {
                return Some(Some(c));
            }
            if stop() {
                return Some(None);
            }
            // Across hosts: the supervisor asks again for what a link lost: this tick's
            // state (and scan) again; every reader drops an exact duplicate.
            if control.take_resend(id).is_some() {
                let _ = send(&state_pub, state);
                if let (Some(pubr), Some(t), Some(cfg)) = (&scan_pub, truth, &lidar_cfg)
                    && want.is_multiple_of(period)
                    && t.header.tick == want
                {
                    let _ = send_in_place(pubr, |scan: &mut LidarScan| {
                        let _ = scan_target(cfg, &state, &t, &obstacles, dt, monotonic_ns(), scan);
                    });
                }
                wakers.wake();
            }
            while let Ok(Some(c)) = cmd_sub.receive() {
                let duplicate =
                    |l: &Command| l.header.tick == c.header.tick && l.hash_fields() == c.hash_fields();
                if c.header.tick < want
                    && (last_cmd.as_ref().is_some_and(duplicate) || handed.iter().any(duplicate))
                {
                    continue;
                }
                let verdict = check(&*c, ctx.run_id, FUSION_ID, Some(want))
                    .and_then(|()| if c.agent_id == id { Ok(()) } else { Err(Reject::UnknownSender) });
                match verdict {
                    Ok(()) => return Some(Some(*c)),
                    Err(r) => count(&mut rejected, r),
                }
            }
            None
        });
        match got {
            Some(Some(cmd)) => {
                if let Some(at) = sent_at.take() {
                    meter.latency(want, monotonic_ns().saturating_sub(at));
                }
                last_cmd = Some(cmd);
                state = step(&state, &cmd, dt, &limits, monotonic_ns());
            }
            Some(None) => {
                let header = Header::new(id, ctx.run_id, state.header.tick, monotonic_ns());
                send_report(&node, ctx, &waiter, &report_pub, meter.report(header, false, None))?;
                return Ok(AgentExit::Stopped);
            }
            None => return Err(TransportError::timed_out(format!("agent {id}: no command for tick {want}"))),
        }
    }
}

fn histogram_error(e: String) -> TransportError {
    TransportError { what: "latency histogram".into(), detail: e }
}

/// Real-time settings of an agent.
#[derive(Debug, Clone, Copy)]
pub struct RealTime {
    /// Hold the last command this long after it stopped coming, then fly straight, s.
    pub hold_s: f64,
    /// After sending its state the agent spins this long for its command before blocking.
    pub spin_after_send: Duration,
}

/// Runs agent `id` in real time: physics every dt on the monotonic clock from the Start's
/// `start_mono_ns`, the newest command applied (held for `hold_s`, then zero: fly
/// straight), scans at the lidar rate; latency of every command recorded; on Stop, a
/// [`LatencyReport`] to the supervisor. A replacement (`resume`) starts from its
/// predecessor's last state, coasted over the outage.
///
/// One period: sleep (precisely, see [`Waiter`]) until the boundary of tick k, taking
/// commands as they arrive; note how late the boundary was (a **deadline miss** is a
/// period that starts more than one period late); scan, publish the state of tick k; spin
/// for the command it will bring; step the physics to k + 1. Nothing in the period
/// allocates (counted, see [`lasso_core::alloc_count`]) or does I/O but the wait, the clock
/// and the publish.
pub fn run_realtime(
    ctx: &RunContext,
    scenario: &Scenario,
    id: u32,
    spin: Duration,
    rt: RealTime,
    resume: bool,
    fifo: bool,
) -> Result<AgentExit, TransportError> {
    let node = ctx.node(&format!("agent-{id}"))?;
    let lidar = scenario.sensing.mode == SensingMode::Lidar;
    let state_pub = publisher_with::<AgentState>(&node, ctx, &names::state(id), Delivery::NeverBlock)?;
    let scan_pub = if lidar {
        Some(publisher_with::<LidarScan>(&node, ctx, &names::scan(id), Delivery::NeverBlock)?)
    } else {
        None
    };
    let report_pub = publisher_with::<LatencyReport>(&node, ctx, names::REPORT, Delivery::NeverBlock)?;
    let cmd_sub = subscriber::<Command>(&node, ctx, &names::command(id))?;
    let truth_sub = if lidar { Some(subscriber::<TargetTruth>(&node, ctx, names::TRUTH)?) } else { None };
    let control = ControlInbox::new(&node, ctx)?;
    let mut waiter = Waiter::new(&node, ctx, &format!("agent/{id}"), spin)?;
    waiter.set_fifo(fifo);
    // Only fusion is woken by a state: the supervisor reads the states off the critical
    // moments, half a period later (see `supervise.rs`).
    let wakers = Wakers::new(&node, ctx, &["fusion".to_string()])?;
    let spec = &scenario.agents[(id - 1) as usize];
    let limits = AgentLimits::from(&scenario.limits);
    let lidar_cfg = lidar_config(scenario).ok();
    let obstacles = scenario.obstacles();
    let period = scenario.scan_period_ticks();
    let dt = scenario.scenario.dt_s;
    let dt_ns = (dt * 1e9).round() as u64;
    let hold_ns = (rt.hold_s * 1e9) as u64;
    let mut state = initial_state(id, spec, ctx.run_id);
    let t0 = if resume {
        // A replacement: the robot kept coasting while its computer was down. Its last
        // published state, propagated at constant velocity (zero controls) to the current
        // period, is where it is now.
        let sub = subscriber::<Resume>(&node, ctx, &names::resume(&format!("agent/{id}")))?;
        let Some(r) = wait_resume(&sub, ctx, &waiter, &control, ResumeRole::Agent, Some(id))? else {
            return Ok(AgentExit::Stopped);
        };
        state = r.agent_state;
        let now_tick = monotonic_ns().saturating_sub(r.start_mono_ns) / dt_ns.max(1) + 1;
        let coast = Command { agent_id: id, ..Command::default() };
        while state.header.tick < now_tick {
            state = step(&state, &coast, dt, &limits, monotonic_ns());
        }
        r.start_mono_ns
    } else {
        let Some(t0) = control.wait_start(&waiter, PATIENCE) else { return Ok(AgentExit::Stopped) };
        t0
    };
    // A long run wraps into the last window; the series only needs to show when.
    let mut meter = Meter::new(scenario.max_steps() + 1, dt_ns).map_err(histogram_error)?;
    let mut truth: Option<TargetTruth> = None;
    let mut command: Option<(Command, u64)> = None;
    let allocations_before = lasso_core::alloc_count::thread_allocations();
    loop {
        let tick = state.header.tick;
        let boundary = t0 + tick * dt_ns;
        // Until the boundary: take commands (and the newest truth) as they come; spin at
        // first, when the command computed from the state just sent is due.
        let stopped = waiter.wait_until_with_spin(boundary, rt.spin_after_send, || {
            if control.stopped() {
                return Some(());
            }
            while let Ok(Some(c)) = cmd_sub.receive() {
                if c.header.run_id == ctx.run_id && c.agent_id == id {
                    let now = monotonic_ns();
                    meter.latency(tick, now.saturating_sub(c.input_stamp_ns));
                    meter.hop(now.saturating_sub(c.header.stamp_ns));
                    command = Some((*c, now));
                }
            }
            None
        });
        if stopped.is_some() {
            break;
        }
        let now = monotonic_ns();
        meter.lateness(tick, now.saturating_sub(boundary));
        if let (Some(pubr), Some(sub), Some(cfg)) = (&scan_pub, &truth_sub, &lidar_cfg) {
            while let Ok(Some(t)) = sub.receive() {
                if t.header.run_id == ctx.run_id {
                    truth = Some(*t);
                }
            }
            if let Some(t) = truth
                && tick.is_multiple_of(period)
            {
                send_in_place(pubr, |scan: &mut LidarScan| {
                    let _ = scan_target(cfg, &state, &t, &obstacles, dt, monotonic_ns(), scan);
                })?;
                meter.sent(1);
            }
        }
        state.header.stamp_ns = monotonic_ns();
        send(&state_pub, state)?;
        meter.sent(1);
        wakers.wake();
        let applied = match command {
            Some((c, at)) if now.saturating_sub(at) <= hold_ns => {
                if now.saturating_sub(at) > 2 * dt_ns {
                    meter.held();
                }
                c
            }
            Some(_) | None => {
                if command.is_some() {
                    meter.straight();
                }
                Command { agent_id: id, ..Command::default() }
            }
        };
        state = step(&state, &Command { agent_id: id, ..applied }, dt, &limits, monotonic_ns());
    }
    let allocations = lasso_core::alloc_count::thread_allocations()
        .zip(allocations_before)
        .map(|(after, before)| after - before);
    let header = Header::new(id, ctx.run_id, state.header.tick, monotonic_ns());
    send_report(&node, ctx, &waiter, &report_pub, meter.report(header, true, allocations))?;
    Ok(AgentExit::Stopped)
}
