//! What a recording holds: plain, serde-encoded copies of the wire messages of every tick,
//! and the run's header and final frames. Field names and units are the wire messages'.

use lasso_core::messages::{AgentState, Command, Estimate, Header, LatencyReport, Phase, TargetTruth};
use lasso_core::messages::{FUSION_ID, TARGET_ID};
use lasso_core::obstacle::TrackSnapshot;
use lasso_world::TickRecord;
use lasso_world::diagnostics::Diagnostics;
use serde::{Deserialize, Serialize};

/// The recording's first frame: what ran, with which scenario and which build.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingHeader {
    /// [`super::FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// The lasso version that wrote it.
    pub lasso_version: String,
    /// The wire protocol version of the messages recorded.
    pub protocol_version: u32,
    /// `sim`, `run lockstep` or `run realtime`.
    pub source: String,
    /// The run id (0 for `sim`).
    pub run_id: u64,
    /// When the recording started, s since the Unix epoch (informative only).
    pub created_unix_s: u64,
    /// The full scenario, as `lasso scenario` prints it.
    pub scenario_toml: String,
}

/// One agent's state (an [`AgentState`] without its rejection counts).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AgentRecord {
    /// 1-based agent id.
    pub agent_id: u32,
    /// Position, m.
    pub position_m: [f64; 2],
    /// Speed, m/s.
    pub speed_mps: f64,
    /// Heading, rad.
    pub heading_rad: f64,
    /// u_α applied over the step that led here, rad/s.
    pub applied_u_alpha_radps: f64,
    /// u_V applied over the step that led here, m/s².
    pub applied_u_v_mps2: f64,
    /// Local limits that acted over that step (`limit_flags` bits).
    pub limit_flags: u32,
    /// The agent's monotonic stamp, ns (0 in `sim`).
    pub stamp_ns: u64,
}

/// The target's true state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TruthRecord {
    /// Centre, m.
    pub position_m: [f64; 2],
    /// Speed, m/s.
    pub speed_mps: f64,
    /// Heading, rad.
    pub heading_rad: f64,
    /// Lateral acceleration, m/s².
    pub lateral_accel_mps2: f64,
    /// Radius, m.
    pub radius_m: f64,
    /// The target's monotonic stamp, ns.
    pub stamp_ns: u64,
}

/// One command of fusion to one agent.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CommandRecord {
    /// The agent, 1-based.
    pub agent_id: u32,
    /// Phase wire value (0 caging, 1 gripping).
    pub phase: u32,
    /// `command_flags` bits.
    pub flags: u32,
    /// u_α, rad/s.
    pub u_alpha_radps: f64,
    /// u_V, m/s².
    pub u_v_mps2: f64,
    /// Fusion's stamp when it computed the command, ns.
    pub stamp_ns: u64,
    /// Stamp of the newest input it was computed from, ns (now − this is the latency).
    pub input_stamp_ns: u64,
}

/// Fusion's estimate, with the lidar fix it took in (the scans' summary).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EstimateRecord {
    /// The filter is initialised.
    pub valid: bool,
    /// This tick's scans gave a fix.
    pub fix_valid: bool,
    /// The estimate drove this tick's guidance.
    pub driving: bool,
    /// The fix (r_X m, θ_X rad).
    pub fix: [f64; 2],
    /// Mean (r_X m, θ_X rad, V_r,X m/s, V_θ,X m/s).
    pub mean: [f64; 4],
    /// Covariance of the mean.
    pub covariance: [[f64; 4]; 4],
    /// Fixes so far.
    pub fixes: u64,
    /// Scan ticks without a fix so far.
    pub missed_fixes: u64,
    /// Fusion's stamp, ns.
    pub stamp_ns: u64,
}

