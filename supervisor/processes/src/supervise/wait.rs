//! The supervisor's wait: it pumps the books until what a tick needs is there, and on the
//! way delivers kills, detects deaths and recovers by the run's policy (degrade, restart
//! with a resume point, abort); it watches Ctrl-C and the patience.

use super::book::{Book, Ports};
use super::procs::{Env, Procs};
use crate::children::{link_of, process_name, role_of, spawn};
use crate::faults::{FaultReport, OnDeath};
use iceoryx2::port::publisher::Publisher;
use lasso_core::messages::{
    Control, ControlKind, FUSION_ID, Header, LidarScan, Resume, ResumeRole, SUPERVISOR_ID, TARGET_ID,
    resume_flags,
};
use lasso_core::transport::{self, Ipc, connections, monotonic_ns, names, publisher, send, send_in_place};
use lasso_world::outcome::Outcome;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Why the loop stopped waiting.
pub(super) type Waited = Result<(), Outcome>;

/// The loop's state, borrowed apart so the waiter's closure can pump the books.
pub(super) struct Loop<'a, 'b> {
    pub(super) env: Env<'a>,
    pub(super) ports: Ports,
    pub(super) book: Book,
    pub(super) procs: Procs<'b>,
    /// Lazily created publishers of the replacements' resume points.
    pub(super) resume_pubs: BTreeMap<String, Publisher<Ipc, Resume, ()>>,
    pub(super) relay_scans: Option<Publisher<Ipc, LidarScan, ()>>,
    /// Resends so far (reported on stderr at the end of a run over hosts).
    pub(super) resends: u64,
}

impl Loop<'_, '_> {
    /// Waits until `have` holds, pumping messages; delivers kills, detects deaths and
    /// recovers; watches Ctrl-C and the patience.
    pub(super) fn wait_for(&mut self, what: &str, have: &dyn Fn(&Book) -> bool) -> Waited {
        let start = Instant::now();
        let mut resent_at = start;
        loop {
            let Loop { env, ports, book, procs, .. } = self;
            let start_mono_ns = env.start_mono_ns;
            // Real time: the books are read half-way between period boundaries, off the
            // moments when the agents and fusion compute and publish (nobody wakes the
            // supervisor then); the node listing and the recorder run in the same slot.
            let slot = if book.realtime {
                let dt_ns = (env.dt_s * 1e9).round().max(1.0) as u64;
                let now = monotonic_ns();
                let phase = (now.saturating_sub(start_mono_ns) + dt_ns / 2) % dt_ns;
                Duration::from_nanos(dt_ns - phase)
            } else {
                Duration::from_millis(5)
            };
            let dt_s = env.dt_s;
            let got = env.waiter.wait(slot, || {
                book.pump(ports);
                procs.deliver_kills(book, start_mono_ns, dt_s);
                (have(book) || crate::children::interrupted()).then_some(())
            });
            if crate::children::interrupted() {
                return Err(Outcome::Interrupted);
            }
            let dead = self.procs.find_dead(&self.env);
            for (idx, how) in dead {
                self.on_death(idx, how)?;
            }
            if let Some(place) = &self.env.opts.hosts {
                self.watch_outage(place);
            }
            if got.is_some() && have(&self.book) {
                return Ok(());
            }
            self.watch_cuts()?;
            // Across hosts, lockstep: nothing came for RESEND_AFTER, so something may have been
            // lost on a link: ask again, and again every RESEND_AFTER (see `crate::hosts`).
            if self.env.opts.hosts.is_some()
                && !self.book.realtime
                && resent_at.elapsed() >= crate::hosts::RESEND_AFTER
            {
                self.resend();
                resent_at = Instant::now();
            }
            if !self.procs.in_flight.is_empty()
                || !self.procs.recovering.is_empty()
                || self.procs.cut.iter().any(|c| !c.degraded)
            {
                continue;
            }
            // Across hosts a sample still missing after every resend: the stall is named.
            let (patience, lost) = match self.env.opts.hosts {
                Some(_) => (self.env.opts.patience.min(crate::hosts::LINK_PATIENCE), "lost on a link: "),
                None => (self.env.opts.patience, ""),
            };
            if start.elapsed() > patience {
                return Err(Outcome::Aborted {
                    reason: format!(
                        "{lost}no {what} within {patience:?} ({})",
                        self.book.waiting_for(self.book.floor)
                    ),
                });
            }
        }
    }

