//! Fusion's side of fault recovery (issue 5): a checkpoint of its whole state that a
//! restarted fusion resumes from bit for bit, and degrade mode, which drops a dead agent and
//! re-plans with the survivors.

use super::Fusion;
use crate::ekf::Ekf;
use crate::estimator::Estimator;
use crate::guidance::RigidGraph;
use lasso_core::Vec2;
use lasso_core::geometry::wrap_angle;
use lasso_core::kinematics::{los_frame, weighted_sum, weights_of};
use lasso_core::messages::{AgentState, FusionCheckpoint, MAX_EDGES, Phase};
use lasso_core::scenario::MAX_AGENTS;
use thiserror::Error;

/// Why a checkpoint could not be restored or an agent not dropped.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum RecoveryError {
    /// The checkpoint does not fit this configuration.
    #[error("checkpoint does not fit the scenario: {0}")]
    Mismatch(String),
    /// The filter in the checkpoint is not a valid filter.
    #[error("checkpoint's filter: {0}")]
    Filter(String),
    /// The agent is not in the formation.
    #[error("agent {0} is not in the formation")]
    NotInFormation(u32),
    /// Fewer than three agents cannot cage (SPEC §5 needs n ≥ 3).
    #[error("dropping agent {0} would leave {1} agents; caging needs at least 3")]
    TooFewAgents(u32, usize),
}

impl Fusion {
    /// Writes fusion's state into `cp` (the outputs of the tick are the caller's to fill).
    pub fn save(&self, cp: &mut FusionCheckpoint) {
        cp.live_mask = self.ids.iter().fold(0u64, |m, &id| m | 1 << (id - 1));
        cp.n_live = self.ids.len() as u32;
        match self.estimator.ekf() {
            Some(e) => {
                cp.ekf_valid = 1;
                cp.ekf_mean = e.mean_augmented();
                cp.ekf_covariance = e.covariance_augmented();
            }
            None => cp.ekf_valid = 0,
        }
        cp.counters = self.estimator.counters();
        match &self.rest_lengths {
            Some(r) => {
                cp.rest_valid = 1;
                cp.n_rest = r.len() as u32;
                cp.rest_lengths[..r.len()].copy_from_slice(r);
            }
            None => cp.rest_valid = 0,
        }
        cp.last[..self.last.len()].copy_from_slice(&self.last);
        match &self.prev_states {
            Some(p) => {
                cp.prev_valid = 1;
                cp.prev_states[..p.len()].copy_from_slice(p);
            }
            None => cp.prev_valid = 0,
        }
    }

    /// A fusion process resumed from `cp`, saved by [`Fusion::save`] under the same
    /// configuration: it continues exactly as the saved one would have.
    pub fn restore(cfg: super::FusionConfig, cp: &FusionCheckpoint) -> Result<Fusion, RecoveryError> {
        let n = cfg.n_agents;
        let mut f = Fusion::new(cfg);
        let ids: Vec<u32> = (1..=n as u32).filter(|id| cp.live_mask & (1 << (id - 1)) != 0).collect();
        let m = ids.len();
        if n > MAX_AGENTS || m != cp.n_live as usize || m < 3 || cp.live_mask >> n != 0 {
            return Err(RecoveryError::Mismatch(format!(
                "live mask {:#x} ({} live) for {n} agents",
                cp.live_mask, cp.n_live
            )));
        }
        f.set_formation(ids);
        let n_rest = cp.n_rest as usize;
        if cp.rest_valid == 1 {
            if n_rest != f.graph.edges.len() || n_rest > MAX_EDGES {
                return Err(RecoveryError::Mismatch(format!(
                    "{n_rest} rest lengths for {} edges",
                    f.graph.edges.len()
                )));
            }
            f.rest_lengths = Some(cp.rest_lengths[..n_rest].to_vec());
        }
        f.last = cp.last[..m].to_vec();
        // The latch of `guidance.grip_range_m`: the saved tick's commands carry its phase.
        f.grip_started = m > 0 && cp.commands[0].phase == Phase::Gripping as u32;
        if cp.prev_valid == 1 {
            f.prev_states = Some(cp.prev_states[..m].to_vec());
        }
        let ekf = if cp.ekf_valid == 1 {
            let cfg = f.estimator.config().ekf;
            Some(
                Ekf::from_parts_augmented(cp.ekf_mean, cp.ekf_covariance, cfg)
                    .map_err(|e| RecoveryError::Filter(e.to_string()))?,
            )
        } else {
            None
        };
        f.estimator = Estimator::from_parts(*f.estimator.config(), ekf, cp.counters);
        Ok(f)
    }

