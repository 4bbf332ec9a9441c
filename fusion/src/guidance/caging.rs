//! The caging system A U = Y (SPEC §5): one cone row for the virtual point X, 2n − 3
//! rigid-link rows, one open-end row; 2n − 1 rows for 2n unknowns.

use super::graph::RigidGraph;
use super::rows::{
    LinkStabiliser, OpenEndGains, PairRow, cone_coef, cone_target_term, link_row, open_end_row,
};
use super::{AgentKin, GuidanceError, TargetView, solver::solve_min_norm};
use lasso_core::cone::Cone;
use lasso_core::kinematics::{RelativeState, weighted_sum};
use nalgebra::{DMatrix, DVector};

/// The caging law's references and gains.
#[derive(Debug, Clone, PartialEq)]
pub struct CagingParams {
    /// λ_i of the virtual point, positive, summing to 1.
    pub lambda: Vec<f64>,
    /// Reference w for y_X, m².
    pub w: f64,
    /// Cone gain K, 1/s.
    pub k_cone: f64,
    /// Open-end gains and desired bearing.
    pub open_end: OpenEndGains,
    /// Link stabiliser stiffness k_p, 1/s²; applied while `stabilise` is set.
    pub link_kp: f64,
    /// Link stabiliser damping k_d, 1/s.
    pub link_kd: f64,
}

/// The assembled system, with the geometry it came from.
#[derive(Debug, Clone)]
pub struct CagingSystem {
    /// A, (2n − 1) × 2n.
    pub a: DMatrix<f64>,
    /// Y, 2n − 1.
    pub y: DVector<f64>,
    /// Relative state of the target from X.
    pub rel_x: RelativeState,
    /// The cone of X.
    pub cone_x: Cone,
}

fn put_pair(a: &mut DMatrix<f64>, y: &mut DVector<f64>, row: usize, p: &PairRow) {
    a[(row, 2 * p.i)] += p.coef_i[0];
    a[(row, 2 * p.i + 1)] += p.coef_i[1];
    a[(row, 2 * p.j)] += p.coef_j[0];
    a[(row, 2 * p.j + 1)] += p.coef_j[1];
    y[row] = p.rhs;
}

impl CagingSystem {
    /// Assembles A and Y. `rest_lengths` holds r_ij(0) for each edge of `graph`; the
    /// stabiliser acts only when `stabilise` is true (caging), SPEC §5.
    pub fn assemble(
        agents: &[AgentKin],
        target: &TargetView,
        graph: &RigidGraph,
        rest_lengths: &[f64],
        params: &CagingParams,
        stabilise: bool,
    ) -> Result<CagingSystem, GuidanceError> {
        let n = agents.len();
        let p_x = weighted_sum(&params.lambda, agents.iter().map(|a| a.position));
        let v_x = weighted_sum(&params.lambda, agents.iter().map(|a| a.velocity()));
        let rel_x = RelativeState::between(p_x, v_x, target.position, target.velocity);
        let cone_x = Cone::evaluate(&rel_x, target.radius_m)?;
        let rows = graph.edges.len() + 2;
        let mut a = DMatrix::zeros(rows, 2 * n);
        let mut y = DVector::zeros(rows);
        // Row 0: the cone of X, ė = −K e with e = y_X − w (SPEC §5.1).
        for (i, ag) in agents.iter().enumerate() {
            let c = cone_coef(&cone_x, ag, rel_x.theta_rad, params.lambda[i]);
            a[(0, 2 * i)] = c[0];
            a[(0, 2 * i + 1)] = c[1];
        }
        y[0] = params.k_cone * (cone_x.y_m2 - params.w) + cone_target_term(&cone_x, target, rel_x.theta_rad);
        // Rows 1..=2n−3: the rigid links (SPEC §5.2).
        for (e, &(i, j)) in graph.edges.iter().enumerate() {
            let stab = stabilise.then(|| LinkStabiliser {
                kp: params.link_kp,
                kd: params.link_kd,
                rest_length_m: rest_lengths[e],
            });
            put_pair(&mut a, &mut y, 1 + e, &link_row(agents, i, j, stab));
        }
        // Last row: the open end (SPEC §5.3).
        put_pair(&mut a, &mut y, rows - 1, &open_end_row(agents, &params.open_end));
        Ok(CagingSystem { a, y, rel_x, cone_x })
    }

    /// The minimum-norm controls U (SPEC §5).
    pub fn solve(&self) -> Result<DVector<f64>, GuidanceError> {
        Ok(solve_min_norm(&self.a, &self.y)?)
    }
}