/// One tick as the referee saw it (a [`TickRecord`] without its derived diagnostics).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TickFrame {
    /// k.
    pub tick: u64,
    /// k · dt, s.
    pub t_s: f64,
    /// Phase wire value.
    pub phase: u32,
    /// Agent states at k.
    pub states: Vec<AgentRecord>,
    /// Target truth at k.
    pub truth: TruthRecord,
    /// Commands for k → k + 1.
    pub commands: Vec<CommandRecord>,
    /// Agent states at k + 1 (carrying the controls applied).
    pub next_states: Vec<AgentRecord>,
    /// Fusion's estimate after k (lidar mode).
    pub estimate: Option<EstimateRecord>,
    /// Fusion's obstacle tracks after k (lidar mode with clustering, `sim` only). Not in the
    /// tick's own frame: a [`TracksFrame`] after it carries them when there are any, so a
    /// recording without tracks is byte for byte what it was before they were recorded, and
    /// an older reader skips their frames.
    #[serde(skip)]
    pub tracks: Vec<TrackSnapshot>,
}

/// The obstacle tracks of one tick ([`super::Kind::Tracks`]), written right after its
/// [`TickFrame`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TracksFrame {
    /// k, the tick they belong to.
    pub tick: u64,
    /// Every track after tick k.
    pub tracks: Vec<TrackSnapshot>,
}

/// One control process's timing report (a [`LatencyReport`]), µs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LatencyRecord {
    /// The sender: an agent (1-based), the target (`TARGET_ID`) or fusion (`FUSION_ID`).
    pub agent_id: u32,
    /// Commands received.
    pub count: u64,
    /// Physics ticks that started more than a period late.
    pub deadline_misses: u64,
    /// Ticks flown on a held command.
    pub held_ticks: u64,
    /// Ticks flown straight.
    pub straight_ticks: u64,
    /// Input stamp → command at the agent: median, µs.
    pub p50_us: f64,
    /// 90th percentile, µs.
    pub p90_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Maximum, µs.
    pub max_us: f64,
    /// Fusion → agent hop: median, µs.
    pub hop_p50_us: f64,
    /// Fusion → agent hop: 99th percentile, µs (NaN: not measured).
    pub hop_p99_us: f64,
    /// Worst lateness of a period (fusion: newest input → commands out), µs.
    pub worst_late_us: f64,
    /// Heap allocations during the periods (`None`: not counted).
    pub hot_path_allocations: Option<u64>,
    /// A real-time run's report (else lockstep).
    pub realtime: bool,
    /// Ticks per window of the series.
    pub window_ticks: u64,
    /// Samples per bucket of [`lasso_core::latency::bucket_upper_us`].
    pub buckets: Vec<u32>,
    /// Worst latency per window, µs.
    pub window_max_us: Vec<f32>,
    /// Worst lateness per window, µs.
    pub window_late_us: Vec<f32>,
}

impl LatencyRecord {
    /// The sender as people name it: `agent 3`, `target`, `fusion`.
    pub fn process(&self) -> String {
        match self.agent_id {
            lasso_core::messages::TARGET_ID => "target".into(),
            lasso_core::messages::FUSION_ID => "fusion".into(),
            i => format!("agent {i}"),
        }
    }

    /// An agent's report (not the target's or fusion's).
    pub fn is_agent(&self) -> bool {
        self.agent_id < lasso_core::messages::TARGET_ID
    }

    /// The cumulative distribution from the buckets: (upper edge µs, % of samples at or
    /// below), one point per non-empty bucket.
    pub fn cdf(&self) -> Vec<(f64, f64)> {
        let total: u64 = self.buckets.iter().map(|&c| u64::from(c)).sum();
        let mut acc = 0u64;
        let mut out = Vec::new();
        for (i, &c) in self.buckets.iter().enumerate() {
            if c > 0 {
                acc += u64::from(c);
                out.push((lasso_core::latency::bucket_upper_us(i), 100.0 * acc as f64 / total as f64));
            }
        }
        out
    }
}

