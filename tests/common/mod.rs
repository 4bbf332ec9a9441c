//! What the end-to-end tests share: the binary, the shipped scenarios, temp directories,
//! watchdog waits, and the checks that a run left nothing behind. Each test file uses part.

#![allow(dead_code)]

use lasso_core::scenario::Scenario;
use lasso_core::transport::file_prefix;
use lasso_processes::launch::{LaunchOptions, Mode, SwarmReport, run_dir};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The `lasso` binary under test.
pub fn exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_lasso"))
}

/// Options of an in-process supervisor running the binary under test, no faults.
pub fn opts(mode: Mode) -> LaunchOptions {
    LaunchOptions {
        mode,
        spin: Duration::from_micros(50),
        exe: exe(),
        patience: Duration::from_secs(30),
        rogue: false,
        faults: Default::default(),
        sched: Default::default(),
        hosts: None,
    }
}

/// The path of a shipped scenario file.
pub fn scenario_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios").join(name)
}

/// A shipped scenario, loaded.
pub fn scenario_file(name: &str) -> Scenario {
    Scenario::load(Some(&scenario_path(name)), &[]).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// In-process supervisors of one test binary run one at a time. Once, with every swarm test
/// running at once, a run supervised from a test thread stalled at tick 256 (one subscriber
/// buffer's worth; the lockstep window now keeps the swarm within 4 ticks of its
/// supervisor). Parallel runs are tested as separate `lasso run` processes, which is how
/// they are used.
static IN_PROCESS: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Holds the one-in-process-supervisor lock.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    IN_PROCESS.lock().unwrap_or_else(|e| e.into_inner())
}

/// A directory of this test's own, removed when dropped.
pub struct TempDir(pub PathBuf);

impl TempDir {
    /// `$TMPDIR/lasso-test-<name>-<pid>`, empty.
    pub fn new(name: &str) -> TempDir {
        let p = std::env::temp_dir().join(format!("lasso-test-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Waits until `cond` holds, polling; panics (a watchdog, not a timing assertion) after
/// `limit`.
pub fn wait_until(what: &str, limit: Duration, mut cond: impl FnMut() -> bool) {
    let start = Instant::now();
    while !cond() {
        assert!(start.elapsed() < limit, "watchdog: {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Whether process `pid` runs. A reaped child has no /proc entry; a zombie shows state Z.
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| !s.contains(") Z "))
}

/// The children of process `pid`.
pub fn children(pid: u32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .map(|c| c.split_whitespace().filter_map(|p| p.parse().ok()).collect())
        .unwrap_or_default()
}

/// The files in /dev/shm whose names start with `prefix`.
pub fn shm_files(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().to_string())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// Nothing of run `report` is left: no child process (replacements and killed ones
/// included), no shared-memory file with its prefix, no run directory.
pub fn assert_clean(report: &SwarmReport) {
    for &pid in &report.child_pids {
        assert!(!alive(pid), "child {pid} outlived the run");
    }
    for &pid in &report.link_pids {
        assert!(!alive(pid), "link {pid} outlived the run");
    }
    for f in report.summary.faults.iter().filter(|f| f.pid != 0) {
        assert!(!alive(f.pid), "killed process {} still alive", f.pid);
    }
    let left = shm_files(&file_prefix(report.run_id));
    assert!(left.is_empty(), "shared memory left behind: {left:?}");
    assert!(!run_dir(report.run_id).exists(), "run directory left behind");
}
