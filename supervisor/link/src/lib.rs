//! The link of one host (`lasso link`, one process per host): it joins the host's iceoryx2
//! domain to the other hosts' with iceoryx2's link tunnel over a zenoh session
//! (`iceoryx2-link`, `iceoryx2-link-tunnel`, `iceoryx2-integrations-zenoh-link-carrier`).
//!
//! - **What crosses.** Only the services of the host's allow list (`iceoryx2-link-backend`'s
//!   [`AllowList`]): those its own processes publish or read that a process on another host
//!   reads or publishes. The wake-up events never cross: each link wakes its own host's
//!   roles itself.
//! - **Zenoh.** Peer mode on the loopback endpoints the supervisor assigns (host 0 listens,
//!   the others connect to it), multicast scouting and gossip off, so a link meets only its
//!   run's links; the carrier's channels are reliable (TCP) and keep zenoh's default
//!   congestion control (Drop), with a 64-frame inbox per channel: **a sample can be lost**.
//!   The supervisor detects it (`lasso_processes::hosts`).
//! - **Waking.** Samples published locally are taken only at [`Link::propagate`], so the link
//!   listens to the wake-up events of every role that runs on another host (the run's
//!   processes notify them after publishing) and to the carrier's own wake (a frame arrived
//!   from a peer); it blocks in `ppoll` on all of them, propagates, and after a frame came in
//!   notifies its own host's roles. It runs [`Link::discover`] every 10 ms for its first 2 s
//!   (while the swarm connects), every 100 ms after.

pub mod faulty;

pub use faulty::Faults;
use faulty::Faulty;
use iceoryx2::port::listener::Listener;
use iceoryx2_integrations_zenoh_link_carrier::ZenohCarrier;
use iceoryx2_link::Link;
use iceoryx2_link_backend::AllowList;
use iceoryx2_link_tunnel::Tunnel;
use lasso_core::transport::{Ipc, RunContext, TransportError, Wakers, wake_listener};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What one host's link is told by the supervisor.
#[derive(Debug, Clone, Default)]
pub struct LinkPlan {
    /// The host's index (0: the supervisor's).
    pub host: u32,
    /// Zenoh endpoints this link listens on (`tcp/127.0.0.1:7447`).
    pub listen: Vec<String>,
    /// Zenoh endpoints this link connects to.
    pub connect: Vec<String>,
    /// The service paths (`agent/3/state`) it relays; the run's prefix is added.
    pub services: Vec<String>,
    /// Roles on this host, woken when frames arrive (`agent/3`, `fusion`, `supervisor`).
    pub local_roles: Vec<String>,
    /// Roles on other hosts this host's processes send to: the link listens to their
    /// wake-up events here.
    pub remote_roles: Vec<String>,
    /// Faults to inject (tests, radio emulation).
    pub faults: Faults,
}

/// Why a link could not run.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// iceoryx2 refused something.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The zenoh configuration or session.
    #[error("link of host {host}: zenoh: {detail}")]
    Zenoh {
        /// The host.
        host: u32,
        /// What zenoh or the carrier said.
        detail: String,
    },
}

/// What a link did, printed on its way out.
#[derive(Debug, Clone, Copy, Default)]
pub struct LinkStats {
    /// Loop iterations that propagated.
    pub cycles: u64,
    /// Iterations woken by a frame from a peer.
    pub remote_wakes: u64,
    /// Partitions: sessions closed on request (`cut`).
    pub partitions: u64,
    /// Frames dropped on purpose (`Faults`).
    pub dropped: u64,
    /// Frames held by the radio's delay (`Faults`).
    pub delayed: u64,
    /// Discovery or propagation cycles that failed (the link stays usable).
    pub errors: u64,
}

/// The zenoh configuration of a link: peer mode, the given endpoints, no scouting.
pub fn zenoh_config(plan: &LinkPlan) -> Result<zenoh::Config, LinkError> {
    let list = |v: &[String]| v.iter().map(|e| format!("\"{e}\"")).collect::<Vec<_>>().join(", ");
    let json = format!(
        r#"{{
            mode: "peer",
            listen: {{ endpoints: [{}] }},
            connect: {{ endpoints: [{}] }},
            scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
        }}"#,
        list(&plan.listen),
        list(&plan.connect)
    );
    zenoh::Config::from_json5(&json).map_err(|e| LinkError::Zenoh { host: plan.host, detail: e.to_string() })
}