impl From<&AgentState> for AgentRecord {
    fn from(s: &AgentState) -> Self {
        AgentRecord {
            agent_id: s.header.sender_id,
            position_m: s.position_m,
            speed_mps: s.speed_mps,
            heading_rad: s.heading_rad,
            applied_u_alpha_radps: s.applied_u_alpha_radps,
            applied_u_v_mps2: s.applied_u_v_mps2,
            limit_flags: s.limit_flags,
            stamp_ns: s.header.stamp_ns,
        }
    }
}

impl AgentRecord {
    /// The wire message of tick `tick` of run `run_id`.
    pub fn to_message(&self, run_id: u64, tick: u64) -> AgentState {
        AgentState {
            header: Header::new(self.agent_id, run_id, tick, self.stamp_ns),
            position_m: self.position_m,
            speed_mps: self.speed_mps,
            heading_rad: self.heading_rad,
            applied_u_alpha_radps: self.applied_u_alpha_radps,
            applied_u_v_mps2: self.applied_u_v_mps2,
            limit_flags: self.limit_flags,
            ..AgentState::default()
        }
    }
}

impl From<&TargetTruth> for TruthRecord {
    fn from(t: &TargetTruth) -> Self {
        TruthRecord {
            position_m: t.position_m,
            speed_mps: t.speed_mps,
            heading_rad: t.heading_rad,
            lateral_accel_mps2: t.lateral_accel_mps2,
            radius_m: t.radius_m,
            stamp_ns: t.header.stamp_ns,
        }
    }
}

impl TruthRecord {
    /// The wire message.
    pub fn to_message(&self, run_id: u64, tick: u64) -> TargetTruth {
        TargetTruth {
            header: Header::new(TARGET_ID, run_id, tick, self.stamp_ns),
            position_m: self.position_m,
            speed_mps: self.speed_mps,
            heading_rad: self.heading_rad,
            lateral_accel_mps2: self.lateral_accel_mps2,
            radius_m: self.radius_m,
        }
    }
}

impl From<&Command> for CommandRecord {
    fn from(c: &Command) -> Self {
        CommandRecord {
            agent_id: c.agent_id,
            phase: c.phase,
            flags: c.flags,
            u_alpha_radps: c.u_alpha_radps,
            u_v_mps2: c.u_v_mps2,
            stamp_ns: c.header.stamp_ns,
            input_stamp_ns: c.input_stamp_ns,
        }
    }
}

impl CommandRecord {
    /// The wire message.
    pub fn to_message(&self, run_id: u64, tick: u64) -> Command {
        Command {
            header: Header::new(FUSION_ID, run_id, tick, self.stamp_ns),
            agent_id: self.agent_id,
            phase: self.phase,
            flags: self.flags,
            reserved: 0,
            input_stamp_ns: self.input_stamp_ns,
            u_alpha_radps: self.u_alpha_radps,
            u_v_mps2: self.u_v_mps2,
        }
    }
}

impl From<&Estimate> for EstimateRecord {
    fn from(e: &Estimate) -> Self {
        EstimateRecord {
            valid: e.valid == 1,
            fix_valid: e.fix_valid == 1,
            driving: e.driving == 1,
            fix: e.fix,
            mean: e.mean,
            covariance: e.covariance,
            fixes: e.fixes,
            missed_fixes: e.missed_fixes,
            stamp_ns: e.header.stamp_ns,
        }
    }
}

impl EstimateRecord {
    /// The wire message.
    pub fn to_message(&self, run_id: u64, tick: u64) -> Estimate {
        Estimate {
            header: Header::new(FUSION_ID, run_id, tick, self.stamp_ns),
            valid: u32::from(self.valid),
            fix_valid: u32::from(self.fix_valid),
            driving: u32::from(self.driving),
            reserved: 0,
            fix: self.fix,
            mean: self.mean,
            covariance: self.covariance,
            fixes: self.fixes,
            missed_fixes: self.missed_fixes,
        }
    }

