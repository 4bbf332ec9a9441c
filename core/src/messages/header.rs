//! The header every wire message starts with.

use iceoryx2::prelude::ZeroCopySend;

/// The wire protocol version; bump on any change of a message layout or meaning.
pub const PROTOCOL_VERSION: u32 = 1;

/// Sender id of the target process (agents are 1..=n).
pub const TARGET_ID: u32 = 1000;
/// Sender id of the fusion process.
pub const FUSION_ID: u32 = 1001;
/// Sender id of the supervisor.
pub const SUPERVISOR_ID: u32 = 1002;

/// Common header: who sent it, for which run and tick, and when.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("lasso::Header")]
#[repr(C)]
pub struct Header {
    /// [`PROTOCOL_VERSION`] of the sender.
    pub protocol_version: u32,
    /// Agent id (1-based), [`TARGET_ID`], [`FUSION_ID`] or [`SUPERVISOR_ID`].
    pub sender_id: u32,
    /// The run this message belongs to.
    pub run_id: u64,
    /// The simulation tick the message describes (tick k is time k·dt).
    pub tick: u64,
    /// Monotonic timestamp of the sender, ns (0 in the in-process engine, which has no clock).
    pub stamp_ns: u64,
}

impl Header {
    /// A header of the current protocol version.
    pub fn new(sender_id: u32, run_id: u64, tick: u64, stamp_ns: u64) -> Self {
        Header { protocol_version: PROTOCOL_VERSION, sender_id, run_id, tick, stamp_ns }
    }
}
