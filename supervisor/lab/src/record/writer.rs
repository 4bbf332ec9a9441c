//! Writing a recording: [`Recorder`] for a file named up front (`lasso sim --record`),
//! [`RunRecorder`] for `lasso run`, which learns the run id from the first tick.

use super::codec;
use super::frames::{LatencyRecord, RecordingHeader, TickFrame, TracksFrame};
use super::{FORMAT_VERSION, Kind, MAGIC, checksum};
use lasso_core::scenario::Scenario;
use lasso_processes::faults::FaultReport;
use lasso_world::TickRecord;
use lasso_world::summary::RunSummary;
use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// An open recording. Each frame goes to the file with one `write`, so every finished
/// frame survives a SIGKILL of the writer (not a power cut: nothing is fsynced).
#[derive(Debug)]
pub struct Recorder {
    file: File,
    path: PathBuf,
    frames: u64,
    bytes: u64,
    error: Option<io::Error>,
}

fn to_io(e: codec::CodecError) -> io::Error {
    io::Error::other(e.to_string())
}

impl Recorder {
    /// Creates (or truncates) `path` and writes the preamble and the header frame.
    pub fn create(path: &Path, scenario: &Scenario, source: &str, run_id: u64) -> io::Result<Recorder> {
        let header = RecordingHeader {
            format_version: FORMAT_VERSION,
            lasso_version: env!("CARGO_PKG_VERSION").to_string(),
            protocol_version: lasso_core::messages::PROTOCOL_VERSION,
            source: source.to_string(),
            run_id,
            created_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            scenario_toml: toml::to_string(scenario).map_err(io::Error::other)?,
        };
        let mut file = File::create(path)?;
        let mut pre = MAGIC.to_vec();
        pre.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        file.write_all(&pre)?;
        let mut r =
            Recorder { file, path: path.to_path_buf(), frames: 0, bytes: pre.len() as u64, error: None };
        r.frame(Kind::Header, &codec::encode(&header).map_err(to_io)?)?;
        Ok(r)
    }

    fn frame(&mut self, kind: Kind, payload: &[u8]) -> io::Result<()> {
        let len = u32::try_from(payload.len()).map_err(|_| io::Error::other("frame too large"))?;
        let mut buf = Vec::with_capacity(super::FRAME_HEAD_BYTES + payload.len());
        buf.extend_from_slice(&len.to_le_bytes());
        buf.push(kind as u8);
        buf.extend_from_slice(&checksum(kind as u8, payload).to_le_bytes());
        buf.extend_from_slice(payload);
        self.file.write_all(&buf)?;
        self.frames += 1;
        self.bytes += buf.len() as u64;
        Ok(())
    }

    fn encoded<T: serde::Serialize>(&mut self, kind: Kind, value: &T) -> io::Result<()> {
        let payload = codec::encode(value).map_err(to_io)?;
        self.frame(kind, &payload)
    }

    /// Records one tick. An I/O error is kept (see [`Recorder::error`]) and stops the
    /// recording, never the run: this is called from the run's observer.
    pub fn tick(&mut self, r: &TickRecord<'_>) {
        if self.error.is_none() {
            self.error = self.encoded(Kind::Tick, &TickFrame::of(r)).err();
        }
        if self.error.is_none() && !r.tracks.is_empty() {
            let frame = TracksFrame { tick: r.tick, tracks: r.tracks.to_vec() };
            self.error = self.encoded(Kind::Tracks, &frame).err();
        }
    }

    /// Records the agents' real-time latency reports.
    pub fn latency(&mut self, reports: &[lasso_core::messages::LatencyReport]) -> io::Result<()> {
        let recs: Vec<LatencyRecord> = reports.iter().map(LatencyRecord::from).collect();
        self.encoded(Kind::Latency, &recs)
    }

    /// Records a fault of one process.
    pub fn fault(&mut self, fault: &FaultReport) -> io::Result<()> {
        self.encoded(Kind::Fault, fault)
    }

    /// Records the final summary (as JSON text: fields can be added to it freely).
    pub fn summary(&mut self, summary: &RunSummary) -> io::Result<()> {
        let json = serde_json::to_string(summary).map_err(io::Error::other)?;
        self.encoded(Kind::Summary, &json)
    }

    /// The first error of a tick write, if any.
    pub fn error(&self) -> Option<&io::Error> {
        self.error.as_ref()
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Bytes written so far.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Closes the file; returns the first tick write's error, if any.
    pub fn finish(self) -> io::Result<(u64, u64)> {
        match self.error {
            Some(e) => Err(e),
            None => Ok((self.frames, self.bytes)),
        }
    }
}

/// The recorder of a `lasso run`: creates `DIR/<run id>/recording.lasso` at the first tick
/// (the run id is in every message) and says where on stderr.
#[derive(Debug)]
pub struct RunRecorder {
    dir: PathBuf,
    scenario: Scenario,
    source: String,
    /// The open recording, once the first tick came.
    pub recorder: Option<Recorder>,
    /// Why the recording could not be created.
    pub error: Option<io::Error>,
}

impl RunRecorder {
    /// A recorder that will write under `dir`.
    pub fn new(dir: &Path, scenario: &Scenario, source: &str) -> RunRecorder {
        RunRecorder {
            dir: dir.to_path_buf(),
            scenario: scenario.clone(),
            source: source.to_string(),
            recorder: None,
            error: None,
        }
    }

    /// The path for run `run_id`.
    pub fn path_for(dir: &Path, run_id: u64) -> PathBuf {
        dir.join(format!("{run_id:016x}")).join("recording.lasso")
    }

    /// The observer: records `r`, creating the file first if needed.
    pub fn tick(&mut self, r: &TickRecord<'_>) {
        if self.recorder.is_none() && self.error.is_none() {
            let run_id = r.states.first().map_or(0, |s| s.header.run_id);
            let path = Self::path_for(&self.dir, run_id);
            let created = path
                .parent()
                .map_or(Ok(()), std::fs::create_dir_all)
                .and_then(|()| Recorder::create(&path, &self.scenario, &self.source, run_id));
            match created {
                Ok(rec) => {
                    eprintln!("recording to {}", path.display());
                    self.recorder = Some(rec);
                }
                Err(e) => {
                    eprintln!("warning: cannot record to {}: {e}", path.display());
                    self.error = Some(e);
                }
            }
        }
        if let Some(rec) = &mut self.recorder {
            rec.tick(r);
        }
    }
}

impl RunRecorder {
    /// Ends the recording of a finished run: its latency reports (real time) and summary.
    /// Returns the recording's path, if one was made.
    pub fn finish(
        self,
        summary: &RunSummary,
        latency: &[lasso_core::messages::LatencyReport],
    ) -> io::Result<Option<PathBuf>> {
        if let Some(e) = self.error {
            return Err(e);
        }
        let Some(mut rec) = self.recorder else { return Ok(None) };
        if !latency.is_empty() {
            rec.latency(latency)?;
        }
        for f in &summary.faults {
            rec.fault(f)?;
        }
        rec.summary(summary)?;
        let path = rec.path.clone();
        rec.finish()?;
        Ok(Some(path))
    }
}
