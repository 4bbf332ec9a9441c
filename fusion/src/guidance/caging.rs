//! The caging system A U = Y (SPEC §5): one cone row for the virtual point X, 2n − 3
//! rigid-link rows, one open-end row; 2n − 1 rows for 2n unknowns.
//!
//! On x86-64 the link rows are built two at a time (`rows::link_rows_frames2`): both
//! links' square roots and divisions 1 / r in one SSE2 instruction each, every other
//! operation lane by lane in the scalar `link_row_frames`'s order, so the same rows to the
//! bit (a property test compares both paths on random formations, stabiliser off, on every
//! link, on the chain only).

use super::graph::RigidGraph;
use super::rows::{
    AgentFrame, LinkStabiliser, OpenEndGains, PairRow, cone_coef_frame, cone_target_term_frame,
    link_row_frames, open_end_row_frames,
};
#[cfg(target_arch = "x86_64")]
use super::rows::{link_rows_frames2, with_stabiliser};
use super::small::solve_small;
use super::solver::{SolveError, solve_min_norm};
use super::structured::{BorderedSystem, StructuredWorkspace, solve_banded, solve_structured};
use super::{AgentKin, GuidanceError, TargetView};
use lasso_core::cone::Cone;
use lasso_core::kinematics::{LineOfSight, weighted_sum};
use lasso_core::scenario::SolverKind;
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

fn put_pair(a: &mut DMatrix<f64>, y: &mut DVector<f64>, row: usize, p: &PairRow) {
    a[(row, 2 * p.i)] += p.coef_i[0];
    a[(row, 2 * p.i + 1)] += p.coef_i[1];
    a[(row, 2 * p.j)] += p.coef_j[0];
    a[(row, 2 * p.j + 1)] += p.coef_j[1];
    y[row] = p.rhs;
}

/// The assembled system, with the geometry it came from.
#[derive(Debug, Clone, Default)]
pub struct CagingSystem {
    /// The rows in structured form: cone, links (graph order), open end.
    pub rows: BorderedSystem,
    /// The line of sight from X to the target (r, V_r, V_θ, e_r; no bearing).
    pub los_x: LineOfSight,
    /// The cone of X.
    pub cone_x: Cone,
    /// The agents' frames (scratch: one sin_cos per agent per step).
    pub frames: Vec<AgentFrame>,
    /// Assemble the link rows one at a time where the two-at-a-time path exists
    /// (`link_rows_frames2`, x86-64): the reference, for the test that compares the two
    /// to the bit.
    pub(crate) scalar_links: bool,
}

/// The buffers of one caging solve, reused from step to step.
#[derive(Debug, Clone, Default)]
pub struct CagingWorkspace {
    /// The assembled system.
    pub system: CagingSystem,
    /// The structured solver's buffers.
    pub structured: StructuredWorkspace,
    /// The solution U, 2n.
    pub u: Vec<f64>,
    /// The agents as the guidance sees them.
    pub agents: Vec<AgentKin>,
}

