//! Reading a recording back, to its last complete frame.

use super::codec;
use super::frames::{LatencyRecord, RecordingHeader, TickFrame, TracksFrame};
use super::{FORMAT_VERSION, FRAME_HEAD_BYTES, Kind, MAGIC, PREAMBLE_BYTES, checksum};
use lasso_core::scenario::{Scenario, ScenarioError};
use lasso_processes::faults::FaultReport;
use std::path::Path;

/// How the frames of a recording end.
#[derive(Debug, Clone, PartialEq)]
pub enum End {
    /// The file ends exactly after a complete frame.
    Complete,
    /// The file ends inside a frame (the writer was killed while writing it).
    Truncated {
        /// Where the incomplete frame starts.
        at_byte: u64,
        /// Complete frames before it.
        after_frame: u64,
    },
    /// A frame fails its checksum or does not decode; nothing after it is read.
    Corrupt {
        /// Where the bad frame starts.
        at_byte: u64,
        /// Complete frames before it.
        after_frame: u64,
        /// What is wrong with it.
        reason: String,
    },
}

/// A recording, read to its last complete frame.
#[derive(Debug, Clone)]
pub struct Recording {
    /// What ran.
    pub header: RecordingHeader,
    /// Every tick, in order.
    pub ticks: Vec<TickFrame>,
    /// The agents' real-time latency reports (empty otherwise).
    pub latency: Vec<LatencyRecord>,
    /// Faults recorded.
    pub faults: Vec<FaultReport>,
    /// The run summary (`None` when the run did not finish).
    pub summary: Option<serde_json::Value>,
    /// Complete frames read, the header included.
    pub frames: u64,
    /// Frames of kinds this build does not know, skipped.
    pub skipped_frames: u64,
    /// Bytes of the preamble and the complete frames.
    pub bytes: u64,
    /// How the frames end.
    pub end: End,
}

/// Why a file cannot be read as a recording at all.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// It does not start with the magic bytes.
    #[error("not a lasso recording (no LASSOREC preamble)")]
    NotARecording,
    /// Written by a format version this build does not read.
    #[error("recording format version {found}; this build reads version {FORMAT_VERSION}")]
    Version {
        /// The file's version.
        found: u32,
    },
    /// Not even the header frame is complete.
    #[error("the recording has no complete header frame ({0})")]
    NoHeader(String),
}

/// Reads the recording in `path`.
pub fn read(path: &Path) -> Result<Recording, ReadError> {
    let bytes =
        std::fs::read(path).map_err(|source| ReadError::Io { path: path.display().to_string(), source })?;
    read_bytes(&bytes)
}

/// One frame's kind and payload, or how the frames end.
fn next_frame(bytes: &[u8], at: usize) -> Result<(u8, &[u8]), String> {
    let rest = &bytes[at..];
    if rest.len() < FRAME_HEAD_BYTES {
        return Err("truncated".into());
    }
    let len = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
    let kind = rest[4];
    let crc = u32::from_le_bytes([rest[5], rest[6], rest[7], rest[8]]);
    if len > codec::MAX_PAYLOAD_BYTES {
        return Err(format!("corrupt: frame length {len} beyond the limit"));
    }
    let Some(payload) = rest.get(FRAME_HEAD_BYTES..FRAME_HEAD_BYTES + len) else {
        return Err("truncated".into());
    };
    if checksum(kind, payload) != crc {
        return Err("corrupt: checksum mismatch".into());
    }
    Ok((kind, payload))
}