    /// A child died: detect, report, and recover by the policy.
    pub(super) fn on_death(&mut self, idx: usize, how: &str) -> Waited {
        let n = self.book.n;
        if let Some(h) = link_of(idx) {
            return self.link_died(h, idx);
        }
        if idx > n + 1 {
            return Ok(()); // the rogue (tests) may come and go
        }
        let (killed_at, report) = match self.procs.in_flight.remove(&idx) {
            Some(x) => x,
            None => {
                let pid = self.procs.children[idx].as_ref().map_or(0, |c| c.id());
                let tick = self.book.floor;
                let at_s = tick as f64 * self.env.dt_s;
                let policy = self.procs.plan.on_death;
                self.procs.faults.push(FaultReport::new(
                    process_name(idx, n),
                    pid,
                    "unexpected",
                    at_s,
                    tick,
                    policy.name(),
                    "",
                ));
                (Instant::now(), self.procs.faults.len() - 1)
            }
        };
        // Reap it if the node list saw it first.
        if let Some(c) = &mut self.procs.children[idx] {
            let _ = c.wait();
        }
        {
            let f = &mut self.procs.faults[report];
            f.detected_after_ms = killed_at.elapsed().as_secs_f64() * 1e3;
            f.detected_by = how.to_string();
        }
        // The dead node's stale resources (its ports in every service, its listener) go
        // first: lossless publishers must not wait on a dead subscriber.
        transport::clean_dead_nodes(self.env.ctx);
        let name = process_name(idx, n);
        let policy = match (self.procs.plan.on_death, idx < n) {
            (OnDeath::Degrade, false) => OnDeath::Restart,
            (p, _) => p,
        };
        match policy {
            OnDeath::Abort => {
                self.procs.faults[report].action = "run aborted".into();
                Err(Outcome::Aborted { reason: format!("{name} died; policy abort") })
            }
            OnDeath::Degrade => self.degrade(idx, report, killed_at),
            OnDeath::Restart => {
                self.procs.restarts[idx] += 1;
                let attempt = self.procs.restarts[idx];
                if attempt > self.procs.plan.max_restarts {
                    self.procs.faults[report].action =
                        format!("not restarted: {name} already restarted {} times", attempt - 1);
                    return Err(Outcome::Aborted {
                        reason: format!(
                            "{name} died more than --max-restarts {}",
                            self.procs.plan.max_restarts
                        ),
                    });
                }
                std::thread::sleep(self.procs.plan.backoff * 2u32.saturating_pow(attempt - 1));
                self.restart(idx, report, killed_at)
            }
        }
    }

    /// Degrade mode: agent `idx` leaves the formation from the first tick it did not publish.
    pub(super) fn degrade(&mut self, idx: usize, report: usize, killed_at: Instant) -> Waited {
        let n = self.book.n;
        self.book.pump(&self.ports);
        let from = self.book.last_state[idx].map_or(0, |s| s.header.tick + 1);
        let survivors = (0..n).filter(|&i| i != idx && self.book.lost[i].is_none()).count();
        if survivors < 3 {
            self.procs.faults[report].action = format!("run aborted: {survivors} agents cannot cage");
            return Err(Outcome::Aborted {
                reason: format!(
                    "agent {} died; {survivors} survivors cannot cage (degrade needs 3)",
                    idx + 1
                ),
            });
        }
        self.book.lost[idx] = Some(from);
        self.procs.gone[idx] = true;
        // What the dead agent would have published from `from` on never comes; forget it.
        for (&k, d) in self.book.ticks.iter_mut() {
            if k >= from {
                d.states[idx] = None;
            }
        }
        let mut c = Control::new(ControlKind::AgentLost, self.env.ctx.run_id, from, monotonic_ns());
        c.agent_id = idx as u32 + 1;
        send(&self.ports.control, c).map_err(|e| Outcome::Aborted { reason: e.to_string() })?;
        if let Ok(w) = transport::Wakers::new(self.env.node, self.env.ctx, &["fusion".to_string()]) {
            w.wake();
        }
        self.procs.faults[report].action = format!(
            "dropped from the formation from tick {from} (t = {:.2} s); {survivors} agents re-plan",
            from as f64 * self.env.dt_s
        );
        self.procs.recovering.push((report, killed_at));
        Ok(())
    }

