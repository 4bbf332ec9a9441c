//! The children and what happens to them: the scheduled kills, delivered from inside the
//! wait, and the search for dead processes (reaped, or listed dead by iceoryx2).

use super::book::Book;
use crate::children::{LINK_BASE, LaunchOptions, link_of, node_name, process_name};
use crate::faults::{FaultPlan, FaultReport, KillPhase, OnDeath, Partition, Victim};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::{CallbackProgression, NodeState};
use lasso_core::transport::{Ipc, IpcNode, RunContext, Waiter, monotonic_ns};
use std::collections::BTreeMap;
use std::process::Child;
use std::time::{Duration, Instant};

/// The children and what happens to them.
pub(super) struct Procs<'a> {
    /// `None`: a remote host's agent (another computer runs it).
    pub(super) children: &'a mut Vec<Option<Child>>,
    /// The arguments each child was started with (agents, target, fusion, rogue).
    pub(super) args: Vec<Vec<String>>,
    pub(super) n: usize,
    pub(super) plan: FaultPlan,
    /// Scheduled kills: index of the victim, the tick (lockstep) or wall deadline, whether
    /// delivered, the kill's time.
    pub(super) pending: Vec<(usize, u64, f64)>,
    /// Victim index → (when SIGKILL was sent, its report's index), until detected.
    pub(super) in_flight: BTreeMap<usize, (Instant, usize)>,
    pub(super) restarts: Vec<u32>,
    /// Children that died for good (degrade mode): not watched any more.
    pub(super) gone: Vec<bool>,
    pub(super) faults: Vec<FaultReport>,
    /// Reports waiting for the swarm's first completed tick after their recovery.
    pub(super) recovering: Vec<(usize, Instant)>,
    pub(super) last_node_scan: Instant,
    /// The hosts' link processes (host order; empty on one host).
    pub(super) links: &'a mut Vec<Child>,
    /// The arguments each link was started with (a restarted link gets them again).
    pub(super) link_args: Vec<Vec<String>>,
    pub(super) link_restarts: Vec<u32>,
    /// Partitions not yet begun (real time).
    pub(super) partitions: Vec<Partition>,
    /// Partitions begun and not yet recovered from.
    pub(super) cut: Vec<Cut>,
}

/// A partition in progress: its report, when it began, its plan, whether it has ended,
/// whether the supervisor has seen its host's agents fall silent, and whether it dropped
/// them (`--on-death degrade`).
#[derive(Debug)]
pub(super) struct Cut {
    pub(super) report: usize,
    pub(super) at: Instant,
    pub(super) plan: Partition,
    pub(super) ended: bool,
    pub(super) seen: bool,
    pub(super) degraded: bool,
    /// Nobody planned it: the remote host's agents fell silent (the network between two
    /// computers); it ends when their states come again.
    pub(super) unplanned: bool,
}

pub(super) fn victim_index(v: Victim, n: usize) -> usize {
    match v {
        Victim::Agent(i) => i as usize - 1,
        Victim::Target => n,
        Victim::Fusion => n + 1,
        Victim::Link(h) => LINK_BASE + h as usize,
    }
}

/// Inputs of the supervisor loop that do not change.
pub(super) struct Env<'a> {
    pub(super) opts: &'a LaunchOptions,
    pub(super) ctx: &'a RunContext,
    pub(super) node: &'a IpcNode,
    pub(super) waiter: Waiter,
    pub(super) dt_s: f64,
    pub(super) lidar: bool,
    /// Real time: CLOCK_MONOTONIC of tick 0, ns.
    pub(super) start_mono_ns: u64,
}

