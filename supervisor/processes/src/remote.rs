//! Two computers (issue 13 item 3): `lasso run --listen tcp/0.0.0.0:7447 --remote-agent-ids
//! 3,4` on the first runs the supervisor, the target, fusion and the other agents on host 0;
//! `lasso host --connect tcp/ADDR:7447 --agent-ids 3,4` on the second runs agents 3 and 4 as
//! host 1. On one machine the supervisor checks every host's domain itself
//! ([`crate::hosts::handshake`]); another computer's domain it cannot see, so the remote
//! host checks its own and says so, over a handshake.
//!
//! - **The handshake services** have fixed, run-independent names, `lasso/handshake/offer`
//!   (supervisor → host) and `lasso/handshake/answer` (host → supervisor): the remote
//!   cannot know the run id, which every other service name holds, before it is told. Host
//!   0's link admits them besides the run's services; the remote first runs a link of its
//!   own that admits only them, in a domain of its own (a run directory and file prefix of
//!   a fresh id), so it can wait before any run exists. Its message ([`HostMsg`]) has a
//!   layout frozen apart from the protocol version: it is what two builds must still be
//!   able to exchange to say that they differ.
//! - **The offer**: the run id, the scenario as TOML, the mode (and the spin, hold and
//!   real-time spin), the agents the host runs, the build id ([`build_id`]: the version
//!   and a hash of the executable, since hashes are only comparable within one build, SPEC
//!   §12) and, in its header, the wire protocol version. The host refuses another build,
//!   another protocol, other agents than its `--agent-ids`, or a scenario it cannot load,
//!   with a named [`RemoteError`]; it sends the reason, and the supervisor fails with
//!   [`RemoteError::Refused`]. Otherwise it accepts.
//! - **The clock**: then [`PINGS`] NTP-style exchanges (t1 the supervisor's send, t2 the
//!   host's receipt, t3 its reply, t4 the supervisor's receipt; offset ((t2 − t1) + (t3 −
//!   t4)) / 2, round trip (t4 − t1) − (t3 − t2)); the exchange of the least round trip is
//!   kept (its offset's error is at most half its round trip). Reported as
//!   `hosts_clock_offset_us` and `hosts_clock_rtt_us`. Both sides spin while it lasts.
//! - **Go**: the supervisor sends the offset; the host starts its run link (exactly the
//!   allow list [`crate::hosts::Placement::link_args_at`] gives host 1) and its agents in
//!   the run's host-1 domain (`lasso-<run>-h1`, prefix `lasso<run>_h1_`), checks its ports
//!   as the one-machine handshake checks host 1's, and answers **Ready**. The supervisor,
//!   having checked host 0's, then plays host 0's side of the link probes and the host
//!   echoes each probe back (host 1's side); then Start.
//! - **While the run lasts** the supervisor sends a heartbeat (`Alive`, every
//!   [`HEARTBEAT`], from a thread of its own). **The end**: the remote agents exit on the
//!   Stop like every process; the supervisor sends `Bye` once it has their reports, and
//!   the host stops its run link (the agents wait for their reports' readers to go, which
//!   on their host is the link), reaps its agents, stops its handshake link, removes both
//!   domains' files and directories, and exits 0. If the supervisor goes silent for
//!   `--patience`, the host stops everything the same way and fails with
//!   [`RemoteError::SupervisorVanished`].
//! - **What is not done across computers**: a remote agent that dies is not restarted (the
//!   run stalls and ends `aborted`, "lost on a link"), kills and partitions of the remote
//!   host are refused ([`check_faults`]). Real time starts the remote agents at the
//!   supervisor's `start_mono_ns` shifted by the offset onto their clock
//!   (`--clock-offset-ns`); the stamps of what crosses (a command's, in an agent's hop)
//!   are still compared across the two clocks, off by the offset.
//! - **Bad input**: everything arriving over the run link passes every process's checks
//!   as on one machine; a handshake message is taken only with this protocol version, this
//!   run id and lengths in bounds, and the scenario it carries is loaded and checked like a
//!   file.

