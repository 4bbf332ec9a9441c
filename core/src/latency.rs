//! What a control process measures of its own timing, without allocating: an HdrHistogram
//! of latencies (exact percentiles), the same samples in fixed log-spaced buckets (the whole
//! distribution travels in the [`LatencyReport`] for the report's figure), the worst
//! latency and lateness per window of ticks (when the misses happened), and the deadline
//! misses. See [`LatencyReport`] for what each process counts as latency and as a miss.

use crate::messages::{Header, LatencyReport};
use hdrhistogram::Histogram;

/// Buckets of the distribution: bucket i holds samples in (edge(i − 1), edge(i)] µs with
/// edge(i) = 2^(i / [`BUCKETS_PER_OCTAVE`]), so 1 µs … 2^25 µs (33 s) at 9 % resolution.
pub const LATENCY_BUCKETS: usize = 200;
/// Buckets per doubling.
pub const BUCKETS_PER_OCTAVE: usize = 8;
/// Windows of the over-time series; a run of T ticks uses windows of ⌈T / this⌉ ticks.
pub const LATENCY_WINDOWS: usize = 512;

/// The upper edge of bucket `i`, µs.
pub fn bucket_upper_us(i: usize) -> f64 {
    (2f64).powf(i as f64 / BUCKETS_PER_OCTAVE as f64)
}

/// The bucket of a sample of `us` microseconds.
pub fn bucket_of(us: f64) -> usize {
    if us.is_nan() || us <= 1.0 {
        return 0;
    }
    let i = (us.log2() * BUCKETS_PER_OCTAVE as f64).ceil();
    (i as usize).min(LATENCY_BUCKETS - 1)
}

/// A process's timing record (see the module documentation).
pub struct Meter {
    latency: Histogram<u64>,
    hop: Histogram<u64>,
    period_ns: u64,
    window_ticks: u64,
    report: LatencyReport,
    worst_late_ns: u64,
    loans: u64,
}

impl Meter {
    /// A meter for a run of at most `max_ticks` ticks of `period_ns`.
    pub fn new(max_ticks: u64, period_ns: u64) -> Result<Meter, String> {
        let latency = Histogram::<u64>::new_with_bounds(1, 60_000_000, 3).map_err(|e| e.to_string())?;
        let window_ticks = max_ticks.div_ceil(LATENCY_WINDOWS as u64).max(1);
        Ok(Meter {
            hop: latency.clone(),
            latency,
            period_ns,
            window_ticks,
            report: LatencyReport { window_ticks, ..LatencyReport::default() },
            worst_late_ns: 0,
            loans: 0,
        })
    }

    fn window(&mut self, tick: u64) -> usize {
        let w = ((tick / self.window_ticks) as usize).min(LATENCY_WINDOWS - 1);
        self.report.windows = self.report.windows.max(w as u64 + 1);
        w
    }

    /// A latency sample of `ns` at `tick`.
    pub fn latency(&mut self, tick: u64, ns: u64) {
        let us = (ns / 1000).max(1);
        let _ = self.latency.record(us);
        self.report.buckets[bucket_of(ns as f64 / 1e3)] += 1;
        let w = self.window(tick);
        let v = &mut self.report.window_max_us[w];
        *v = v.max(ns as f32 / 1e3);
    }

    /// A fusion → agent hop of `ns`.
    pub fn hop(&mut self, ns: u64) {
        let _ = self.hop.record((ns / 1000).max(1));
    }

    /// The period of `tick` started (or, fusion, its commands left) `late_ns` after it was
    /// due; more than one period late is a deadline miss.
    pub fn lateness(&mut self, tick: u64, late_ns: u64) {
        let w = self.window(tick);
        if late_ns > self.period_ns {
            self.report.deadline_misses += 1;
            self.report.window_misses[w] = self.report.window_misses[w].saturating_add(1);
        }
        self.worst_late_ns = self.worst_late_ns.max(late_ns);
        let v = &mut self.report.window_late_us[w];
        *v = v.max(late_ns as f32 / 1e3);
    }

    /// A sample was loaned and sent: iceoryx2 0.10 allocates one small shared state per
    /// loaned sample (`ChunkMutSharedState`; pinned by `tests/hot_path.rs`), which
    /// [`Meter::report`] does not count against the process's own code.
    pub fn sent(&mut self, samples: u64) {
        self.loans += samples;
    }

    /// A tick flown on a held command.
    pub fn held(&mut self) {
        self.report.held_ticks += 1;
    }

    /// A tick flown straight.
    pub fn straight(&mut self) {
        self.report.straight_ticks += 1;
    }

    /// Deadline misses so far.
    pub fn misses(&self) -> u64 {
        self.report.deadline_misses
    }

