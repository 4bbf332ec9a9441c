//! iceoryx2 plumbing shared by every lasso process: per-run isolation (its own root, file
//! prefix and service names), the one set of settings every service is opened with, and
//! the hybrid wait (spin with `yield`, then block on an event).
//!
//! Nothing here knows the mathematics; the processes are thin loops around the same step
//! functions the in-process engine calls.

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::fmt::Debug;
use std::path::{Path as StdPath, PathBuf};
use std::time::Duration;

/// The iceoryx2 service variant: inter-process, shared memory.
pub type Ipc = ipc::Service;
/// A node of the run.
pub type IpcNode = Node<Ipc>;
/// A publisher of the run.
pub type Pub<T> = Publisher<Ipc, T, ()>;

/// An iceoryx2 operation failed; `what` says which, `detail` is iceoryx2's own error.
#[derive(Debug, thiserror::Error)]
#[error("{what}: {detail}")]
pub struct TransportError {
    /// What was attempted.
    pub what: String,
    /// iceoryx2's error, debug-printed.
    pub detail: String,
}

impl TransportError {
    /// A wait for `what` that ran out of patience.
    pub fn timed_out(what: impl Into<String>) -> TransportError {
        TransportError { what: what.into(), detail: "timed out".into() }
    }
}

fn fail(what: impl Into<String>) -> impl FnOnce(&dyn Debug) -> TransportError {
    let what = what.into();
    move |e| TransportError { what, detail: format!("{e:?}") }
}

macro_rules! io {
    ($e:expr, $what:expr) => {
        $e.map_err(|e| fail($what)(&e))
    };
}

mod wait;
pub use wait::Waiter;

/// Subscriber buffer of every service but the scans: lockstep never loses a sample
/// (publishers wait when it is full), and a slow reader may lag this many ticks.
pub const SUBSCRIBER_BUFFER: usize = 256;
/// Subscriber buffer of the scan services (17 KiB samples; fusion reads every one before
/// the agent can scan again in lockstep).
pub const SCAN_BUFFER: usize = 8;
/// Publishers per service: the owner, its restarted replacement, and one rogue for the
/// bad-input tests.
pub const MAX_PUBLISHERS: usize = 4;
/// Subscribers of a point-to-point service (a state, a scan, a command).
pub const MAX_SUBSCRIBERS: usize = 8;
/// Subscribers of a fan-out service (control, truth, tick), and publishers of the fan-in
/// one (the agents' latency reports): every role.
pub const MAX_FANOUT_SUBSCRIBERS: usize = crate::scenario::MAX_AGENTS + 8;
/// Nodes per service: every role plus spares.
pub const MAX_NODES: usize = crate::scenario::MAX_AGENTS + 8;

/// CLOCK_MONOTONIC now, ns: the one clock every process on this machine shares, so a
/// stamp from one process can be subtracted from a reading in another.
pub fn monotonic_ns() -> u64 {
    use nix::time::{ClockId, clock_gettime};
    // CLOCK_MONOTONIC cannot fail on Linux; a zero stamp would only make a latency look long.
    clock_gettime(ClockId::CLOCK_MONOTONIC)
        .map(|t| (t.tv_sec() as u64).wrapping_mul(1_000_000_000).wrapping_add(t.tv_nsec() as u64))
        .unwrap_or(0)
}

/// Silences iceoryx2's own log below errors (it warns, for instance, when it runs without
/// a config file, which lasso never uses: every setting is made in code).
pub fn quiet_logs() {
    set_log_level(LogLevel::Error);
}

/// The file prefix of run `run_id` in `/dev/shm` and under its root.
pub fn file_prefix(run_id: u64) -> String {
    format!("lasso{run_id:016x}_")
}

/// The file prefix of host `host` of run `run_id`: it starts with [`file_prefix`], so
/// everything that removes a run's files removes its hosts' too.
pub fn host_file_prefix(run_id: u64, host: u32) -> String {
    format!("{}h{host}_", file_prefix(run_id))
}

/// Extra ports a host's link adds to every service it bridges: one publisher, one
/// subscriber (and one node).
pub const LINK_PORTS: usize = 1;