impl Procs<'_> {
    /// Delivers the kills that are due, from inside the wait: lockstep `mid` kills when
    /// their tick's first message shows up, `boundary` kills when the books hold the whole
    /// world of their tick, real-time kills when the clock passes them.
    pub(super) fn deliver_kills(&mut self, book: &Book, start_mono_ns: u64, dt_s: f64) {
        self.deliver_partitions(book, start_mono_ns, dt_s);
        if self.pending.is_empty() {
            return;
        }
        let policy = self.plan.on_death;
        let phase = self.plan.phase;
        let now_ns = monotonic_ns();
        let mut due = Vec::new();
        self.pending.retain(|&(idx, tick, at_s)| {
            let now = if book.realtime {
                now_ns >= start_mono_ns + (at_s * 1e9) as u64
            } else {
                match phase {
                    KillPhase::Mid => book.newest_tick >= tick,
                    KillPhase::Boundary => book.world_complete(tick) || book.floor > tick,
                }
            };
            if now {
                due.push((idx, tick, at_s));
            }
            !now
        });
        for (idx, tick, at_s) in due {
            if self.in_flight.contains_key(&idx) || (idx < book.n && book.lost[idx].is_some()) {
                continue; // already dead or dropped: nothing to kill
            }
            self.kill(idx, tick, at_s, policy);
        }
    }

    /// Sends SIGKILL to child `idx` now, and opens its fault report.
    pub(super) fn kill(&mut self, idx: usize, tick: u64, at_s: f64, policy: OnDeath) {
        let pid = match link_of(idx) {
            Some(h) => match self.links.get(h as usize) {
                Some(l) => l.id(),
                None => return,
            },
            None => match &self.children[idx] {
                Some(c) => c.id(),
                None => return, // refused up front (`remote::check_faults`)
            },
        };
        let _ =
            nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), nix::sys::signal::Signal::SIGKILL);
        let now = Instant::now();
        self.faults.push(FaultReport::new(
            process_name(idx, self.n),
            pid,
            "scheduled",
            at_s,
            tick,
            policy.name(),
            "not detected",
        ));
        self.in_flight.insert(idx, (now, self.faults.len() - 1));
    }

    /// Real time over hosts: begins and ends the partitions whose time has come. A
    /// partition is SIGUSR1 to its host's link (it closes its zenoh session), its end SIGUSR2
    /// (it opens a new one); its report is opened when it begins.
    fn deliver_partitions(&mut self, book: &Book, start_mono_ns: u64, dt_s: f64) {
        let now_ns = monotonic_ns();
        let due = |t: f64| now_ns >= start_mono_ns + (t * 1e9) as u64;
        let signal = |links: &[Child], h: u32, sig| {
            if let Some(l) = links.get(h as usize) {
                let _ = nix::sys::signal::kill(nix::unistd::Pid::from_raw(l.id() as i32), sig);
            }
        };
        let mut begun = Vec::new();
        self.partitions.retain(|p| {
            let now = book.realtime && due(p.from_s);
            if now {
                begun.push(*p);
            }
            !now
        });
        for p in begun {
            signal(self.links, p.host, nix::sys::signal::Signal::SIGUSR1);
            let pid = self.links.get(p.host as usize).map_or(0, |l| l.id());
            let mut r = FaultReport::new(
                format!("link:{}", p.host),
                pid,
                "partition",
                p.from_s,
                (p.from_s / dt_s).round() as u64,
                self.plan.on_death.name(),
                &format!("zenoh session closed from {} s to {} s", p.from_s, p.to_s),
            );
            r.detected_by = "link".into();
            self.faults.push(r);
            self.cut.push(Cut {
                report: self.faults.len() - 1,
                at: Instant::now(),
                plan: p,
                ended: false,
                seen: false,
                degraded: false,
                unplanned: false,
            });
        }
        for c in self.cut.iter_mut().filter(|c| !c.unplanned && !c.ended && due(c.plan.to_s)) {
            signal(self.links, c.plan.host, nix::sys::signal::Signal::SIGUSR2);
            c.ended = true;
        }
    }

    /// Dead children (reaped now) and children whose node iceoryx2 lists dead; each with how
    /// it was found.
    pub(super) fn find_dead(&mut self, env: &Env<'_>) -> Vec<(usize, &'static str)> {
        let mut dead = Vec::new();
        for (i, c) in self.children.iter_mut().enumerate() {
            if self.gone.get(i).copied().unwrap_or(false) {
                continue;
            }
            if let Some(Ok(Some(_))) = c.as_mut().map(Child::try_wait) {
                dead.push((i, "exit"));
            }
        }
        for (h, l) in self.links.iter_mut().enumerate() {
            if let Ok(Some(_)) = l.try_wait() {
                dead.push((LINK_BASE + h, "link"));
            }
        }
        // iceoryx2's liveness: a SIGKILLed process leaves its node behind, seen dead by the
        // next listing (every 10 ms while a kill is in flight, else every 200 ms).
        // Listing costs 0.2–0.5 ms of CPU: often only while a kill is in flight (the reaped
        // child is the other, cheaper signal), else once a second.
        let every = if self.in_flight.is_empty() { 1000 } else { 10 };
        if self.last_node_scan.elapsed() >= Duration::from_millis(every) {
            self.last_node_scan = Instant::now();
            let names: Vec<String> = (0..self.n + 2).map(|i| node_name(i, self.n)).collect();
            let _ = iceoryx2::node::Node::<Ipc>::list(env.ctx.config(), |state| {
                if let NodeState::Dead(view) = state
                    && let Some(name) = view.details().as_ref().map(|d| d.name().as_str().to_string())
                    && let Some(i) = names.iter().position(|n| *n == name)
                    && !self.gone[i]
                    && !dead.iter().any(|(d, _)| *d == i)
                {
                    dead.push((i, "node_list"));
                }
                CallbackProgression::Continue
            });
        }
        dead
    }
}