    /// The report, sent as `header`; `allocations` is the count of heap allocations during
    /// the periods (`None`: not counted in this process), of which the report keeps those
    /// beyond iceoryx2's one per loaned sample (see [`Meter::sent`]).
    pub fn report(&self, header: Header, realtime: bool, allocations: Option<u64>) -> LatencyReport {
        let q = |h: &Histogram<u64>, p: f64| if h.is_empty() { 0.0 } else { h.value_at_quantile(p) as f64 };
        let hop = |p: f64| if self.hop.is_empty() { f64::NAN } else { q(&self.hop, p) };
        LatencyReport {
            header,
            count: self.latency.len(),
            p50_us: q(&self.latency, 0.5),
            p90_us: q(&self.latency, 0.9),
            p99_us: q(&self.latency, 0.99),
            max_us: if self.latency.is_empty() { 0.0 } else { self.latency.max() as f64 },
            hop_p50_us: hop(0.5),
            hop_p99_us: hop(0.99),
            worst_late_us: self.worst_late_ns as f64 / 1e3,
            hot_path_allocations: allocations.map_or(u64::MAX, |a| a.saturating_sub(self.loans)),
            realtime: u32::from(realtime),
            ..self.report
        }
    }
}

/// The deadline misses of a real-time run split into those of machine-wide stalls and the
/// rest (issue 10).
///
/// The agents and the target keep periods on their own clocks and do not wait for one
/// another inside a period. Every one of them has a period boundary in any interval of one
/// period dt, so if the machine stops running the guest for L seconds (the hypervisor
/// descheduled it, or a higher-priority task held every CPU), each of them starts some period
/// at least L − dt late, and the worst of them about L late. A window of the over-time
/// series is therefore a **machine-wide stall** when
///
/// - some process missed a deadline in it (a period started more than dt late), and
/// - every agent that reported and the target were late in it, or in a window next to it,
///   by at least
///   max(dt / 10, worst − dt − dt / 4): the lateness one common stall gives each of them,
///   less a quarter period for the queueing after it (six processes resume on two CPUs), and
///   at least a tenth of a period, ten times an ordinary period's lateness here, so that
///   "late together" never means "on time together". The late period of each process is the
///   first it starts after the stall, at most about two ticks apart from the others', so a
///   stall at a window's edge puts some of them in the next window: hence the neighbours.
///
/// A process late on its own, with the others on time, is never machine-wide. Fusion is left
/// out of the test (its miss is measured from its newest input, which a stall delays as well),
/// and so is a run with fewer than two such processes. On this machine the stalls are the
/// hypervisor's: `scripts/stress-realtime.sh -y` shows a SCHED_FIFO 99 cyclictest thread,
/// which nothing in the guest can preempt, late by as much in the same batch.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct MachineStalls {
    /// Windows that were machine-wide stalls.
    pub windows: u64,
    /// Ticks per window.
    pub window_ticks: u64,
    /// Per report (in the order given): its misses inside those windows.
    pub misses_in_stalls: Vec<u64>,
}