/// Makes lasso's service settings the defaults of `config`: a link mirrors a remote service
/// with the defaults ("with the local system's default settings"), and lasso opens it with
/// its own afterwards, which iceoryx2 allows only where the existing service offers at
/// least as much: so every `max_*` is the largest lasso asks of any service plus the link's
/// ports, the buffers and history the largest lasso uses, and safe overflow off as lasso
/// has it (iceoryx2's default is on, and a mismatch refuses the open). The link's own
/// publishers use the default back-pressure, `DiscardData`: a link never blocks on a full
/// reader (a lost sample is the supervisor's to detect, see `lasso_processes::hosts`).
pub fn set_lasso_defaults(config: &mut Config) {
    let ps = &mut config.defaults.publish_subscribe;
    ps.max_publishers = MAX_FANOUT_SUBSCRIBERS + LINK_PORTS;
    ps.max_subscribers = MAX_FANOUT_SUBSCRIBERS + LINK_PORTS;
    ps.max_nodes = MAX_NODES + LINK_PORTS;
    ps.subscriber_max_buffer_size = SUBSCRIBER_BUFFER;
    ps.subscriber_max_borrowed_samples = crate::scenario::MAX_AGENTS;
    ps.publisher_history_size = 1;
    ps.enable_safe_overflow = false;
    ps.backpressure_strategy = BackpressureStrategy::DiscardData;
    let ev = &mut config.defaults.event;
    ev.max_notifiers = crate::scenario::MAX_AGENTS + 8 + LINK_PORTS;
    ev.max_listeners = WAKE_LISTENERS;
    ev.max_nodes = MAX_NODES + LINK_PORTS;
}

/// Listeners of a wake-up event: its role, and (across hosts) the link of a host that
/// does not run the role, which forwards what is published there.
pub const WAKE_LISTENERS: usize = 2;

/// The longest path a Unix socket may have (`sun_path` holds 108 bytes with its NUL).
pub const MAX_SOCKET_PATH: usize = 107;

/// The most decimal digits of the id in an iceoryx2 socket's name that lasso allows for:
/// iceoryx2 0.10's `UniqueSystemId` is a u128 whose top 32 bits are a per-process counter
/// of ids made (then pid, nanoseconds, seconds), so below 2^20 ids in one process it stays
/// under 2^116 ≈ 8.3e34: 35 digits (seen: 30–31; the u128 maximum would be 39).
pub const SOCKET_ID_DIGITS: usize = 35;

/// The longest path of an iceoryx2 event socket under `root` (ending in `/`) with file
/// prefix `prefix`: iceoryx2 0.10 names it `<root><prefix><id>.event`, with `id` a
/// `UniqueSystemId` printed in decimal ([`SOCKET_ID_DIGITS`]).
pub fn longest_socket_path(root: &str, prefix: &str) -> usize {
    root.len() + prefix.len() + SOCKET_ID_DIGITS + ".event".len()
}

/// One run's isolation: its id, its directory (scenario, iceoryx2 root) and the iceoryx2
/// configuration with the run's own root and file prefix.
pub struct RunContext {
    /// The run id.
    pub run_id: u64,
    /// The run's directory.
    pub run_dir: PathBuf,
    config: Config,
    host: Option<u32>,
    clock_offset_ns: i64,
}

impl RunContext {
    /// The context of run `run_id` whose directory is `run_dir` (created if missing).
    pub fn new(run_id: u64, run_dir: &StdPath) -> Result<RunContext, TransportError> {
        RunContext::for_host(run_id, run_dir, None)
    }

