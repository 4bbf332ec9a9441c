//! The run summary (the `--json` object) and the accumulator that builds it tick by tick.

use crate::diagnostics::Diagnostics;
use crate::outcome::Outcome;
use crate::tick::TickRecord;
use lasso_core::hash::TrajectoryHash;
use lasso_core::messages::{Phase, command_flags};
use serde::{Deserialize, Serialize};

/// Everything a run reports. Units are in the field names; angles in degrees.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    /// Scenario name.
    pub scenario: String,
    /// Scenario seed.
    pub seed: u64,
    /// `contact`, `timeout`, `diverged`, `agent_collision`.
    pub outcome: String,
    /// Why it diverged, which agents collided; `null` otherwise.
    pub outcome_detail: Option<String>,
    /// Time of contact, s.
    pub t_contact_s: Option<f64>,
    /// Agent that touched, 1-based.
    pub contact_agent: Option<u32>,
    /// The toucher was agent 1 or n.
    pub contact_by_end_agent: Option<bool>,
    /// The target centre was inside the agents' polygon at contact.
    pub target_caged_at_contact: Option<bool>,
    /// n.
    pub n_agents: usize,
    /// Integration steps taken.
    pub steps: u64,
    /// Simulated time at the end, s.
    pub t_end_s: f64,
    /// y_X at t = 0, m².
    pub y_x_initial: Option<f64>,
    /// y_X at the end, m².
    pub y_x_final: Option<f64>,
    /// r_X at t = 0, m.
    pub r_x_initial_m: f64,
    /// V_r,X at t = 0, m/s.
    pub v_r_x_initial_mps: f64,
    /// V_θ,X at t = 0, m/s.
    pub v_theta_x_initial_mps: f64,
    /// θ_1n at the end, degrees.
    pub open_end_final_deg: f64,
    /// Largest |r_ij − r_ij(0)| over the chain edges while caging, m.
    pub max_link_drift_m: f64,
    /// Largest applied acceleration magnitude, m/s².
    pub max_accel_mps2: f64,
    /// The smallest gap over the run between an agent or a chain link and an obstacle's
    /// edge, m (negative: inside); `null` without obstacles (SPEC §13).
    pub min_obstacle_clearance_m: Option<f64>,
    /// Agent-steps on which a local limit acted.
    pub limit_hits: u64,
    /// Ticks on which the guidance held a command (degenerate geometry).
    pub degenerate_steps: u64,
    /// Ticks on which the swarm held its course for want of an estimate.
    pub hold_course_steps: u64,
    /// `perfect` or `lidar`.
    pub sensing: String,
    /// RMS range error of the estimate after the filter's first second, m (lidar mode).
    pub rmse_range_m: Option<f64>,
    /// RMS bearing error, degrees.
    pub rmse_bearing_deg: Option<f64>,
    /// RMS V_r error, m/s.
    pub rmse_v_r_mps: Option<f64>,
    /// RMS V_θ error, m/s.
    pub rmse_v_theta_mps: Option<f64>,
    /// Mean NEES over the same ticks (4 for a consistent filter).
    pub nees_mean: Option<f64>,
    /// Scan ticks that gave a fix.
    pub fixes: Option<u64>,
    /// Scan ticks that gave none (target out of range, too few points, refused).
    pub missed_fixes: Option<u64>,
    /// Messages the processes rejected, by reason (multi-process runs; zeros in process).
    pub rejected_messages: std::collections::BTreeMap<String, u64>,
    /// Every fault of the run (multi-process runs with `--kill`, or a process that died).
    pub faults: Vec<FaultReport>,
    /// The trajectory hash over every state, truth, estimate and command (SPEC §12; the
    /// four-lane SplitMix64 hash of `lasso_core::hash`), 16 hex digits.
    pub trajectory_hash: String,
    /// Wall-clock duration of the run, s.
    pub wall_s: f64,
}

