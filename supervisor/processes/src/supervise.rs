//! The supervisor's loop over a running swarm: it gathers every message, referees tick by
//! tick with the same [`Referee`] as the in-process engine, delivers the scheduled kills,
//! detects dead processes (the child is reaped, or iceoryx2 lists its node dead) and
//! recovers from them by the run's policy (issue 5):
//!
//! - **restart**: the dead node's stale resources are removed, a replacement is spawned with
//!   `--resume`, and once its ports exist the supervisor hands it one [`Resume`]: its last
//!   published state (fusion: its last checkpoint) and every message addressed to it that it
//!   missed. Everything published after its ports exist reaches it directly; what was
//!   published before is in the supervisor's books, which are complete because the
//!   supervisor subscribes to every channel. In lockstep the swarm waits, so the replacement
//!   publishes exactly what the killed process would have: the trajectory is bit-identical.
//! - **degrade** (agents): every process is told (`AgentLost`) that from the first tick the
//!   agent did not publish, the formation is the survivors.
//! - **abort**: the run ends with outcome `aborted`, and everything is still reported.

mod book;
mod procs;
mod wait;

use self::book::{Book, Ports};
use self::procs::{Env, Procs, victim_index};
use self::wait::Loop;
use crate::children::{LaunchError, LaunchOptions, Mode, process_name};
use crate::faults::FaultReport;
use lasso_core::messages::{
    Command, Control, ControlKind, Estimate, FUSION_ID, Header, LatencyReport, SUPERVISOR_ID, TARGET_ID,
    TickDone,
};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{
    self, IpcNode, RunContext, Waiter, monotonic_ns, names, publisher, send, subscriber,
};
use lasso_world::TickRecord;
use lasso_world::referee::Referee;
use lasso_world::summary::RunSummary;
use std::collections::BTreeMap;
use std::process::Child;
use std::time::{Duration, Instant};

/// What refereeing a run gives besides its summary.
pub(crate) type Refereed = (RunSummary, Option<[f64; 2]>, Vec<LatencyReport>, u64);

