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

use crate::children::{LaunchError, LaunchOptions, Mode, node_name, process_name, role_of, spawn};
use crate::faults::{FaultPlan, FaultReport, KillPhase, OnDeath, Victim};
use iceoryx2::node::NodeView;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{CallbackProgression, NodeState};
use iceoryx2::sample::Sample;
use lasso_core::messages::validate::{RejectCounts, check};
use lasso_core::messages::{
    AgentState, Command, Control, ControlKind, Estimate, FUSION_ID, FusionCheckpoint, Header, LatencyReport,
    LidarScan, PROTOCOL_VERSION, Resume, ResumeRole, SUPERVISOR_ID, TARGET_ID, TargetTruth, TickDone,
    resume_flags,
};
use lasso_core::scenario::{Scenario, SensingMode};
use lasso_core::transport::{
    self, Ipc, IpcNode, RunContext, Waiter, connections, monotonic_ns, names, publisher, send, send_in_place,
    subscriber,
};
use lasso_world::TickRecord;
use lasso_world::outcome::Outcome;
use lasso_world::referee::Referee;
use lasso_world::summary::RunSummary;
use std::collections::BTreeMap;
use std::process::Child;
use std::time::{Duration, Instant};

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

/// The supervisor's subscriptions.
struct Ports {
    state_subs: Vec<Subscriber<Ipc, AgentState, ()>>,
    cmd_subs: Vec<Subscriber<Ipc, Command, ()>>,
    scan_subs: Vec<Subscriber<Ipc, LidarScan, ()>>,
    truth_sub: Subscriber<Ipc, TargetTruth, ()>,
    est_sub: Option<Subscriber<Ipc, Estimate, ()>>,
    tick_sub: Option<Subscriber<Ipc, TickDone, ()>>,
    checkpoint_sub: Subscriber<Ipc, FusionCheckpoint, ()>,
    report_sub: Option<Subscriber<Ipc, LatencyReport, ()>>,
    control: Publisher<Ipc, Control, ()>,
    /// Lockstep: the newest judged tick, to the target (see `LOCKSTEP_WINDOW`).
    judged: Option<(Publisher<Ipc, TickDone, ()>, transport::Wakers)>,
}

type ScanSample = Sample<Ipc, LidarScan, ()>;

/// What the supervisor has seen: enough to referee every tick and to resume any process.
struct Book {
    n: usize,
    run_id: u64,
    realtime: bool,
    ticks: BTreeMap<u64, TickData>,
    /// Ticks below this have been judged; their messages are no longer kept.
    floor: u64,
    last_state: Vec<Option<AgentState>>,
    last_truth: Option<TargetTruth>,
    last_tick_done: Option<u64>,
    /// Fusion's newest checkpoint, held in shared memory (not copied: it is 16 KiB a tick).
    checkpoint: Option<Sample<Ipc, FusionCheckpoint, ()>>,
    scans: Vec<Option<ScanSample>>,
    latest_cmd: Vec<Command>,
    latest_est: Option<Estimate>,
    fusion_rejected: RejectCounts,
    agent_rejected: Vec<RejectCounts>,
    /// The newest tick of any message (a `mid` kill lands when its tick shows up).
    newest_tick: u64,
    /// Degrade mode: the first tick without agent i.
    lost: Vec<Option<u64>>,
}

impl Book {
    fn new(n: usize, run_id: u64, realtime: bool) -> Book {
        Book {
            n,
            run_id,
            realtime,
            ticks: BTreeMap::new(),
            floor: 0,
            last_state: vec![None; n],
            last_truth: None,
            last_tick_done: None,
            checkpoint: None,
            scans: (0..n).map(|_| None).collect(),
            latest_cmd: (1..=n as u32).map(|i| Command { agent_id: i, ..Command::default() }).collect(),
            latest_est: None,
            fusion_rejected: RejectCounts::default(),
            agent_rejected: vec![RejectCounts::default(); n],
            newest_tick: 0,
            lost: vec![None; n],
        }
    }

    fn entry(&mut self, tick: u64) -> &mut TickData {
        let n = self.n;
        self.ticks.entry(tick).or_insert_with(|| TickData::new(n))
    }

