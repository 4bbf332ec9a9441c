//! Fusion → supervisor → replacements: what a killed process needs to resume exactly
//! (issue 5). Fusion checkpoints its whole state every tick *before* it publishes that
//! tick's outputs; the supervisor keeps the newest checkpoint and every message it has seen,
//! and hands a replacement process one [`Resume`] with its restart point and the messages
//! addressed to it that it missed while it was down.

use super::{AgentState, Command, Estimate, Header, TargetTruth, TickDone};
use crate::scenario::MAX_AGENTS;
use iceoryx2::prelude::ZeroCopySend;

/// Rest lengths a checkpoint holds: the 2n − 3 edges of the rigid graph for n ≤ MAX_AGENTS.
pub const MAX_EDGES: usize = 2 * MAX_AGENTS;

/// Fusion's complete state after tick `header.tick`, and the outputs of that tick. With
/// it, a restarted fusion continues bit for bit where the killed one stopped.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("lasso::FusionCheckpoint")]
#[repr(C)]
pub struct FusionCheckpoint {
    /// Sender is [`super::FUSION_ID`]; the tick whose step this follows.
    pub header: Header,
    /// Bit i − 1 set: agent i is in the formation (degrade mode drops agents).
    pub live_mask: u64,
    /// 1 when the EKF has been initialised.
    pub ekf_valid: u32,
    /// 1 when the rest lengths have been taken.
    pub rest_valid: u32,
    /// 1 when `prev_states` holds the states of the previous tick.
    pub prev_valid: u32,
    /// Live agents (the length of `last`, `prev_states` and `commands`).
    pub n_live: u32,
    /// Rest lengths taken so far (≤ [`MAX_EDGES`]).
    pub n_rest: u32,
    /// 1 when `estimate` is an output of this tick (lidar mode).
    pub has_estimate: u32,
    /// EKF mean: (r, θ, V_r, V_θ) of SPEC §9, then a_B (or its placeholder).
    pub ekf_mean: [f64; 5],
    /// EKF covariance of the five.
    pub ekf_covariance: [[f64; 5]; 5],
    /// The estimator's counters: fixes, missed fixes, filter errors.
    pub counters: [u64; 3],
    /// Messages fusion has rejected so far, by reason.
    pub rejected: [u64; 6],
    /// Rest lengths of the rigid graph's edges, m.
    pub rest_lengths: [f64; MAX_EDGES],
    /// The last command of every live agent (u_α, u_V).
    pub last: [[f64; 2]; MAX_AGENTS],
    /// The live agents' states at this tick (the next step's "previous states").
    pub prev_states: [AgentState; MAX_AGENTS],
    /// This tick's commands, live agents in id order.
    pub commands: [Command; MAX_AGENTS],
    /// This tick's estimate.
    pub estimate: Estimate,
    /// This tick's tick-done.
    pub tick_done: TickDone,
}

impl Default for FusionCheckpoint {
    fn default() -> Self {
        FusionCheckpoint {
            header: Header::default(),
            live_mask: 0,
            ekf_valid: 0,
            rest_valid: 0,
            prev_valid: 0,
            n_live: 0,
            n_rest: 0,
            has_estimate: 0,
            ekf_mean: [0.0; 5],
            ekf_covariance: [[0.0; 5]; 5],
            counters: [0; 3],
            rejected: [0; 6],
            rest_lengths: [0.0; MAX_EDGES],
            last: [[0.0; 2]; MAX_AGENTS],
            prev_states: [AgentState::default(); MAX_AGENTS],
            commands: [Command::default(); MAX_AGENTS],
            estimate: Estimate::default(),
            tick_done: TickDone::default(),
        }
    }
}

/// Which process a [`Resume`] is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ResumeRole {
    /// An agent: `agent_state` is its last published state.
    Agent = 1,
    /// The target: `truth` is its last published truth.
    Target = 2,
    /// Fusion: `checkpoint` is its last checkpoint.
    Fusion = 3,
}

/// Bits of [`Resume::flags`].
pub mod resume_flags {
    /// `command` is the command for the agent's last published state (agent).
    pub const HAS_COMMAND: u32 = 1;
    /// `truth` is the target's truth of the agent's next tick (agent), or of the tick after
    /// the checkpoint (fusion).
    pub const HAS_TRUTH: u32 = 2;
    /// Fusion's tick-done of the target's last published tick has been seen (target).
    pub const HAS_TICK_DONE: u32 = 4;
    /// `checkpoint` is valid (fusion; without it, fusion starts from tick 0).
    pub const HAS_CHECKPOINT: u32 = 8;
    /// The estimate of the checkpoint's tick was already delivered (fusion).
    pub const ESTIMATE_DELIVERED: u32 = 16;
    /// `next_command` is the command for the tick after the agent's last state: the killed
    /// agent had half-sent its next state (the supervisor had not seen it, fusion had).
    pub const HAS_NEXT_COMMAND: u32 = 64;
    /// The tick-done of the checkpoint's tick was already delivered (fusion).
    pub const TICK_DONE_DELIVERED: u32 = 32;
}

/// Supervisor → a replacement process: where to resume and what it missed.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("lasso::Resume")]
#[repr(C)]
pub struct Resume {
    /// Sender is [`super::SUPERVISOR_ID`]; tick is the tick to resume at.
    pub header: Header,
    /// [`ResumeRole`] as its wire value.
    pub role: u32,
    /// [`resume_flags`] bits.
    pub flags: u32,
    /// Real time: CLOCK_MONOTONIC time of tick 0, ns (the replacement's clock).
    pub start_mono_ns: u64,
    /// Target: the newest tick whose tick-done the supervisor has seen (`u64::MAX`: none).
    pub tick_done_upto: u64,
    /// Target: the newest tick the supervisor has judged (`u64::MAX`: none); see
    /// [`crate::transport::LOCKSTEP_WINDOW`].
    pub judged_tick: u64,
    /// Fusion: bit i − 1 set when the command of agent i of the checkpoint's tick was already
    /// delivered (the replacement publishes only the others).
    pub commands_delivered: u64,
    /// Fusion: bit i − 1 set when `inbox_states[i − 1]` holds agent i's state of the tick
    /// after the checkpoint.
    pub inbox_mask: u64,
    /// Agent: its last published state.
    pub agent_state: AgentState,
    /// Agent: the command for that state.
    pub command: Command,
    /// Agent: the command for the tick after that state.
    pub next_command: Command,
    /// Agent: the truth of its next tick; target: its last published truth; fusion: the
    /// truth of the tick after the checkpoint.
    pub truth: TargetTruth,
    /// Fusion: its last checkpoint.
    pub checkpoint: FusionCheckpoint,
    /// Fusion: agents' states of the tick after the checkpoint, id order.
    pub inbox_states: [AgentState; MAX_AGENTS],
}

impl Default for Resume {
    fn default() -> Self {
        Resume {
            header: Header::default(),
            role: 0,
            flags: 0,
            start_mono_ns: 0,
            tick_done_upto: u64::MAX,
            judged_tick: u64::MAX,
            commands_delivered: 0,
            inbox_mask: 0,
            agent_state: AgentState::default(),
            command: Command::default(),
            next_command: Command::default(),
            truth: TargetTruth::default(),
            checkpoint: FusionCheckpoint::default(),
            inbox_states: [AgentState::default(); MAX_AGENTS],
        }
    }
}

impl Resume {
    /// Whether flag `bit` is set.
    pub fn has(&self, bit: u32) -> bool {
        self.flags & bit != 0
    }
}
