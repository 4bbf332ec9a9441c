//! The swarm's child processes: the options of a multi-process run, how each child is
//! named (process, role and node), spawned (it dies with the supervisor and leaves Ctrl-C
//! to it) and waited for until every port is connected; and the Ctrl-C flag.

use lasso_core::messages::{AgentState, Command, Control, Estimate, LatencyReport, TargetTruth, TickDone};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{self, RunContext, TransportError, connections, event_listeners, names};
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
    /// Hosts (issue 13): `None` is today's one-host run with no link; `Some` places every
    /// process on a host of its own iceoryx2 domain, joined by one link process per host.
    pub hosts: Option<crate::hosts::Placement>,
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
    /// Across computers: the remote host refused the run, or never answered.
    #[error(transparent)]
    Remote(#[from] crate::remote::RemoteError),
}

pub(crate) fn io_err(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> LaunchError {
    let what = what.into();
    move |source| LaunchError::Io { what, source }
}

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Ctrl-C was pressed.
pub fn interrupted() -> bool {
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

/// Spawns one child process (a role, a benchmark peer); it dies with the supervisor
/// (parent-death signal) and leaves Ctrl-C to it.
pub fn spawn(exe: &Path, args: &[String]) -> Result<Child, LaunchError> {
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

// The children, by index: agents 1..=n at 0..n, then the target, fusion and (tests) the
// rogue. Each has three names: the process's (`agent:3`, in reports and `--kill`), its role's
// (`agent/3`: its wake-up event and resume service) and its iceoryx2 node's (`agent-3`).

/// The process name of child `index`: `agent:3`, `target`, `fusion`, `rogue`.
pub fn process_name(index: usize, n: usize) -> String {
    match index {
        i if i >= LINK_BASE => format!("link:{}", i - LINK_BASE),
        i if i < n => format!("agent:{}", i + 1),
        i if i == n => "target".into(),
        i if i == n + 1 => "fusion".into(),
        _ => "rogue".into(),
    }
}

/// The index of host H's link among the victims of faults, `LINK_BASE + H` (links are not
/// children: agents 0..n, target n, fusion n + 1, the rogue n + 2).
pub const LINK_BASE: usize = 1 << 20;

/// The host of victim `index`, if it is a link.
pub fn link_of(index: usize) -> Option<u32> {
    index.checked_sub(LINK_BASE).map(|h| h as u32)
}

/// The role of child `index` (< n + 2): `agent/3`, `target`, `fusion`.
pub fn role_of(index: usize, n: usize) -> String {
    if index < n { format!("agent/{}", index + 1) } else { process_name(index, n) }
}

/// The iceoryx2 node name of child `index` (< n + 2): `agent-3`, `target`, `fusion`.
pub fn node_name(index: usize, n: usize) -> String {
    if index < n { format!("agent-{}", index + 1) } else { process_name(index, n) }
}

/// The roles of the swarm's processes (everyone the supervisor wakes).
pub fn wake_roles(n: usize) -> Vec<String> {
    (0..n + 2).map(|i| role_of(i, n)).collect()
}

/// Waits until every port of the run is connected (iceoryx2 connects lazily; with no
/// history, a sample sent before its subscriber exists is lost).
pub fn handshake(
    scenario: &Scenario,
    ctx: &RunContext,
    node: &iceoryx2::node::Node<transport::Ipc>,
    children: &mut [Option<Child>],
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
            if let Some(Ok(Some(status))) = c.as_mut().map(Child::try_wait) {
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