    /// Drains every subscription. Every message is checked as the processes check them
    /// (never applying a bad one); ticks already judged are ignored.
    fn pump(&mut self, p: &Ports) {
        let run = self.run_id;
        for i in 0..self.n {
            while let Ok(Some(s)) = p.state_subs[i].receive() {
                if check(&*s, run, i as u32 + 1, None).is_ok() {
                    self.newest_tick = self.newest_tick.max(s.header.tick);
                    self.agent_rejected[i] = s.rejected;
                    if self.last_state[i].is_none_or(|l| s.header.tick >= l.header.tick) {
                        self.last_state[i] = Some(*s);
                    }
                    if s.header.tick >= self.floor {
                        self.entry(s.header.tick).states[i].get_or_insert(*s);
                    }
                }
            }
            while let Ok(Some(c)) = p.cmd_subs[i].receive() {
                if check(&*c, run, FUSION_ID, None).is_ok() && c.agent_id as usize == i + 1 {
                    self.latest_cmd[i] = *c;
                    if !self.realtime && c.header.tick >= self.floor {
                        self.entry(c.header.tick).commands[i].get_or_insert(*c);
                    }
                }
            }
            if let Some(sub) = p.scan_subs.get(i) {
                while let Ok(Some(sc)) = sub.receive() {
                    if check(&*sc, run, i as u32 + 1, None).is_ok() {
                        self.scans[i] = Some(sc);
                    }
                }
            }
        }
        while let Ok(Some(t)) = p.truth_sub.receive() {
            if check(&*t, run, TARGET_ID, None).is_ok() {
                self.newest_tick = self.newest_tick.max(t.header.tick);
                if self.last_truth.is_none_or(|l| t.header.tick >= l.header.tick) {
                    self.last_truth = Some(*t);
                }
                if t.header.tick >= self.floor {
                    self.entry(t.header.tick).truth.get_or_insert(*t);
                }
            }
        }
        if let Some(sub) = &p.est_sub {
            while let Ok(Some(e)) = sub.receive() {
                let valid = e.header.run_id == run
                    && e.header.protocol_version == PROTOCOL_VERSION
                    && e.header.sender_id == FUSION_ID
                    && e.mean.iter().chain(e.covariance.iter().flatten()).all(|v| v.is_finite());
                if valid {
                    self.latest_est = Some(*e);
                    if !self.realtime && e.header.tick >= self.floor {
                        self.entry(e.header.tick).estimate.get_or_insert(*e);
                    }
                }
            }
        }
        if let Some(sub) = &p.tick_sub {
            while let Ok(Some(t)) = sub.receive() {
                if check(&*t, run, FUSION_ID, None).is_ok() {
                    self.fusion_rejected = t.rejected;
                    self.last_tick_done =
                        Some(self.last_tick_done.map_or(t.header.tick, |l| l.max(t.header.tick)));
                }
            }
        }
        while let Ok(Some(cp)) = p.checkpoint_sub.receive() {
            let ours = cp.header.run_id == run
                && cp.header.sender_id == FUSION_ID
                && cp.header.protocol_version == PROTOCOL_VERSION;
            if ours && self.checkpoint.as_ref().is_none_or(|c| cp.header.tick >= c.header.tick) {
                self.checkpoint = Some(cp);
            }
        }
    }

    /// Agent index i is in the formation at `tick`.
    fn live_at(&self, i: usize, tick: u64) -> bool {
        self.lost[i].is_none_or(|from| tick < from)
    }

    fn live_ids(&self, tick: u64) -> Vec<u32> {
        (0..self.n).filter(|&i| self.live_at(i, tick)).map(|i| i as u32 + 1).collect()
    }

    fn states_complete(&self, tick: u64) -> bool {
        self.ticks
            .get(&tick)
            .is_some_and(|d| (0..self.n).all(|i| !self.live_at(i, tick) || d.states[i].is_some()))
    }

    fn world_complete(&self, tick: u64) -> bool {
        self.states_complete(tick) && self.ticks.get(&tick).is_some_and(|d| d.truth.is_some())
    }

