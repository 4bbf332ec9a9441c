//! Hosts (issue 13): a run spread over several iceoryx2 domains on this machine, each with
//! its own config prefix and root ([`RunContext::for_host`]) and one link process
//! (`lasso link`, crate `lasso-link`) that relays the services crossing to other hosts over
//! zenoh. The supervisor is always on host 0.
//!
//! - **Placement** ([`Placement::parse`]): `one` (the default: one host, no link, today's
//!   run), `per-agent` (fusion, target and supervisor on host 0, agent i on host i), or
//!   groups `"fusion,target | agent:1,agent:2 | agent:3,agent:4"` (host 0 is the first).
//! - **What crosses** ([`Placement::services`]): every service with a participant on two
//!   hosts; each host's link admits only the services its own processes publish or read
//!   (agent i's state, scan and command, the control, the reports, and in lidar mode the
//!   truth its lidar reads; host 0 everything its agents' hosts share with it).
//! - **Loss, and its recovery in lockstep.** The carrier can drop a frame (64-frame inbox,
//!   zenoh's Drop congestion control), a link publishes with `DiscardData`, and a killed
//!   link loses what it had taken. Lockstep recovers end to end, by the sender:
//!   - *Detection* is the supervisor's, because it subscribes to every channel and knows
//!     what each tick needs (its books): when nothing a tick needs has come for
//!     [`RESEND_AFTER`], something may have been lost on a link, whatever it was.
//!   - *The ask*: a `Resend` control (one per agent, the target and fusion), again every
//!     `RESEND_AFTER` while the stall lasts. Control crosses every link and keeps its last
//!     sample (history 1), so a restarted link delivers the newest ask too.
//!   - *The answer*: each process publishes its newest output again — an agent its state
//!     (and, on a scan tick, the scan, recomputed: the noise is keyed, so the bits are
//!     the same), the target its truth, fusion its last tick's commands, estimate and
//!     tick-done — **through its own publisher**, so a re-sent sample never overtakes a
//!     newer one on any path (iceoryx2 and each zenoh channel keep one publisher's order;
//!     a first design in which the supervisor re-published fusion's commands from its
//!     books let a link take a newer command first, and the agents counted the old one
//!     stale).
//!   - *Duplicates*: every reader drops an exact duplicate of the newest it holds, as it
//!     already did for a replacement's re-send (agents: of the last command applied;
//!     fusion: of the state, scan and truth it has; the supervisor keeps the first of a
//!     tick; the target takes the newest tick-done), so a resend of what was not lost
//!     changes nothing, and no count of rejected messages moves.
//!   - *Why not a sequence per channel*, with gaps detected by the receiver: in lockstep
//!     every channel carries exactly one sample per tick, so the tick in the header *is*
//!     the sequence, and a receiver waiting for tick k already knows its gap; what it
//!     lacks is a way to tell the sender, which would need a return channel per service
//!     across the links. The supervisor's wait sees every gap at once, and the control
//!     channel already reaches everyone. *Why not re-send from the supervisor's books*: it
//!     lacks what a link lost before host 0 (an agent's state), and its copies travel
//!     another path (above).
//!   - *Giving up*: a sample still missing after [`LINK_PATIENCE`] of asking ends the run
//!     `aborted` with the reason "lost on a link: …", naming what it waits for.
//!   - *Tested* with links that drop every 29th frame they send of the tick data
//!     (`tests/hosts.rs`, `--link-drop-every`), with and without lidar: the hash equals
//!     `sim`'s and no message is counted rejected.
//!   - Only the Start is re-sent unasked (every 20 ms until the world of tick 0 is
//!     complete; see `supervise::referee_run`), after the probes of [`probe_links`].
//!     Everything that arrives over a link is a sample like any other and passes every
//!     process's bad-input checks.
//! - **A killed link** (`--kill link:H@T`, or one that dies): the supervisor reaps it
//!   (reported `detected_by: "link"`, process `link:H`), removes its dead nodes from its
//!   host's domain (a lossless publisher there must not wait on its subscriber), and
//!   restarts it with the same arguments under every policy but `abort`; the swarm waits
//!   and the resends fill in what the dead link took. The hash is unchanged.
//! - **Partitions** (`--partition H@T1-T2`, real time): the supervisor sends host H's link
//!   SIGUSR1 at T1 — it drops its tunnel, which closes its zenoh session — and SIGUSR2 at T2
//!   — it opens a new session and discovers again. The cut-off agents hold their last
//!   command for `--hold-ms`, then fly straight; fusion coasts them (its own 3-tick test);
//!   they rejoin when their states arrive again. The fault (`link:H`, cause `partition`,
//!   `detected_by: "link"`) is detected when the supervisor's books show the host's agents
//!   [`STALE_TICKS`] behind, and recovered at the first judged tick after T2.
//! - **Real time across hosts** is today's real time with the link's hop in every latency
//!   (a state to host 0, its command back); publishers never block, so a lost sample is a
//!   sample the next period replaces.
//! - **Two computers** (`run --listen EP --remote-agent-ids …` and `lasso host`, module
//!   [`crate::remote`]): host 1 is another computer's, whose domain the supervisor cannot
//!   open, so [`handshake`] checks only the hosts this computer runs ([`Placement::local_hosts`])
//!   and the remote host checks its own with the same function and says it is ready. The
//!   remote cannot know the run id before it is told, and every run service's name holds
//!   it: so the handshake goes over two services of fixed names (`lasso/handshake/offer`,
//!   `…/answer`), which host 0's link admits besides the run's and the remote relays with
//!   a first link of its own; it carries the scenario, the mode, the build id and the
//!   protocol version (a host of another build refuses by name), and the clock's
//!   NTP-style exchanges. Why not the zenoh session itself for the handshake: that would be
//!   a socket protocol of lasso's own beside iceoryx2's, and the link already carries
//!   iceoryx2 samples with their types checked. Why not one link on the remote: its allow
//!   list and domain are the run's, known only after the offer.