    /// The formation becomes `ids` (chain order): λ renormalised over them, the rigid graph
    /// rebuilt on their chain, the open end between the first and the last.
    fn set_formation(&mut self, ids: Vec<u32>) {
        self.cfg.caging.lambda = weights_of(&self.base_lambda, &ids);
        self.cfg.n_agents = ids.len();
        self.graph = RigidGraph::chain_with_braces(ids.len());
        self.released = self.graph.without_end_braces();
        self.ids = ids;
    }

    /// Degrade mode (issue 5): agent `id` is dead and leaves the formation. Fusion re-plans
    /// with the survivors: λ over them (SPEC §4), the rigid graph rebuilt on the remaining
    /// chain with their distances at the next tick (SPEC §5), the open end between the first
    /// and the last survivor, whose end agents grip (SPEC §6). The filter's state, relative to
    /// X (SPEC §9), moves to the new X with its covariance (first order).
    pub fn drop_agent(&mut self, id: u32) -> Result<(), RecoveryError> {
        let Some(idx) = self.ids.iter().position(|&i| i == id) else {
            return Err(RecoveryError::NotInFormation(id));
        };
        if self.ids.len() - 1 < 3 {
            return Err(RecoveryError::TooFewAgents(id, self.ids.len() - 1));
        }
        let old_lambda = self.cfg.caging.lambda.clone();
        let mut ids = self.ids.clone();
        ids.remove(idx);
        self.set_formation(ids);
        self.last.remove(idx);
        self.rest_lengths = None;
        if let Some(prev) = self.prev_states.as_mut() {
            let x_of = |lambda: &[f64], states: &[AgentState]| {
                (
                    weighted_sum(lambda, states.iter().map(|s| s.position())),
                    weighted_sum(lambda, states.iter().map(|s| s.velocity())),
                )
            };
            let (x_old, v_old) = x_of(&old_lambda, prev);
            prev.remove(idx);
            let (x_new, v_new) = x_of(&self.cfg.caging.lambda, prev);
            if let Some(e) = self.estimator.ekf() {
                let (mean, cov) = move_relative_state(
                    e.mean_augmented(),
                    e.covariance_augmented(),
                    x_old - x_new,
                    v_old - v_new,
                );
                let cfg = *e.config();
                let ekf = Ekf::from_parts_augmented(mean, cov, cfg)
                    .map_err(|e| RecoveryError::Filter(e.to_string()));
                self.estimator.set_ekf(Some(ekf?));
            }
        }
        Ok(())
    }
}