    /// What the books lack at `tick`, and the newest tick heard from each process: the
    /// diagnosis of a stall (issue 10).
    fn waiting_for(&self, tick: u64) -> String {
        let d = self.ticks.get(&tick);
        let mut missing: Vec<String> = (0..self.n)
            .filter(|&i| self.live_at(i, tick) && d.is_none_or(|d| d.states[i].is_none()))
            .map(|i| format!("state of agent {}", i + 1))
            .collect();
        if d.is_none_or(|d| d.truth.is_none()) {
            missing.push("truth".into());
        }
        let newest: Vec<String> = (0..self.n)
            .map(|i| {
                let t = self.last_state[i].map_or("none".to_string(), |s| s.header.tick.to_string());
                format!("agent {} {t}", i + 1)
            })
            .chain([format!(
                "target {}",
                self.last_truth.map_or("none".to_string(), |t| t.header.tick.to_string())
            )])
            .chain([format!(
                "fusion {}",
                self.last_tick_done
                    .or(self.checkpoint.as_ref().map(|c| c.header.tick))
                    .map_or("none".to_string(), |t| t.to_string())
            )])
            .collect();
        format!(
            "tick {tick} lacks {}; newest tick heard: {}",
            if missing.is_empty() { "nothing".to_string() } else { missing.join(", ") },
            newest.join(", ")
        )
    }

    fn states_at(&self, tick: u64) -> Vec<AgentState> {
        self.ticks
            .get(&tick)
            .map(|d| (0..self.n).filter(|&i| self.live_at(i, tick)).filter_map(|i| d.states[i]).collect())
            .unwrap_or_default()
    }
}

/// The children and what happens to them.
struct Procs<'a> {
    children: &'a mut Vec<Child>,
    /// The arguments each child was started with (agents, target, fusion, rogue).
    args: Vec<Vec<String>>,
    n: usize,
    plan: FaultPlan,
    /// Scheduled kills: index of the victim, the tick (lockstep) or wall deadline, whether
    /// delivered, the kill's time.
    pending: Vec<(usize, u64, f64)>,
    /// Victim index → (when SIGKILL was sent, its report's index), until detected.
    in_flight: BTreeMap<usize, (Instant, usize)>,
    restarts: Vec<u32>,
    /// Children that died for good (degrade mode): not watched any more.
    gone: Vec<bool>,
    faults: Vec<FaultReport>,
    /// Reports waiting for the swarm's first completed tick after their recovery.
    recovering: Vec<(usize, Instant)>,
    last_node_scan: Instant,
}

fn victim_index(v: Victim, n: usize) -> usize {
    match v {
        Victim::Agent(i) => i as usize - 1,
        Victim::Target => n,
        Victim::Fusion => n + 1,
    }
}

/// Inputs of the supervisor loop that do not change.
struct Env<'a> {
    opts: &'a LaunchOptions,
    ctx: &'a RunContext,
    node: &'a IpcNode,
    waiter: Waiter,
    dt_s: f64,
    lidar: bool,
    /// Real time: CLOCK_MONOTONIC of tick 0, ns.
    start_mono_ns: u64,
}