use crate::children::{LaunchError, process_name};
use lasso_core::messages::{
    AgentState, Command, Control, Estimate, FusionCheckpoint, LatencyReport, LidarScan, TargetTruth, TickDone,
};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{IpcNode, RunContext, connections, event_listeners, names};
use std::process::Child;
use std::time::{Duration, Instant};

/// How long the supervisor waits for the next thing a tick needs in a run over hosts
/// before it calls the sample lost on a link (lockstep ticks take tens of µs; a link's
/// discovery runs every 100 ms).
pub const LINK_PATIENCE: Duration = Duration::from_secs(3);

/// Lockstep across hosts: after this long without what a tick needs, the supervisor asks
/// again for what a link may have lost (see the module documentation), and again every
/// `RESEND_AFTER` until it comes. A lockstep tick across hosts takes about 1 ms (its p99
/// tens of ms on the loaded machine); a resend of what was not lost costs a few samples.
pub const RESEND_AFTER: Duration = Duration::from_millis(50);

/// Real time: an agent whose newest state the supervisor holds is this many ticks behind
/// the newest tick is silent (a partition's detection; fusion's own test for a down agent).
pub const STALE_TICKS: u64 = 3;

/// Real time across computers: the remote host's agents silent this long (their newest
/// state this far behind the newest tick) is an outage of the network between the two
/// (`faults` entry `link:1`, cause `outage`). Longer than [`STALE_TICKS`]: on this loaded
/// machine 3-tick silences of 40–65 ms came and went in a run with no outage at all.
pub const OUTAGE_AFTER: Duration = Duration::from_millis(250);

/// A process of the swarm, as `--hosts` names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Proc {
    /// Agent i (1-based).
    Agent(u32),
    /// The target.
    Target,
    /// Fusion.
    Fusion,
    /// The supervisor (always on host 0).
    Supervisor,
}

