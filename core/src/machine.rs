//! What the machine did during a run that no lasso process controls: the time the
//! hypervisor gave to other guests ("steal", the eighth column of `/proc/stat`'s `cpu`
//! line) and the load average.
//!
//! On a virtual machine a real-time period can start tens of milliseconds late in every
//! process at once, because the whole guest was not running. Steal time is how the guest
//! sees that, so `lasso run --mode realtime` reports it beside the deadline misses: a miss
//! during which steal grew is the machine's, not the swarm's. Read outside every control
//! loop (before launch and after stop); never in a period.

/// CPU time counters of the whole machine, summed over every CPU, in nanoseconds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CpuTimes {
    /// Time the hypervisor ran something else while this guest wanted to run.
    pub steal_ns: u64,
    /// Every counter of the `cpu` line together (user … steal).
    pub total_ns: u64,
}

/// Parses the `cpu` line of a `/proc/stat` text; `ticks_per_s` is `sysconf(_SC_CLK_TCK)`.
/// None when the line is absent or malformed (older kernels without a steal column too).
pub fn parse_proc_stat(text: &str, ticks_per_s: u64) -> Option<CpuTimes> {
    let line = text.lines().find(|l| l.starts_with("cpu "))?;
    let ticks: Vec<u64> = line.split_whitespace().skip(1).map(|f| f.parse().ok()).collect::<Option<_>>()?;
    if ticks.len() < 8 || ticks_per_s == 0 {
        return None;
    }
    let ns = |t: u64| t.saturating_mul(1_000_000_000 / ticks_per_s);
    // user nice system idle iowait irq softirq steal [guest guest_nice]: guest time is
    // already inside user, so the total stops at steal.
    Some(CpuTimes { steal_ns: ns(ticks[7]), total_ns: ns(ticks[..8].iter().sum()) })
}

/// The machine's counters now, or None where `/proc/stat` is not readable.
pub fn cpu_times() -> Option<CpuTimes> {
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    parse_proc_stat(&std::fs::read_to_string("/proc/stat").ok()?, u64::try_from(hz).ok()?)
}

/// The one-minute load average, or None where `/proc/loadavg` is not readable.
pub fn load_average_1m() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg").ok()?.split_whitespace().next()?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steal_is_the_eighth_counter_of_the_cpu_line() {
        let text = "cpu  100 2 30 400 5 0 6 7 0 0\ncpu0 50 1 15 200 2 0 3 4 0 0\n";
        let t = parse_proc_stat(text, 100).unwrap();
        assert_eq!(t.steal_ns, 70_000_000);
        assert_eq!(t.total_ns, 550 * 10_000_000);
    }

    #[test]
    fn a_cpu_line_without_steal_or_with_garbage_is_none() {
        assert_eq!(parse_proc_stat("cpu  1 2 3 4 5 6 7\n", 100), None);
        assert_eq!(parse_proc_stat("cpu  1 2 x 4 5 6 7 8\n", 100), None);
        assert_eq!(parse_proc_stat("intr 5\n", 100), None);
    }

    #[test]
    fn this_machine_has_counters() {
        // Linux is the only platform lasso runs on; its /proc/stat has had steal since 2.6.11.
        let t = cpu_times().expect("/proc/stat readable");
        assert!(t.total_ns > 0 && t.steal_ns <= t.total_ns);
    }
}