    /// Restart: spawn the replacement, wait for its ports, hand it its resume point.
    pub(super) fn restart(&mut self, idx: usize, report: usize, killed_at: Instant) -> Waited {
        let n = self.book.n;
        let name = process_name(idx, n);
        let role = role_of(idx, n);
        let abort = |why: String| Outcome::Aborted { reason: format!("restarting {name}: {why}") };
        let mut args = self.procs.args[idx].clone();
        args.push("--resume".into());
        let child = spawn(&self.env.opts.exe, &args).map_err(|e| abort(e.to_string()))?;
        let pid = child.id();
        self.procs.children[idx] = Some(child);
        let resume_path = names::resume(&role);
        let start = Instant::now();
        // Its Resume subscriber is the last port it opens.
        loop {
            let subs = connections::<Resume>(self.env.node, self.env.ctx, &resume_path).map_or(0, |c| c.1);
            if subs >= 1 {
                break;
            }
            if let Some(Ok(Some(status))) = self.procs.children[idx].as_mut().map(|c| c.try_wait()) {
                return Err(abort(format!("the replacement exited ({status}) before connecting")));
            }
            if start.elapsed() > self.env.opts.patience {
                return Err(abort("the replacement did not connect".into()));
            }
            if crate::children::interrupted() {
                return Err(Outcome::Interrupted);
            }
            self.book.pump(&self.ports);
            std::thread::sleep(Duration::from_micros(500));
        }
        // From here on everything published reaches the replacement; what was published
        // before is in the books.
        self.book.pump(&self.ports);
        let resume = self.resume_point(idx).map_err(abort)?;
        if idx == n + 1 && self.env.lidar {
            self.relay_scans(resume.header.tick).map_err(abort)?;
        }
        if !self.resume_pubs.contains_key(&role) {
            let p = publisher::<Resume>(self.env.node, self.env.ctx, &resume_path)
                .map_err(|e| abort(e.to_string()))?;
            self.resume_pubs.insert(role.clone(), p);
        }
        let p = &self.resume_pubs[&role];
        send_in_place(p, |r: &mut Resume| *r = resume).map_err(|e| abort(e.to_string()))?;
        if let Ok(w) = transport::Wakers::new(self.env.node, self.env.ctx, &[role]) {
            w.wake();
        }
        self.procs.faults[report].action =
            format!("restarted as pid {pid}; resumed at tick {}", resume.header.tick);
        self.procs.recovering.push((report, killed_at));
        Ok(())
    }