use crate::children::{LaunchError, LaunchOptions, Mode, io_err, spawn};
use crate::faults::{FaultPlan, Victim};
use crate::hosts::{Placement, probe, probe_back};
use crate::launch::{AgentOptions, agent_args, new_run_id, reap_within, remove_files};
use iceoryx2::port::subscriber::Subscriber;
use lasso_core::messages::{HostKind, HostMsg, PROTOCOL_VERSION, SUPERVISOR_ID};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{
    self, Delivery, Ipc, IpcNode, Pub, RunContext, Wakers, host_file_prefix, monotonic_ns, names,
    publisher_with, send, subscriber,
};
use std::path::{Path, PathBuf};
use std::process::Child;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Clock exchanges of the handshake; the one of least round trip is kept.
pub const PINGS: usize = 16;
/// The supervisor's heartbeat period.
pub const HEARTBEAT: Duration = Duration::from_millis(200);
/// The remote host's index.
const HOST: u32 = 1;

/// Why a run across computers could not go on (either side).
#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    /// The two computers run different builds.
    #[error(
        "another build: this host runs `{here}`, the supervisor `{there}` (hashes are only comparable within one build, SPEC §12)"
    )]
    OtherBuild {
        /// This side's build id.
        here: String,
        /// The other's.
        there: String,
    },
    /// The two computers speak different wire protocols.
    #[error("another wire protocol: this host speaks version {here}, the supervisor {there}")]
    OtherProtocol {
        /// This side's version.
        here: u32,
        /// The other's.
        there: u32,
    },
    /// The supervisor places other agents on this host than it was told to run.
    #[error("other agents: the supervisor places agents {there:?} on this host, --agent-ids says {here:?}")]
    OtherAgents {
        /// `--agent-ids`.
        here: Vec<u32>,
        /// The offer's.
        there: Vec<u32>,
    },
    /// An offer this host cannot use (its scenario, its lengths).
    #[error("a bad offer: {0}")]
    BadOffer(String),
    /// Supervisor: the remote host refused the run, saying why.
    #[error("the remote host refused the run: {0}")]
    Refused(String),
    /// Supervisor: the remote host did not answer.
    #[error("the remote host did not {what} within {patience:?}")]
    NoAnswer {
        /// What it did not do.
        what: String,
        /// How long the supervisor waited.
        patience: Duration,
    },
    /// Host: no offer came.
    #[error(
        "no offer from a supervisor within {0:?} (is `lasso run --listen … --remote-agent-ids …` running and reachable?)"
    )]
    NoOffer(Duration),
    /// Host: the supervisor went silent in the middle of the run.
    #[error("the supervisor vanished: no word from it for {0:?}; stopped the agents and the links")]
    SupervisorVanished(Duration),
    /// Host: one of its own processes failed.
    #[error("{0}")]
    Local(String),
    /// Host: Ctrl-C.
    #[error("interrupted")]
    Interrupted,
}

impl From<transport::TransportError> for RemoteError {
    fn from(e: transport::TransportError) -> Self {
        RemoteError::Local(e.to_string())
    }
}

impl From<LaunchError> for RemoteError {
    fn from(e: LaunchError) -> Self {
        RemoteError::Local(e.to_string())
    }
}

/// The build id: the version and a hash of the executable `exe` (FNV-1a over its 8-byte
/// words, then its tail: the binary with debug information is hundreds of MB).
pub fn build_id(exe: &Path) -> Result<String, LaunchError> {
    let bytes = std::fs::read(exe).map_err(io_err(format!("reading {}", exe.display())))?;
    const PRIME: u64 = 0x0100_0000_01B3;
    let words = bytes.chunks_exact(8);
    let tail = words.remainder();
    let mut hash = 0xCBF2_9CE4_8422_2325u64;
    for w in words {
        hash = (hash ^ u64::from_le_bytes(w.try_into().unwrap_or_default())).wrapping_mul(PRIME);
    }
    for &b in tail {
        hash = (hash ^ u64::from(b)).wrapping_mul(PRIME);
    }
    Ok(format!("lasso {} exe {hash:016x}", env!("CARGO_PKG_VERSION")))
}