impl Proc {
    /// Its wake-up role: `agent/3`, `target`, `fusion`, `supervisor`.
    pub fn role(self) -> String {
        match self {
            Proc::Agent(i) => format!("agent/{i}"),
            Proc::Target => "target".into(),
            Proc::Fusion => "fusion".into(),
            Proc::Supervisor => "supervisor".into(),
        }
    }
}

/// A malformed or impossible `--hosts`.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum HostsError {
    /// A name that is not `fusion`, `target` or `agent:I`.
    #[error("--hosts: unknown process `{0}` (fusion, target, agent:I)")]
    Unknown(String),
    /// An agent id outside 1..=n.
    #[error("--hosts: agent {0} is not one of the scenario's agents 1..={1}")]
    AgentOutOfRange(u32, usize),
    /// A process named twice.
    #[error("--hosts: `{0}` is placed twice")]
    Twice(String),
    /// A process not placed.
    #[error("--hosts: `{0}` is not placed on any host")]
    Missing(String),
    /// An empty group.
    #[error("--hosts: host {0} has no process")]
    Empty(usize),
    /// A remote agent id outside 1..=n.
    #[error("--remote-agent-ids: agent {0} is not one of the scenario's agents 1..={1}")]
    RemoteOutOfRange(u32, usize),
    /// `--remote-agent-ids` without an id.
    #[error("--remote-agent-ids: no agent id")]
    NoRemoteAgents,
    /// Options that do not go together.
    #[error("{0}")]
    Options(String),
}

/// Which host every process runs on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Placement {
    /// Host of agent i at index i − 1.
    pub agents: Vec<u32>,
    /// Host of the target.
    pub target: u32,
    /// Host of fusion.
    pub fusion: u32,
    /// Number of hosts.
    pub hosts: u32,
    /// Across computers (`run --listen EP --remote-agent-ids …`): host 0's link listens on
    /// this endpoint and host 1 is a remote `lasso host` (see [`crate::remote`]).
    pub remote: Option<String>,
}

/// One crossing-capable service: its path and who publishes and reads it.
#[derive(Debug, Clone)]
pub struct ServiceUse {
    /// The service path (`agent/3/state`).
    pub path: String,
    /// Its publishers.
    pub pubs: Vec<Proc>,
    /// Its subscribers.
    pub subs: Vec<Proc>,
}

impl Placement {
    /// Everything on one host (the default run has no placement at all).
    pub fn one(n: usize) -> Placement {
        Placement { agents: vec![0; n], target: 0, fusion: 0, hosts: 1, remote: None }
    }

    /// Parses `--hosts` for a swarm of `n` agents: `one`, `per-agent`, or `|`-separated
    /// groups of `fusion`, `target`, `agent:I` (comma-separated; every process exactly once).
    pub fn parse(text: &str, n: usize) -> Result<Placement, HostsError> {
        match text.trim() {
            "one" => return Ok(Placement::one(n)),
            "per-agent" => {
                return Ok(Placement {
                    agents: (1..=n as u32).collect(),
                    target: 0,
                    fusion: 0,
                    hosts: n as u32 + 1,
                    remote: None,
                });
            }
            _ => {}
        }
        let mut agents: Vec<Option<u32>> = vec![None; n];
        let (mut target, mut fusion) = (None, None);
        let groups: Vec<&str> = text.split('|').collect();
        for (h, group) in groups.iter().enumerate() {
            let names: Vec<&str> = group.split(',').map(str::trim).filter(|s| !s.is_empty()).collect();
            if names.is_empty() {
                return Err(HostsError::Empty(h));
            }
            for name in names {
                let slot = match name {
                    "fusion" => &mut fusion,
                    "target" => &mut target,
                    other => {
                        let id: u32 = other
                            .strip_prefix("agent:")
                            .and_then(|i| i.parse().ok())
                            .ok_or_else(|| HostsError::Unknown(other.to_string()))?;
                        if id == 0 || id as usize > n {
                            return Err(HostsError::AgentOutOfRange(id, n));
                        }
                        &mut agents[id as usize - 1]
                    }
                };
                if slot.replace(h as u32).is_some() {
                    return Err(HostsError::Twice(name.to_string()));
                }
            }
        }
        let missing = |what: &str| HostsError::Missing(what.to_string());
        Ok(Placement {
            agents: agents
                .iter()
                .enumerate()
                .map(|(i, h)| h.ok_or_else(|| missing(&format!("agent:{}", i + 1))))
                .collect::<Result<_, _>>()?,
            target: target.ok_or_else(|| missing("target"))?,
            fusion: fusion.ok_or_else(|| missing("fusion"))?,
            hosts: groups.len() as u32,
            remote: None,
        })
    }

