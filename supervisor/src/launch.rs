//! The multi-process swarm: the supervisor spawns n agent processes, one target and one
//! fusion process (the same `lasso` binary, internal subcommands), waits until every port
//! is connected, then referees the run from the messages it receives — with the same
//! [`Referee`] the in-process engine uses, in the same order, so lockstep reproduces
//! `lasso sim` bit for bit. At the end it stops and reaps every child and removes the run's
//! directory and every shared-memory file with the run's prefix.

use crate::engine::TickRecord;
use crate::outcome::Outcome;
use crate::referee::Referee;
use crate::summary::RunSummary;
use lasso_core::messages::validate::{RejectCounts, check};
use lasso_core::messages::{
    AgentState, Command, Control, ControlKind, Estimate, Header, LatencyReport, PROTOCOL_VERSION,
    SUPERVISOR_ID, TargetTruth, TickDone,
};
use lasso_core::messages::{FUSION_ID, TARGET_ID};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{
    self, RunContext, TransportError, Waiter, connections, event_listeners, file_prefix, monotonic_ns, names,
    publisher, send, subscriber,
};
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How the processes keep time.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// Deterministic tick protocol driven by the data; bit-identical to `lasso sim`.
    Lockstep,
    /// Every process on its own period of the monotonic clock; fusion on arrival.
    RealTime {
        /// An agent whose commands stop holds the last one this long, then flies straight, ms.
        hold_ms: u64,
        /// Spin window around an expected message, µs.
        spin_us: u64,
    },
}

/// Options of a multi-process run.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// Lockstep or real time.
    pub mode: Mode,
    /// Spin budget of the hybrid wait.
    pub spin: Duration,
    /// The `lasso` binary the children run.
    pub exe: PathBuf,
    /// How long to wait for the swarm before giving up on it.
    pub patience: Duration,
    /// Also launch a rogue that publishes every kind of bad message (tests).
    pub rogue: bool,
}

/// What a multi-process run reports besides the summary.
#[derive(Debug, Clone)]
pub struct SwarmReport {
    /// The run summary (same fields as `lasso sim`).
    pub summary: RunSummary,
    /// The run id.
    pub run_id: u64,
    /// The children's PIDs: agents 1..=n, then target, then fusion.
    pub child_pids: Vec<u32>,
    /// Lockstep: median and 99th percentile of the wall time per tick, µs.
    pub tick_us_p50_p99: Option<[f64; 2]>,
    /// Real time: every agent's latency report, id order.
    pub latency: Vec<LatencyReport>,
}

/// Why a multi-process run could not be carried out (as opposed to a run that ended in
/// some outcome, which is a result).
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// iceoryx2 refused something.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// A file or process operation failed.
    #[error("{what}: {source}")]
    Io {
        /// What was attempted.
        what: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The swarm did not come up.
    #[error("the swarm did not connect within {0:?}: {1}")]
    Handshake(Duration, String),
}

fn io_err(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> LaunchError {
    let what = what.into();
    move |source| LaunchError::Io { what, source }
}

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigint(_: i32) {
    INTERRUPTED.store(true, Ordering::SeqCst);
}

/// Installs a SIGINT handler that makes a running swarm end with outcome `interrupted`.
pub fn install_interrupt_handler() {
    use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, sigaction};
    let action = SigAction::new(SigHandler::Handler(on_sigint), SaFlags::empty(), SigSet::empty());
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    let _ = unsafe { sigaction(Signal::SIGINT, &action) };
}

/// A fresh run id: the monotonic clock and the PID, mixed.
pub fn new_run_id() -> u64 {
    crate::campaign::run_seed(monotonic_ns(), u64::from(std::process::id())) << 1 | 1
}

/// The directory of run `run_id`.
pub fn run_dir(run_id: u64) -> PathBuf {
    std::env::temp_dir().join(format!("lasso-{run_id:016x}"))
}

