//! Supervisor → every process: run control.

use super::Header;
use iceoryx2::prelude::ZeroCopySend;

/// What the supervisor tells every process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlKind {
    /// Every port is connected: start at tick 0 (real time: at `start_mono_ns`).
    Start = 1,
    /// The run is over: exit cleanly.
    Stop = 2,
    /// Degrade mode: agent `agent_id` is dead; from `header.tick` on the formation is the
    /// survivors (issue 5).
    AgentLost = 3,
    /// Across hosts, lockstep (issue 13): something of tick `header.tick` was lost on a
    /// link; agent `agent_id` (0: every process) publishes again what it published for that
    /// tick, if that is its newest output. Exact duplicates are dropped by every reader.
    Resend = 4,
}

/// A control message. Sender is [`super::SUPERVISOR_ID`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("lasso::Control")]
#[repr(C)]
pub struct Control {
    /// Header; tick is the last tick the run needs (Stop), 0 (Start) or the first tick without
    /// the lost agent (AgentLost).
    pub header: Header,
    /// [`ControlKind`] as its wire value.
    pub kind: u32,
    /// AgentLost: the lost agent's id; Resend: the agent asked (0: everyone); otherwise zero.
    pub agent_id: u32,
    /// Real-time mode: CLOCK_MONOTONIC time of tick 0, ns.
    pub start_mono_ns: u64,
}

impl Control {
    /// A control message of `kind` from the supervisor.
    pub fn new(kind: ControlKind, run_id: u64, tick: u64, stamp_ns: u64) -> Control {
        Control {
            header: Header::new(super::SUPERVISOR_ID, run_id, tick, stamp_ns),
            kind: kind as u32,
            agent_id: 0,
            start_mono_ns: 0,
        }
    }

    /// The kind, if known.
    pub fn kind(&self) -> Option<ControlKind> {
        match self.kind {
            1 => Some(ControlKind::Start),
            2 => Some(ControlKind::Stop),
            3 => Some(ControlKind::AgentLost),
            4 => Some(ControlKind::Resend),
            _ => None,
        }
    }
}