    /// Two computers: the agents `ids` on host 1, a remote `lasso host`; everything else on
    /// host 0, whose link listens on `listen` (`run --listen EP --remote-agent-ids 3,4`).
    pub fn remote(n: usize, ids: &[u32], listen: &str) -> Result<Placement, HostsError> {
        let mut agents = vec![0; n];
        if ids.is_empty() {
            return Err(HostsError::NoRemoteAgents);
        }
        for &id in ids {
            if id == 0 || id as usize > n {
                return Err(HostsError::RemoteOutOfRange(id, n));
            }
            if std::mem::replace(&mut agents[id as usize - 1], 1) == 1 {
                return Err(HostsError::Twice(format!("agent:{id}")));
            }
        }
        Ok(Placement { agents, target: 0, fusion: 0, hosts: 2, remote: Some(listen.to_string()) })
    }

    /// The hosts that run on this computer (all but a remote host 1).
    pub fn local_hosts(&self) -> Vec<u32> {
        (0..self.hosts).filter(|&h| self.remote.is_none() || h == 0).collect()
    }

    /// The host of `p`.
    pub fn host_of(&self, p: Proc) -> u32 {
        match p {
            Proc::Agent(i) => self.agents[i as usize - 1],
            Proc::Target => self.target,
            Proc::Fusion => self.fusion,
            Proc::Supervisor => 0,
        }
    }

    /// The host of child `index` (agents 1..=n at 0..n, then target, fusion).
    pub fn host_of_child(&self, index: usize) -> u32 {
        let n = self.agents.len();
        match index {
            i if i < n => self.agents[i],
            i if i == n => self.target,
            _ => self.fusion,
        }
    }

    /// Every process of the run.
    pub fn procs(&self) -> Vec<Proc> {
        (1..=self.agents.len() as u32)
            .map(Proc::Agent)
            .chain([Proc::Target, Proc::Fusion, Proc::Supervisor])
            .collect()
    }

    /// The processes on host `h`.
    pub fn procs_on(&self, h: u32) -> Vec<Proc> {
        self.procs().into_iter().filter(|&p| self.host_of(p) == h).collect()
    }

    /// Who publishes and reads each service of a run (the rogue and the resume services of
    /// restarts are not part of a run over hosts). Real time has no tick-done and no judged
    /// tick, and the target and fusion report their periods too.
    pub fn services(&self, lidar: bool, realtime: bool) -> Vec<ServiceUse> {
        use Proc::*;
        let n = self.agents.len() as u32;
        let agents: Vec<Proc> = (1..=n).map(Agent).collect();
        let u = |path: String, pubs: Vec<Proc>, subs: Vec<Proc>| ServiceUse { path, pubs, subs };
        let mut v = Vec::new();
        for i in 1..=n {
            v.push(u(names::state(i), vec![Agent(i)], vec![Fusion, Supervisor]));
            v.push(u(names::command(i), vec![Fusion], vec![Agent(i), Supervisor]));
            if lidar {
                v.push(u(names::scan(i), vec![Agent(i)], vec![Fusion, Supervisor]));
            }
        }
        let mut truth_subs = vec![Fusion, Supervisor];
        if lidar {
            truth_subs.extend(agents.iter().copied());
        }
        v.push(u(names::TRUTH.into(), vec![Target], truth_subs));
        let mut reporters = agents.clone();
        if realtime {
            reporters.extend([Target, Fusion]);
        }
        v.push(u(names::REPORT.into(), reporters, vec![Supervisor]));
        if !realtime {
            v.push(u(names::TICK.into(), vec![Fusion], vec![Target, Supervisor]));
        }
        let mut all = agents;
        all.extend([Target, Fusion]);
        v.push(u(names::CONTROL.into(), vec![Supervisor], all));
        v.push(u(names::CHECKPOINT.into(), vec![Fusion], vec![Supervisor]));
        if !realtime {
            v.push(u(names::JUDGED.into(), vec![Supervisor], vec![Target]));
        }
        if lidar {
            v.push(u(names::ESTIMATE.into(), vec![Fusion], vec![Supervisor]));
        }
        v
    }

