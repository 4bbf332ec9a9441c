//! The fusion process (lockstep): gathers every agent's state (and scan) and the target's
//! truth of tick k, calls [`crate::Fusion::step`], and publishes every agent's command, the
//! estimate and tick-done. Inputs are ordered by agent id, never by arrival (SPEC §12).

use crate::{Fusion, FusionConfig, FusionInput};
use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::sample::Sample;
use lasso_core::latency::Meter;
use lasso_core::messages::validate::{Reject, RejectCounts, check, count};
use lasso_core::messages::{AgentState, Command, Estimate, LidarScan, TargetTruth, TickDone};
use lasso_core::messages::{FUSION_ID, Header, LatencyReport};
use lasso_core::messages::{FusionCheckpoint, Resume, ResumeRole, TARGET_ID, resume_flags};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{
    ControlInbox, Delivery, Ipc, RunContext, TransportError, Waiter, Wakers, monotonic_ns, names, publisher,
    publisher_with, send, send_in_place, subscriber, wait_resume,
};
use std::time::Duration;

/// How long fusion waits for the inputs of one tick before it gives up.
pub const PATIENCE: Duration = Duration::from_secs(30);

type ScanSample = Sample<Ipc, LidarScan, ()>;

/// A replacement's subscriptions: its resume point, and the scans relayed to it.
type ResumePorts = (Subscriber<Ipc, Resume, ()>, Subscriber<Ipc, LidarScan, ()>);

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
    checkpoint_pub: Publisher<Ipc, FusionCheckpoint, ()>,
    /// A replacement's resume point and the scans it missed.
    resume: Option<ResumePorts>,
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
        resume: bool,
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
        let resume = if resume {
            Some((
                subscriber::<Resume>(&node, ctx, &names::resume("fusion"))?,
                subscriber::<LidarScan>(&node, ctx, names::RESUME_SCAN)?,
            ))
        } else {
            None
        };
        let mut roles: Vec<String> = ids.iter().map(|i| format!("agent/{i}")).collect();
        if lockstep {
            // Real time: the supervisor reads the books half a period later, unwoken.
            roles.push("target".to_string());
            roles.push("supervisor".to_string());
        }
        Ok(Ports {
            state_subs,
            scan_subs,
            truth_sub: subscriber::<TargetTruth>(&node, ctx, names::TRUTH)?,
            control: ControlInbox::new(&node, ctx)?,
            cmd_pubs,
            est_pub,
            tick_pub,
            checkpoint_pub: publisher_with::<FusionCheckpoint>(&node, ctx, names::CHECKPOINT, delivery)?,
            resume,
            waiter: Waiter::new(&node, ctx, "fusion", spin)?,
            wakers: Wakers::new(&node, ctx, &roles)?,
            _node: node,
        })
    }

    /// A replacement: waits for the supervisor's [`Resume`] (`None` on Stop).
    fn wait_resume(&self, ctx: &RunContext) -> Result<Option<Resume>, TransportError> {
        let Some((sub, _)) = &self.resume else { return Ok(None) };
        wait_resume(sub, ctx, &self.waiter, &self.control, ResumeRole::Fusion, None)
    }

    /// Checkpoints `fusion` after `tick` with that tick's outputs, written in place.
    fn checkpoint(
        &self,
        fusion: &Fusion,
        out: &crate::FusionOutput,
        done: &TickDone,
        rejected: RejectCounts,
    ) -> Result<(), TransportError> {
        send_in_place(&self.checkpoint_pub, |cp: &mut FusionCheckpoint| {
            fusion.save(cp);
            cp.header = done.header;
            cp.rejected = rejected;
            cp.commands[..out.commands.len()].copy_from_slice(&out.commands);
            if let Some(e) = out.estimate {
                cp.has_estimate = 1;
                cp.estimate = e;
            }
            cp.tick_done = *done;
        })
    }
}

/// An empty vector of scan references with `v`'s allocation, for another lifetime: the
/// in-place collect of `vec::IntoIter` keeps the buffer (same element layout), so the
/// real-time cycle reuses one buffer instead of allocating (counted: see the report's
/// `hot_path_allocations`).
fn relifetime<'b>(mut v: Vec<&LidarScan>) -> Vec<&'b LidarScan> {
    v.clear();
    v.into_iter().map(|_| unreachable!("the vector is empty")).collect()
}