impl Procs<'_> {
    /// Delivers the kills that are due, from inside the wait: lockstep `mid` kills when
    /// their tick's first message shows up, `boundary` kills when the books hold the whole
    /// world of their tick, real-time kills when the clock passes them.
    fn deliver_kills(&mut self, book: &Book, start_mono_ns: u64) {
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
    fn kill(&mut self, idx: usize, tick: u64, at_s: f64, policy: OnDeath) {
        let pid = self.children[idx].id();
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

    /// Dead children (reaped now) and children whose node iceoryx2 lists dead; each with how
    /// it was found.
    fn find_dead(&mut self, env: &Env<'_>) -> Vec<(usize, &'static str)> {
        let mut dead = Vec::new();
        for (i, c) in self.children.iter_mut().enumerate() {
            if self.gone.get(i).copied().unwrap_or(false) {
                continue;
            }
            if let Ok(Some(_)) = c.try_wait() {
                dead.push((i, "exit"));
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

/// Why the loop stopped waiting.
type Waited = Result<(), Outcome>;

/// The loop's state, borrowed apart so the waiter's closure can pump the books.
struct Loop<'a, 'b> {
    env: Env<'a>,
    ports: Ports,
    book: Book,
    procs: Procs<'b>,
    /// Lazily created publishers of the replacements' resume points.
    resume_pubs: BTreeMap<String, Publisher<Ipc, Resume, ()>>,
    relay_scans: Option<Publisher<Ipc, LidarScan, ()>>,
}

impl Loop<'_, '_> {
    /// Waits until `have` holds, pumping messages; delivers kills, detects deaths and
    /// recovers; watches Ctrl-C and the patience.
    fn wait_for(&mut self, what: &str, have: &dyn Fn(&Book) -> bool) -> Waited {
        let start = Instant::now();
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
            let got = env.waiter.wait(slot, || {
                book.pump(ports);
                procs.deliver_kills(book, start_mono_ns);
                (have(book) || crate::children::interrupted()).then_some(())
            });
            if crate::children::interrupted() {
                return Err(Outcome::Interrupted);
            }
            let dead = self.procs.find_dead(&self.env);
            for (idx, how) in dead {
                self.on_death(idx, how)?;
            }
            if got.is_some() && have(&self.book) {
                return Ok(());
            }
            if !self.procs.in_flight.is_empty() || !self.procs.recovering.is_empty() {
                continue;
            }
            if start.elapsed() > self.env.opts.patience {
                return Err(Outcome::Aborted {
                    reason: format!(
                        "no {what} within {:?} ({})",
                        self.env.opts.patience,
                        self.book.waiting_for(self.book.floor)
                    ),
                });
            }
        }
    }

    /// A child died: detect, report, and recover by the policy.
    fn on_death(&mut self, idx: usize, how: &str) -> Waited {
        let n = self.book.n;
        if idx > n + 1 {
            return Ok(()); // the rogue (tests) may come and go
        }
        let (killed_at, report) = match self.procs.in_flight.remove(&idx) {
            Some(x) => x,
            None => {
                let pid = self.procs.children[idx].id();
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
        let _ = self.procs.children[idx].wait();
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
    fn degrade(&mut self, idx: usize, report: usize, killed_at: Instant) -> Waited {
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
    fn restart(&mut self, idx: usize, report: usize, killed_at: Instant) -> Waited {
        let n = self.book.n;
        let name = process_name(idx, n);
        let role = role_of(idx, n);
        let abort = |why: String| Outcome::Aborted { reason: format!("restarting {name}: {why}") };
        let mut args = self.procs.args[idx].clone();
        args.push("--resume".into());
        let child = spawn(&self.env.opts.exe, &args).map_err(|e| abort(e.to_string()))?;
        let pid = child.id();
        self.procs.children[idx] = child;
        let resume_path = names::resume(&role);
        let start = Instant::now();
        // Its Resume subscriber is the last port it opens.
        loop {
            let subs = connections::<Resume>(self.env.node, self.env.ctx, &resume_path).map_or(0, |c| c.1);
            if subs >= 1 {
                break;
            }
            if let Ok(Some(status)) = self.procs.children[idx].try_wait() {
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
    fn resume_point(&self, idx: usize) -> Result<Resume, String> {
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
    fn relay_scans(&mut self, tick: u64) -> Result<(), String> {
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

    /// A tick was judged: every recovery in progress is complete.
    fn judged(&mut self) {
        for (report, at) in self.procs.recovering.drain(..) {
            self.procs.faults[report].recovered_after_ms = Some(at.elapsed().as_secs_f64() * 1e3);
        }
    }
}

/// What refereeing a run gives besides its summary.
pub(crate) type Refereed = (RunSummary, Option<[f64; 2]>, Vec<LatencyReport>);

/// Referees a started swarm to its end (see the module documentation).
#[allow(clippy::too_many_arguments)]
pub(crate) fn referee_run(
    scenario: &Scenario,
    opts: &LaunchOptions,
    ctx: &RunContext,
    node: &IpcNode,
    children: &mut Vec<Child>,
    args: Vec<Vec<String>>,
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
    crate::children::handshake(scenario, ctx, node, children, opts.patience, realtime)?;
    // Real time: every process starts its clock at the same instant, a little ahead.
    let start_mono_ns = if realtime { monotonic_ns() + 100_000_000 } else { 0 };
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
        },
        resume_pubs: BTreeMap::new(),
        relay_scans: None,
    };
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
        let ended = referee.tick(k, &states, &truth, &commands, &next, estimate.as_ref(), observe);
        lp.judged();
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
    Ok((summary, tick_us, reports.into_iter().flatten().collect()))
}