/// Spawns one child process (a role, a benchmark peer); it dies with the supervisor
/// (parent-death signal) and leaves Ctrl-C to it.
pub(crate) fn spawn(exe: &Path, args: &[String]) -> Result<Child, LaunchError> {
    let mut cmd = Process::new(exe);
    cmd.args(args);
    // SAFETY: only async-signal-safe calls between fork and exec: prctl, sigaction, getppid.
    unsafe {
        let parent = std::process::id();
        cmd.pre_exec(move || {
            use nix::sys::signal::{SigHandler, Signal, signal};
            nix::sys::prctl::set_pdeathsig(Signal::SIGKILL).map_err(std::io::Error::from)?;
            // Ctrl-C reaches the whole process group: the supervisor handles it (outcome
            // `interrupted`) and stops the children itself, so they ignore it.
            signal(Signal::SIGINT, SigHandler::SigIgn).map_err(std::io::Error::from)?;
            // The parent may have died between fork and prctl.
            if nix::unistd::getppid().as_raw() as u32 != parent {
                return Err(std::io::Error::other("parent died before the child started"));
            }
            Ok(())
        });
    }
    cmd.spawn().map_err(io_err(format!("spawning {} {}", exe.display(), args.join(" "))))
}

/// Everything received for one tick.
#[derive(Debug, Clone, Default)]
struct TickData {
    states: Vec<Option<AgentState>>,
    truth: Option<TargetTruth>,
    commands: Vec<Option<Command>>,
    estimate: Option<Estimate>,
}

impl TickData {
    fn new(n: usize) -> Self {
        TickData { states: vec![None; n], truth: None, commands: vec![None; n], estimate: None }
    }
}