/// Real time: an agent this many ticks behind the newest is down; fusion plans without
/// waiting for it.
pub const STALE_TICKS: u64 = 3;

/// `s` propagated at constant velocity to `tick` (a down agent coasts).
fn coast(s: &AgentState, tick: u64, dt_s: f64) -> AgentState {
    let t = (tick - s.header.tick) as f64 * dt_s;
    let p = s.position() + s.velocity() * t;
    let mut out = *s;
    out.position_m = [p.x, p.y];
    out.header.tick = tick;
    out
}

/// The same state apart from its timestamp (a replacement's re-send of a half-sent one).
fn same_state(a: &AgentState, b: &AgentState) -> bool {
    a.header.tick == b.header.tick && a.hash_fields() == b.hash_fields()
}

/// Publishes `command` to its agent.
fn send_command(cmd_pubs: &[Publisher<Ipc, Command, ()>], c: &Command) -> Result<(), TransportError> {
    match cmd_pubs.get((c.agent_id as usize).wrapping_sub(1)) {
        Some(p) => send(p, *c),
        None => Err(TransportError { what: "fusion".into(), detail: format!("no agent {}", c.agent_id) }),
    }
}

/// Degrade mode: drops every agent the supervisor reported lost from `tick` on.
fn apply_losses(fusion: &mut Fusion, control: &ControlInbox, tick: u64) -> Result<(), TransportError> {
    for (id, from) in control.lost_agents() {
        if from <= tick && fusion.ids().contains(&id) {
            fusion
                .drop_agent(id)
                .map_err(|e| TransportError { what: "fusion: degrade".into(), detail: e.to_string() })?;
        }
    }
    Ok(())
}