/// The target's state relative to X, (r, θ, V_r, V_θ, a_B), re-expressed relative to a point
/// displaced by −`dx` with velocity −`dv` from X (dx = X_old − X_new, dv likewise; a_B is the
/// target's own and does not change), and its covariance mapped through the Jacobian of that
/// map (central differences).
pub fn move_relative_state(
    mean: [f64; 5],
    cov: [[f64; 5]; 5],
    dx: Vec2,
    dv: Vec2,
) -> ([f64; 5], [[f64; 5]; 5]) {
    let map = |x: [f64; 5]| -> [f64; 5] {
        let (e_r, e_t) = los_frame(x[1]);
        let d = dx + e_r * x[0];
        let w = dv + e_r * x[2] + e_t * x[3];
        let theta = d.y.atan2(d.x);
        let (n_r, n_t) = los_frame(theta);
        [d.norm(), theta, w.dot(n_r), w.dot(n_t), x[4]]
    };
    let y = map(mean);
    let mut j = [[0.0f64; 5]; 5];
    for k in 0..5 {
        let h = 1e-6 * mean[k].abs().max(1.0);
        let (mut lo, mut hi) = (mean, mean);
        lo[k] -= h;
        hi[k] += h;
        let (a, b) = (map(lo), map(hi));
        for i in 0..5 {
            let diff = if i == 1 { wrap_angle(b[i] - a[i]) } else { b[i] - a[i] };
            j[i][k] = diff / (2.0 * h);
        }
    }
    // J P Jᵀ, symmetrised.
    let jp = |r: usize, c: usize| {
        (0..5).map(|a| (0..5).map(|b| j[r][a] * cov[a][b] * j[c][b]).sum::<f64>()).sum::<f64>()
    };
    let full: [[f64; 5]; 5] = std::array::from_fn(|r| std::array::from_fn(|c| jp(r, c)));
    let out: [[f64; 5]; 5] =
        std::array::from_fn(|r| std::array::from_fn(|c| 0.5 * (full[r][c] + full[c][r])));
    (y, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_range_gated_grip_start_survives_a_restore_from_the_checkpoint() {
        // `guidance.grip_range_m`: once the gripping law has started it stays on, even if X
        // leaves the range again; a resumed fusion reads the latch from the saved tick's
        // commands, whose phase is the one the law ran.
        let mut s = lasso_core::scenario::Scenario::default();
        s.guidance.grip_range_m = 80.0;
        let cfg = super::super::FusionConfig::from_scenario(&s, 7);
        for (phase, started) in [(Phase::Gripping, true), (Phase::Caging, false)] {
            let mut f = Fusion::new(cfg.clone());
            f.grip_started = started;
            let mut cp = FusionCheckpoint::default();
            f.save(&mut cp);
            cp.commands[0].phase = phase as u32;
            let g = Fusion::restore(cfg.clone(), &cp).unwrap();
            assert_eq!(g.grip_started, started, "{phase:?}");
        }
    }

    #[test]
    fn moving_by_nothing_changes_nothing() {
        let mean = [200.0, 0.8, -12.0, 0.5, -0.3];
        let cov = [
            [0.01, 0.0, 0.0, 0.0, 0.0],
            [0.0, 1e-6, 0.0, 0.0, 0.0],
            [0.0, 0.0, 4.0, 0.1, 0.0],
            [0.0, 0.0, 0.1, 4.0, 0.01],
            [0.0, 0.0, 0.0, 0.01, 0.25],
        ];
        let (m, c) = move_relative_state(mean, cov, Vec2::ZERO, Vec2::ZERO);
        for i in 0..5 {
            assert!((m[i] - mean[i]).abs() < 1e-9, "{m:?}");
            for k in 0..5 {
                assert!((c[i][k] - cov[i][k]).abs() < 1e-6 * (1.0 + cov[i][k].abs()), "{c:?}");
            }
        }
    }

    #[test]
    fn moving_keeps_the_target_where_it_is() {
        // The target is at X_old + r e_r; after the move, X_new + r' e_r' is the same point.
        let mean = [50.0, 0.3, -3.0, 1.0, 0.2];
        let x_old = Vec2::new(10.0, -4.0);
        let x_new = Vec2::new(12.5, -1.0);
        let (m, _) = move_relative_state(mean, [[0.0; 5]; 5], x_old - x_new, Vec2::ZERO);
        assert_eq!(m[4], mean[4], "a_B belongs to the target");
        let p_old = x_old + los_frame(mean[1]).0 * mean[0];
        let p_new = x_new + los_frame(m[1]).0 * m[0];
        assert!((p_old - p_new).norm() < 1e-9, "{p_old:?} vs {p_new:?}");
    }
}