    /// The context of run `run_id` on host `host` (`None`: the one-host run of
    /// [`RunContext::new`]). A host is an iceoryx2 domain of its own: its root is
    /// `<run dir>/h<H>`, its file prefix [`host_file_prefix`], so no iceoryx2 resource
    /// is shared with another host; the hosts' links relay the services between them. Its
    /// configuration makes lasso's service settings the defaults ([`set_lasso_defaults`]):
    /// a link mirrors a remote service with the defaults, and lasso must still open it.
    ///
    /// Fails, naming the path, where the root is too long for iceoryx2's event sockets
    /// ([`MAX_SOCKET_PATH`]): a long TMPDIR would otherwise fail later, and only for some
    /// ports, with iceoryx2's `ResourceCreationFailed`.
    pub fn for_host(run_id: u64, run_dir: &StdPath, host: Option<u32>) -> Result<RunContext, TransportError> {
        let root = match host {
            None => run_dir.join("iox2"),
            Some(h) => run_dir.join(format!("h{h}")),
        };
        let root_str = format!("{}/", root.display());
        let prefix = match host {
            None => file_prefix(run_id),
            Some(h) => host_file_prefix(run_id, h),
        };
        let longest = longest_socket_path(&root_str, &prefix);
        if longest > MAX_SOCKET_PATH {
            return Err(TransportError {
                what: format!("iceoryx2's root {root_str}"),
                detail: format!(
                    "too long: its event sockets' paths could reach {longest} bytes, {} more than a \
                     Unix socket's path holds ({MAX_SOCKET_PATH}); use a TMPDIR at least that much \
                     shorter than {} (e.g. /tmp)",
                    longest - MAX_SOCKET_PATH,
                    std::env::temp_dir().display()
                ),
            });
        }
        io!(std::fs::create_dir_all(&root), format!("creating {}", root.display()))?;
        let mut config = Config::default();
        config.global.set_root_path(&io!(Path::new(root_str.as_bytes()), format!("root path {root_str}"))?);
        config.global.prefix = io!(FileName::new(prefix.as_bytes()), "file prefix")?;
        if host.is_some() {
            set_lasso_defaults(&mut config);
        }
        Ok(RunContext { run_id, run_dir: run_dir.to_path_buf(), config, host, clock_offset_ns: 0 })
    }

    /// This context on a computer whose CLOCK_MONOTONIC reads `offset_ns` more than the
    /// supervisor's (a remote host's agents, `lasso_processes::remote`): the Start's
    /// `start_mono_ns` is read on this clock ([`ControlInbox`]).
    pub fn with_clock_offset(mut self, offset_ns: i64) -> RunContext {
        self.clock_offset_ns = offset_ns;
        self
    }

    /// The host this context is the domain of (0 for a one-host run).
    pub fn host(&self) -> u32 {
        self.host.unwrap_or(0)
    }

    /// The iceoryx2 configuration of this run.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// A node named `name` (e.g. `agent-3`). Signal handling is off: the supervisor stops
    /// children with a Stop message, and they die with it (parent-death signal).
    pub fn node(&self, name: &str) -> Result<Node<Ipc>, TransportError> {
        let node_name = io!(NodeName::new(name), format!("node name {name}"))?;
        io!(
            NodeBuilder::new()
                .name(&node_name)
                .config(&self.config)
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .create::<Ipc>(),
            format!("creating node {name}")
        )
    }

    /// The service name `lasso/<run id>/<path>`; a path that starts with `/` is
    /// run-independent, `lasso<path>` (the handshake of a remote host, [`names::OFFER`]).
    pub fn service_name(&self, path: &str) -> Result<ServiceName, TransportError> {
        let name = match path.strip_prefix('/') {
            Some(fixed) => format!("lasso/{fixed}"),
            None => format!("lasso/{:016x}/{path}", self.run_id),
        };
        io!(ServiceName::new(&name), format!("service name {name}"))
    }
}

/// Service paths, one place for all of them.
pub mod names {
    /// Agent i's state.
    pub fn state(id: u32) -> String {
        format!("agent/{id}/state")
    }
    /// Agent i's scans.
    pub fn scan(id: u32) -> String {
        format!("agent/{id}/scan")
    }
    /// Agent i's commands.
    pub fn command(id: u32) -> String {
        format!("agent/{id}/command")
    }
    /// The target's truth.
    pub const TRUTH: &str = "target/truth";
    /// Fusion's estimate.
    pub const ESTIMATE: &str = "fusion/estimate";
    /// Fusion's tick-done.
    pub const TICK: &str = "fusion/tick";
    /// The supervisor's control.
    pub const CONTROL: &str = "supervisor/control";
    /// The agents' latency reports (real time).
    pub const REPORT: &str = "agents/report";
    /// The newest tick the supervisor has judged (lockstep; to the target).
    pub const JUDGED: &str = "supervisor/judged";
    /// Fusion's checkpoint of every tick (to the supervisor).
    pub const CHECKPOINT: &str = "fusion/checkpoint";
    /// Supervisor → a remote host (`lasso host`): the offer of a run, the clock's pings, the
    /// heartbeat and the goodbye. Run-independent (`lasso/handshake/offer`): the remote
    /// does not know the run id before the offer.
    pub const OFFER: &str = "/handshake/offer";
    /// A remote host → the supervisor: its acceptance or refusal, the clock's pongs, ready.
    pub const ANSWER: &str = "/handshake/answer";
    /// Supervisor → a replacement process (`agent/3`, `target`, `fusion`): its resume point.
    pub fn resume(role: &str) -> String {
        format!("resume/{role}")
    }
    /// Supervisor → a replacement fusion: the scans of the tick it resumes at.
    pub const RESUME_SCAN: &str = "resume/fusion/scans";
    /// The wake-up event of a receiving role: `fusion`, `target`, `supervisor`, `agent/3`.
    pub fn wake(role: &str) -> String {
        format!("wake/{role}")
    }
}

