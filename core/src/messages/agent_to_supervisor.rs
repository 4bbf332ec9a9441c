//! Control process → supervisor: what a control process measured over a run, sent on the
//! way out (agents: their latency; fusion: its cycles; the target: its periods).

use super::Header;
use crate::latency::{LATENCY_BUCKETS, LATENCY_WINDOWS};
use iceoryx2::prelude::ZeroCopySend;

/// What one control process measured (issues 4, 10, 11).
///
/// - An **agent** (sender 1..=n): the latency of every command it received, µs — in real
///   time from the stamp of the newest input the command was computed from to the moment
///   the agent had it, in lockstep from publishing its state to receiving the command of
///   that tick; the fusion → agent hop alone (real time); its deadline misses: periods that
///   started more than one period late.
/// - **Fusion** ([`super::FUSION_ID`]): per cycle, from its newest input's stamp to its
///   commands leaving; a miss is a cycle whose commands leave more than one period after
///   its newest input.
/// - The **target** ([`super::TARGET_ID`]): only its periods' lateness and misses.
///
/// `buckets` holds the whole distribution ([`crate::latency::bucket_upper_us`] gives the
/// edges) and the `window_*` arrays the worst latency and lateness per window of
/// `window_ticks` ticks, so a reader sees when the misses happened.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("lasso::LatencyReport3")]
#[repr(C)]
pub struct LatencyReport {
    /// Sender is the process.
    pub header: Header,
    /// Latency samples (commands received; fusion: cycles).
    pub count: u64,
    /// Periods (fusion: cycles) that ended more than one period late.
    pub deadline_misses: u64,
    /// Physics ticks flown on a held command (none newer within `hold_s`… or at all).
    pub held_ticks: u64,
    /// Physics ticks flown straight because the commands stopped.
    pub straight_ticks: u64,
    /// Latency percentiles and maximum, µs.
    pub p50_us: f64,
    /// 90th percentile, µs.
    pub p90_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Maximum, µs.
    pub max_us: f64,
    /// Fusion → agent hop, median, µs (real time; NaN otherwise).
    pub hop_p50_us: f64,
    /// Fusion → agent hop, 99th percentile, µs (real time; NaN otherwise).
    pub hop_p99_us: f64,
    /// Worst lateness of a period's start (fusion: of a cycle's commands past one period
    /// after its newest input), µs.
    pub worst_late_us: f64,
    /// Heap allocations during the periods (`u64::MAX`: not counted in this process).
    pub hot_path_allocations: u64,
    /// Ticks per window of the `window_*` series.
    pub window_ticks: u64,
    /// Windows of the series in use.
    pub windows: u64,
    /// 1: real time, 0: lockstep.
    pub realtime: u32,
    /// Padding.
    pub _pad: u32,
    /// Latency samples per bucket.
    pub buckets: [u32; LATENCY_BUCKETS],
    /// Worst latency per window, µs (0: none).
    pub window_max_us: [f32; LATENCY_WINDOWS],
    /// Worst lateness per window, µs.
    pub window_late_us: [f32; LATENCY_WINDOWS],
    /// Deadline misses per window (saturating), so the supervisor can tell a machine-wide
    /// stall, every process late together, from a process's own miss
    /// ([`crate::latency::machine_stalls`]).
    pub window_misses: [u16; LATENCY_WINDOWS],
}

impl Default for LatencyReport {
    fn default() -> Self {
        LatencyReport {
            header: Header::default(),
            count: 0,
            deadline_misses: 0,
            held_ticks: 0,
            straight_ticks: 0,
            p50_us: 0.0,
            p90_us: 0.0,
            p99_us: 0.0,
            max_us: 0.0,
            hop_p50_us: f64::NAN,
            hop_p99_us: f64::NAN,
            worst_late_us: 0.0,
            hot_path_allocations: u64::MAX,
            window_ticks: 1,
            windows: 0,
            realtime: 0,
            _pad: 0,
            buckets: [0; LATENCY_BUCKETS],
            window_max_us: [0.0; LATENCY_WINDOWS],
            window_late_us: [0.0; LATENCY_WINDOWS],
            window_misses: [0; LATENCY_WINDOWS],
        }
    }
}