/// Runs the link of `plan.host` in `ctx` (the host's context) until `stop` is set. While
/// `cut` is set the link is partitioned: it drops its tunnel, which closes its zenoh session
/// and removes its ports from the host's services, and opens a new one (a new session, a new
/// discovery) once `cut` is cleared.
pub fn run_link(
    ctx: &RunContext,
    plan: &LinkPlan,
    stop: &AtomicBool,
    cut: &AtomicBool,
) -> Result<LinkStats, LinkError> {
    let host = plan.host;
    // Listeners and wakers on a node of their own: the tunnel owns its node, and they
    // outlive a partition.
    let ports_node = ctx.node(&format!("link-{host}-wake"))?;
    let remote: Vec<Listener<Ipc>> =
        plan.remote_roles.iter().map(|r| wake_listener(&ports_node, ctx, r)).collect::<Result<_, _>>()?;
    let local = Wakers::new(&ports_node, ctx, &plan.local_roles)?;
    let names: Vec<String> = plan
        .services
        .iter()
        .map(|p| ctx.service_name(p).map(|n| n.as_str().to_string()))
        .collect::<Result<_, _>>()?;
    let mut stats = LinkStats::default();
    while !stop.load(Ordering::Relaxed) {
        if cut.load(Ordering::Relaxed) {
            stats.partitions += 1;
            while cut.load(Ordering::Relaxed) && !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(2));
            }
            continue;
        }
        session(ctx, plan, &names, &remote, &local, stop, cut, &mut stats)?;
    }
    stats.dropped = faulty::DROPPED.load(Ordering::Relaxed);
    stats.delayed = faulty::DELAYED.load(Ordering::Relaxed);
    Ok(stats)
}

/// One zenoh session of the link, until `stop` or `cut`.
#[allow(clippy::too_many_arguments)]
fn session(
    ctx: &RunContext,
    plan: &LinkPlan,
    names: &[String],
    remote: &[Listener<Ipc>],
    local: &Wakers,
    stop: &AtomicBool,
    cut: &AtomicBool,
    stats: &mut LinkStats,
) -> Result<(), LinkError> {
    let host = plan.host;
    let node = ctx.node(&format!("link-{host}"))?;
    let carrier = ZenohCarrier::create(zenoh_config(plan)?)
        .map_err(|e| LinkError::Zenoh { host, detail: format!("{e:?}") })?;
    let allow = AllowList::new(names);
    let mut link = Link::new(node, Tunnel::new(Faulty::new(carrier, plan.faults), ctx.config()))
        .with_filter(move |n| allow.admits(n.as_str()));
    let from_peer = link
        .listener()
        .map_err(|e| LinkError::Zenoh { host, detail: format!("the carrier's wake: {e:?}") })?;
    let fds: Vec<i32> = std::iter::once(fd_of(&from_peer)).chain(remote.iter().map(fd_of)).collect();
    let started = Instant::now();
    let mut last_discovery: Option<Instant> = None;
    while !stop.load(Ordering::Relaxed) && !cut.load(Ordering::Relaxed) {
        let every = if started.elapsed() < Duration::from_secs(2) { 10 } else { 100 };
        if last_discovery.is_none_or(|t| t.elapsed() >= Duration::from_millis(every)) {
            if link.discover().is_err() {
                stats.errors += 1;
            }
            last_discovery = Some(Instant::now());
        }
        // Drain the wakes before propagating: one that fires after is seen by the next poll.
        let mut peer = false;
        let _ = from_peer.try_wait(|_| peer = true);
        for l in remote {
            let _ = l.try_wait(|_| {});
        }
        faulty::reset_next_due();
        if link.propagate().is_err() {
            stats.errors += 1;
        }
        stats.cycles += 1;
        if peer {
            stats.remote_wakes += 1;
            local.wake();
        }
        let next_discovery = Duration::from_millis(every)
            .saturating_sub(last_discovery.map_or(Duration::ZERO, |t| t.elapsed()));
        // Held radio frames: poll again by the earliest due time.
        let wait = faulty::next_due().map_or(next_discovery, |d| d.min(next_discovery));
        block(&fds, wait.max(Duration::from_micros(100)));
    }
    Ok(())
}

/// Blocks in `ppoll` on `fds` (the carrier's wake and the remote roles' wake-ups) until
/// one fires or `timeout` passes.
fn block(fds: &[i32], timeout: Duration) {
    use nix::poll::{PollFd, PollFlags, ppoll};
    use std::os::fd::BorrowedFd;
    // SAFETY: the descriptors belong to listeners that outlive this call (the caller's);
    // they are only polled, never closed or read here.
    let mut fds: Vec<PollFd<'_>> =
        fds.iter().map(|&fd| PollFd::new(unsafe { BorrowedFd::borrow_raw(fd) }, PollFlags::POLLIN)).collect();
    let ts = nix::sys::time::TimeSpec::from_duration(timeout);
    // EINTR (SIGTERM) or an error only ends this block early: the caller re-checks.
    let _ = ppoll(&mut fds, Some(ts), None);
}

/// The descriptor of a listener, to poll.
fn fd_of<L: iceoryx2_bb_posix::file_descriptor::FileDescriptorBased>(l: &L) -> i32 {
    // SAFETY: the descriptor is only read as a number to poll while its listener lives.
    unsafe { l.file_descriptor().native_handle() }
}