/// Subscriber buffer of the handshake services (33 KiB samples; a few in flight at once).
pub const HANDSHAKE_BUFFER: usize = 16;

fn buffer_of(path: &str) -> usize {
    if path.ends_with("/scan") {
        SCAN_BUFFER
    } else if path == names::RESUME_SCAN {
        crate::scenario::MAX_AGENTS
    } else if path.starts_with("resume/") {
        2
    } else if path.starts_with("/handshake/") {
        HANDSHAKE_BUFFER
    } else {
        SUBSCRIBER_BUFFER
    }
}

fn pubsub<T: Debug + ZeroCopySend>(
    node: &Node<Ipc>,
    ctx: &RunContext,
    path: &str,
) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>, TransportError> {
    let name = ctx.service_name(path)?;
    let fanout = [names::CONTROL, names::TRUTH, names::TICK, "bench/tick"].contains(&path);
    io!(
        node.service_builder(&name)
            .publish_subscribe::<T>()
            .max_publishers(if path == names::REPORT { MAX_FANOUT_SUBSCRIBERS } else { MAX_PUBLISHERS })
            .max_subscribers(if fanout { MAX_FANOUT_SUBSCRIBERS } else { MAX_SUBSCRIBERS })
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(buffer_of(path))
            // A replacement fusion holds every relayed scan of its tick at once.
            .subscriber_max_borrowed_samples(if path == names::RESUME_SCAN {
                crate::scenario::MAX_AGENTS
            } else {
                2
            })
            .history_size(if path == names::CONTROL { 1 } else { 0 })
            .enable_safe_overflow(false)
            .open_or_create(),
        format!("opening service {path}")
    )
}

/// Lockstep: the target publishes the truth of tick k only once the supervisor has judged
/// tick k − LOCKSTEP_WINDOW, so the swarm never runs more than this many ticks ahead of the
/// supervisor: no lossless publisher ever waits on the supervisor's full buffers, and a kill
/// "at tick k" lands while the swarm is at tick k.
pub const LOCKSTEP_WINDOW: u64 = 4;

/// What a publisher does when a subscriber's buffer is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Wait until there is room: lockstep loses nothing.
    Lossless,
    /// Drop the sample for that subscriber: a real-time loop never blocks on a slow reader.
    NeverBlock,
}

/// A lossless publisher on `path` (see [`Delivery::Lossless`]).
pub fn publisher<T: Debug + ZeroCopySend>(
    node: &Node<Ipc>,
    ctx: &RunContext,
    path: &str,
) -> Result<Publisher<Ipc, T, ()>, TransportError> {
    publisher_with(node, ctx, path, Delivery::Lossless)
}

/// A publisher on `path` with the given [`Delivery`].
pub fn publisher_with<T: Debug + ZeroCopySend>(
    node: &Node<Ipc>,
    ctx: &RunContext,
    path: &str,
    delivery: Delivery,
) -> Result<Publisher<Ipc, T, ()>, TransportError> {
    let svc = pubsub::<T>(node, ctx, path)?;
    let strategy = match delivery {
        Delivery::Lossless => BackpressureStrategy::RetryUntilDelivered,
        Delivery::NeverBlock => BackpressureStrategy::DiscardData,
    };
    io!(svc.publisher_builder().backpressure_strategy(strategy).create(), format!("publisher on {path}"))
}