/// The extra arguments of a link that relays the handshake of remote host `h`: host 0's
/// (`remote` false) listens to the host's wake-up, which the supervisor notifies after each
/// handshake message; the remote's handshake link (`remote` true) listens to the
/// supervisor's and wakes the host's.
pub fn handshake_link_args(h: u32, remote: bool) -> Vec<String> {
    let mut v: Vec<String> =
        [names::OFFER, names::ANSWER].iter().flat_map(|s| ["--service".to_string(), s.to_string()]).collect();
    let host = format!("host/{h}");
    if remote {
        v.extend(["--local-role".into(), host, "--remote-role".into(), "supervisor".into()]);
    } else {
        v.extend(["--remote-role".into(), host]);
    }
    v
}

/// Refuses the faults a run across computers cannot deliver: kills of the remote host's
/// agents or link, and its partitions (the supervisor has no process of it to signal).
pub fn check_faults(plan: &FaultPlan, place: &Placement) -> Result<(), crate::hosts::HostsError> {
    let bad = |what: String| Err(crate::hosts::HostsError::Options(what));
    for k in &plan.kills {
        match k.victim {
            Victim::Agent(i) if place.agents.get(i as usize - 1) == Some(&HOST) => {
                return bad(format!("--kill agent:{i}: agent {i} runs on the remote host"));
            }
            Victim::Link(HOST) => return bad("--kill link:1: host 1 is the remote host".into()),
            _ => {}
        }
    }
    if plan.partitions.iter().any(|p| p.host == HOST) {
        return bad("--partition 1@…: host 1 is the remote host (set its network down instead)".into());
    }
    Ok(())
}

/// The remote host's clock offset, as the handshake estimated it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockOffset {
    /// The host's CLOCK_MONOTONIC minus the supervisor's, µs.
    pub offset_us: f64,
    /// The round trip of the exchange it comes from, µs (the offset's error is at most half).
    pub rtt_us: f64,
}

/// A handshake message of this run and this protocol (what is not is not taken).
fn take(sub: &Subscriber<Ipc, HostMsg, ()>, run_id: u64) -> Option<HostMsg> {
    while let Ok(Some(s)) = sub.receive() {
        let m = *s;
        if m.header.protocol_version == PROTOCOL_VERSION && m.header.run_id == run_id && m.kind().is_some() {
            return Some(m);
        }
    }
    None
}

/// The supervisor's side of the handshake with the remote host.
pub struct Session {
    /// The clock offset estimated.
    pub clock: ClockOffset,
    run_id: u64,
    /// The node of the handshake's ports (kept while they live).
    _node: IpcNode,
    offer: Pub<HostMsg>,
    answers: Subscriber<Ipc, HostMsg, ()>,
    wake: Wakers,
    go: HostMsg,
    beating: Arc<AtomicBool>,
    heartbeat: Option<std::thread::JoinHandle<()>>,
}