    /// The resume point of process `idx` from the books.
    pub(super) fn resume_point(&self, idx: usize) -> Result<Resume, String> {
        let n = self.book.n;
        let b = &self.book;
        let mut r = Resume {
            header: Header::new(SUPERVISOR_ID, self.env.ctx.run_id, 0, monotonic_ns()),
            start_mono_ns: self.env.start_mono_ns,
            ..Resume::default()
        };
        if idx < n {
            let s = b.last_state[idx].ok_or("it never published a state")?;
            r.role = ResumeRole::Agent as u32;
            r.header.tick = s.header.tick;
            r.agent_state = s;
            let k = s.header.tick;
            if let Some(c) = b.ticks.get(&k).and_then(|d| d.commands[idx]) {
                r.command = c;
                r.flags |= resume_flags::HAS_COMMAND;
            }
            if let Some(c) = b.ticks.get(&(k + 1)).and_then(|d| d.commands[idx]) {
                r.next_command = c;
                r.flags |= resume_flags::HAS_NEXT_COMMAND;
            }
            if let Some(t) = b.ticks.get(&(k + 1)).and_then(|d| d.truth) {
                r.truth = t;
                r.flags |= resume_flags::HAS_TRUTH;
            }
        } else if idx == n {
            let t = b.last_truth.ok_or("it never published a truth")?;
            r.role = ResumeRole::Target as u32;
            r.header.tick = t.header.tick;
            r.truth = t;
            r.tick_done_upto = b.last_tick_done.unwrap_or(u64::MAX);
            r.judged_tick = b.floor.checked_sub(1).unwrap_or(u64::MAX);
        } else {
            r.role = ResumeRole::Fusion as u32;
            let next = match &b.checkpoint {
                Some(cp) => {
                    let c = cp.header.tick;
                    r.checkpoint = **cp;
                    r.flags |= resume_flags::HAS_CHECKPOINT;
                    // Which of tick c's outputs were delivered: all of them if the tick has
                    // been judged, else what the books hold.
                    match b.ticks.get(&c).filter(|_| c >= b.floor && !b.realtime) {
                        Some(d) => {
                            for (i, cmd) in d.commands.iter().enumerate() {
                                if cmd.is_some() {
                                    r.commands_delivered |= 1 << i;
                                }
                            }
                            if d.estimate.is_some() {
                                r.flags |= resume_flags::ESTIMATE_DELIVERED;
                            }
                        }
                        None => {
                            r.commands_delivered = u64::MAX;
                            r.flags |= resume_flags::ESTIMATE_DELIVERED;
                        }
                    }
                    if b.realtime || b.last_tick_done.is_some_and(|d| d >= c) {
                        r.flags |= resume_flags::TICK_DONE_DELIVERED;
                    }
                    c + 1
                }
                None => 0,
            };
            r.header.tick = next;
            if let Some(d) = b.ticks.get(&next) {
                for (i, s) in d.states.iter().enumerate() {
                    if let Some(s) = s {
                        r.inbox_states[i] = *s;
                        r.inbox_mask |= 1 << i;
                    }
                }
                if let Some(t) = d.truth {
                    r.truth = t;
                    r.flags |= resume_flags::HAS_TRUTH;
                }
            }
        }
        Ok(r)
    }

    /// A replacement fusion gets the scans of the tick it resumes at that were published
    /// before it existed.
    pub(super) fn relay_scans(&mut self, tick: u64) -> Result<(), String> {
        if self.relay_scans.is_none() {
            self.relay_scans = Some(
                publisher::<LidarScan>(self.env.node, self.env.ctx, names::RESUME_SCAN)
                    .map_err(|e| e.to_string())?,
            );
        }
        let p = self.relay_scans.as_ref().ok_or("no relay")?;
        for sc in self.book.scans.iter().flatten().filter(|s| s.header.tick == tick) {
            send_in_place(p, |out: &mut LidarScan| *out = **sc).map_err(|e| e.to_string())?;
        }
        Ok(())
    }

    /// Tick `k` was judged: every recovery in progress is complete, and so is every
    /// partition that has ended before `k`'s time (its agents are in the world again).
    pub(super) fn judged(&mut self, k: u64) {
        for (report, at) in self.procs.recovering.drain(..) {
            self.procs.faults[report].recovered_after_ms = Some(at.elapsed().as_secs_f64() * 1e3);
        }
        let t = k as f64 * self.env.dt_s;
        let faults = &mut self.procs.faults;
        self.procs.cut.retain(|c| {
            let back = c.ended && t >= c.plan.to_s;
            let f = &mut faults[c.report];
            if back && c.degraded {
                f.action = format!("{}; the link was back at tick {k}, the agents stay out", f.action);
            } else if back {
                f.recovered_after_ms = Some(c.at.elapsed().as_secs_f64() * 1e3);
                f.action = format!("{}; its agents rejoined at tick {k}", f.action);
            }
            !back
        });
    }

