//! The supervisor's books: its subscriptions and everything it has received, checked,
//! tick by tick; enough to referee every tick and to resume any process.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::sample::Sample;
use lasso_core::messages::validate::{RejectCounts, check};
use lasso_core::messages::{
    AgentState, Command, Control, Estimate, FUSION_ID, FusionCheckpoint, LatencyReport, LidarScan,
    PROTOCOL_VERSION, TARGET_ID, TargetTruth, TickDone,
};
use lasso_core::transport::{self, Ipc};
use std::collections::BTreeMap;

/// Everything received for one tick.
#[derive(Debug, Clone, Default)]
pub(super) struct TickData {
    pub(super) states: Vec<Option<AgentState>>,
    pub(super) truth: Option<TargetTruth>,
    pub(super) commands: Vec<Option<Command>>,
    pub(super) estimate: Option<Estimate>,
}

impl TickData {
    pub(super) fn new(n: usize) -> Self {
        TickData { states: vec![None; n], truth: None, commands: vec![None; n], estimate: None }
    }
}

/// The supervisor's subscriptions.
pub(super) struct Ports {
    pub(super) state_subs: Vec<Subscriber<Ipc, AgentState, ()>>,
    pub(super) cmd_subs: Vec<Subscriber<Ipc, Command, ()>>,
    pub(super) scan_subs: Vec<Subscriber<Ipc, LidarScan, ()>>,
    pub(super) truth_sub: Subscriber<Ipc, TargetTruth, ()>,
    pub(super) est_sub: Option<Subscriber<Ipc, Estimate, ()>>,
    pub(super) tick_sub: Option<Subscriber<Ipc, TickDone, ()>>,
    pub(super) checkpoint_sub: Subscriber<Ipc, FusionCheckpoint, ()>,
    pub(super) report_sub: Option<Subscriber<Ipc, LatencyReport, ()>>,
    pub(super) control: Publisher<Ipc, Control, ()>,
    /// Lockstep: the newest judged tick, to the target (see `LOCKSTEP_WINDOW`).
    pub(super) judged: Option<(Publisher<Ipc, TickDone, ()>, transport::Wakers)>,
}

pub(super) type ScanSample = Sample<Ipc, LidarScan, ()>;

/// What the supervisor has seen: enough to referee every tick and to resume any process.
pub(super) struct Book {
    pub(super) n: usize,
    pub(super) run_id: u64,
    pub(super) realtime: bool,
    pub(super) ticks: BTreeMap<u64, TickData>,
    /// Ticks below this have been judged; their messages are no longer kept.
    pub(super) floor: u64,
    pub(super) last_state: Vec<Option<AgentState>>,
    pub(super) last_truth: Option<TargetTruth>,
    pub(super) last_tick_done: Option<u64>,
    /// Fusion's newest checkpoint, held in shared memory (not copied: it is 16 KiB a tick).
    pub(super) checkpoint: Option<Sample<Ipc, FusionCheckpoint, ()>>,
    pub(super) scans: Vec<Option<ScanSample>>,
    pub(super) latest_cmd: Vec<Command>,
    pub(super) latest_est: Option<Estimate>,
    pub(super) fusion_rejected: RejectCounts,
    pub(super) agent_rejected: Vec<RejectCounts>,
    /// The newest tick of any message (a `mid` kill lands when its tick shows up).
    pub(super) newest_tick: u64,
    /// Degrade mode: the first tick without agent i.
    pub(super) lost: Vec<Option<u64>>,
}

impl Book {
    pub(super) fn new(n: usize, run_id: u64, realtime: bool) -> Book {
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

    pub(super) fn entry(&mut self, tick: u64) -> &mut TickData {
        let n = self.n;
        self.ticks.entry(tick).or_insert_with(|| TickData::new(n))
    }

    /// Drains every subscription. Every message is checked as the processes check them
    /// (never applying a bad one); ticks already judged are ignored.
    pub(super) fn pump(&mut self, p: &Ports) {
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
    pub(super) fn live_at(&self, i: usize, tick: u64) -> bool {
        self.lost[i].is_none_or(|from| tick < from)
    }

    pub(super) fn live_ids(&self, tick: u64) -> Vec<u32> {
        (0..self.n).filter(|&i| self.live_at(i, tick)).map(|i| i as u32 + 1).collect()
    }

    pub(super) fn states_complete(&self, tick: u64) -> bool {
        self.ticks
            .get(&tick)
            .is_some_and(|d| (0..self.n).all(|i| !self.live_at(i, tick) || d.states[i].is_some()))
    }

    pub(super) fn world_complete(&self, tick: u64) -> bool {
        self.states_complete(tick) && self.ticks.get(&tick).is_some_and(|d| d.truth.is_some())
    }

    /// What the books lack at `tick`, and the newest tick heard from each process: the
    /// diagnosis of a stall (issue 10).
    pub(super) fn waiting_for(&self, tick: u64) -> String {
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

    pub(super) fn states_at(&self, tick: u64) -> Vec<AgentState> {
        self.ticks
            .get(&tick)
            .map(|d| (0..self.n).filter(|&i| self.live_at(i, tick)).filter_map(|i| d.states[i]).collect())
            .unwrap_or_default()
    }
}