    fn crosses(&self, s: &ServiceUse) -> bool {
        let mut hosts = s.pubs.iter().chain(&s.subs).map(|&p| self.host_of(p));
        let first = hosts.next();
        hosts.any(|h| Some(h) != first)
    }

    /// What host `h`'s link is told: its allow list (the crossing services its processes
    /// use), its host's roles, the other hosts' roles, and its zenoh endpoints (host 0
    /// listens on `port`, the others connect to it).
    pub fn link_args(&self, h: u32, lidar: bool, realtime: bool, port: u16) -> Vec<String> {
        self.link_args_at(h, lidar, realtime, &format!("tcp/127.0.0.1:{port}"))
    }

    /// [`Placement::link_args`] with host 0's zenoh endpoint (`tcp/0.0.0.0:7447` to listen
    /// on, `tcp/192.168.1.2:7447` to connect to). Across computers host 0's link also relays
    /// the handshake and listens to the remote host's wake-up (`host/1`), see [`crate::remote`].
    pub fn link_args_at(&self, h: u32, lidar: bool, realtime: bool, endpoint: &str) -> Vec<String> {
        let here = |p: &Proc| self.host_of(*p) == h;
        let mut args = vec!["--host".to_string(), h.to_string()];
        args.extend([if h == 0 { "--listen" } else { "--connect" }.to_string(), endpoint.to_string()]);
        if h == 0 && self.remote.is_some() {
            args.extend(crate::remote::handshake_link_args(1, false));
        }
        for s in self.services(lidar, realtime) {
            if self.crosses(&s) && s.pubs.iter().chain(&s.subs).any(here) {
                args.extend(["--service".to_string(), s.path]);
            }
        }
        // The probes of the start (see [`probe_links`]): host 0 with every host, host h with 0.
        for other in 1..self.hosts {
            if h == 0 || h == other {
                args.extend([
                    "--service".to_string(),
                    probe(other),
                    "--service".to_string(),
                    probe_back(other),
                ]);
            }
        }
        for p in self.procs() {
            let flag = if here(&p) { "--local-role" } else { "--remote-role" };
            args.extend([flag.to_string(), p.role()]);
        }
        args
    }
}

/// The probe from host 0 to host `h`.
pub(crate) fn probe(h: u32) -> String {
    format!("link/probe/{h}")
}

/// The probe from host `h` back to host 0.
pub(crate) fn probe_back(h: u32) -> String {
    format!("link/probe/{h}/back")
}