/// One fault as the run saw it (the `faults` entries of the summary, and the recording's
/// fault frames).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultReport {
    /// `agent:3`, `target`, `fusion`.
    pub process: String,
    /// The PID that died.
    pub pid: u32,
    /// `scheduled` (a `--kill`) or `unexpected` (it died on its own).
    pub cause: String,
    /// Scheduled kill time, simulated s (the tick's time for unexpected deaths).
    pub at_s: f64,
    /// The tick the kill landed in.
    pub tick: u64,
    /// Wall time from SIGKILL (or from the previous check, unexpected) to detection, ms.
    pub detected_after_ms: f64,
    /// How it was detected: `exit` (the child was reaped) or `node_list` (iceoryx2 listed its
    /// node dead).
    pub detected_by: String,
    /// Wall time from SIGKILL to the swarm's first completed tick after recovery, ms
    /// (`null` if it never recovered).
    pub recovered_after_ms: Option<f64>,
    /// The policy applied.
    pub policy: String,
    /// What happened, in words.
    pub action: String,
}

impl FaultReport {
    /// A report of process `process` (pid 0: never started) at `at_s` / `tick` under policy
    /// `policy` (`restart`, `degrade`, `abort`), not yet detected or recovered.
    pub fn new(
        process: String,
        pid: u32,
        cause: &str,
        at_s: f64,
        tick: u64,
        policy: &str,
        action: &str,
    ) -> Self {
        FaultReport {
            process,
            pid,
            cause: cause.into(),
            at_s,
            tick,
            detected_after_ms: 0.0,
            detected_by: String::new(),
            recovered_after_ms: None,
            policy: policy.into(),
            action: action.into(),
        }
    }
}

impl RunSummary {
    /// Sets `rejected_messages` from counts in the wire order of the reasons.
    pub fn set_rejections(&mut self, counts: &lasso_core::messages::validate::RejectCounts) {
        for (r, c) in lasso_core::messages::validate::Reject::ALL.iter().zip(counts) {
            self.rejected_messages.insert(r.name().to_string(), *c);
        }
    }
}

/// Accumulates a [`RunSummary`] from the tick records of a run, whichever transport ran it.
#[derive(Debug, Clone)]
pub struct SummaryBuilder {
    scenario: String,
    seed: u64,
    n: usize,
    hash: TrajectoryHash,
    initial: Option<Diagnostics>,
    last: Option<Diagnostics>,
    chain0: Vec<f64>,
    max_drift: f64,
    /// The largest |a|² so far, m²/s⁴: its square root is the largest |a| = √|a|² the run
    /// had, to the bit, because √ is correctly rounded and so monotone (x ≤ y gives
    /// √x ≤ √y), `max` ignores a NaN either way (√NaN is NaN), and √0 = 0 is the start.
    /// One root a run instead of one an agent a tick.
    max_accel_sq: f64,
    limit_hits: u64,
    degenerate: u64,
    hold_course: u64,
    steps: u64,
    sensing: String,
    est: EstimationStats,
}

/// Accumulated estimation errors, from the filter's first second on (SPEC §9 outputs).
#[derive(Debug, Clone, Default)]
struct EstimationStats {
    first_valid_s: Option<f64>,
    sq: [f64; 4],
    nees_sum: f64,
    nees_count: u64,
    count: u64,
    fixes: u64,
    missed: u64,
    seen: bool,
}

/// The estimation statistics skip the filter's first second.
pub const ESTIMATION_SETTLE_S: f64 = 1.0;

impl SummaryBuilder {
    /// An empty builder.
    pub fn new(scenario: &str, seed: u64, n: usize, sensing: &str) -> Self {
        SummaryBuilder {
            scenario: scenario.to_string(),
            seed,
            n,
            hash: TrajectoryHash::new(),
            initial: None,
            last: None,
            chain0: Vec::new(),
            max_drift: 0.0,
            max_accel_sq: 0.0,
            limit_hits: 0,
            degenerate: 0,
            hold_course: 0,
            steps: 0,
            sensing: sensing.to_string(),
            est: EstimationStats::default(),
        }
    }