    /// Standard deviations of the four components.
    pub fn sigmas(&self) -> [f64; 4] {
        [0, 1, 2, 3].map(|i| self.covariance[i][i].max(0.0).sqrt())
    }
}

impl From<&LatencyReport> for LatencyRecord {
    fn from(r: &LatencyReport) -> Self {
        let windows = (r.windows as usize).min(lasso_core::latency::LATENCY_WINDOWS);
        LatencyRecord {
            agent_id: r.header.sender_id,
            count: r.count,
            deadline_misses: r.deadline_misses,
            held_ticks: r.held_ticks,
            straight_ticks: r.straight_ticks,
            p50_us: r.p50_us,
            p90_us: r.p90_us,
            p99_us: r.p99_us,
            max_us: r.max_us,
            hop_p50_us: r.hop_p50_us,
            hop_p99_us: r.hop_p99_us,
            worst_late_us: r.worst_late_us,
            hot_path_allocations: (r.hot_path_allocations != u64::MAX).then_some(r.hot_path_allocations),
            realtime: r.realtime == 1,
            window_ticks: r.window_ticks,
            buckets: r.buckets.to_vec(),
            window_max_us: r.window_max_us[..windows].to_vec(),
            window_late_us: r.window_late_us[..windows].to_vec(),
        }
    }
}

impl TickFrame {
    /// The frame of one tick record.
    pub fn of(r: &TickRecord<'_>) -> TickFrame {
        TickFrame {
            tick: r.tick,
            t_s: r.t_s,
            phase: r.phase as u32,
            states: r.states.iter().map(AgentRecord::from).collect(),
            truth: TruthRecord::from(r.truth),
            commands: r.commands.iter().map(CommandRecord::from).collect(),
            next_states: r.next_states.iter().map(AgentRecord::from).collect(),
            estimate: r.estimate.map(EstimateRecord::from),
            tracks: r.tracks.to_vec(),
        }
    }

    /// The wire messages again, to be viewed as a [`TickRecord`] with [`TickMessages::record`].
    pub fn to_messages(&self, run_id: u64) -> TickMessages {
        let k = self.tick;
        TickMessages {
            tick: k,
            t_s: self.t_s,
            phase: Phase::from_wire(self.phase).unwrap_or(Phase::Caging),
            states: self.states.iter().map(|s| s.to_message(run_id, k)).collect(),
            truth: self.truth.to_message(run_id, k),
            commands: self.commands.iter().map(|c| c.to_message(run_id, k)).collect(),
            next_states: self.next_states.iter().map(|s| s.to_message(run_id, k + 1)).collect(),
            estimate: self.estimate.map(|e| e.to_message(run_id, k)),
            tracks: self.tracks.clone(),
        }
    }
}

/// A recorded tick as owned wire messages.
#[derive(Debug, Clone)]
pub struct TickMessages {
    tick: u64,
    t_s: f64,
    phase: Phase,
    states: Vec<AgentState>,
    truth: TargetTruth,
    commands: Vec<Command>,
    next_states: Vec<AgentState>,
    estimate: Option<Estimate>,
    tracks: Vec<TrackSnapshot>,
}

impl TickMessages {
    /// The tick as the engine's observer saw it, its diagnostics computed as the referee
    /// computes them (weights `lambda`).
    pub fn record(&self, lambda: &[f64]) -> TickRecord<'_> {
        let diag = Diagnostics::of(&self.states, &self.truth, lambda);
        TickRecord {
            nees: lasso_world::tick::nees_of(self.estimate.as_ref(), &diag),
            tick: self.tick,
            t_s: self.t_s,
            phase: self.phase,
            states: &self.states,
            truth: &self.truth,
            commands: &self.commands,
            next_states: &self.next_states,
            estimate: self.estimate.as_ref(),
            tracks: &self.tracks,
            diag,
        }
    }
}
