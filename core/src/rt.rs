//! Real-time scheduling of the control processes (agents, target, fusion): SCHED_FIFO,
//! CPU affinity, locked and pre-faulted memory, and a tight timer slack.
//!
//! Each option is best effort: where the kernel refuses (no CAP_SYS_NICE, RLIMIT_MEMLOCK,
//! a CPU that does not exist), the process says so in one warning on stderr and runs with
//! the normal policy. A run never fails because it could not get real-time priority.
//!
//! **Spinning under SCHED_FIFO.** `sched_yield` only yields to tasks of the same priority,
//! so a FIFO process that yield-spins keeps every normal task (the supervisor, a load) off
//! its core for as long as it spins; on 2 cores two such spinners starve the machine. So a
//! FIFO process never yield-spins: its waits poll for at most [`FIFO_SPIN_CAP`] and then
//! block in `ppoll`, which hands the core to lower priorities until the event or the
//! deadline (see [`crate::transport::Waiter`]). A blocked FIFO task preempts a normal one
//! the moment it is woken, which is what spinning buys a normal task.

use std::time::Duration;

/// The longest a SCHED_FIFO process polls before it blocks.
pub const FIFO_SPIN_CAP: Duration = Duration::from_micros(20);

/// How much stack the control loops pre-fault before their first period, bytes.
pub const PREFAULT_STACK_BYTES: usize = 512 * 1024;

/// The scheduling a control process asks for.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtOptions {
    /// SCHED_FIFO at this priority (1–99); `None`: the normal policy.
    pub priority: Option<u8>,
    /// Pin the process to these CPUs; empty: anywhere.
    pub cpus: Vec<usize>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` and pre-fault the stack.
    pub lock_memory: bool,
}

/// What [`apply`] got: whether FIFO is in force (the waits then never yield-spin) and the
/// warnings for what the kernel refused.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtApplied {
    /// SCHED_FIFO is in force.
    pub fifo: bool,
    /// One line per refused option.
    pub warnings: Vec<String>,
}

impl RtOptions {
    /// Parses a CPU list: `1`, `0,1`, `0-1`.
    pub fn parse_cpus(text: &str) -> Result<Vec<usize>, String> {
        let mut out = Vec::new();
        for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let bad = || format!("CPU list {text:?}: {part:?} is not a CPU number or range a-b");
            if let Some((a, b)) = part.split_once('-') {
                let a: usize = a.trim().parse().map_err(|_| bad())?;
                let b: usize = b.trim().parse().map_err(|_| bad())?;
                if a > b {
                    return Err(bad());
                }
                out.extend(a..=b);
            } else {
                out.push(part.parse().map_err(|_| bad())?);
            }
        }
        if out.is_empty() {
            return Err(format!("CPU list {text:?} names no CPU"));
        }
        out.sort_unstable();
        out.dedup();
        Ok(out)
    }

    /// The options as arguments of a child process (`--rt-priority P --cpu-affinity L --mlock`).
    pub fn to_args(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(p) = self.priority {
            v.extend(["--rt-priority".to_string(), p.to_string()]);
        }
        if !self.cpus.is_empty() {
            let list: Vec<String> = self.cpus.iter().map(usize::to_string).collect();
            v.extend(["--cpu-affinity".to_string(), list.join(",")]);
        }
        if self.lock_memory {
            v.push("--mlock".to_string());
        }
        v
    }
}

/// Applies `opts` to the calling process (single-threaded control processes: the whole
/// process). Always sets a 1 µs timer slack so that the periods' timed waits end on time.
pub fn apply(opts: &RtOptions) -> RtApplied {
    let mut got = RtApplied::default();
    // The default slack (50 µs) lets the kernel coalesce our wake-ups that late.
    let _ = nix::sys::prctl::set_timerslack(1_000);
    if !opts.cpus.is_empty() {
        let mut set = nix::sched::CpuSet::new();
        let mut ok = true;
        for &c in &opts.cpus {
            if set.set(c).is_err() {
                ok = false;
            }
        }
        let r = if ok { nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &set) } else { Ok(()) };
        if !ok || r.is_err() {
            got.warnings.push(format!(
                "cpu affinity {:?} not applied ({}); running on every CPU",
                opts.cpus,
                r.err().map_or("no such CPU".to_string(), |e| e.desc().to_string())
            ));
        }
    }
    if opts.lock_memory {
        use nix::sys::mman::{MlockAllFlags, mlockall};
        match mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            Ok(()) => prefault_stack(),
            Err(e) => got.warnings.push(format!("mlockall refused ({}); memory may page", e.desc())),
        }
    }
    if let Some(p) = opts.priority {
        let param = libc::sched_param { sched_priority: i32::from(p) };
        // SAFETY: sched_setscheduler reads `param` and changes only the calling process.
        let r = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if r == 0 {
            got.fifo = true;
        } else {
            got.warnings.push(format!(
                "SCHED_FIFO priority {p} not permitted ({}); running with the normal policy",
                std::io::Error::last_os_error()
            ));
        }
    }
    got
}

/// Touches [`PREFAULT_STACK_BYTES`] of stack so the periods never fault a stack page in.
#[inline(never)]
fn prefault_stack() {
    let mut block = [0u8; PREFAULT_STACK_BYTES];
    for i in (0..block.len()).step_by(4096) {
        // SAFETY: `i` is within `block`; the volatile write keeps the touch.
        unsafe { std::ptr::write_volatile(block.as_mut_ptr().add(i), 1) };
    }
    std::hint::black_box(&block);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_parse_singles_lists_and_ranges() {
        assert_eq!(RtOptions::parse_cpus("1"), Ok(vec![1]));
        assert_eq!(RtOptions::parse_cpus("1,0"), Ok(vec![0, 1]));
        assert_eq!(RtOptions::parse_cpus("0-2,1"), Ok(vec![0, 1, 2]));
        assert!(RtOptions::parse_cpus("").is_err());
        assert!(RtOptions::parse_cpus("2-1").is_err());
        assert!(RtOptions::parse_cpus("x").unwrap_err().contains("\"x\""));
    }

    #[test]
    fn options_round_trip_through_child_arguments() {
        let o = RtOptions { priority: Some(10), cpus: vec![0, 1], lock_memory: true };
        assert_eq!(o.to_args(), ["--rt-priority", "10", "--cpu-affinity", "0,1", "--mlock"]);
        assert!(RtOptions::default().to_args().is_empty());
    }

    #[test]
    fn a_cpu_that_does_not_exist_is_a_warning_not_a_failure() {
        let got = apply(&RtOptions { cpus: vec![100_000], ..RtOptions::default() });
        assert!(!got.fifo);
        assert_eq!(got.warnings.len(), 1, "{:?}", got.warnings);
    }
}
