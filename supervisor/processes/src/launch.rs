//! The multi-process swarm: the supervisor spawns n agent processes, one target and one
//! fusion process (the same `lasso` binary, internal subcommands), waits until every port
//! is connected, then referees the run from the messages it receives — with the same
//! [`Referee`] the in-process engine uses, in the same order, so lockstep reproduces
//! `lasso sim` bit for bit. At the end it stops and reaps every child and removes the run's
//! directory and every shared-memory file with the run's prefix.

use crate::engine::TickRecord;
use crate::summary::RunSummary;
use lasso_core::messages::{
    AgentState, Command, Control, ControlKind, Estimate, LatencyReport, TargetTruth, TickDone,
};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{
    self, RunContext, TransportError, connections, event_listeners, file_prefix, monotonic_ns, names,
    publisher, send,
};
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
    /// Kills to deliver and what to do when a process dies.
    pub faults: crate::faults::FaultPlan,
    /// Real-time scheduling of the control processes (agents, target, fusion).
    pub sched: lasso_core::rt::RtOptions,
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

/// Ctrl-C was pressed.
pub(crate) fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}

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
    // Agents 1..=n, target, fusion (and the rogue): the arguments a replacement gets too.
    let mut args: Vec<Vec<String>> = (1..=n)
        .map(|i| {
            let mut a = common("agent");
            a.extend(["--id".into(), i.to_string()]);
            a
        })
        .collect();
    for a in &mut args {
        a.extend(opts.sched.to_args());
    }
    for role in ["target", "fusion"] {
        let mut a = common(role);
        a.extend(opts.sched.to_args());
        args.push(a);
    }
    if opts.rogue {
        args.push(common("rogue"));
    }
    let outcome = (|| {
        for a in &args {
            children.push(spawn(&opts.exe, a)?);
        }
        let node = ctx.node("supervisor")?;
        crate::supervise::referee_run(scenario, opts, &ctx, &node, &mut children, args.clone(), observe)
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
        let stop = Control::new(ControlKind::Stop, ctx.run_id, 0, monotonic_ns());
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

// The children, by index: agents 1..=n at 0..n, then the target, fusion and (tests) the
// rogue. Each has three names: the process's (`agent:3`, in reports and `--kill`), its role's
// (`agent/3`: its wake-up event and resume service) and its iceoryx2 node's (`agent-3`).

/// The process name of child `index`: `agent:3`, `target`, `fusion`, `rogue`.
pub(crate) fn process_name(index: usize, n: usize) -> String {
    match index {
        i if i < n => format!("agent:{}", i + 1),
        i if i == n => "target".into(),
        i if i == n + 1 => "fusion".into(),
        _ => "rogue".into(),
    }
}

/// The role of child `index` (< n + 2): `agent/3`, `target`, `fusion`.
pub(crate) fn role_of(index: usize, n: usize) -> String {
    if index < n { format!("agent/{}", index + 1) } else { process_name(index, n) }
}

/// The iceoryx2 node name of child `index` (< n + 2): `agent-3`, `target`, `fusion`.
pub(crate) fn node_name(index: usize, n: usize) -> String {
    if index < n { format!("agent-{}", index + 1) } else { process_name(index, n) }
}

/// The roles of the swarm's processes (everyone the supervisor wakes).
pub(crate) fn wake_roles(n: usize) -> Vec<String> {
    (0..n + 2).map(|i| role_of(i, n)).collect()
}

/// Waits until every port of the run is connected (iceoryx2 connects lazily; with no
/// history, a sample sent before its subscriber exists is lost).
pub(crate) fn handshake(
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
        // Every agent reports its latency; in real time the target and fusion report too.
        let reporters = if realtime { n + 2 } else { n };
        check(names::REPORT.into(), connections::<LatencyReport>(node, ctx, names::REPORT)?, (reporters, 1));
        if !realtime {
            check(names::TICK.into(), connections::<TickDone>(node, ctx, names::TICK)?, (1, 2));
        }
        check(names::CONTROL.into(), connections::<Control>(node, ctx, names::CONTROL)?, (1, n + 2));
        check(
            names::CHECKPOINT.into(),
            connections::<lasso_core::messages::FusionCheckpoint>(node, ctx, names::CHECKPOINT)?,
            (1, 1),
        );
        if !realtime {
            check(names::JUDGED.into(), connections::<TickDone>(node, ctx, names::JUDGED)?, (1, 1));
        }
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
                    format!("{} exited ({status}) before connecting", process_name(i, n)),
                ));
            }
        }
        if start.elapsed() > patience {
            return Err(LaunchError::Handshake(patience, missing.join("; ")));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}
