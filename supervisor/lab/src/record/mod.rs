//! The flight recorder: an append-only file of checksummed frames, one per tick, behind a
//! header with the scenario and the versions, and ending with the run's latency reports,
//! faults and summary.
//!
//! # Format
//!
//! ```text
//! file   = "LASSOREC" format_version:u32le frame*
//! frame  = payload_len:u32le kind:u8 crc32(kind ‖ payload):u32le payload
//! ```
//!
//! The first frame is the [`RecordingHeader`]; then one [`TickFrame`] per tick, each followed
//! by a [`TracksFrame`] when fusion had obstacle tracks after it (lidar with clustering); at the end
//! the latency reports (real time), any faults ([`lasso_processes::faults::FaultReport`]) and the summary (its JSON text, so
//! that fields added to the summary need no change here). Payloads are bincode
//! ([`codec`]). Every frame is written whole with one `write` (no user-space buffer), so a
//! process killed at any moment leaves every frame it finished in the file; a reader stops
//! at the first frame that is short or fails its checksum and says where ([`End`]).
//! Unknown kinds are skipped, so a newer writer's extra frames do not stop an older reader.

pub mod codec;
mod frames;
mod reader;
mod writer;

pub use frames::{
    AgentRecord, CommandRecord, EstimateRecord, LatencyRecord, RecordingHeader, TickFrame, TickMessages,
    TracksFrame, TruthRecord,
};
pub use reader::{End, ReadError, Recording, read, read_bytes};
pub use writer::{Recorder, RunRecorder};

/// The file's first eight bytes.
pub const MAGIC: &[u8; 8] = b"LASSOREC";
/// The format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 2;
/// Bytes before the first frame: the magic and the format version.
pub const PREAMBLE_BYTES: usize = 12;
/// Bytes of a frame before its payload: length, kind and checksum.
pub const FRAME_HEAD_BYTES: usize = 9;

/// What a frame holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Kind {
    /// [`RecordingHeader`].
    Header = 1,
    /// [`TickFrame`].
    Tick = 2,
    /// `Vec<LatencyRecord>`, one per agent.
    Latency = 3,
    /// [`lasso_processes::faults::FaultReport`].
    Fault = 4,
    /// The run summary as JSON text.
    Summary = 5,
    /// [`TracksFrame`]: fusion's obstacle tracks of the tick just before.
    Tracks = 6,
}

impl Kind {
    fn from_byte(b: u8) -> Option<Kind> {
        [Kind::Header, Kind::Tick, Kind::Latency, Kind::Fault, Kind::Summary, Kind::Tracks]
            .into_iter()
            .find(|k| *k as u8 == b)
    }
}

/// The checksum of a frame: CRC-32 (IEEE) over its kind byte and payload.
fn checksum(kind: u8, payload: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(&[kind]);
    h.update(payload);
    h.finalize()
}

#[cfg(test)]
mod tests;