    /// Partitions in progress: the moment the supervisor's books show the cut-off host's
    /// agents silent (their newest state `fusion`'s [`STALE_TICKS`] behind the newest tick)
    /// is the partition's detection. Then the policy acts as for a dead agent: `restart`
    /// waits for the link to return (a partition has nothing to restart), `degrade` drops
    /// the host's agents from the formation (`AgentLost`, as [`Self::degrade`] does for a
    /// dead one; the survivors re-plan and the referee stops waiting for them), `abort`
    /// ends the run.
    ///
    /// [`STALE_TICKS`]: crate::hosts::STALE_TICKS
    fn watch_cuts(&mut self) -> Waited {
        let opts = self.env.opts;
        let Some(place) = &opts.hosts else { return Ok(()) };
        let b = &self.book;
        let mut seen = Vec::new();
        for (ci, c) in self.procs.cut.iter_mut().enumerate().filter(|(_, c)| !c.seen) {
            // Counted from the cut: an agent whose states lag across its link (a loaded
            // machine) can be STALE_TICKS behind already when the partition begins.
            let from_tick = (c.plan.from_s / self.env.dt_s).round() as u64;
            let silent = b.newest_tick >= from_tick + crate::hosts::STALE_TICKS
                && (0..b.n).filter(|&i| place.agents[i] == c.plan.host).all(|i| {
                    b.last_state[i].is_none_or(|s| s.header.tick + crate::hosts::STALE_TICKS < b.newest_tick)
                });
            if silent {
                c.seen = true;
                self.procs.faults[c.report].detected_after_ms = c.at.elapsed().as_secs_f64() * 1e3;
                seen.push(ci);
            }
        }
        for ci in seen {
            let (report, at, host) = {
                let c = &self.procs.cut[ci];
                (c.report, c.at, c.plan.host)
            };
            match self.procs.plan.on_death {
                OnDeath::Restart => {}
                OnDeath::Abort => {
                    self.procs.faults[report].action = "run aborted".into();
                    return Err(Outcome::Aborted {
                        reason: format!("link:{host} partitioned; policy abort"),
                    });
                }
                OnDeath::Degrade => {
                    let cut_off: Vec<usize> = (0..self.book.n)
                        .filter(|&i| place.agents[i] == host && self.book.lost[i].is_none())
                        .collect();
                    let mut actions = Vec::new();
                    for i in cut_off {
                        self.degrade(i, report, at)?;
                        actions.push(format!("agent {}: {}", i + 1, self.procs.faults[report].action));
                    }
                    self.procs.faults[report].action = actions.join("; ");
                    self.procs.cut[ci].degraded = true;
                }
            }
        }
        Ok(())
    }

    /// Real time across computers: an outage nobody planned (the network between them). When
    /// every agent of the remote host is [`crate::hosts::OUTAGE_AFTER`] behind the newest
    /// tick, a fault `link:1` (cause `outage`, detected by the link) is opened as a
    /// partition's would be, and handled by the same policy; it ends when their states are
    /// fresh again ([`crate::hosts::STALE_TICKS`]), and is recovered at the next judged tick.
    fn watch_outage(&mut self, place: &crate::hosts::Placement) {
        const HOST: u32 = 1;
        let b = &self.book;
        if !b.realtime || place.remote.is_none() {
            return;
        }
        let stale = crate::hosts::STALE_TICKS;
        let theirs: Vec<usize> =
            (0..b.n).filter(|&i| place.agents[i] == HOST && b.lost[i].is_none()).collect();
        let last = theirs.iter().filter_map(|&i| b.last_state[i].map(|s| s.header.tick)).max();
        let fresh =
            theirs.iter().all(|&i| b.last_state[i].is_some_and(|s| s.header.tick + stale >= b.newest_tick));
        let dt_s = self.env.dt_s;
        if let Some(c) = self.procs.cut.iter_mut().find(|c| c.unplanned && !c.ended) {
            if fresh {
                c.ended = true;
                c.plan.to_s = b.newest_tick as f64 * dt_s;
            }
            return;
        }
        let Some(last) = last else { return }; // not started yet
        let outage = (crate::hosts::OUTAGE_AFTER.as_secs_f64() / dt_s).ceil() as u64;
        let silent = !theirs.is_empty()
            && theirs.iter().all(|&i| b.last_state[i].is_none_or(|s| s.header.tick + outage < b.newest_tick));
        if !silent || self.procs.cut.iter().any(|c| c.plan.host == HOST) {
            return;
        }
        let from = last + 1;
        let mut r = FaultReport::new(
            format!("link:{HOST}"),
            0,
            "outage",
            from as f64 * dt_s,
            from,
            self.procs.plan.on_death.name(),
            "the remote host's agents fell silent (the network between the computers)",
        );
        r.detected_by = "link".into();
        self.procs.faults.push(r);
        let behind = Duration::from_secs_f64(b.newest_tick.saturating_sub(from) as f64 * dt_s);
        self.procs.cut.push(super::procs::Cut {
            report: self.procs.faults.len() - 1,
            at: Instant::now().checked_sub(behind).unwrap_or_else(Instant::now),
            plan: crate::faults::Partition { host: HOST, from_s: from as f64 * dt_s, to_s: f64::INFINITY },
            ended: false,
            seen: false,
            degraded: false,
            unplanned: true,
        });
    }

