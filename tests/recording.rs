//! The flight recorder under SIGKILL: `lasso sim --record` killed at random moments, and a
//! recording `lasso run` killed mid-run. Every file reads back to its last complete frame;
//! the swarm leaves no process and, after `lasso clean`, no shared memory behind.
//! No test asserts a timing; waits are bounded by watchdogs.

mod common;
use common::{TempDir, alive, children, exe, wait_until};
use lasso_core::transport::file_prefix;
use lasso_lab::record::{End, read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A deterministic stream of "random" numbers in [0, 1) (SplitMix64), so a failure repeats.
struct Draws(u64);

impl Draws {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The thesis engagement at dt = 1 ms: 13 728 frames, long enough to be killed mid-run.
const LONG: [&str; 3] = ["sim", "--set", "scenario.dt_s=0.001"];

#[test]
fn sim_record_killed_at_random_moments_reads_back_to_its_last_complete_frame() {
    let dir = TempDir::new("kill-sim");
    let reference = dir.0.join("reference.lasso");
    let out = Command::new(exe()).args(LONG).arg("--record").arg(&reference).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let full = read(&reference).unwrap();
    assert!(full.summary.is_some() && full.end == End::Complete);
    let full_bytes = std::fs::metadata(&reference).unwrap().len();
    let mut draws = Draws(6);
    let (mut mid_run, mut torn, mut attempts) = (0, 0, 0);
    while mid_run < 24 {
        attempts += 1;
        assert!(attempts <= 100, "only {mid_run} kills landed mid-run in 100 attempts");
        let path = dir.0.join(format!("killed-{attempts}.lasso"));
        // Kill once the file has grown past a random size (polled as fast as we can).
        let threshold = (draws.next() * full_bytes as f64) as u64;
        let mut child = Command::new(exe())
            .args(LONG)
            .arg("--record")
            .arg(&path)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let start = Instant::now();
        loop {
            let size = std::fs::metadata(&path).map_or(0, |m| m.len());
            if size >= threshold || start.elapsed() > Duration::from_secs(60) {
                break;
            }
            if let Ok(Some(_)) = child.try_wait() {
                break;
            }
            std::hint::spin_loop();
        }
        let _ = child.kill(); // SIGKILL
        let _ = child.wait();
        let Ok(r) = read(&path) else {
            // Killed before the header frame was complete: no recording, and it says so.
            let err = read(&path).unwrap_err().to_string();
            assert!(
                err.contains("header")
                    || err.contains("not a lasso recording")
                    || err.contains("cannot read"),
                "{err}"
            );
            continue;
        };
        // Every frame it has is the reference's frame, in order, up to where it stops.
        assert_eq!(r.ticks[..], full.ticks[..r.ticks.len()], "attempt {attempts}");
        match &r.end {
            End::Complete => {}
            End::Truncated { after_frame, .. } => {
                assert_eq!(*after_frame, r.frames);
                torn += 1;
            }
            End::Corrupt { reason, .. } => {
                panic!("attempt {attempts}: a kill cannot corrupt a frame: {reason}")
            }
        }
        if r.summary.is_none() {
            mid_run += 1;
            assert!(r.note().is_some());
        }
    }
    eprintln!("{attempts} kills: {mid_run} mid-run ({torn} in the middle of a frame)");
}

fn shm_files(prefix: &str) -> usize {
    std::fs::read_dir("/dev/shm")
        .map(|d| d.flatten().filter(|e| e.file_name().to_string_lossy().starts_with(prefix)).count())
        .unwrap_or(0)
}

fn recording_in(runs: &Path) -> Option<(u64, PathBuf)> {
    let e = std::fs::read_dir(runs).ok()?.flatten().next()?;
    let id = u64::from_str_radix(&e.file_name().to_string_lossy(), 16).ok()?;
    Some((id, e.path().join("recording.lasso")))
}

#[test]
fn a_recording_run_killed_mid_run_leaves_a_readable_file_and_no_orphans() {
    let dir = TempDir::new("kill-run");
    let runs = dir.0.join("runs");
    // Real time lasts as long as the engagement (about 14 s): long enough to kill mid-run.
    let mut sup = Command::new(exe())
        .args(["run", "--mode", "realtime", "--record-dir"])
        .arg(&runs)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let sup_pid = sup.id();
    wait_until("the swarm starts", Duration::from_secs(30), || children(sup_pid).len() == 6);
    let kids = children(sup_pid);
    wait_until("the recording has ticks", Duration::from_secs(30), || {
        recording_in(&runs).is_some_and(|(_, p)| read(&p).is_ok_and(|r| r.ticks.len() > 100))
    });
    sup.kill().unwrap();
    sup.wait().unwrap();
    wait_until("every child dies with the supervisor", Duration::from_secs(10), || {
        kids.iter().all(|&p| !alive(p))
    });
    let (run_id, path) = recording_in(&runs).unwrap();
    let r = read(&path).unwrap();
    assert!(r.ticks.len() > 100 && r.summary.is_none(), "{} ticks", r.ticks.len());
    assert_eq!(r.header.run_id, run_id);
    assert_eq!(r.header.source, "run realtime");
    assert!(r.ticks.windows(2).all(|w| w[0].tick < w[1].tick));
    // The shared memory stays behind a SIGKILL; `lasso clean` removes it.
    let out = Command::new(exe()).arg("clean").output().unwrap();
    assert!(out.status.success());
    assert_eq!(shm_files(&file_prefix(run_id)), 0, "lasso clean left shared memory");
    assert!(!lasso_processes::launch::run_dir(run_id).exists(), "lasso clean left the run directory");
}
