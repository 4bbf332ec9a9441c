//! Agent → supervisor: the agent's latency report at the end of a real-time run.

use super::Header;
use iceoryx2::prelude::ZeroCopySend;

/// What one agent measured in real time (issue 4): the latency of every command it
/// received, from the stamp of the newest input the command was computed from to the
/// moment the agent had it, µs; the fusion → agent hop alone; and its deadline misses.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("lasso::LatencyReport")]
#[repr(C)]
pub struct LatencyReport {
    /// Sender is the agent.
    pub header: Header,
    /// Commands received.
    pub count: u64,
    /// Physics ticks that started more than one period late.
    pub deadline_misses: u64,
    /// Physics ticks flown on a held command (none newer within `hold_s`… or at all).
    pub held_ticks: u64,
    /// Physics ticks flown straight because the commands stopped.
    pub straight_ticks: u64,
    /// End-to-end latency percentiles and maximum, µs.
    pub p50_us: f64,
    /// 90th percentile, µs.
    pub p90_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Maximum, µs.
    pub max_us: f64,
    /// Fusion → agent hop, median, µs.
    pub hop_p50_us: f64,
    /// Fusion → agent hop, 99th percentile, µs.
    pub hop_p99_us: f64,
}