/// Waits until a sample crosses every link both ways, before Start: the handshake sees
/// only each host's iceoryx2 ports, not whether the zenoh sessions are connected (a peer
/// retries its connection with back-off) nor whether the other side's channel declarations
/// have arrived — without this, a run on a loaded machine lost the Start or the first
/// states in 3 of 16 runs. The probe services' bridges open after every other bridge (the
/// links discover them after the handshake), and a zenoh session delivers declarations in
/// order, so a probe that crossed means every earlier channel is matched too. One node in
/// host 0's domain publishes to every host h and reads back, one in h's does the reverse;
/// they publish every 5 ms until both directions have arrived.
pub fn probe_links(hosts: &[(RunContext, IpcNode)], patience: Duration) -> Result<(), LaunchError> {
    use lasso_core::transport::{Delivery, publisher_with, send, subscriber};
    let Some(((ctx0, node0), rest)) = hosts.split_first() else { return Ok(()) };
    let mut probes = Vec::new();
    for (i, (ctx, node)) in rest.iter().enumerate() {
        let h = i as u32 + 1;
        probes.push((
            h,
            publisher_with::<u64>(node0, ctx0, &probe(h), Delivery::NeverBlock)?,
            subscriber::<u64>(node, ctx, &probe(h))?,
            publisher_with::<u64>(node, ctx, &probe_back(h), Delivery::NeverBlock)?,
            subscriber::<u64>(node0, ctx0, &probe_back(h))?,
            [false; 2],
        ));
    }
    let start = Instant::now();
    loop {
        for (_, out, at_h, back, at_0, got) in &mut probes {
            if !got[0] {
                send(out, 1)?;
            }
            if !got[1] {
                send(back, 1)?;
            }
            got[0] |= matches!(at_h.receive(), Ok(Some(_)));
            got[1] |= matches!(at_0.receive(), Ok(Some(_)));
        }
        let waiting: Vec<String> = probes
            .iter()
            .filter(|p| !(p.5[0] && p.5[1]))
            .map(|p| format!("host {} ({})", p.0, if p.5[0] { "back" } else { "out" }))
            .collect();
        if waiting.is_empty() {
            return Ok(());
        }
        if start.elapsed() > patience {
            return Err(LaunchError::Handshake(
                patience,
                format!("no probe crossed the link to {}", waiting.join(", ")),
            ));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// A free TCP port on loopback for host 0's link to listen on.
pub fn free_port() -> Result<u16, LaunchError> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")
        .map_err(crate::children::io_err("finding a free loopback port"))?;
    l.local_addr().map(|a| a.port()).map_err(crate::children::io_err("finding a free loopback port"))
}

/// Waits until every port of a run over hosts is connected, checking each host's own
/// domain (one node per host this computer runs; a remote host checks its own with this
/// too, see [`crate::remote`]): on every host, the ports of
/// its own processes, plus the link's publisher and subscriber on every service that
/// crosses; and every role's wake-up listener on its host.
pub fn handshake(
    scenario: &Scenario,
    place: &Placement,
    hosts: &[(RunContext, IpcNode)],
    children: &mut [Option<Child>],
    links: &mut [Child],
    patience: Duration,
    realtime: bool,
) -> Result<(), LaunchError> {
    let n = scenario.n_agents();
    let lidar = scenario.sensing.mode == SensingMode::Lidar;
    let services = place.services(lidar, realtime);
    let start = Instant::now();
    loop {
        let mut missing = Vec::new();
        for (ctx, node) in hosts {
            let h = ctx.host();
            for s in &services {
                let local = |ps: &[Proc]| ps.iter().filter(|&&p| place.host_of(p) == h).count();
                let (pubs, subs) = (local(&s.pubs), local(&s.subs));
                if pubs + subs == 0 {
                    continue;
                }
                let link = usize::from(place.crosses(s));
                let want = (pubs + link, subs + link);
                let got = counts(node, ctx, &s.path)?;
                if got.0 < want.0 || got.1 < want.1 {
                    missing.push(format!(
                        "host {h}: {} has {}/{} publishers, {}/{} subscribers",
                        s.path, got.0, want.0, got.1, want.1
                    ));
                }
            }
            for p in place.procs_on(h) {
                if event_listeners(node, ctx, &p.role())? < 1 {
                    missing.push(format!("host {h}: wake/{} has no listener", p.role()));
                }
            }
        }
        if missing.is_empty() {
            return Ok(());
        }
        let watched = children.iter_mut().enumerate().map(|(i, c)| (process_name(i, n), c.as_mut()));
        let links = links.iter_mut().enumerate().map(|(h, c)| (format!("link:{h}"), Some(c)));
        for (name, c) in watched.chain(links) {
            let Some(c) = c else { continue };
            if let Ok(Some(status)) = c.try_wait() {
                return Err(LaunchError::Handshake(
                    start.elapsed(),
                    format!("{name} exited ({status}) before connecting"),
                ));
            }
        }
        if start.elapsed() > patience {
            return Err(LaunchError::Handshake(patience, missing.join("; ")));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn counts(node: &IpcNode, ctx: &RunContext, path: &str) -> Result<(usize, usize), LaunchError> {
    Ok(if path == names::CONTROL {
        connections::<Control>(node, ctx, path)?
    } else if path == names::TRUTH {
        connections::<TargetTruth>(node, ctx, path)?
    } else if path == names::REPORT {
        connections::<LatencyReport>(node, ctx, path)?
    } else if path == names::TICK || path == names::JUDGED {
        connections::<TickDone>(node, ctx, path)?
    } else if path == names::CHECKPOINT {
        connections::<FusionCheckpoint>(node, ctx, path)?
    } else if path == names::ESTIMATE {
        connections::<Estimate>(node, ctx, path)?
    } else if path.ends_with("/state") {
        connections::<AgentState>(node, ctx, path)?
    } else if path.ends_with("/command") {
        connections::<Command>(node, ctx, path)?
    } else {
        connections::<LidarScan>(node, ctx, path)?
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn per_agent_puts_agent_i_on_host_i_and_the_rest_on_host_zero() {
        let p = Placement::parse("per-agent", 4).unwrap();
        assert_eq!(p.agents, vec![1, 2, 3, 4]);
        assert_eq!((p.target, p.fusion, p.hosts), (0, 0, 5));
    }

    #[test]
    fn groups_place_processes_explicitly_and_name_what_is_wrong() {
        let p = Placement::parse("fusion,target | agent:1,agent:2 | agent:3,agent:4", 4).unwrap();
        assert_eq!(p.agents, vec![1, 1, 2, 2]);
        assert_eq!((p.target, p.fusion, p.hosts), (0, 0, 3));
        let p = Placement::parse("agent:1 | fusion, agent:2 | target,agent:3", 3).unwrap();
        assert_eq!((p.agents.clone(), p.target, p.fusion), (vec![0, 1, 2], 2, 1));
        assert_eq!(
            Placement::parse("fusion,target | agent:1", 2),
            Err(HostsError::Missing("agent:2".into()))
        );
        assert_eq!(Placement::parse("fusion,target | agent:5", 4), Err(HostsError::AgentOutOfRange(5, 4)));
        assert_eq!(Placement::parse("fusion,target,fusion", 0), Err(HostsError::Twice("fusion".into())));
        assert_eq!(Placement::parse("fusion,target | | agent:1", 1), Err(HostsError::Empty(1)));
        assert_eq!(Placement::parse("fusion,drone:1", 1), Err(HostsError::Unknown("drone:1".into())));
    }

    #[test]
    fn an_agent_host_relays_only_its_own_agent_and_scans_cross_only_to_fusion() {
        let p = Placement::parse("per-agent", 3).unwrap();
        let args = p.link_args(2, true, false, 7000);
        let services: Vec<&str> =
            args.windows(2).filter(|w| w[0] == "--service").map(|w| w[1].as_str()).collect();
        assert_eq!(
            services,
            [
                "agent/2/state",
                "agent/2/command",
                "agent/2/scan",
                "target/truth",
                "agents/report",
                "supervisor/control",
                "link/probe/2",
                "link/probe/2/back"
            ]
        );
        assert!(args.windows(2).any(|w| w[0] == "--connect" && w[1] == "tcp/127.0.0.1:7000"));
        let host0 = p.link_args(0, true, false, 7000);
        for i in 1..=3 {
            assert!(host0.contains(&format!("agent/{i}/scan")));
        }
        assert!(!host0.contains(&"fusion/tick".to_string()), "tick stays on host 0");
    }
}