/// Runs fusion for `scenario` in run `ctx` until the supervisor says Stop. A replacement
/// (`resume`) takes its resume point from the supervisor instead of waiting for Start.
pub fn run_lockstep(
    ctx: &RunContext,
    scenario: &Scenario,
    spin: Duration,
    resume: bool,
) -> Result<(), TransportError> {
    let n = scenario.n_agents();
    let lidar = scenario.sensing.mode == SensingMode::Lidar;
    let ports = Ports::open(ctx, scenario, spin, true, resume)?;
    let Ports {
        state_subs, scan_subs, truth_sub, control, cmd_pubs, est_pub, tick_pub, waiter, wakers, ..
    } = &ports;
    let cfg = FusionConfig::from_scenario(scenario, ctx.run_id);
    let mut states: Vec<Option<AgentState>> = vec![None; n];
    let mut scans: Vec<Option<ScanSample>> = (0..n).map(|_| None).collect();
    let mut truth: Option<TargetTruth> = None;
    let mut rejected = RejectCounts::default();
    let (mut fusion, first_tick) = if resume {
        let Some(r) = ports.wait_resume(ctx)? else { return Ok(()) };
        let fusion = if r.has(resume_flags::HAS_CHECKPOINT) {
            let cp = &r.checkpoint;
            let f = Fusion::restore(cfg, cp)
                .map_err(|e| TransportError { what: "fusion: resume".into(), detail: e.to_string() })?;
            rejected = cp.rejected;
            // The outputs of the checkpoint's tick that the killed fusion had not delivered.
            for (c, id) in cp.commands.iter().zip(f.ids()) {
                if r.commands_delivered & (1 << (id - 1)) == 0 {
                    send_command(cmd_pubs, c)?;
                }
            }
            if let (Some(p), 1, false) = (est_pub, cp.has_estimate, r.has(resume_flags::ESTIMATE_DELIVERED)) {
                send(p, cp.estimate)?;
            }
            if let (Some(p), false) = (tick_pub, r.has(resume_flags::TICK_DONE_DELIVERED)) {
                send(p, cp.tick_done)?;
            }
            wakers.wake();
            f
        } else {
            Fusion::new(cfg)
        };
        // What the killed fusion had received of the resume tick (and the replacement missed).
        for (i, slot) in states.iter_mut().enumerate() {
            if r.inbox_mask & (1 << i) != 0 {
                *slot = Some(r.inbox_states[i]);
            }
        }
        if r.has(resume_flags::HAS_TRUTH) {
            truth = Some(r.truth);
        }
        (fusion, r.header.tick)
    } else {
        if control.wait_start(waiter, PATIENCE).is_none() {
            return Ok(());
        }
        (Fusion::new(cfg), 0)
    };
    let relayed_scans = ports.resume.as_ref().map(|(_, s)| s);
    // The last tick's outputs, for a Resend (runs over hosts).
    let mut last_cmds: Vec<Command> = Vec::with_capacity(n);
    let mut last_est: Option<Estimate> = None;
    let mut last_done: Option<TickDone> = None;
    let mut scan_used: Vec<Option<u64>> = vec![None; n];
    let period = scenario.scan_period_ticks();
    for tick in first_tick..scenario.max_steps() {
        let scanning = lidar && tick.is_multiple_of(period);
        let mut failed: Option<TransportError> = None;
        let ready = waiter.wait(PATIENCE, || {
            if control.stopped() {
                return Some(false);
            }
            if let Err(e) = apply_losses(&mut fusion, control, tick) {
                failed = Some(e);
                return Some(false);
            }
            // Across hosts: the supervisor asks again for what a link may have lost: the
            // outputs of the last tick again, through the same publishers (so never after a
            // newer one); every reader drops an exact duplicate of the newest it holds.
            if control.take_resend(FUSION_ID).is_some()
                && let Some(done) = last_done
            {
                for c in &last_cmds {
                    let _ = send_command(cmd_pubs, c);
                }
                if let (Some(p), Some(e)) = (est_pub, last_est) {
                    let _ = send(p, e);
                }
                if let Some(p) = tick_pub {
                    let _ = send(p, done);
                }
                wakers.wake();
            }
            // Every message is checked before it is used; a rejected one is counted. A
            // replacement process re-sends the message its predecessor may have half-sent:
            // an exact duplicate of what was used is dropped silently.
            for (i, sub) in state_subs.iter().enumerate() {
                while let Ok(Some(s)) = sub.receive() {
                    match check(&*s, ctx.run_id, i as u32 + 1, Some(tick)) {
                        Ok(()) => states[i] = Some(*s),
                        Err(Reject::StaleTick) if states[i].is_some_and(|u| same_state(&u, &s)) => {}
                        Err(r) => count(&mut rejected, r),
                    }
                }
            }
            for (i, sub) in
                scan_subs.iter().enumerate().chain(relayed_scans.into_iter().map(|s| (usize::MAX, s)))
            {
                while let Ok(Some(s)) = sub.receive() {
                    // Relayed scans (a replacement's) go to their sender's slot.
                    let i = if i == usize::MAX { (s.header.sender_id as usize).wrapping_sub(1) } else { i };
                    if i >= n {
                        count(&mut rejected, Reject::UnknownSender);
                        continue;
                    }
                    match check(&*s, ctx.run_id, i as u32 + 1, Some(tick)) {
                        Ok(()) if scanning => scans[i] = Some(s),
                        Ok(()) => count(&mut rejected, Reject::StaleTick),
                        Err(Reject::StaleTick) if scan_used[i] == Some(s.header.tick) => {}
                        Err(r) => count(&mut rejected, r),
                    }
                }
            }
            while let Ok(Some(t)) = truth_sub.receive() {
                match check(&*t, ctx.run_id, TARGET_ID, Some(tick)) {
                    Ok(()) => truth = Some(*t),
                    Err(Reject::StaleTick)
                        if truth.is_some_and(|u| {
                            u.header.tick == t.header.tick && u.hash_fields() == t.hash_fields()
                        }) => {}
                    Err(r) => count(&mut rejected, r),
                }
            }
            let live = fusion.ids();
            let slot = |id: &u32| (*id as usize) - 1;
            let have_states = live.iter().all(|id| states[slot(id)].is_some_and(|s| s.header.tick == tick));
            let have_scans = !scanning
                || live.iter().all(|id| scans[slot(id)].as_ref().is_some_and(|s| s.header.tick == tick));
            let have_truth = truth.is_some_and(|t| t.header.tick == tick);
            (have_states && have_scans && have_truth).then_some(true)
        });
        if let Some(e) = failed {
            return Err(e);
        }
        match ready {
            Some(true) => {}
            Some(false) => return Ok(()),
            None => {
                let missing: Vec<String> = fusion
                    .ids()
                    .iter()
                    .map(|&id| id as usize - 1)
                    .flat_map(|i| {
                        let st = states[i]
                            .is_none_or(|s| s.header.tick != tick)
                            .then(|| format!("state of agent {}", i + 1));
                        let sc = (scanning && scans[i].as_ref().is_none_or(|s| s.header.tick != tick))
                            .then(|| format!("scan of agent {}", i + 1));
                        [st, sc]
                    })
                    .flatten()
                    .chain(truth.is_none_or(|t| t.header.tick != tick).then(|| "truth".to_string()))
                    .collect();
                return Err(TransportError::timed_out(format!(
                    "fusion: inputs of tick {tick} incomplete (missing {})",
                    missing.join(", ")
                )));
            }
        }
        let live = fusion.ids().to_vec();
        let st: Vec<AgentState> = live.iter().filter_map(|&id| states[id as usize - 1]).collect();
        let sc: Vec<&LidarScan> = if scanning {
            live.iter().filter_map(|&id| scans[id as usize - 1].as_deref()).collect()
        } else {
            Vec::new()
        };
        let Some(t) = truth else { continue };
        let input = FusionInput { tick, states: &st, truth: &t, scans: &sc, stamp_ns: monotonic_ns() };
        let out = fusion
            .step(&input)
            .map_err(|e| TransportError { what: "fusion step".into(), detail: e.to_string() })?;
        let done =
            TickDone { header: out.commands[0].header, phase: out.phase as u32, flags: out.flags, rejected };
        // Checkpoint first: whatever of this tick's outputs a kill cuts off, the replacement
        // can publish from the checkpoint.
        ports.checkpoint(&fusion, &out, &done, rejected)?;
        for c in &out.commands {
            send_command(cmd_pubs, c)?;
        }
        if let (Some(p), Some(e)) = (est_pub, out.estimate) {
            send(p, e)?;
        }
        if let Some(p) = tick_pub {
            send(p, done)?;
        }
        wakers.wake();
        last_cmds.clone_from(&out.commands);
        last_est = out.estimate;
        last_done = Some(done);
        for (used, s) in scan_used.iter_mut().zip(scans.iter_mut()) {
            if let Some(s) = s.take() {
                *used = Some(s.header.tick);
            }
        }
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
    resume: bool,
    fifo: bool,
) -> Result<(), TransportError> {
    let n = scenario.n_agents();
    let mut ports = Ports::open(ctx, scenario, spin, false, resume)?;
    ports.waiter.set_fifo(fifo);
    let report_pub = publisher_with::<LatencyReport>(&ports._node, ctx, names::REPORT, Delivery::NeverBlock)?;
    let Ports { state_subs, scan_subs, truth_sub, control, cmd_pubs, est_pub, waiter, wakers, .. } = &ports;
    let cfg = FusionConfig::from_scenario(scenario, ctx.run_id);
    let (t0, mut fusion) = if resume {
        // A replacement: its predecessor's last checkpoint, then on arrival as before.
        let Some(r) = ports.wait_resume(ctx)? else { return Ok(()) };
        let fusion = if r.has(resume_flags::HAS_CHECKPOINT) {
            Fusion::restore(cfg, &r.checkpoint)
                .map_err(|e| TransportError { what: "fusion: resume".into(), detail: e.to_string() })?
        } else {
            Fusion::new(cfg)
        };
        (r.start_mono_ns, fusion)
    } else {
        let Some(t0) = control.wait_start(waiter, PATIENCE) else { return Ok(()) };
        (t0, Fusion::new(cfg))
    };
    let dt_s = scenario.scenario.dt_s;
    let dt_ns = (dt_s * 1e9).round() as u64;
    let mut states: Vec<Option<AgentState>> = vec![None; n];
    let mut truth: Option<TargetTruth> = None;
    let mut scans: Vec<Option<ScanSample>> = (0..n).map(|_| None).collect();
    let mut last_tick: Option<u64> = None;
    let mut last_scan_tick: Option<u64> = None;
    let mut rejected = RejectCounts::default();
    let mut meter = Meter::new(scenario.max_steps() + 1, dt_ns)
        .map_err(|e| TransportError { what: "latency histogram".into(), detail: e })?;
    // Reused every cycle: the period allocates nothing of its own.
    let mut st: Vec<AgentState> = Vec::with_capacity(n);
    let mut spare_sc: Vec<&'static LidarScan> = Vec::with_capacity(n);
    let mut out = crate::FusionOutput { commands: Vec::with_capacity(n), ..crate::FusionOutput::empty() };
    let allocations_before = lasso_core::alloc_count::thread_allocations();
    loop {
        // The agents publish right after each period boundary: block until just before the
        // next one, then spin (`spin_window`) so the states are taken the moment they land.
        let next = t0 + last_tick.map_or(0, |l| l + 1) * dt_ns;
        let wake_at = next.saturating_sub(spin_window.as_nanos() as u64 / 2);
        let stop = waiter.wait_until(wake_at, || control.stopped().then_some(()));
        if stop.is_some() {
            break;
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
            if apply_losses(&mut fusion, control, last_tick.unwrap_or(0)).is_err() {
                return Some(false);
            }
            // An agent whose state is STALE_TICKS behind the newest is down (killed, say):
            // fusion does not wait for it.
            let newest = states.iter().flatten().map(|s| s.header.tick).max().unwrap_or(0);
            let fresh = fusion.ids().iter().all(|&id| {
                states[id as usize - 1].is_some_and(|s| {
                    last_tick.is_none_or(|l| s.header.tick > l) || s.header.tick + STALE_TICKS < newest
                })
            });
            (fresh && truth.is_some()).then_some(true)
        });
        if go != Some(true) {
            break;
        }
        // A down agent keeps coasting (its controls gone, a robot rolls on): fusion plans with
        // its last state propagated at constant velocity to the newest tick.
        let newest = states.iter().flatten().map(|s| s.header.tick).max().unwrap_or(0);
        st.clear();
        st.extend(
            fusion
                .ids()
                .iter()
                .filter_map(|&id| states[id as usize - 1])
                .map(|s| if s.header.tick < newest { coast(&s, newest, dt_s) } else { s }),
        );
        let tick = st.iter().map(|s| s.header.tick).min().unwrap_or(0);
        // A complete scan set of one tick, not used before.
        let scan_tick = scans.first().and_then(|s| s.as_ref().map(|s| s.header.tick));
        let complete = scan_tick.is_some_and(|k| {
            last_scan_tick.is_none_or(|l| k > l)
                && scans.iter().all(|s| s.as_ref().is_some_and(|s| s.header.tick == k))
        });
        let mut sc = relifetime(std::mem::take(&mut spare_sc));
        if complete {
            sc.extend(scans.iter().flatten().map(|s| &**s));
        }
        let input_tick = if complete { scan_tick.unwrap_or(tick) } else { tick };
        let input_stamp = if complete {
            sc.iter().map(|s| s.header.stamp_ns).max().unwrap_or(0)
        } else {
            st.iter().map(|s| s.header.stamp_ns).max().unwrap_or(0)
        };
        let Some(t) = truth else { continue };
        let input =
            FusionInput { tick: input_tick, states: &st, truth: &t, scans: &sc, stamp_ns: monotonic_ns() };
        if fusion.step_into(&input, &mut out).is_ok() {
            let done = TickDone {
                header: out.commands[0].header,
                phase: out.phase as u32,
                flags: out.flags,
                rejected,
            };
            ports.checkpoint(&fusion, &out, &done, rejected)?;
            for c in &out.commands {
                send_command(cmd_pubs, &Command { input_stamp_ns: input_stamp, ..*c })?;
            }
            let mut sent = 1 + out.commands.len() as u64;
            if let (Some(p), Some(e)) = (est_pub, out.estimate) {
                send(p, e)?;
                sent += 1;
            }
            meter.sent(sent);
            wakers.wake();
            // Fusion's part: its newest input → its commands out; over a period is a miss.
            let took = monotonic_ns().saturating_sub(input_stamp);
            meter.latency(input_tick, took);
            meter.lateness(input_tick, took);
        }
        if complete {
            last_scan_tick = scan_tick;
        }
        last_tick = st.iter().map(|s| s.header.tick).max();
        sc.clear();
        spare_sc = relifetime(sc);
    }
    let allocations = lasso_core::alloc_count::thread_allocations()
        .zip(allocations_before)
        .map(|(after, before)| after - before);
    let header = Header::new(FUSION_ID, ctx.run_id, last_tick.unwrap_or(0), monotonic_ns());
    let report = meter.report(header, true, allocations);
    lasso_core::transport::send_report(&ports._node, ctx, &ports.waiter, &report_pub, report)
}