    /// Across hosts, lockstep: what the waiting swarm may have lost on a link, again (the
    /// design is argued in `crate::hosts`): every agent, the target and fusion are asked
    /// (`Resend`) to publish their newest output again — state and scan, truth, the last
    /// tick's commands, estimate and tick-done — through their own publishers. Every reader
    /// drops an exact duplicate of the newest it holds, so a resend of what was not lost
    /// changes nothing.
    pub(super) fn resend(&mut self) {
        let (node, ctx) = (self.env.node, self.env.ctx);
        let run = ctx.run_id;
        self.resends += 1;
        let ask = |who: u32| {
            let mut c = Control::new(ControlKind::Resend, run, self.book.floor, monotonic_ns());
            c.agent_id = who;
            c
        };
        let agents =
            (0..self.book.n).filter(|&i| self.book.live_at(i, self.book.floor)).map(|i| i as u32 + 1);
        for who in agents.chain([TARGET_ID, FUSION_ID]) {
            let _ = send(&self.ports.control, ask(who));
        }
        if let Ok(w) = transport::Wakers::new(node, ctx, &crate::children::wake_roles(self.book.n)) {
            w.wake();
        }
    }

    /// Host `h`'s link died (killed, or on its own): detect, report, and restart it (every
    /// policy but abort); the swarm waits, and the resends fill in what it lost.
    fn link_died(&mut self, h: u32, idx: usize) -> Waited {
        let name = format!("link:{h}");
        let (killed_at, report) = match self.procs.in_flight.remove(&idx) {
            Some(x) => x,
            None => {
                let pid = self.procs.links[h as usize].id();
                let tick = self.book.floor;
                self.procs.faults.push(FaultReport::new(
                    name.clone(),
                    pid,
                    "unexpected",
                    tick as f64 * self.env.dt_s,
                    tick,
                    self.procs.plan.on_death.name(),
                    "",
                ));
                (Instant::now(), self.procs.faults.len() - 1)
            }
        };
        let status = self.procs.links[h as usize].wait().map_or("unknown".to_string(), |s| s.to_string());
        {
            let f = &mut self.procs.faults[report];
            f.detected_after_ms = killed_at.elapsed().as_secs_f64() * 1e3;
            f.detected_by = "link".into();
        }
        // The dead link's ports in its host's services go first: a lossless publisher there
        // must not wait on its dead subscriber.
        if let Ok(c) =
            lasso_core::transport::RunContext::for_host(self.env.ctx.run_id, &self.env.ctx.run_dir, Some(h))
        {
            transport::clean_dead_nodes(&c);
        }
        if self.procs.plan.on_death == OnDeath::Abort {
            self.procs.faults[report].action = "run aborted".into();
            return Err(Outcome::Aborted { reason: format!("{name} exited ({status}); policy abort") });
        }
        self.procs.link_restarts[h as usize] += 1;
        let attempt = self.procs.link_restarts[h as usize];
        if attempt > self.procs.plan.max_restarts {
            self.procs.faults[report].action =
                format!("not restarted: {name} already restarted {} times", attempt - 1);
            return Err(Outcome::Aborted {
                reason: format!(
                    "{name} exited ({status}) more than --max-restarts {}",
                    self.procs.plan.max_restarts
                ),
            });
        }
        std::thread::sleep(self.procs.plan.backoff * 2u32.saturating_pow(attempt - 1));
        let abort = |why: String| Outcome::Aborted { reason: format!("restarting {name}: {why}") };
        let child =
            spawn(&self.env.opts.exe, &self.procs.link_args[h as usize]).map_err(|e| abort(e.to_string()))?;
        let pid = child.id();
        self.procs.links[h as usize] = child;
        // Lockstep waits for what the dead link took (the resends fill it in); real time goes
        // on, the cut-off agents holding their commands until the new link is up.
        let meanwhile =
            if self.book.realtime { "its agents were cut off meanwhile" } else { "the swarm waited" };
        self.procs.faults[report].action = format!("restarted as pid {pid}; {meanwhile}");
        self.procs.recovering.push((report, killed_at));
        Ok(())
    }
}