impl Session {
    /// Offers the run to the remote host until it accepts or refuses (or the patience ends),
    /// then estimates its clock offset and starts the heartbeat; `text` is the scenario.
    pub fn offer(
        scenario: &Scenario,
        opts: &LaunchOptions,
        place: &Placement,
        ctx: &RunContext,
        text: &str,
        links: &mut [Child],
    ) -> Result<Session, LaunchError> {
        let run_id = ctx.run_id;
        let node = ctx.node("supervisor-handshake")?;
        let offer = publisher_with::<HostMsg>(&node, ctx, names::OFFER, Delivery::NeverBlock)?;
        let answers = subscriber::<HostMsg>(&node, ctx, names::ANSWER)?;
        let wake = Wakers::new(&node, ctx, &[format!("host/{HOST}")])?;
        let mut m = HostMsg::new(HostKind::Offer, SUPERVISOR_ID, run_id, 0, monotonic_ns());
        m.host = HOST;
        m.set_text(text).ok_or_else(|| {
            RemoteError::BadOffer(format!(
                "the scenario's TOML has {} bytes, more than an offer holds",
                text.len()
            ))
        })?;
        m.set_build(&build_id(&opts.exe)?);
        let ids: Vec<u32> =
            (1..=scenario.n_agents() as u32).filter(|&i| place.agents[i as usize - 1] == HOST).collect();
        m.agent_ids[..ids.len()].copy_from_slice(&ids);
        m.n_ids = ids.len() as u32;
        m.spin_us = opts.spin.as_micros() as u64;
        if let Mode::RealTime { hold_ms, spin_us } = opts.mode {
            (m.realtime, m.hold_ms, m.rt_spin_us) = (1, hold_ms, spin_us);
        }
        let start = Instant::now();
        let mut sent: Option<Instant> = None;
        loop {
            if sent.is_none_or(|t| t.elapsed() >= Duration::from_millis(100)) {
                send(&offer, m)?;
                wake.wake();
                sent = Some(Instant::now());
            }
            match take(&answers, run_id) {
                Some(a) if a.kind() == Some(HostKind::Accept) => break,
                Some(a) if a.kind() == Some(HostKind::Refuse) => {
                    return Err(RemoteError::Refused(a.text().unwrap_or("(unreadable)").to_string()).into());
                }
                _ => {}
            }
            if let Some(Ok(Some(status))) = links.first_mut().map(Child::try_wait) {
                return Err(LaunchError::Handshake(start.elapsed(), format!("link:0 exited ({status})")));
            }
            if crate::children::interrupted() || start.elapsed() > opts.patience {
                let what = "accept the offer (is `lasso host --connect … --agent-ids …` running?)".into();
                return Err(RemoteError::NoAnswer { what, patience: opts.patience }.into());
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let clock = ping(&offer, &answers, &wake, run_id, opts.patience)?;
        let beating = Arc::new(AtomicBool::new(true));
        let heartbeat = {
            let (beating, dir) = (beating.clone(), ctx.run_dir.clone());
            std::thread::spawn(move || heartbeat(run_id, &dir, &beating))
        };
        let mut go = HostMsg::new(HostKind::Go, SUPERVISOR_ID, run_id, 0, monotonic_ns());
        go.clock_offset_ns = (clock.offset_us * 1e3).round() as i64;
        Ok(Session {
            clock,
            run_id,
            _node: node,
            offer,
            answers,
            wake,
            go,
            beating,
            heartbeat: Some(heartbeat),
        })
    }

    /// Sends Go (again every 200 ms) until the host is ready, then plays host 0's side of
    /// the link probes with it (`ctx`, `node`: host 0's), until the probe came back.
    pub fn wait_ready(
        &mut self,
        ctx: &RunContext,
        node: &IpcNode,
        patience: Duration,
    ) -> Result<(), LaunchError> {
        let start = Instant::now();
        let mut sent: Option<Instant> = None;
        let no = |what: &str| RemoteError::NoAnswer { what: what.into(), patience };
        loop {
            if sent.is_none_or(|t| t.elapsed() >= Duration::from_millis(200)) {
                send(&self.offer, self.go)?;
                self.wake.wake();
                sent = Some(Instant::now());
            }
            match take(&self.answers, self.run_id).and_then(|a| a.kind()) {
                Some(HostKind::Ready) => break,
                Some(HostKind::Refuse) => return Err(RemoteError::Refused("after the offer".into()).into()),
                _ => {}
            }
            if crate::children::interrupted() || start.elapsed() > patience {
                return Err(no("connect its agents and say ready").into());
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let out = publisher_with::<u64>(node, ctx, &probe(HOST), Delivery::NeverBlock)?;
        let back = subscriber::<u64>(node, ctx, &probe_back(HOST))?;
        let start = Instant::now();
        loop {
            send(&out, 1)?;
            self.wake.wake();
            if matches!(back.receive(), Ok(Some(_))) {
                return Ok(());
            }
            if crate::children::interrupted() || start.elapsed() > patience {
                return Err(LaunchError::Handshake(
                    patience,
                    format!("no probe crossed the link to host {HOST}"),
                ));
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The run is over: stops the heartbeat and says goodbye (three times, 20 ms apart).
    pub fn bye(mut self) {
        self.beating.store(false, Ordering::SeqCst);
        if let Some(h) = self.heartbeat.take() {
            let _ = h.join();
        }
        for _ in 0..3 {
            let _ =
                send(&self.offer, HostMsg::new(HostKind::Bye, SUPERVISOR_ID, self.run_id, 0, monotonic_ns()));
            self.wake.wake();
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        self.beating.store(false, Ordering::SeqCst);
        if let Some(h) = self.heartbeat.take() {
            let _ = h.join();
        }
    }
}

/// The clock exchanges (see the module documentation); both sides spin meanwhile.
fn ping(
    offer: &Pub<HostMsg>,
    answers: &Subscriber<Ipc, HostMsg, ()>,
    wake: &Wakers,
    run_id: u64,
    patience: Duration,
) -> Result<ClockOffset, LaunchError> {
    let mut best: Option<ClockOffset> = None;
    let start = Instant::now();
    let mut seq = 0u64;
    let mut done = 0;
    while done < PINGS {
        seq += 1;
        let mut m = HostMsg::new(HostKind::Ping, SUPERVISOR_ID, run_id, seq, monotonic_ns());
        let t1 = monotonic_ns();
        m.t_ns[0] = t1;
        send(offer, m)?;
        wake.wake();
        let asked = Instant::now();
        while asked.elapsed() < Duration::from_millis(500) {
            let Some(a) = take(answers, run_id) else {
                std::thread::yield_now();
                continue;
            };
            if a.kind() != Some(HostKind::Pong) || a.header.tick != seq || a.t_ns[0] != t1 {
                continue;
            }
            let t4 = monotonic_ns();
            let [_, t2, t3] = a.t_ns.map(|t| t as i128);
            let (t1, t4) = (t1 as i128, t4 as i128);
            let rtt = (t4 - t1) - (t3 - t2);
            let offset = ((t2 - t1) + (t3 - t4)) as f64 / 2.0;
            if rtt >= 0 && best.is_none_or(|b| (rtt as f64) / 1e3 < b.rtt_us) {
                best = Some(ClockOffset { offset_us: offset / 1e3, rtt_us: rtt as f64 / 1e3 });
            }
            done += 1;
            break;
        }
        if start.elapsed() > patience {
            break;
        }
    }
    best.ok_or_else(|| RemoteError::NoAnswer { what: "answer a clock ping".into(), patience }.into())
}

/// The heartbeat thread: `Alive` every [`HEARTBEAT`] on a node of its own in host 0's
/// domain, until `beating` is cleared.
fn heartbeat(run_id: u64, dir: &Path, beating: &AtomicBool) {
    let Ok(ctx) = RunContext::for_host(run_id, dir, Some(0)) else { return };
    let Ok(node) = ctx.node("supervisor-heartbeat") else { return };
    let Ok(p) = publisher_with::<HostMsg>(&node, &ctx, names::OFFER, Delivery::NeverBlock) else { return };
    let Ok(wake) = Wakers::new(&node, &ctx, &[format!("host/{HOST}")]) else { return };
    while beating.load(Ordering::SeqCst) {
        let _ = send(&p, HostMsg::new(HostKind::Alive, SUPERVISOR_ID, run_id, 0, monotonic_ns()));
        wake.wake();
        let until = Instant::now() + HEARTBEAT;
        while beating.load(Ordering::SeqCst) && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// What `lasso host` is told.
#[derive(Debug, Clone)]
pub struct HostOptions {
    /// Host 0's zenoh endpoint (`tcp/192.168.1.2:7447`).
    pub connect: String,
    /// The agents this host runs.
    pub agent_ids: Vec<u32>,
    /// How long to wait for an offer, and how long the supervisor may be silent.
    pub patience: Duration,
    /// The `lasso` binary (its links and agents).
    pub exe: PathBuf,
    /// Tests: claim this build id instead of the executable's.
    pub build: Option<String>,
}

/// What a remote host's run was.
#[derive(Debug, Clone)]
pub struct HostReport {
    /// The run id.
    pub run_id: u64,
    /// The clock offset the supervisor estimated, ns.
    pub clock_offset_ns: i64,
    /// The agents' exit statuses were all success.
    pub agents_ok: bool,
}

/// What a host has started: its links (handshake first) and agents (index = child index of
/// the run: agent i at i − 1), and the domains to remove.
struct Started {
    links: Vec<Child>,
    agents: Vec<Option<Child>>,
    domains: Vec<(String, PathBuf)>,
}

impl Started {
    /// Stops the run link (SIGTERM), reaps the agents (5 s, then SIGKILL), stops the
    /// handshake link, and removes every domain's files and directory. Whether every agent
    /// exited by itself with success.
    fn stop(&mut self) -> bool {
        let term = |c: &Child| {
            let _ = nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(c.id() as i32),
                nix::sys::signal::Signal::SIGTERM,
            );
        };
        if let Some(run_link) = self.links.get(1) {
            term(run_link);
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut ok = true;
        for c in self.agents.iter_mut().flatten() {
            loop {
                match c.try_wait() {
                    Ok(Some(s)) => {
                        ok &= s.success();
                        break;
                    }
                    Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(2)),
                    _ => {
                        ok = false;
                        let _ = c.kill();
                        let _ = c.wait();
                        break;
                    }
                }
            }
        }
        if let Some(hs) = self.links.first() {
            term(hs);
        }
        let mut links: Vec<&mut Child> = self.links.iter_mut().collect();
        reap_within(&mut links, Instant::now() + Duration::from_secs(5), "link", "SIGTERM");
        self.links.clear();
        for (prefix, dir) in self.domains.drain(..) {
            remove_files(&prefix, &dir);
        }
        ok
    }
}

impl Drop for Started {
    fn drop(&mut self) {
        if !self.links.is_empty() || !self.domains.is_empty() {
            self.stop();
        }
    }
}

/// `lasso host`: serves one run as host 1 (see the module documentation); removes
/// everything it created whatever happens.
pub fn serve(o: &HostOptions) -> Result<HostReport, RemoteError> {
    let local_id = new_run_id();
    let hs_dir = crate::launch::run_dir(local_id);
    std::fs::create_dir_all(&hs_dir).map_err(io_err(format!("creating {}", hs_dir.display())))?;
    let mut started = Started {
        links: Vec::new(),
        agents: Vec::new(),
        domains: vec![(transport::file_prefix(local_id), hs_dir.clone())],
    };
    std::fs::write(hs_dir.join("supervisor.pid"), std::process::id().to_string())
        .map_err(io_err("writing supervisor.pid"))?;
    let result = serve_in(o, local_id, &hs_dir, &mut started);
    let ok = started.stop();
    result.map(|r| HostReport { agents_ok: ok, ..r })
}

fn serve_in(
    o: &HostOptions,
    local_id: u64,
    hs_dir: &Path,
    started: &mut Started,
) -> Result<HostReport, RemoteError> {
    let build = match &o.build {
        Some(b) => b.clone(),
        None => build_id(&o.exe)?,
    };
    let hs = RunContext::for_host(local_id, hs_dir, Some(HOST))?;
    let mut a = vec!["link".to_string(), "--run-dir".into(), hs_dir.display().to_string()];
    a.extend(["--run-id".into(), format!("{local_id:016x}"), "--host".into(), HOST.to_string()]);
    a.extend(["--connect".into(), o.connect.clone()]);
    a.extend(handshake_link_args(HOST, true));
    started.links.push(spawn(&o.exe, &a)?);
    let node = hs.node("host")?;
    let offers = subscriber::<HostMsg>(&node, &hs, names::OFFER)?;
    let answer = publisher_with::<HostMsg>(&node, &hs, names::ANSWER, Delivery::NeverBlock)?;
    let wake = Wakers::new(&node, &hs, &["supervisor".to_string()])?;
    let reply = |m: HostMsg| -> Result<(), RemoteError> {
        send(&answer, m)?;
        wake.wake();
        Ok(())
    };
    // The offer: any run id; this protocol only.
    let start = Instant::now();
    let offer = loop {
        let mut got = None;
        while let Ok(Some(s)) = offers.receive() {
            if s.kind() == Some(HostKind::Offer) {
                got = Some(*s);
            }
        }
        if let Some(m) = got {
            break m;
        }
        if let Some(Ok(Some(status))) = started.links.first_mut().map(Child::try_wait) {
            return Err(RemoteError::Local(format!("the handshake link exited ({status})")));
        }
        if start.elapsed() > o.patience {
            return Err(RemoteError::NoOffer(o.patience));
        }
        if crate::children::interrupted() {
            return Err(RemoteError::Interrupted);
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    let run_id = offer.header.run_id;
    eprintln!("host {HOST}: run {run_id:016x} offered");
    let dir = std::env::temp_dir().join(format!("lasso-{run_id:016x}-h{HOST}"));
    started.domains.push((host_file_prefix(run_id, HOST), dir.clone()));
    let checked = check_offer(&offer, &build, &o.agent_ids, &dir);
    let scenario = match checked {
        Ok(s) => s,
        Err(e) => {
            let mut m = HostMsg::new(HostKind::Refuse, HOST, run_id, 0, monotonic_ns());
            let _ = m.set_text(&e.to_string());
            m.set_build(&build);
            for _ in 0..10 {
                reply(m)?;
                std::thread::sleep(Duration::from_millis(100));
            }
            return Err(e);
        }
    };
    let mut accept = HostMsg::new(HostKind::Accept, HOST, run_id, 0, monotonic_ns());
    accept.set_build(&build);
    reply(accept)?;
    // The clock, until Go; spinning, so t2 and t3 are read as the samples come and go.
    let mut last_word = Instant::now();
    let go = loop {
        match take(&offers, run_id) {
            Some(m) if m.kind() == Some(HostKind::Ping) => {
                let t2 = monotonic_ns();
                let mut p = HostMsg::new(HostKind::Pong, HOST, run_id, m.header.tick, 0);
                p.t_ns = [m.t_ns[0], t2, 0];
                p.t_ns[2] = monotonic_ns();
                p.header.stamp_ns = p.t_ns[2];
                reply(p)?;
                last_word = Instant::now();
            }
            Some(m) if m.kind() == Some(HostKind::Offer) => {
                reply(accept)?;
                last_word = Instant::now();
            }
            Some(m) if m.kind() == Some(HostKind::Go) => break m,
            Some(_) => last_word = Instant::now(),
            None => std::thread::yield_now(),
        }
        if last_word.elapsed() > o.patience {
            return Err(RemoteError::SupervisorVanished(o.patience));
        }
        if crate::children::interrupted() {
            return Err(RemoteError::Interrupted);
        }
    };
    // The run: its link and agents in host 1's domain.
    let n = scenario.n_agents();
    let lidar = scenario.sensing.mode == SensingMode::Lidar;
    let realtime = go_mode(&offer) != Mode::Lockstep;
    let place =
        Placement::remote(n, &o.agent_ids, &o.connect).map_err(|e| RemoteError::BadOffer(e.to_string()))?;
    let ctx = RunContext::for_host(run_id, &dir, Some(HOST))?;
    let mut a = vec!["link".to_string(), "--run-dir".into(), dir.display().to_string()];
    a.extend(["--run-id".into(), format!("{run_id:016x}")]);
    a.extend(place.link_args_at(HOST, lidar, realtime, &o.connect));
    started.links.push(spawn(&o.exe, &a)?);
    let agent_opts = AgentOptions {
        spin: Duration::from_micros(offer.spin_us),
        mode: go_mode(&offer),
        sched: Default::default(),
    };
    started.agents = (0..n + 2).map(|_| None).collect();
    for &id in &o.agent_ids {
        started.agents[id as usize - 1] =
            Some(spawn(&o.exe, &agent_args(&dir, run_id, &agent_opts, id, Some(HOST)))?);
    }
    let node1 = ctx.node("host-check")?;
    let hosts = [(ctx, node1)];
    crate::hosts::handshake(&scenario, &place, &hosts, &mut started.agents, &mut [], o.patience, realtime)?;
    let (ctx, node1) = &hosts[0];
    let probes = subscriber::<u64>(node1, ctx, &probe(HOST))?;
    let back = publisher_with::<u64>(node1, ctx, &probe_back(HOST), Delivery::NeverBlock)?;
    let control = subscriber::<lasso_core::messages::Control>(node1, ctx, names::CONTROL)?;
    let wake_sup = Wakers::new(node1, ctx, &["supervisor".to_string()])?;
    let ready = HostMsg::new(HostKind::Ready, HOST, run_id, 0, monotonic_ns());
    reply(ready)?;
    let mut last_word = Instant::now();
    let mut stop_seen: Option<Instant> = None;
    loop {
        let mut bye = false;
        while let Some(m) = take(&offers, run_id) {
            last_word = Instant::now();
            match m.kind() {
                Some(HostKind::Bye) => bye = true,
                Some(HostKind::Go) => reply(ready)?,
                _ => {}
            }
        }
        while let Ok(Some(_)) = probes.receive() {
            send(&back, 1)?;
            wake_sup.wake();
        }
        while let Ok(Some(c)) = control.receive() {
            if c.header.run_id == run_id && c.kind() == Some(lasso_core::messages::ControlKind::Stop) {
                stop_seen.get_or_insert_with(Instant::now);
            }
        }
        if bye || stop_seen.is_some_and(|t| t.elapsed() > Duration::from_secs(2)) {
            break;
        }
        let all_exited = started.agents.iter_mut().flatten().all(|c| matches!(c.try_wait(), Ok(Some(_))));
        if all_exited {
            break;
        }
        if let Some(Ok(Some(status))) = started.links.get_mut(1).map(Child::try_wait) {
            return Err(RemoteError::Local(format!("the run's link exited ({status})")));
        }
        if last_word.elapsed() > o.patience {
            return Err(RemoteError::SupervisorVanished(o.patience));
        }
        if crate::children::interrupted() {
            return Err(RemoteError::Interrupted);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(HostReport { run_id, clock_offset_ns: go.clock_offset_ns, agents_ok: true })
}

fn go_mode(offer: &HostMsg) -> Mode {
    if offer.realtime == 1 {
        Mode::RealTime { hold_ms: offer.hold_ms, spin_us: offer.rt_spin_us }
    } else {
        Mode::Lockstep
    }
}

/// The offer's checks (see the module documentation); writes and loads its scenario in
/// `dir`, the run's host-1 directory.
fn check_offer(m: &HostMsg, build: &str, ids: &[u32], dir: &Path) -> Result<Scenario, RemoteError> {
    if m.header.protocol_version != PROTOCOL_VERSION {
        return Err(RemoteError::OtherProtocol { here: PROTOCOL_VERSION, there: m.header.protocol_version });
    }
    let there = m.build().ok_or_else(|| RemoteError::BadOffer("an unreadable build id".into()))?;
    if there != build {
        return Err(RemoteError::OtherBuild { here: build.to_string(), there: there.to_string() });
    }
    let offered = m.agent_ids().ok_or_else(|| RemoteError::BadOffer("too many agent ids".into()))?;
    let (mut a, mut b) = (offered.to_vec(), ids.to_vec());
    a.sort_unstable();
    b.sort_unstable();
    if a != b || m.host != HOST {
        return Err(RemoteError::OtherAgents { here: ids.to_vec(), there: offered.to_vec() });
    }
    if m.realtime > 1 {
        return Err(RemoteError::BadOffer(format!("mode {}", m.realtime)));
    }
    let text = m.text().ok_or_else(|| RemoteError::BadOffer("an unreadable scenario".into()))?;
    std::fs::create_dir_all(dir).map_err(io_err(format!("creating {}", dir.display())))?;
    std::fs::write(dir.join("supervisor.pid"), std::process::id().to_string())
        .map_err(io_err("writing supervisor.pid"))?;
    let path = dir.join("scenario.toml");
    std::fs::write(&path, text).map_err(io_err(format!("writing {}", path.display())))?;
    let s =
        Scenario::load(Some(&path), &[]).map_err(|e| RemoteError::BadOffer(format!("its scenario: {e}")))?;
    s.check_process_limit().map_err(|e| RemoteError::BadOffer(format!("its scenario: {e}")))?;
    if ids.iter().any(|&i| i == 0 || i as usize > s.n_agents()) {
        return Err(RemoteError::BadOffer(format!(
            "agents {ids:?} are not all among the scenario's 1..={}",
            s.n_agents()
        )));
    }
    Ok(s)
}

/// The host's remaining run directory, if a crashed host left it (`lasso clean`).
pub fn is_host_dir(name: &str) -> Option<(u64, u32)> {
    let rest = name.strip_prefix("lasso-")?;
    let (hex, h) = rest.split_once("-h")?;
    Some((u64::from_str_radix(hex, 16).ok()?, h.parse().ok()?))
}

/// Removes a crashed host's run files (its domain only: the supervisor's may be alive).
pub fn remove_host_files(run_id: u64, host: u32, dir: &Path) {
    remove_files(&host_file_prefix(run_id, host), dir);
}