/// A subscriber on `path`.
pub fn subscriber<T: Debug + ZeroCopySend>(
    node: &Node<Ipc>,
    ctx: &RunContext,
    path: &str,
) -> Result<Subscriber<Ipc, T, ()>, TransportError> {
    let svc = pubsub::<T>(node, ctx, path)?;
    io!(svc.subscriber_builder().buffer_size(buffer_of(path)).create(), format!("subscriber on {path}"))
}

/// (publishers, subscribers) connected to `path` right now.
pub fn connections<T: Debug + ZeroCopySend>(
    node: &Node<Ipc>,
    ctx: &RunContext,
    path: &str,
) -> Result<(usize, usize), TransportError> {
    let svc = pubsub::<T>(node, ctx, path)?;
    let d = svc.dynamic_config();
    Ok((d.number_of_publishers(), d.number_of_subscribers()))
}

fn event(
    node: &Node<Ipc>,
    ctx: &RunContext,
    role: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, TransportError> {
    let name = ctx.service_name(&names::wake(role))?;
    io!(
        node.service_builder(&name)
            .event()
            .max_notifiers(crate::scenario::MAX_AGENTS + 8)
            .max_listeners(WAKE_LISTENERS)
            .max_nodes(MAX_NODES)
            .open_or_create(),
        format!("opening event wake/{role}")
    )
}

/// A listener on the wake-up event of `role` (a host's link listens to the roles it
/// forwards to; a role waits through [`Waiter`]).
pub fn wake_listener(
    node: &Node<Ipc>,
    ctx: &RunContext,
    role: &str,
) -> Result<iceoryx2::port::listener::Listener<Ipc>, TransportError> {
    io!(event(node, ctx, role)?.listener_builder().create(), format!("listener of {role}"))
}

/// Listeners on the wake-up event of `role` right now.
pub fn event_listeners(node: &Node<Ipc>, ctx: &RunContext, role: &str) -> Result<usize, TransportError> {
    Ok(event(node, ctx, role)?.dynamic_config().number_of_listeners())
}

/// Sends `value` on `publisher`.
pub fn send<T: Debug + ZeroCopySend>(
    publisher: &Publisher<Ipc, T, ()>,
    value: T,
) -> Result<(), TransportError> {
    let sample = io!(publisher.loan_uninit(), "loaning a sample")?;
    io!(sample.write_payload(value).send(), "sending a sample").map(|_| ())
}

/// Loans a sample, zeroes it, lets `fill` write it in place in shared memory, and sends
/// it: for the 17 KiB scan, nothing is copied or serialised. `T` must be valid when
/// all-zero (true of every lasso message: numbers only).
pub fn send_in_place<T: Debug + ZeroCopySend, R>(
    publisher: &Publisher<Ipc, T, ()>,
    fill: impl FnOnce(&mut T) -> R,
) -> Result<R, TransportError> {
    let mut sample = io!(publisher.loan_uninit(), "loaning a sample")?;
    // SAFETY: lasso's messages are #[repr(C)] structs of integers and floats, for which the
    // all-zero bit pattern is a valid value; after write_bytes the payload is initialised.
    let (result, sample) = unsafe {
        let ptr = sample.payload_mut().as_mut_ptr();
        ptr.write_bytes(0, 1);
        let r = fill(&mut *ptr);
        (r, sample.assume_init())
    };
    io!(sample.send(), "sending a sample")?;
    Ok(result)
}

/// Notifies the roles' wake-up events (best effort: a role that is gone is not an error).
pub struct Wakers {
    notifiers: Vec<Notifier<Ipc>>,
}

impl Wakers {
    /// Notifiers for each of `roles`.
    pub fn new(node: &Node<Ipc>, ctx: &RunContext, roles: &[String]) -> Result<Wakers, TransportError> {
        let notifiers = roles
            .iter()
            .map(|r| io!(event(node, ctx, r)?.notifier_builder().create(), format!("notifier for {r}")))
            .collect::<Result<_, _>>()?;
        Ok(Wakers { notifiers })
    }

    /// Wakes every role.
    pub fn wake(&self) {
        for n in &self.notifiers {
            let _ = n.notify();
        }
    }
}

/// A process's view of the supervisor's control channel.
pub struct ControlInbox {
    sub: Subscriber<Ipc, crate::messages::Control, ()>,
    run_id: u64,
    clock_offset_ns: i64,
    stopped: std::cell::Cell<bool>,
    started: std::cell::Cell<Option<u64>>,
    lost: std::cell::RefCell<Vec<(u32, u64)>>,
    /// The newest tick a Resend asked of each id (0: everyone), not yet taken.
    resend: std::cell::RefCell<Vec<(u32, u64)>>,
}

impl ControlInbox {
    /// Subscribes to the run's control channel (it keeps its last sample, so a process
    /// that subscribes late still sees Start).
    pub fn new(node: &Node<Ipc>, ctx: &RunContext) -> Result<ControlInbox, TransportError> {
        Ok(ControlInbox {
            sub: subscriber(node, ctx, names::CONTROL)?,
            run_id: ctx.run_id,
            clock_offset_ns: ctx.clock_offset_ns,
            stopped: std::cell::Cell::new(false),
            started: std::cell::Cell::new(None),
            lost: std::cell::RefCell::new(Vec::new()),
            resend: std::cell::RefCell::new(Vec::new()),
        })
    }

    fn drain(&self) {
        use crate::messages::ControlKind;
        while let Ok(Some(c)) = self.sub.receive() {
            if c.header.run_id != self.run_id || c.header.sender_id != crate::messages::SUPERVISOR_ID {
                continue;
            }
            match c.kind() {
                Some(ControlKind::Start) => {
                    self.started.set(Some(c.start_mono_ns.saturating_add_signed(self.clock_offset_ns)))
                }
                Some(ControlKind::Stop) => self.stopped.set(true),
                Some(ControlKind::AgentLost) => {
                    let entry = (c.agent_id, c.header.tick);
                    let mut lost = self.lost.borrow_mut();
                    if !lost.contains(&entry) {
                        lost.push(entry);
                    }
                }
                Some(ControlKind::Resend) => {
                    let mut asked = self.resend.borrow_mut();
                    match asked.iter_mut().find(|(id, _)| *id == c.agent_id) {
                        Some(slot) => slot.1 = slot.1.max(c.header.tick),
                        None => asked.push((c.agent_id, c.header.tick)),
                    }
                }
                None => {}
            }
        }
    }

    /// Lockstep across hosts: the tick a Resend asked of `id` (or of everyone) since the last
    /// call, the newest if several; taken, so each request is answered once.
    pub fn take_resend(&self, id: u32) -> Option<u64> {
        self.drain();
        let mut asked = self.resend.borrow_mut();
        let mut tick = None;
        asked.retain(|&(who, t)| {
            let mine = who == id || who == 0;
            if mine {
                tick = Some(tick.map_or(t, |x: u64| x.max(t)));
            }
            !mine
        });
        tick
    }

    /// Drains the channel; true once Stop has been seen.
    pub fn stopped(&self) -> bool {
        self.drain();
        self.stopped.get()
    }

    /// Degrade mode: the agents reported lost so far, with the first tick without each.
    pub fn lost_agents(&self) -> Vec<(u32, u64)> {
        self.drain();
        self.lost.borrow().clone()
    }

    /// Waits for Start: its `start_mono_ns`, or `None` on Stop or after `patience`.
    pub fn wait_start(&self, waiter: &Waiter, patience: Duration) -> Option<u64> {
        waiter
            .wait(patience, || {
                self.drain();
                if self.stopped.get() {
                    return Some(None);
                }
                self.started.get().map(Some)
            })
            .flatten()
    }
}

/// A replacement process (`--resume`) waits on `sub` for the supervisor's
/// [`crate::messages::Resume`] for `role` (and, for an agent, its id): `None` on Stop.
pub fn wait_resume(
    sub: &Subscriber<Ipc, crate::messages::Resume, ()>,
    ctx: &RunContext,
    waiter: &Waiter,
    control: &ControlInbox,
    role: crate::messages::ResumeRole,
    agent_id: Option<u32>,
) -> Result<Option<crate::messages::Resume>, TransportError> {
    let got = waiter.wait(RESUME_PATIENCE, || {
        if control.stopped() {
            return Some(None);
        }
        while let Ok(Some(r)) = sub.receive() {
            if r.header.run_id == ctx.run_id
                && r.header.sender_id == crate::messages::SUPERVISOR_ID
                && r.role == role as u32
                && agent_id.is_none_or(|id| r.agent_state.agent_id() == id)
            {
                return Some(Some(*r));
            }
        }
        None
    });
    got.ok_or_else(|| TransportError::timed_out(format!("{role:?}: no resume point from the supervisor")))
}

/// How long a replacement waits for its resume point.
pub const RESUME_PATIENCE: Duration = Duration::from_secs(30);

/// Removes the stale resources of every dead node of this run (the pattern of iceoryx2's
/// `health_monitoring` example); returns how many dead nodes were found.
pub fn clean_dead_nodes(ctx: &RunContext) -> usize {
    let mut dead = 0;
    let _ = Node::<Ipc>::list(ctx.config(), |state| {
        if let NodeState::Dead(view) = state {
            dead += 1;
            let _ = view.try_remove_stale_resources();
        }
        CallbackProgression::Continue
    });
    dead
}

/// Nodes of this run that are alive.
pub fn alive_nodes(ctx: &RunContext) -> usize {
    let mut alive = 0;
    let _ = Node::<Ipc>::list(ctx.config(), |state| {
        if let NodeState::Alive(_) = state {
            alive += 1;
        }
        CallbackProgression::Continue
    });
    alive
}

/// Sends a control process's timing `report` to the supervisor and stays until it has read
/// it: a sample whose publisher is gone cannot be received, so the process waits until the
/// supervisor has closed its subscriber (or 5 s).
pub fn send_report(
    node: &IpcNode,
    ctx: &RunContext,
    waiter: &Waiter,
    report_pub: &Pub<crate::messages::LatencyReport>,
    report: crate::messages::LatencyReport,
) -> Result<(), TransportError> {
    send(report_pub, report)?;
    Wakers::new(node, ctx, &["supervisor".to_string()])?.wake();
    waiter.wait(Duration::from_secs(5), || {
        let subscribers = connections::<crate::messages::LatencyReport>(node, ctx, names::REPORT);
        subscribers.map_or(Some(()), |(_, subs)| (subs == 0).then_some(()))
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sockets_under(dir: &StdPath) -> Vec<PathBuf> {
        use std::os::unix::fs::FileTypeExt;
        let mut out = Vec::new();
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let path = e.path();
            match e.file_type() {
                Ok(t) if t.is_dir() => out.extend(sockets_under(&path)),
                Ok(t) if t.is_socket() => out.push(path),
                _ => {}
            }
        }
        out
    }

    #[test]
    fn a_root_too_long_for_the_event_sockets_is_refused_by_name_and_the_bound_holds_for_a_real_listener() {
        let pid = std::process::id();
        let run_id = 0x5a00_0000_0000_0000 | u64::from(pid);
        let base = std::env::temp_dir().join(format!("lst{pid}"));
        let long = base.join("x".repeat(80));
        let err =
            RunContext::for_host(run_id, &long, Some(1)).err().expect("a root of 100+ bytes is refused");
        let text = err.to_string();
        assert!(text.contains("too long") && text.contains(&MAX_SOCKET_PATH.to_string()), "{text}");
        assert!(!long.exists(), "nothing is created for a refused root");

        let ctx = RunContext::for_host(run_id, &base, Some(1)).unwrap();
        let node = ctx.node("socket-bound").unwrap();
        let service =
            node.service_builder(&ctx.service_name("wake/test").unwrap()).event().open_or_create().unwrap();
        let listener = service.listener_builder().create().unwrap();
        let sockets = sockets_under(&base);
        let root = format!("{}/", base.join("h1").display());
        let bound = longest_socket_path(&root, &host_file_prefix(run_id, 1));
        drop((listener, service, node, ctx));
        let _ = std::fs::remove_dir_all(&base);
        // What iceoryx2 keeps of a node after it is dropped (its global management file),
        // removed as a run's cleanup removes it (`lasso_processes::launch`).
        for e in std::fs::read_dir("/dev/shm").into_iter().flatten().flatten() {
            if e.file_name().to_string_lossy().starts_with(&file_prefix(run_id)) {
                let _ = std::fs::remove_file(e.path());
            }
        }
        assert!(!sockets.is_empty(), "the listener made no socket under {}", base.display());
        for s in sockets {
            assert!(s.as_os_str().len() <= bound, "{} is longer than the bound {bound}", s.display());
            assert!(s.starts_with(&root), "{} outside the host's root", s.display());
        }
    }
}