    /// Takes one tick: hashes it (SPEC §12 order: agent states in id order, target truth,
    /// commands in id order) and updates the statistics.
    pub fn add(&mut self, rec: &TickRecord<'_>) {
        for s in rec.states {
            self.hash.f64s(&s.hash_fields());
        }
        self.hash.f64s(&rec.truth.hash_fields());
        if let Some(e) = rec.estimate.filter(|e| e.valid == 1) {
            self.hash.f64s(&e.mean);
        }
        for c in rec.commands {
            self.hash.f64s(&c.hash_fields());
        }
        if let Some(e) = rec.estimate {
            self.add_estimate(rec, e);
        }
        if self.initial.is_none() {
            self.chain0 = rec.diag.chain_m.clone();
            self.initial = Some(rec.diag.clone());
        }
        // Degrade mode: the survivors' chain is a new formation; its drift counts from now.
        if rec.diag.chain_m.len() != self.chain0.len() {
            self.chain0 = rec.diag.chain_m.clone();
        }
        if rec.phase == Phase::Caging {
            for (r, r0) in rec.diag.chain_m.iter().zip(&self.chain0) {
                self.max_drift = self.max_drift.max((r - r0).abs());
            }
        }
        for s in rec.next_states {
            // |u_V t + V u_α n| = √(u_V² + (V u_α)²): t and n are orthonormal, so no sin_cos.
            // The largest square is kept and its root taken once, in `build` (see
            // `max_accel_sq`).
            let a = lasso_core::Vec2::new(s.applied_u_v_mps2, s.speed_mps * s.applied_u_alpha_radps);
            self.max_accel_sq = self.max_accel_sq.max(a.norm_sq());
            if s.limit_flags != 0 {
                self.limit_hits += 1;
            }
        }
        if rec.commands.iter().any(|c| c.flags & command_flags::DEGENERATE != 0) {
            self.degenerate += 1;
        }
        if rec.commands.iter().any(|c| c.flags & command_flags::NO_ESTIMATE != 0) {
            self.hold_course += 1;
        }
        self.steps += 1;
    }

    fn add_estimate(&mut self, rec: &TickRecord<'_>, e: &lasso_core::messages::Estimate) {
        let st = &mut self.est;
        st.seen = true;
        st.fixes = e.fixes;
        st.missed = e.missed_fixes;
        if e.valid != 1 {
            return;
        }
        let t0 = *st.first_valid_s.get_or_insert(rec.t_s);
        if rec.t_s < t0 + ESTIMATION_SETTLE_S {
            return;
        }
        let err = lasso_core::nees::error(&e.mean, &rec.diag.rel_x);
        for (acc, v) in st.sq.iter_mut().zip(err) {
            *acc += v * v;
        }
        st.count += 1;
        if let Some(n) = rec.nees {
            st.nees_sum += n;
            st.nees_count += 1;
        }
    }

    /// Takes the final world state (after the last step), hashed like a tick without commands.
    pub fn finish_world(
        &mut self,
        diag: Diagnostics,
        states: &[lasso_core::messages::AgentState],
        truth: &lasso_core::messages::TargetTruth,
    ) {
        for s in states {
            self.hash.f64s(&s.hash_fields());
        }
        self.hash.f64s(&truth.hash_fields());
        self.last = Some(diag);
    }

    /// The summary for `outcome` at `t_end_s`.
    pub fn build(&self, outcome: &Outcome, t_end_s: f64, wall_s: f64) -> RunSummary {
        let init = self.initial.as_ref();
        let last = self.last.as_ref().or(init);
        let (t_contact_s, contact_agent, by_end, caged) = match outcome {
            Outcome::Contact { agent, by_end_agent, caged } => {
                (Some(t_end_s), Some(*agent), Some(*by_end_agent), Some(*caged))
            }
            _ => (None, None, None, None),
        };
        let detail = match outcome {
            Outcome::Diverged { reason } | Outcome::Aborted { reason } | Outcome::Invalid { reason } => {
                Some(reason.clone())
            }
            Outcome::AgentCollision { agents, distance_m } => {
                Some(format!("agents {} and {} at {distance_m:.3} m", agents[0], agents[1]))
            }
            Outcome::ObstacleCollision { what, obstacle, depth_m } => {
                Some(format!("{what} and obstacle {obstacle}, {depth_m:.3} m inside its disc"))
            }
            _ => None,
        };
        RunSummary {
            scenario: self.scenario.clone(),
            seed: self.seed,
            outcome: outcome.name().to_string(),
            outcome_detail: detail,
            t_contact_s,
            contact_agent,
            contact_by_end_agent: by_end,
            target_caged_at_contact: caged,
            n_agents: self.n,
            steps: self.steps,
            t_end_s,
            y_x_initial: init.and_then(|d| d.y_x_m2()),
            y_x_final: last.and_then(|d| d.y_x_m2()),
            r_x_initial_m: init.map_or(f64::NAN, |d| d.rel_x.r_m),
            v_r_x_initial_mps: init.map_or(f64::NAN, |d| d.rel_x.v_r_mps),
            v_theta_x_initial_mps: init.map_or(f64::NAN, |d| d.rel_x.v_theta_mps),
            open_end_final_deg: last.map_or(f64::NAN, |d| d.theta_1n_rad().to_degrees()),
            max_link_drift_m: self.max_drift,
            max_accel_mps2: self.max_accel_sq.sqrt(),
            min_obstacle_clearance_m: None,
            limit_hits: self.limit_hits,
            degenerate_steps: self.degenerate,
            hold_course_steps: self.hold_course,
            sensing: self.sensing.clone(),
            rmse_range_m: rmse(&self.est, 0, 1.0),
            rmse_bearing_deg: rmse(&self.est, 1, 1f64.to_degrees()),
            rmse_v_r_mps: rmse(&self.est, 2, 1.0),
            rmse_v_theta_mps: rmse(&self.est, 3, 1.0),
            nees_mean: (self.est.nees_count > 0).then(|| self.est.nees_sum / self.est.nees_count as f64),
            fixes: self.est.seen.then_some(self.est.fixes),
            missed_fixes: self.est.seen.then_some(self.est.missed),
            rejected_messages: lasso_core::messages::validate::Reject::ALL
                .iter()
                .map(|r| (r.name().to_string(), 0))
                .collect(),
            faults: Vec::new(),
            trajectory_hash: self.hash.hex(),
            wall_s,
        }
    }
}