/// Reads a recording from memory.
pub fn read_bytes(bytes: &[u8]) -> Result<Recording, ReadError> {
    if bytes.len() < PREAMBLE_BYTES || &bytes[..8] != MAGIC {
        return Err(ReadError::NotARecording);
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if version != FORMAT_VERSION {
        return Err(ReadError::Version { found: version });
    }
    let mut at = PREAMBLE_BYTES;
    let mut header: Option<RecordingHeader> = None;
    let mut rec = Recording {
        header: placeholder_header(),
        ticks: Vec::new(),
        latency: Vec::new(),
        faults: Vec::new(),
        summary: None,
        frames: 0,
        skipped_frames: 0,
        bytes: 0,
        end: End::Complete,
    };
    let end = loop {
        if at == bytes.len() {
            break End::Complete;
        }
        let bad = |reason: String| -> End {
            if reason == "truncated" {
                End::Truncated { at_byte: at as u64, after_frame: rec.frames }
            } else {
                End::Corrupt { at_byte: at as u64, after_frame: rec.frames, reason }
            }
        };
        let (kind, payload) = match next_frame(bytes, at) {
            Ok(f) => f,
            Err(reason) => break bad(reason),
        };
        let decoded = match Kind::from_byte(kind) {
            _ if header.is_none() && kind != Kind::Header as u8 => {
                Err("the first frame is not the header".into())
            }
            Some(Kind::Header) if header.is_some() => Err("a second header".into()),
            Some(Kind::Header) => codec::decode(payload).map(|h| header = Some(h)).map_err(|e| e.to_string()),
            Some(Kind::Tick) => codec::decode(payload).map(|t| rec.ticks.push(t)).map_err(|e| e.to_string()),
            Some(Kind::Tracks) => {
                codec::decode::<TracksFrame>(payload).map_err(|e| e.to_string()).and_then(|f| {
                    match rec.ticks.last_mut() {
                        Some(t) if t.tick == f.tick => {
                            t.tracks = f.tracks;
                            Ok(())
                        }
                        last => Err(format!(
                            "tracks of tick {} after {}",
                            f.tick,
                            last.map_or("no tick".to_string(), |t| format!("tick {}", t.tick))
                        )),
                    }
                })
            }
            Some(Kind::Latency) => codec::decode(payload).map(|l| rec.latency = l).map_err(|e| e.to_string()),
            Some(Kind::Fault) => {
                codec::decode(payload).map(|f| rec.faults.push(f)).map_err(|e| e.to_string())
            }
            Some(Kind::Summary) => codec::decode::<String>(payload)
                .map_err(|e| e.to_string())
                .and_then(|s| serde_json::from_str(&s).map_err(|e| e.to_string()))
                .map(|v| rec.summary = Some(v)),
            None => {
                rec.skipped_frames += 1;
                Ok(())
            }
        };
        if let Err(e) = decoded {
            break bad(format!("corrupt: kind {kind}: {e}"));
        }
        at += FRAME_HEAD_BYTES + payload.len();
        rec.frames += 1;
    };
    rec.bytes = at as u64;
    rec.end = end;
    match header {
        Some(h) => {
            rec.header = h;
            Ok(rec)
        }
        None => Err(ReadError::NoHeader(describe(&rec.end).unwrap_or_else(|| "the file is empty".into()))),
    }
}

fn placeholder_header() -> RecordingHeader {
    RecordingHeader {
        format_version: 0,
        lasso_version: String::new(),
        protocol_version: 0,
        source: String::new(),
        run_id: 0,
        created_unix_s: 0,
        scenario_toml: String::new(),
    }
}

fn describe(end: &End) -> Option<String> {
    match end {
        End::Complete => None,
        End::Truncated { at_byte, after_frame } => {
            Some(format!("recording ends in a truncated frame at byte {at_byte} after frame {after_frame}"))
        }
        End::Corrupt { at_byte, after_frame, reason } => {
            Some(format!("recording has a bad frame at byte {at_byte} after frame {after_frame} ({reason})"))
        }
    }
}

impl Recording {
    /// The scenario it ran.
    pub fn scenario(&self) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml_str(&self.header.scenario_toml, "the recording's header")
    }

    /// What a reader should be told about this recording's end: a torn or corrupt tail, a
    /// run that did not finish. `None` for a whole recording.
    pub fn note(&self) -> Option<String> {
        let n = self.ticks.len();
        match (describe(&self.end), &self.summary) {
            (Some(tail), _) => Some(format!("{tail}; using the {} complete frames ({n} ticks)", self.frames)),
            (None, None) => Some(format!("recording has no summary (the run did not finish); {n} ticks")),
            (None, Some(_)) => None,
        }
    }
}
