//! The recorder's contract: what is written reads back exactly, and a file cut or damaged
//! anywhere reads back to its last complete frame and says where it ends.

use super::*;
use lasso_core::scenario::Scenario;
use lasso_processes::faults::OnDeath;
use lasso_world::Engine;

/// A short lidar run (so ticks carry estimates), recorded to a temp file and read back.
fn recorded(ticks: u64) -> (Vec<u8>, Vec<TickFrame>, lasso_world::RunSummary) {
    let mut s = Scenario::load(None, &["sensing.mode=lidar".into()]).unwrap();
    s.scenario.t_max_s = ticks as f64 * s.scenario.dt_s;
    // One directory per call: tests run in parallel.
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let call = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("lasso-record-test-{}-{call}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("r.lasso");
    let mut rec = Recorder::create(&path, &s, "sim", 0).unwrap();
    let mut frames = Vec::new();
    let summary = Engine::new(&s, 0).run(|r| {
        frames.push(TickFrame::of(r));
        rec.tick(r);
    });
    rec.summary(&summary).unwrap();
    rec.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    (bytes, frames, summary)
}

#[test]
fn a_recording_reads_back_every_tick_and_the_summary_exactly() {
    let (bytes, frames, summary) = recorded(40);
    let r = read_bytes(&bytes).unwrap();
    assert_eq!(r.end, End::Complete);
    assert_eq!(r.ticks, frames);
    assert!(r.ticks.iter().any(|t| t.estimate.is_some_and(|e| e.valid)));
    assert_eq!(r.summary.as_ref().unwrap()["trajectory_hash"], summary.trajectory_hash.as_str());
    assert_eq!(r.frames, 1 + 40 + 1);
    assert_eq!(r.bytes, bytes.len() as u64);
    assert!(r.note().is_none());
    assert_eq!(r.scenario().unwrap().sensing.mode, lasso_core::scenario::SensingMode::Lidar);
}

#[test]
fn a_recording_cut_at_any_byte_reads_back_to_its_last_complete_frame() {
    let (bytes, frames, _) = recorded(6);
    let full = read_bytes(&bytes).unwrap();
    // Frame boundaries of the whole file.
    let mut bounds = vec![PREAMBLE_BYTES];
    while *bounds.last().unwrap() < bytes.len() {
        let at = *bounds.last().unwrap();
        let len = u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        bounds.push(at + FRAME_HEAD_BYTES + len);
    }
    assert_eq!(bounds.len() as u64 - 1, full.frames);
    for cut in 0..bytes.len() {
        let r = read_bytes(&bytes[..cut]);
        let header_end = bounds[1];
        if cut < header_end {
            assert!(r.is_err(), "cut at {cut}: no header, no recording");
            continue;
        }
        let r = r.unwrap_or_else(|e| panic!("cut at {cut}: {e}"));
        let complete = bounds.iter().filter(|&&b| b <= cut).count() as u64 - 1;
        assert_eq!(r.frames, complete, "cut at {cut}");
        assert_eq!(r.ticks[..], frames[..r.ticks.len()], "cut at {cut}");
        if bounds.contains(&cut) {
            assert_eq!(r.end, End::Complete, "cut at {cut}");
        } else {
            let start = bounds[complete as usize] as u64;
            assert_eq!(r.end, End::Truncated { at_byte: start, after_frame: complete }, "cut at {cut}");
            let note = r.note().unwrap();
            assert!(
                note.contains(&format!("truncated frame at byte {start} after frame {complete}")),
                "{note}"
            );
        }
    }
}

#[test]
fn a_flipped_byte_stops_the_reading_at_that_frame_and_is_reported() {
    let (bytes, frames, _) = recorded(6);
    let full = read_bytes(&bytes).unwrap();
    let third = PREAMBLE_BYTES + (full.bytes as usize - PREAMBLE_BYTES) / 2;
    for at in [third, bytes.len() - 1] {
        let mut bad = bytes.clone();
        bad[at] ^= 0x40;
        let r = read_bytes(&bad).unwrap();
        assert!(matches!(r.end, End::Corrupt { .. }), "{:?}", r.end);
        assert_eq!(r.ticks[..], frames[..r.ticks.len()]);
        assert!(r.note().unwrap().contains("bad frame"));
    }
}

#[test]
fn files_that_are_not_recordings_are_errors_not_panics() {
    assert!(matches!(read_bytes(b""), Err(ReadError::NotARecording)));
    assert!(matches!(read_bytes(b"PNG\x89 something else"), Err(ReadError::NotARecording)));
    let mut v = MAGIC.to_vec();
    v.extend_from_slice(&99u32.to_le_bytes());
    assert!(matches!(read_bytes(&v), Err(ReadError::Version { found: 99 })));
    let mut v = MAGIC.to_vec();
    v.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    assert!(matches!(read_bytes(&v), Err(ReadError::NoHeader(_))));
}

#[test]
fn unknown_frame_kinds_are_skipped() {
    let (mut bytes, frames, _) = recorded(3);
    let payload = b"from a newer writer";
    bytes.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    bytes.push(200);
    bytes.extend_from_slice(&checksum(200, payload).to_le_bytes());
    bytes.extend_from_slice(payload);
    let r = read_bytes(&bytes).unwrap();
    assert_eq!((r.end, r.skipped_frames, r.ticks), (End::Complete, 1, frames));
}

#[test]
fn faults_and_latency_reports_are_recorded() {
    let dir = std::env::temp_dir().join(format!("lasso-record-fault-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("f.lasso");
    let mut rec = Recorder::create(&path, &Scenario::default(), "run realtime", 7).unwrap();
    let fault = lasso_processes::faults::FaultReport {
        detected_after_ms: 12.0,
        ..lasso_processes::faults::FaultReport::new(
            "agent:2".into(),
            4711,
            "scheduled",
            3.5,
            350,
            OnDeath::Abort.name(),
            "killed",
        )
    };
    rec.fault(&fault).unwrap();
    let mut lat = lasso_core::messages::LatencyReport::default();
    lat.header.sender_id = 1;
    lat.p50_us = 85.0;
    rec.latency(&[lat]).unwrap();
    rec.finish().unwrap();
    let r = read(&path).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert_eq!(r.faults, vec![fault]);
    assert_eq!((r.latency[0].agent_id, r.latency[0].p50_us), (1, 85.0));
    assert_eq!(r.header.run_id, 7);
    assert!(r.note().unwrap().contains("no summary"));
}