/// A workspace is scratch: it carries nothing from one step to the next, so any two are
/// equal (this lets the fusion state that owns one compare by its real state).
impl PartialEq for CagingWorkspace {
    fn eq(&self, _: &Self) -> bool {
        true
    }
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
        let mut sys = CagingSystem::default();
        sys.assemble_into(agents, target, graph, rest_lengths, params, stabilise)?;
        Ok(sys)
    }

    /// [`CagingSystem::assemble`] into `self`, reusing its buffers.
    pub fn assemble_into(
        &mut self,
        agents: &[AgentKin],
        target: &TargetView,
        graph: &RigidGraph,
        rest_lengths: &[f64],
        params: &CagingParams,
        stabilise: bool,
    ) -> Result<(), GuidanceError> {
        self.frames.clear();
        self.frames.extend(agents.iter().map(AgentFrame::of));
        self.assemble_from_frames(target, graph, rest_lengths, params, stabilise, false)
    }

    /// [`CagingSystem::assemble_into`] for the agents whose frames `self.frames` already holds
    /// (fusion makes them once a tick from the headings' unit vectors it has at hand), with the
    /// stabiliser also on the chain links (i, i+1), the graph's first `n_chain` edges, when
    /// `stabilise_chain` is set (`guidance.grip_chain_stabilise` while gripping: the links
    /// that carry the rope keep their length; the braces, which give way, stay without).
    /// `rest_lengths[e]` is edge e's rest length for the chain edges of every graph (they come
    /// first in each).
    pub fn assemble_from_frames(
        &mut self,
        target: &TargetView,
        graph: &RigidGraph,
        rest_lengths: &[f64],
        params: &CagingParams,
        stabilise: bool,
        stabilise_chain: bool,
    ) -> Result<(), GuidanceError> {
        let frames = &self.frames;
        let p_x = weighted_sum(&params.lambda, frames.iter().map(|f| f.position));
        let v_x = weighted_sum(&params.lambda, frames.iter().map(|f| f.velocity));
        // e_x = d / r from the line of sight itself, not (cos θ, sin θ) of an atan2; the
        // cone needs no θ (the same cone, to the bit, as from the relative state).
        let los = LineOfSight::between(p_x, v_x, target.position, target.velocity);
        let e_x = los.e_r;
        let cone_x = Cone::of_components(los.r_m, los.v_r_mps, los.v_theta_mps, target.radius_m)?;
        let rows = &mut self.rows;
        // Row 0: the cone of X, ė = −K e with e = y_X − w (SPEC §5.1).
        rows.cone.clear();
        for (f, &lambda) in frames.iter().zip(&params.lambda) {
            rows.cone.extend(cone_coef_frame(&cone_x, f, e_x, lambda));
        }
        rows.cone_rhs =
            params.k_cone * (cone_x.y_m2 - params.w) + cone_target_term_frame(&cone_x, target, e_x);
        // Rows 1..=2n−3: the rigid links (SPEC §5.2).
        rows.links.clear();
        let stab = |e: usize| {
            let on = stabilise || (stabilise_chain && e < graph.n_chain && e < rest_lengths.len());
            on.then(|| LinkStabiliser {
                kp: params.link_kp,
                kd: params.link_kd,
                rest_length_m: rest_lengths[e],
            })
        };
        // On x86-64 two links at a time (`link_rows_frames2`, the same bits as
        // `link_row_frames`), the last one of an odd count alone; elsewhere one at a time.
        let mut first = 0;
        #[cfg(target_arch = "x86_64")]
        if !self.scalar_links {
            for (k, pair) in graph.edges.chunks_exact(2).enumerate() {
                let e = 2 * k;
                let [a, b] = link_rows_frames2(frames, [pair[0], pair[1]]);
                rows.links.push(with_stabiliser(a, stab(e)));
                rows.links.push(with_stabiliser(b, stab(e + 1)));
            }
            first = graph.edges.len() & !1;
        }
        for (e, &(i, j)) in graph.edges.iter().enumerate().skip(first) {
            rows.links.push(link_row_frames(frames, i, j, stab(e)));
        }
        // Last row: the open end (SPEC §5.3).
        rows.open_end = open_end_row_frames(frames, &params.open_end);
        self.los_x = los;
        self.cone_x = cone_x;
        Ok(())
    }

    /// The cone row of X with K = 0: ẏ_X = 0, y_X held where it is (extension of SPEC §5.1,
    /// `guidance.grip_cone_hold_inside`; `FusionState::guide` calls it while X is inside the
    /// target's disc, r_X < R). The coefficients stay; the right side keeps only the a_B term.
    ///
    /// Why: by SPEC §3, with V² = V_θ² + V_r²,
    ///
    /// ```text
    /// ∂y/∂V_θ =  2 r² V_θ V_r² / V⁴,   ∂y/∂V_r = −2 r² V_θ² V_r / V⁴,
    /// ```
    ///
    /// so |∇y| = 2 r² |V_θ| |V_r| / V³: both partials vanish at X's closest approach to the
    /// target, V_r,X = 0, where y_X = r_X² − R² is the largest y over the directions of the
    /// relative velocity. The row ė = −K e then reads ∇y · a_X = K (y_X − w) + (a_B term)
    /// with a left side ∝ V_r,X and a right side that does not vanish unless y_X = w: the
    /// minimum-norm controls grow like K (y_X − w) / |∇y| ∝ 1/V_r,X. Inside the disc every
    /// relative velocity is a collision course (y_X ≤ r_X² − R² < 0: the target is in the
    /// cage), and the thesis's reference w (y_X = w: X's predicted miss √(R² + w)) has done
    /// its work; with K = 0 the right side is the a_B term alone,
    /// a_B [∂y/∂V_θ cos(β − θ_X) − ∂y/∂V_r sin(β − θ_X)], which is ∝ |∇y| too (at most
    /// |a_B| |∇y|), so the row-normalised row (SPEC §5) keeps a bounded right side through
    /// V_r,X = 0. Issue 14's campaigns: X passing 1–2 m from the target's centre with
    /// y_X − w of 1–2 m², |∇y| 0.1 → 0.02 m·s over the last 0.3 s, an inner agent at 3 m/s
    /// asked for u_α of −25 rad/s, then every agent beyond 1e3 m/s².
    pub fn hold_cone(&mut self, target: &TargetView) {
        self.rows.cone_rhs = cone_target_term_frame(&self.cone_x, target, self.los_x.e_r);
    }

    /// A and Y as dense matrices, (2n − 1) × 2n: cone row, links in graph order, open end.
    pub fn dense(&self) -> (DMatrix<f64>, DVector<f64>) {
        let r = &self.rows;
        let n = r.n_agents();
        let rows = r.rows();
        let mut a = DMatrix::zeros(rows, 2 * n);
        let mut y = DVector::zeros(rows);
        for (c, v) in r.cone.iter().enumerate() {
            a[(0, c)] = *v;
        }
        y[0] = r.cone_rhs;
        for (e, p) in r.links.iter().enumerate() {
            put_pair(&mut a, &mut y, 1 + e, p);
        }
        put_pair(&mut a, &mut y, rows - 1, &r.open_end);
        (a, y)
    }

    /// The minimum-norm controls U (SPEC §5) with `solver`, into `u`; the structured solve
    /// reuses `ws` and allocates nothing once the buffers have grown.
    ///
    /// The structured solve of the full chain-with-braces graph (2n − 3 links) is
    /// [`solve_structured`]. A system with fewer links — the gripping phase's graph with the
    /// end braces released (`FusionState::guide`, issue 11 item 3) — is banded too and goes
    /// through [`solve_banded`]; only a graph that fits neither band takes the dense SVD.
    pub fn solve_into(
        &self,
        solver: SolverKind,
        ws: &mut StructuredWorkspace,
        u: &mut Vec<f64>,
    ) -> Result<(), GuidanceError> {
        let full_graph = self.rows.links.len() + 3 == 2 * self.rows.n_agents();
        let dense = |u: &mut Vec<f64>| {
            let (a, y) = self.dense();
            let sol = solve_min_norm(&a, &y)?;
            u.clear();
            u.extend(sol.iter());
            Ok(())
        };
        match solver {
            // Up to `SMALL_MAX` agents the same solve with fixed sizes (`small.rs`, the
            // same bits); off its path (a failure, a refinement) the general one.
            SolverKind::Structured if full_graph => {
                if solve_small(&self.rows, u) {
                    return Ok(());
                }
                Ok(solve_structured(&self.rows, ws, u)?)
            }
            SolverKind::Structured => match solve_banded(&self.rows, ws, u) {
                Err(SolveError::NotBanded { .. }) => dense(u),
                r => Ok(r?),
            },
            SolverKind::Svd => dense(u),
        }
    }

    /// The minimum-norm controls U (SPEC §5) with `solver`.
    pub fn solve(&self, solver: SolverKind) -> Result<DVector<f64>, GuidanceError> {
        let mut u = Vec::new();
        self.solve_into(solver, &mut StructuredWorkspace::default(), &mut u)?;
        Ok(DVector::from_vec(u))
    }
}