fn rmse(st: &EstimationStats, i: usize, scale: f64) -> Option<f64> {
    (st.count > 0).then(|| (st.sq[i] / st.count as f64).sqrt() * scale)
}

#[cfg(test)]
mod tests {
    use super::*;
    use lasso_core::messages::{AgentState, TargetTruth};

    /// The largest applied acceleration, with the root taken once at the end, is the
    /// largest of the per-agent roots (the old form) to the bit: accelerations an ulp
    /// apart, zero, subnormal, huge (their squares overflow), NaN and infinite controls.
    #[test]
    fn the_largest_acceleration_is_the_largest_root_to_the_bit() {
        let states = [AgentState::default(); 2];
        let truth = TargetTruth { radius_m: 1.0, position_m: [10.0, 0.0], ..TargetTruth::default() };
        let lambda = [0.5, 0.5];
        let near = f64::from_bits(3.7f64.to_bits() + 1);
        let cases: [&[(f64, f64, f64)]; 6] = [
            &[(3.7, 1.0, 0.0), (near, 1.0, 0.0), (0.0, 2.0, 1.85)],
            &[(0.0, 0.0, 0.0), (1e-310, 1.0, 0.0)],
            &[(f64::NAN, 1.0, 0.0), (1.0, 3.0, 0.5)],
            &[(1e200, 1.0, 0.0), (1.0, 1.0, 1.0)],
            &[(1.0, 1.0, f64::INFINITY), (2.0, 0.0, 0.0)],
            &[(-2.5, 7.0, -0.3), (0.1, 7.0, 0.35), (2.4, 6.9, 0.1)],
        ];
        for (i, ticks) in cases.iter().enumerate() {
            let mut b = SummaryBuilder::new("t", 0, 2, "perfect");
            let mut want: f64 = 0.0;
            for &(u_v, speed, u_alpha) in ticks.iter() {
                let next = [AgentState {
                    applied_u_v_mps2: u_v,
                    speed_mps: speed,
                    applied_u_alpha_radps: u_alpha,
                    ..AgentState::default()
                }; 2];
                want = want.max(lasso_core::Vec2::new(u_v, speed * u_alpha).norm());
                let rec = TickRecord {
                    tick: 0,
                    t_s: 0.0,
                    phase: Phase::Caging,
                    states: &states,
                    truth: &truth,
                    commands: &[],
                    next_states: &next,
                    estimate: None,
                    tracks: &[],
                    diag: Diagnostics::of(&states, &truth, &lambda),
                    nees: None,
                };
                b.add(&rec);
            }
            let got = b.build(&Outcome::Timeout, 0.0, 0.0).max_accel_mps2;
            assert_eq!(got.to_bits(), want.to_bits(), "case {i}: {got} against {want}");
        }
    }
}