/// Splits the misses of `reports` (real-time reports of one run, any order; periods of
/// `period_us`) into machine-wide stalls and the rest; see [`MachineStalls`].
pub fn machine_stalls(reports: &[LatencyReport], period_us: f64) -> MachineStalls {
    use crate::messages::FUSION_ID;
    let keeps_periods = |r: &LatencyReport| r.realtime == 1 && r.header.sender_id != FUSION_ID;
    let periodic: Vec<&LatencyReport> = reports.iter().filter(|r| keeps_periods(r)).collect();
    let window_ticks = periodic.first().map_or(1, |r| r.window_ticks);
    let mut out = MachineStalls { windows: 0, window_ticks, misses_in_stalls: vec![0; reports.len()] };
    if periodic.len() < 2 || periodic.iter().any(|r| r.window_ticks != window_ticks) {
        return out;
    }
    for w in 0..LATENCY_WINDOWS {
        if periodic.iter().all(|r| r.window_misses[w] == 0) {
            continue;
        }
        let near = |r: &LatencyReport| {
            r.window_late_us[w.saturating_sub(1)..(w + 2).min(LATENCY_WINDOWS)]
                .iter()
                .fold(0.0, |m, &v| f64::max(m, v.into()))
        };
        let worst = periodic.iter().map(|r| near(r)).fold(0.0, f64::max);
        let floor = (period_us / 10.0).max(worst - 1.25 * period_us);
        if periodic.iter().all(|r| near(r) >= floor) {
            out.windows += 1;
            for (k, r) in reports.iter().enumerate() {
                if keeps_periods(r) {
                    out.misses_in_stalls[k] += u64::from(r.window_misses[w]);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_cover_one_microsecond_to_half_a_minute_in_order() {
        assert_eq!(bucket_of(0.5), 0);
        assert_eq!(bucket_of(1.0), 0);
        assert_eq!(bucket_of(2.0), BUCKETS_PER_OCTAVE);
        assert!(bucket_of(100.0) < bucket_of(101.0) || bucket_of(100.0) == bucket_of(101.0));
        assert_eq!(bucket_of(1e9), LATENCY_BUCKETS - 1);
        for us in [1.5, 3.0, 87.0, 250.0, 12_000.0] {
            let i = bucket_of(us);
            assert!(us <= bucket_upper_us(i) * (1.0 + 1e-12) && us > bucket_upper_us(i - 1), "{us} in {i}");
        }
    }

    #[test]
    fn a_period_more_than_one_period_late_is_a_miss_and_is_placed_in_its_window() {
        let mut m = Meter::new(4000, 10_000_000).unwrap();
        assert_eq!(m.window_ticks, 8);
        m.lateness(3, 9_000_000);
        m.lateness(100, 10_000_001);
        m.latency(100, 150_000);
        let r = m.report(Header::default(), true, Some(0));
        assert_eq!(r.deadline_misses, 1);
        assert_eq!(r.worst_late_us, 10_000.001);
        assert_eq!(r.window_late_us[0], 9_000.0);
        assert_eq!(r.window_late_us[12], 10_000.001);
        assert_eq!(r.window_max_us[12], 150.0);
        assert_eq!(r.windows, 13);
        assert_eq!(r.count, 1);
        assert_eq!(r.buckets.iter().sum::<u32>(), 1);
        assert!(r.hop_p50_us.is_nan(), "no hop recorded");
        assert_eq!(r.hot_path_allocations, 0);
        assert_eq!(r.window_misses[12], 1);
        assert_eq!(r.window_misses[0], 0, "9 ms late is not a miss");
    }

    /// A real-time report from `sender`, period 10 ms, windows of 8 ticks, late by
    /// `late_ms` at each tick given.
    fn late_at(sender: u32, late: &[(u64, f64)]) -> LatencyReport {
        let mut m = Meter::new(4000, 10_000_000).unwrap();
        for &(t, ms) in late {
            m.lateness(t, (ms * 1e6) as u64);
        }
        m.report(Header { sender_id: sender, ..Header::default() }, true, None)
    }

    #[test]
    fn misses_are_machine_wide_only_in_windows_where_every_agent_and_the_target_was_late_together() {
        use crate::messages::{FUSION_ID, TARGET_ID};
        // Window 12 (ticks 96–103): a 14 ms stall; agents start 13.9 ms late, the target,
        // whose boundary fell 10 ms into the stall, 3.8 ms (as seen in a real batch).
        // Window 50: agent 2 alone 11 ms late, the rest on time. Window 100: every agent
        // 12 ms late, the target on time (0.1 ms).
        let reports = [
            late_at(1, &[(100, 13.9), (800, 12.0), (401, 0.1)]),
            late_at(2, &[(100, 13.8), (400, 11.0), (800, 12.0)]),
            late_at(TARGET_ID, &[(101, 3.8), (400, 0.1), (800, 0.1)]),
            late_at(FUSION_ID, &[(100, 0.5)]),
        ];
        let s = machine_stalls(&reports, 10_000.0);
        assert_eq!(s.windows, 1, "{s:?}");
        assert_eq!(s.window_ticks, 8);
        assert_eq!(s.misses_in_stalls, vec![1, 1, 0, 0], "the target's 3.8 ms is not a miss of its own");
        // A stall at a window's edge: the target's late period is the first of the next window.
        let edge =
            [late_at(1, &[(103, 11.0)]), late_at(2, &[(103, 11.0)]), late_at(TARGET_ID, &[(104, 7.0)])];
        assert_eq!(machine_stalls(&edge, 10_000.0).misses_in_stalls, vec![1, 1, 0]);
        // A 30 ms stall: everyone at least 30 − 12.5 ms late.
        let long = [late_at(1, &[(100, 30.0)]), late_at(TARGET_ID, &[(100, 18.0)])];
        assert_eq!(machine_stalls(&long, 10_000.0).misses_in_stalls, vec![1, 1]);
        let short_of_it = [late_at(1, &[(100, 30.0)]), late_at(TARGET_ID, &[(100, 16.0)])];
        assert_eq!(machine_stalls(&short_of_it, 10_000.0).windows, 0);
        // Fusion missing does not make a window machine-wide.
        let quiet = [late_at(1, &[]), late_at(TARGET_ID, &[]), late_at(FUSION_ID, &[(5, 20.0)])];
        assert_eq!(machine_stalls(&quiet, 10_000.0).windows, 0);
        // One periodic process alone says nothing about the machine.
        let alone = [late_at(TARGET_ID, &[(100, 20.0)])];
        assert_eq!(
            machine_stalls(&alone, 10_000.0),
            MachineStalls { windows: 0, window_ticks: 8, misses_in_stalls: vec![0] }
        );
    }
}
