//! Fusion → agent: the commanded controls for one agent.

use super::Header;
use iceoryx2::prelude::ZeroCopySend;

/// The guidance phase (SPEC §5–6).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Phase {
    /// Caging: every agent uses the pseudoinverse solution.
    Caging = 0,
    /// Gripping: the end agents use the grip law (SPEC §6).
    Gripping = 1,
}

impl Phase {
    /// The phase from its wire value; unknown values are `None`.
    pub fn from_wire(v: u32) -> Option<Phase> {
        match v {
            0 => Some(Phase::Caging),
            1 => Some(Phase::Gripping),
            _ => None,
        }
    }

    /// Lower-case name, as in CSV and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Caging => "caging",
            Phase::Gripping => "gripping",
        }
    }
}

/// Bits of [`Command::flags`]: what the guidance could not do this tick and how it coped.
pub mod command_flags {
    /// The caging system was rank-deficient or unsolvable; the last command is held.
    pub const CAGING_SINGULAR: u32 = 1;
    /// The grip 2 × 2 system of this agent was singular; this agent holds its last command.
    pub const GRIP_SINGULAR: u32 = 2;
    /// The cone function was undefined (no relative velocity); the last command is held.
    pub const CONE_UNDEFINED: u32 = 4;
    /// No estimate of the target exists yet (or `before_feedback = "hold"`); the agent holds
    /// its course (zero command).
    pub const NO_ESTIMATE: u32 = 8;
    /// An obstacle avoidance row (SPEC §13) acted on this agent's command.
    pub const AVOIDING: u32 = 16;
    /// The flags that mean degenerate geometry (counted as `degenerate_steps`).
    pub const DEGENERATE: u32 = CAGING_SINGULAR | GRIP_SINGULAR | CONE_UNDEFINED;
}

/// The controls fusion commands to one agent for the step from `header.tick` to the next.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("lasso::Command")]
#[repr(C)]
pub struct Command {
    /// Sender is [`super::FUSION_ID`]; tick is the tick the command applies from.
    pub header: Header,
    /// The agent this command is for (1-based).
    pub agent_id: u32,
    /// [`Phase`] as its wire value.
    pub phase: u32,
    /// [`command_flags`] bits.
    pub flags: u32,
    /// Padding, zero.
    pub reserved: u32,
    /// Stamp of the newest input this command was computed from, ns (latency, issue 4).
    pub input_stamp_ns: u64,
    /// Turn-rate command u_α, rad/s.
    pub u_alpha_radps: f64,
    /// Speed-rate command u_V, m/s².
    pub u_v_mps2: f64,
}

impl Command {
    /// The f64 fields in the hash order of SPEC §12.
    pub fn hash_fields(&self) -> [f64; 2] {
        [self.u_alpha_radps, self.u_v_mps2]
    }
}
