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
}

/// A control message. Sender is [`super::SUPERVISOR_ID`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("lasso::Control")]
#[repr(C)]
pub struct Control {
    /// Header; tick is the last tick the run needs (Stop) or 0 (Start).
    pub header: Header,
    /// [`ControlKind`] as its wire value.
    pub kind: u32,
    /// Padding, zero.
    pub reserved: u32,
    /// Real-time mode: CLOCK_MONOTONIC time of tick 0, ns.
    pub start_mono_ns: u64,
}

impl Control {
    /// The kind, if known.
    pub fn kind(&self) -> Option<ControlKind> {
        match self.kind {
            1 => Some(ControlKind::Start),
            2 => Some(ControlKind::Stop),
            _ => None,
        }
    }
}