/// Runs `scenario` as a swarm of processes; `observe` sees every tick as the engine's does.
pub fn run_swarm(
    scenario: &Scenario,
    opts: &LaunchOptions,
    observe: &mut dyn FnMut(&TickRecord<'_>),
) -> Result<SwarmReport, LaunchError> {
    let run_id = new_run_id();
    let dir = run_dir(run_id);
    std::fs::create_dir_all(&dir).map_err(io_err(format!("creating {}", dir.display())))?;
    // First thing in the directory: who owns it (`lasso clean` leaves live owners' runs).
    let pid_written = std::fs::write(dir.join("supervisor.pid"), std::process::id().to_string())
        .map_err(io_err("writing supervisor.pid"));
    let result = pid_written.and_then(|()| run_in(scenario, opts, run_id, &dir, observe));
    remove_run_files(run_id, &dir);
    result
}

/// Removes the run's directory and every file in /dev/shm with the run's prefix.
pub fn remove_run_files(run_id: u64, dir: &Path) {
    let _ = std::fs::remove_dir_all(dir);
    let prefix = file_prefix(run_id);
    if let Ok(entries) = std::fs::read_dir("/dev/shm") {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

fn run_in(
    scenario: &Scenario,
    opts: &LaunchOptions,
    run_id: u64,
    dir: &Path,
    observe: &mut dyn FnMut(&TickRecord<'_>),
) -> Result<SwarmReport, LaunchError> {
    let text = toml::to_string(scenario).map_err(|e| LaunchError::Io {
        what: "serialising the scenario".into(),
        source: std::io::Error::other(e.to_string()),
    })?;
    let scenario_path = dir.join("scenario.toml");
    std::fs::write(&scenario_path, text).map_err(io_err(format!("writing {}", scenario_path.display())))?;
    let ctx = RunContext::new(run_id, dir)?;
    let n = scenario.n_agents();
    let common = |role: &str| -> Vec<String> {
        let mut v = vec![
            role.to_string(),
            "--run-dir".into(),
            dir.display().to_string(),
            "--run-id".into(),
            format!("{run_id:016x}"),
            "--spin-us".into(),
            opts.spin.as_micros().to_string(),
        ];
        if let Mode::RealTime { hold_ms, spin_us } = opts.mode {
            v.extend([
                "--realtime".into(),
                "--hold-ms".into(),
                hold_ms.to_string(),
                "--rt-spin-us".into(),
                spin_us.to_string(),
            ]);
        }
        v
    };
    let mut children: Vec<Child> = Vec::new();
    let outcome = (|| {
        for i in 1..=n {
            let mut args = common("agent");
            args.extend(["--id".into(), i.to_string()]);
            children.push(spawn(&opts.exe, &args)?);
        }
        children.push(spawn(&opts.exe, &common("target"))?);
        children.push(spawn(&opts.exe, &common("fusion"))?);
        if opts.rogue {
            children.push(spawn(&opts.exe, &common("rogue"))?);
        }
        referee_run(scenario, opts, &ctx, &mut children, observe)
    })();
    let child_pids: Vec<u32> = children.iter().take(n + 2).map(|c| c.id()).collect();
    shutdown(&ctx, &mut children, n);
    let (summary, tick_us, latency) = outcome?;
    Ok(SwarmReport { summary, run_id, child_pids, tick_us_p50_p99: tick_us, latency })
}

/// Sends Stop, waits for every child (5 s), kills what is left, reaps, cleans dead nodes.
/// The Stop publisher lives until the children are gone: a sample whose publisher has been
/// dropped can no longer be received.
fn shutdown(ctx: &RunContext, children: &mut [Child], n: usize) {
    let stop_node = ctx.node("supervisor-stop").ok();
    let stop_pub = stop_node.as_ref().and_then(|node| publisher::<Control>(node, ctx, names::CONTROL).ok());
    if let (Some(node), Some(p)) = (&stop_node, &stop_pub) {
        let stop = Control {
            header: Header::new(SUPERVISOR_ID, ctx.run_id, 0, monotonic_ns()),
            kind: ControlKind::Stop as u32,
            reserved: 0,
            start_mono_ns: 0,
        };
        let _ = send(p, stop);
        let mut roles = wake_roles(n);
        roles.push("rogue".into());
        if let Ok(w) = transport::Wakers::new(node, ctx, &roles) {
            w.wake();
        }
    }
    let deadline = Instant::now() + Duration::from_secs(5);
    for c in children.iter_mut() {
        loop {
            match c.try_wait() {
                Ok(Some(_)) => break,
                Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(2)),
                _ => {
                    eprintln!("warning: child {} did not exit within 5 s of Stop; killed", c.id());
                    let _ = c.kill();
                    let _ = c.wait();
                    break;
                }
            }
        }
    }
    drop(stop_pub);
    drop(stop_node);
    transport::clean_dead_nodes(ctx);
}

fn wake_roles(n: usize) -> Vec<String> {
    let mut roles: Vec<String> = (1..=n).map(|i| format!("agent/{i}")).collect();
    roles.extend(["target".to_string(), "fusion".to_string()]);
    roles
}

type Refereed = (RunSummary, Option<[f64; 2]>, Vec<LatencyReport>);

fn referee_run(
    scenario: &Scenario,
    opts: &LaunchOptions,
    ctx: &RunContext,
    children: &mut [Child],
    observe: &mut dyn FnMut(&TickRecord<'_>),
) -> Result<Refereed, LaunchError> {
    let node = ctx.node("supervisor")?;
    let n = scenario.n_agents();
    let ids: Vec<u32> = (1..=n as u32).collect();
    let lidar = scenario.sensing.mode == SensingMode::Lidar;
    let state_subs = ids
        .iter()
        .map(|&i| subscriber::<AgentState>(&node, ctx, &names::state(i)))
        .collect::<Result<Vec<_>, _>>()?;
    let cmd_subs = ids
        .iter()
        .map(|&i| subscriber::<Command>(&node, ctx, &names::command(i)))
        .collect::<Result<Vec<_>, _>>()?;
    let truth_sub = subscriber::<TargetTruth>(&node, ctx, names::TRUTH)?;
    let est_sub = if lidar { Some(subscriber::<Estimate>(&node, ctx, names::ESTIMATE)?) } else { None };
    let realtime = opts.mode != Mode::Lockstep;
    let tick_sub = if realtime { None } else { Some(subscriber::<TickDone>(&node, ctx, names::TICK)?) };
    let report_sub =
        if realtime { Some(subscriber::<LatencyReport>(&node, ctx, names::REPORT)?) } else { None };
    let control = publisher::<Control>(&node, ctx, names::CONTROL)?;
    let waiter = Waiter::new(&node, ctx, "supervisor", opts.spin)?;
    handshake(scenario, ctx, &node, children, opts.patience, realtime)?;
    // Real time: every process starts its clock at the same instant, a little ahead.
    let start_mono_ns = if realtime { monotonic_ns() + 100_000_000 } else { 0 };
    send(
        &control,
        Control {
            header: Header::new(SUPERVISOR_ID, ctx.run_id, 0, monotonic_ns()),
            kind: ControlKind::Start as u32,
            reserved: 0,
            start_mono_ns,
        },
    )?;
    transport::Wakers::new(&node, ctx, &wake_roles(n))?.wake();

    let mut ticks: BTreeMap<u64, TickData> = BTreeMap::new();
    let latest_cmd: RefCell<Vec<Command>> =
        RefCell::new(ids.iter().map(|&i| Command { agent_id: i, ..Command::default() }).collect());
    let latest_est: RefCell<Option<Estimate>> = RefCell::new(None);
    let ours = |h: &Header| h.run_id == ctx.run_id && h.protocol_version == PROTOCOL_VERSION;
    // The referee checks every message as the processes do (never applying a bad one), and
    // ignores ticks it has already judged; the processes' own rejection counts arrive in
    // fusion's tick-done and in every agent's state.
    let floor = std::cell::Cell::new(0u64);
    let fusion_rejected = std::cell::Cell::new(RejectCounts::default());
    let agent_rejected: RefCell<Vec<RejectCounts>> = RefCell::new(vec![RejectCounts::default(); n]);
    let pump = |ticks: &mut BTreeMap<u64, TickData>| {
        for (i, sub) in state_subs.iter().enumerate() {
            while let Ok(Some(s)) = sub.receive() {
                if check(&*s, ctx.run_id, i as u32 + 1, None).is_ok() && s.header.tick >= floor.get() {
                    agent_rejected.borrow_mut()[i] = s.rejected;
                    let slot = &mut ticks.entry(s.header.tick).or_insert_with(|| TickData::new(n)).states[i];
                    slot.get_or_insert(*s);
                }
            }
        }
        for (i, sub) in cmd_subs.iter().enumerate() {
            while let Ok(Some(c)) = sub.receive() {
                if check(&*c, ctx.run_id, FUSION_ID, None).is_ok() && c.agent_id as usize == i + 1 {
                    latest_cmd.borrow_mut()[i] = *c;
                    if !realtime && c.header.tick >= floor.get() {
                        let slot =
                            &mut ticks.entry(c.header.tick).or_insert_with(|| TickData::new(n)).commands[i];
                        slot.get_or_insert(*c);
                    }
                }
            }
        }
        while let Ok(Some(t)) = truth_sub.receive() {
            if check(&*t, ctx.run_id, TARGET_ID, None).is_ok() && t.header.tick >= floor.get() {
                ticks.entry(t.header.tick).or_insert_with(|| TickData::new(n)).truth.get_or_insert(*t);
            }
        }
        if let Some(sub) = &est_sub {
            while let Ok(Some(e)) = sub.receive() {
                let valid = ours(&e.header)
                    && e.header.sender_id == FUSION_ID
                    && e.mean.iter().chain(e.covariance.iter().flatten()).all(|v| v.is_finite());
                if valid {
                    *latest_est.borrow_mut() = Some(*e);
                    if !realtime && e.header.tick >= floor.get() {
                        ticks
                            .entry(e.header.tick)
                            .or_insert_with(|| TickData::new(n))
                            .estimate
                            .get_or_insert(*e);
                    }
                }
            }
        }
        if let Some(sub) = &tick_sub {
            while let Ok(Some(t)) = sub.receive() {
                if check(&*t, ctx.run_id, FUSION_ID, None).is_ok() {
                    fusion_rejected.set(t.rejected);
                }
            }
        }
    };

    let mut referee = Referee::new(scenario);
    let mut tick: u64 = 0;
    let mut tick_times: Vec<f64> = Vec::new();
    let mut last = Instant::now();
    // Wait for what `have` needs, pumping messages; watch the children and Ctrl-C.
    let wait_for = |ticks: &mut BTreeMap<u64, TickData>,
                    children: &mut [Child],
                    what: &str,
                    have: &dyn Fn(&BTreeMap<u64, TickData>) -> bool|
     -> Result<(), Outcome> {
        let start = Instant::now();
        loop {
            let got = waiter.wait(Duration::from_millis(200), || {
                pump(ticks);
                (have(ticks) || INTERRUPTED.load(Ordering::SeqCst)).then_some(())
            });
            if INTERRUPTED.load(Ordering::SeqCst) {
                return Err(Outcome::Interrupted);
            }
            if got.is_some() {
                return Ok(());
            }
            for (i, c) in children.iter_mut().enumerate() {
                if let Ok(Some(status)) = c.try_wait() {
                    return Err(Outcome::Aborted {
                        reason: format!("{} exited ({status}) while waiting for {what}", role_name(i, n)),
                    });
                }
            }
            if start.elapsed() > opts.patience {
                return Err(Outcome::Aborted { reason: format!("no {what} within {:?}", opts.patience) });
            }
        }
    };
    // Real time drops a sample for a reader that lags (it never blocks the physics), so the
    // referee takes the next tick whose world and successor are both complete.
    let complete = |d: &TickData| d.truth.is_some() && d.states.iter().all(Option::is_some);
    let next_complete = |t: &BTreeMap<u64, TickData>, from: u64| {
        t.range(from..)
            .find(|(k, d)| {
                complete(d) && t.get(&(**k + 1)).is_some_and(|d| d.states.iter().all(Option::is_some))
            })
            .map(|(k, _)| *k)
    };
    let outcome = loop {
        if realtime {
            let from = tick;
            let have = |t: &BTreeMap<u64, TickData>| next_complete(t, from).is_some();
            if let Err(o) =
                wait_for(&mut ticks, children, &format!("the world at tick {from} or later"), &have)
            {
                break o;
            }
            tick = next_complete(&ticks, from).unwrap_or(from);
            floor.set(tick);
            ticks.retain(|k, _| *k >= tick);
        }
        let k = tick;
        let world = |t: &BTreeMap<u64, TickData>| {
            t.get(&k).is_some_and(|d| d.truth.is_some() && d.states.iter().all(Option::is_some))
        };
        if let Err(o) = wait_for(&mut ticks, children, &format!("the world at tick {k}"), &world) {
            break o;
        }
        let d = &ticks[&k];
        let states: Vec<AgentState> = d.states.iter().flatten().copied().collect();
        let truth = d.truth.unwrap_or_default();
        if let Some(o) = referee.before_tick(k, &states, &truth) {
            break o;
        }
        let acted = |t: &BTreeMap<u64, TickData>| {
            (realtime
                || t.get(&k).is_some_and(|d| {
                    d.commands.iter().all(Option::is_some) && (!lidar || d.estimate.is_some())
                }))
                && t.get(&(k + 1)).is_some_and(|d| d.states.iter().all(Option::is_some))
        };
        if let Err(o) = wait_for(&mut ticks, children, &format!("the commands of tick {k}"), &acted) {
            break o;
        }
        let d = &ticks[&k];
        // Real time: the commands the agents had most recently (a command is not tied to a
        // tick there), and the newest estimate.
        let (commands, estimate) = if realtime {
            (latest_cmd.borrow().clone(), *latest_est.borrow())
        } else {
            (d.commands.iter().flatten().copied().collect(), d.estimate)
        };
        let next: Vec<AgentState> = ticks[&(k + 1)].states.iter().flatten().copied().collect();
        let ended = referee.tick(k, &states, &truth, &commands, &next, estimate.as_ref(), observe);
        let now = Instant::now();
        tick_times.push(now.duration_since(last).as_secs_f64() * 1e6);
        last = now;
        if let Some(o) = ended {
            break o;
        }
        ticks.remove(&k);
        tick += 1;
        floor.set(tick);
    };
    let (states, truth) = ticks
        .get(&tick)
        .map(|d| (d.states.iter().flatten().copied().collect::<Vec<_>>(), d.truth.unwrap_or_default()))
        .unwrap_or_default();
    let states = if states.len() == n {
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
    let mut totals = fusion_rejected.get();
    for a in agent_rejected.borrow().iter() {
        for (t, v) in totals.iter_mut().zip(a) {
            *t += v;
        }
    }
    summary.set_rejections(&totals);
    tick_times.sort_by(f64::total_cmp);
    let pct =
        |p: f64| tick_times[((p * (tick_times.len() - 1) as f64).round() as usize).min(tick_times.len() - 1)];
    let tick_us = (!tick_times.is_empty() && !realtime).then(|| [pct(0.5), pct(0.99)]);
    let mut reports: Vec<Option<LatencyReport>> = vec![None; n];
    if let Some(sub) = &report_sub {
        // Stop, then collect every agent's report (they send it on the way out).
        send(
            &control,
            Control {
                header: Header::new(SUPERVISOR_ID, ctx.run_id, tick, monotonic_ns()),
                kind: ControlKind::Stop as u32,
                reserved: 0,
                start_mono_ns: 0,
            },
        )?;
        transport::Wakers::new(&node, ctx, &wake_roles(n))?.wake();
        waiter.wait(Duration::from_secs(3), || {
            // Keep draining: an agent blocked on a full buffer of ours would never see Stop.
            pump(&mut ticks);
            while let Ok(Some(r)) = sub.receive() {
                let i = r.header.sender_id as usize;
                if ours(&r.header) && (1..=n).contains(&i) {
                    reports[i - 1] = Some(*r);
                }
            }
            reports.iter().all(Option::is_some).then_some(())
        });
    }
    Ok((summary, tick_us, reports.into_iter().flatten().collect()))
}

fn role_name(index: usize, n: usize) -> String {
    match index {
        i if i < n => format!("agent {}", i + 1),
        i if i == n => "target".into(),
        i if i == n + 1 => "fusion".into(),
        _ => "rogue".into(),
    }
}

/// Waits until every port of the run is connected (iceoryx2 connects lazily; with no
/// history, a sample sent before its subscriber exists is lost).
fn handshake(
    scenario: &Scenario,
    ctx: &RunContext,
    node: &iceoryx2::node::Node<transport::Ipc>,
    children: &mut [Child],
    patience: Duration,
    realtime: bool,
) -> Result<(), LaunchError> {
    let n = scenario.n_agents();
    let lidar = scenario.sensing.mode == SensingMode::Lidar;
    let start = Instant::now();
    loop {
        let mut missing = Vec::new();
        let mut check = |what: String, got: (usize, usize), want: (usize, usize)| {
            if got.0 < want.0 || got.1 < want.1 {
                missing.push(format!(
                    "{what} has {}/{} publishers, {}/{} subscribers",
                    got.0, want.0, got.1, want.1
                ));
            }
        };
        for i in 1..=n as u32 {
            check(names::state(i), connections::<AgentState>(node, ctx, &names::state(i))?, (1, 2));
            check(names::command(i), connections::<Command>(node, ctx, &names::command(i))?, (1, 2));
            if lidar {
                check(
                    names::scan(i),
                    connections::<lasso_core::messages::LidarScan>(node, ctx, &names::scan(i))?,
                    (1, 1),
                );
            }
        }
        let truth_subs = if lidar { 2 + n } else { 2 };
        check(names::TRUTH.into(), connections::<TargetTruth>(node, ctx, names::TRUTH)?, (1, truth_subs));
        if realtime {
            check(names::REPORT.into(), connections::<LatencyReport>(node, ctx, names::REPORT)?, (n, 1));
        } else {
            check(names::TICK.into(), connections::<TickDone>(node, ctx, names::TICK)?, (1, 2));
        }
        check(names::CONTROL.into(), connections::<Control>(node, ctx, names::CONTROL)?, (1, n + 2));
        if lidar {
            check(names::ESTIMATE.into(), connections::<Estimate>(node, ctx, names::ESTIMATE)?, (1, 1));
        }
        for role in wake_roles(n).into_iter().chain(["supervisor".to_string()]) {
            if event_listeners(node, ctx, &role)? < 1 {
                missing.push(format!("wake/{role} has no listener"));
            }
        }
        if missing.is_empty() {
            return Ok(());
        }
        for (i, c) in children.iter_mut().enumerate() {
            if let Ok(Some(status)) = c.try_wait() {
                return Err(LaunchError::Handshake(
                    start.elapsed(),
                    format!("{} exited ({status}) before connecting", role_name(i, n)),
                ));
            }
        }
        if start.elapsed() > patience {
            return Err(LaunchError::Handshake(patience, missing.join("; ")));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}