/// Referees a started swarm to its end (see the module documentation).
#[allow(clippy::too_many_arguments)]
pub(crate) fn referee_run(
    scenario: &Scenario,
    opts: &LaunchOptions,
    ctx: &RunContext,
    node: &IpcNode,
    children: &mut Vec<Option<Child>>,
    links: &mut Vec<Child>,
    args: Vec<Vec<String>>,
    link_args: Vec<Vec<String>>,
    remote: Option<&mut crate::remote::Session>,
    observe: &mut dyn FnMut(&TickRecord<'_>),
) -> Result<Refereed, LaunchError> {
    let n = scenario.n_agents();
    let ids: Vec<u32> = (1..=n as u32).collect();
    let lidar = scenario.sensing.mode == SensingMode::Lidar;
    let realtime = opts.mode != Mode::Lockstep;
    let ports = Ports {
        state_subs: ids.iter().map(|&i| subscriber(node, ctx, &names::state(i))).collect::<Result<_, _>>()?,
        cmd_subs: ids.iter().map(|&i| subscriber(node, ctx, &names::command(i))).collect::<Result<_, _>>()?,
        scan_subs: if lidar {
            ids.iter().map(|&i| subscriber(node, ctx, &names::scan(i))).collect::<Result<_, _>>()?
        } else {
            Vec::new()
        },
        truth_sub: subscriber(node, ctx, names::TRUTH)?,
        est_sub: if lidar { Some(subscriber(node, ctx, names::ESTIMATE)?) } else { None },
        tick_sub: if realtime { None } else { Some(subscriber(node, ctx, names::TICK)?) },
        checkpoint_sub: subscriber(node, ctx, names::CHECKPOINT)?,
        report_sub: Some(subscriber(node, ctx, names::REPORT)?),
        control: publisher(node, ctx, names::CONTROL)?,
        judged: if realtime {
            None
        } else {
            Some((
                transport::publisher_with(node, ctx, names::JUDGED, transport::Delivery::NeverBlock)?,
                transport::Wakers::new(node, ctx, &["target".to_string()])?,
            ))
        },
    };
    let waiter = Waiter::new(node, ctx, "supervisor", opts.spin)?;
    match &opts.hosts {
        None => crate::children::handshake(scenario, ctx, node, children, opts.patience, realtime)?,
        Some(place) => {
            // One checking node in every host's domain this computer runs; a remote host
            // checks its own and says it is ready.
            let hosts = place
                .local_hosts()
                .into_iter()
                .map(|h| {
                    let c = RunContext::for_host(ctx.run_id, &ctx.run_dir, Some(h))?;
                    let nd = c.node("supervisor-check")?;
                    Ok::<_, LaunchError>((c, nd))
                })
                .collect::<Result<Vec<_>, _>>()?;
            crate::hosts::handshake(scenario, place, &hosts, children, links, opts.patience, realtime)?;
            if let Some(r) = remote {
                r.wait_ready(ctx, node, opts.patience)?;
            }
            crate::hosts::probe_links(&hosts, opts.patience)?;
        }
    }
    // Real time: every process starts its clock at the same instant, a little ahead (across
    // hosts further ahead: the Start crosses a link, 300 ms late at worst in a first run
    // with 100 ms, which made every agent miss its first 30 periods).
    let lead_ns = if opts.hosts.is_some() { 500_000_000 } else { 100_000_000 };
    let start_mono_ns = if realtime { monotonic_ns() + lead_ns } else { 0 };
    let mut go = Control::new(ControlKind::Start, ctx.run_id, 0, monotonic_ns());
    go.start_mono_ns = start_mono_ns;
    send(&ports.control, go)?;
    transport::Wakers::new(node, ctx, &crate::children::wake_roles(n))?.wake();
    let dt_s = scenario.scenario.dt_s;
    let pending = opts
        .faults
        .kills
        .iter()
        .map(|k| (victim_index(k.victim, n), scenario.tick_at(k.at_s), k.at_s))
        .collect();
    let mut lp = Loop {
        env: Env { opts, ctx, node, waiter, dt_s, lidar, start_mono_ns },
        ports,
        book: Book::new(n, ctx.run_id, realtime),
        procs: Procs {
            children,
            args,
            n,
            plan: opts.faults.clone(),
            pending,
            in_flight: BTreeMap::new(),
            restarts: vec![0; n + 2],
            gone: vec![false; n + 3],
            faults: Vec::new(),
            recovering: Vec::new(),
            last_node_scan: Instant::now(),
            link_restarts: vec![0; links.len()],
            links,
            link_args,
            partitions: opts.faults.partitions.clone(),
            cut: Vec::new(),
        },
        resume_pubs: BTreeMap::new(),
        relay_scans: None,
        resends: 0,
    };
    if opts.hosts.is_some() {
        // Across hosts the Start can be lost on a link (the probes of the handshake made it
        // rare, not impossible): send it again every 20 ms until the world of tick 0 is in
        // the books. A process that has started takes a second Start as a no-op.
        let wake_all = transport::Wakers::new(node, ctx, &crate::children::wake_roles(n))?;
        let since = Instant::now();
        let mut sent = Instant::now();
        while !lp.book.world_complete(0) && since.elapsed() < crate::hosts::LINK_PATIENCE {
            lp.book.pump(&lp.ports);
            if sent.elapsed() >= Duration::from_millis(20) {
                send(&lp.ports.control, go)?;
                wake_all.wake();
                sent = Instant::now();
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let mut referee = Referee::new(scenario);
    let mut formation = ids.clone();
    let mut tick: u64 = 0;
    let mut tick_times: Vec<f64> = Vec::new();
    let mut last = Instant::now();
    // Real time drops a sample for a reader that lags (it never blocks the physics), so the
    // referee takes the next tick whose world and successor are both complete.
    let next_complete = |b: &Book, from: u64| {
        b.ticks
            .keys()
            .copied()
            .filter(|&k| k >= from)
            .find(|&k| b.world_complete(k) && b.states_complete(k + 1))
    };
    let outcome = loop {
        if realtime {
            let from = tick;
            let have = |b: &Book| next_complete(b, from).is_some();
            if let Err(o) = lp.wait_for(&format!("the world at tick {from} or later"), &have) {
                break o;
            }
            tick = next_complete(&lp.book, from).unwrap_or(from);
            lp.book.floor = tick;
            lp.book.ticks.retain(|k, _| *k >= tick);
        }
        let k = tick;
        if let Err(o) = lp.wait_for(&format!("the world at tick {k}"), &|b: &Book| b.world_complete(k)) {
            break o;
        }
        let live = lp.book.live_ids(k);
        if live != formation {
            referee.set_formation(&live);
            formation = live;
        }
        let states = lp.book.states_at(k);
        let truth = lp.book.ticks.get(&k).and_then(|d| d.truth).unwrap_or_default();
        if let Some(o) = referee.before_tick(k, &states, &truth) {
            break o;
        }
        let acted = |b: &Book| {
            (realtime
                || b.ticks.get(&k).is_some_and(|d| {
                    (0..b.n).all(|i| !b.live_at(i, k) || d.commands[i].is_some())
                        && (!lidar || d.estimate.is_some())
                }))
                && b.states_complete(k + 1)
        };
        if let Err(o) = lp.wait_for(&format!("the commands of tick {k}"), &acted) {
            break o;
        }
        // A death may have changed the formation while we waited (degrade): re-read it.
        let b = &lp.book;
        let d = &b.ticks[&k];
        // Real time: the commands the agents had most recently (a command is not tied to a
        // tick there), and the newest estimate.
        let (commands, estimate): (Vec<Command>, Option<Estimate>) = if realtime {
            ((0..n).filter(|&i| b.live_at(i, k)).map(|i| b.latest_cmd[i]).collect(), b.latest_est)
        } else {
            ((0..n).filter(|&i| b.live_at(i, k)).filter_map(|i| d.commands[i]).collect(), d.estimate)
        };
        let next = b.states_at(k + 1);
        let ended = referee.tick(k, &states, &truth, &commands, &next, estimate.as_ref(), &[], observe);
        lp.judged(k);
        let now = Instant::now();
        tick_times.push(now.duration_since(last).as_secs_f64() * 1e6);
        last = now;
        if let Some(o) = ended {
            break o;
        }
        lp.book.ticks.remove(&k);
        tick += 1;
        lp.book.floor = tick;
        if let Some((p, wake)) = &lp.ports.judged {
            let _ = send(
                p,
                TickDone {
                    header: Header::new(SUPERVISOR_ID, ctx.run_id, k, monotonic_ns()),
                    ..TickDone::default()
                },
            );
            wake.wake();
        }
    };
    let states = lp.book.states_at(tick);
    let truth = lp.book.ticks.get(&tick).and_then(|d| d.truth).unwrap_or_default();
    let states = if !states.is_empty() {
        states
    } else {
        // Aborted or interrupted before the world of this tick was complete: report the
        // initial geometry rather than nothing.
        scenario
            .agents
            .iter()
            .enumerate()
            .map(|(i, a)| lasso_agent::initial_state((i + 1) as u32, a, ctx.run_id))
            .collect()
    };
    let mut summary = referee.finish(&outcome, tick, &states, &truth);
    let mut totals = lp.book.fusion_rejected;
    for a in &lp.book.agent_rejected {
        for (t, v) in totals.iter_mut().zip(a) {
            *t += v;
        }
    }
    summary.set_rejections(&totals);
    // Kills scheduled after the end never happened; say so.
    for (idx, tick, at_s) in lp.procs.pending.drain(..) {
        let action = "not delivered: the run ended first";
        lp.procs.faults.push(FaultReport::new(
            process_name(idx, n),
            0,
            "scheduled",
            at_s,
            tick,
            opts.faults.on_death.name(),
            action,
        ));
    }
    summary.faults = std::mem::take(&mut lp.procs.faults);
    tick_times.sort_by(f64::total_cmp);
    let pct =
        |p: f64| tick_times[((p * (tick_times.len() - 1) as f64).round() as usize).min(tick_times.len() - 1)];
    let tick_us = (!tick_times.is_empty() && !realtime).then(|| [pct(0.5), pct(0.99)]);
    // Every agent reports its latency on the way out; in real time the target and fusion
    // report their periods too. Order: agents by id, then the target, then fusion.
    let senders: Vec<u32> =
        (1..=n as u32).chain(if realtime { vec![TARGET_ID, FUSION_ID] } else { Vec::new() }).collect();
    let mut reports: Vec<Option<LatencyReport>> = vec![None; senders.len()];
    let resends = lp.resends;
    let Loop { env, ports, book, .. } = &mut lp;
    if let Some(sub) = &ports.report_sub {
        // Stop, then collect every report (they send it on the way out).
        send(&ports.control, Control::new(ControlKind::Stop, ctx.run_id, tick, monotonic_ns()))?;
        transport::Wakers::new(node, ctx, &crate::children::wake_roles(n))?.wake();
        env.waiter.wait(Duration::from_secs(3), || {
            // Keep draining: an agent blocked on a full buffer of ours would never see Stop.
            book.pump(ports);
            while let Ok(Some(r)) = sub.receive() {
                let slot = senders.iter().position(|&s| s == r.header.sender_id);
                if let (true, Some(i)) = (r.header.run_id == ctx.run_id, slot) {
                    reports[i] = Some(*r);
                }
            }
            let expected = |i: usize| i >= n || book.lost[i].is_none();
            reports.iter().enumerate().all(|(i, r)| r.is_some() || !expected(i)).then_some(())
        });
    }
    Ok((summary, tick_us, reports.into_iter().flatten().collect(), resends))
}
