//! The caging system A U = Y (SPEC §5): one cone row for the virtual point X, 2n − 3
//! rigid-link rows, one open-end row; 2n − 1 rows for 2n unknowns.
//!
//! On x86-64 the link rows are built two at a time (`rows::link_rows_frames2_into`): both
//! links' square roots and divisions 1 / r in one SSE2 instruction each, every other
//! operation lane by lane in the scalar `link_row_frames`'s order, so the same rows to the
//! bit (a property test compares both paths on random formations, stabiliser off, on every
//! link, on the chain only).

use super::graph::RigidGraph;
#[cfg(target_arch = "x86_64")]
use super::rows::link_rows_frames2_into;
use super::rows::{
    AgentFrame, LinkStabiliser, OpenEndGains, PairRow, cone_coef_frame, cone_target_term_frame,
    link_row_frames, open_end_row_frames,
};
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

/// The link rows of `edges` into `out` (as long), two at a time in lanes
/// ([`link_rows_frames2_into`]), a last odd one alone ([`link_row_frames`]), all with the
/// stabiliser (`stab`: its gains, and the edges' rest lengths) or all without.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn link_run(
    frames: &[AgentFrame],
    edges: &[(usize, usize)],
    out: &mut [PairRow],
    stab: Option<(&LinkStabiliser, &[f64])>,
) {
    let mut pairs = out.chunks_exact_mut(2);
    for (k, (o, pair)) in (&mut pairs).zip(edges.chunks_exact(2)).enumerate() {
        let rest = stab.map(|(s, rest)| (s, [rest[2 * k], rest[2 * k + 1]]));
        link_rows_frames2_into(frames, [pair[0], pair[1]], rest, o);
    }
    if let ([o], Some(&(i, j))) = (pairs.into_remainder(), edges.last()) {
        let last = edges.len() - 1;
        *o = link_row_frames(
            frames,
            i,
            j,
            stab.map(|(s, rest)| LinkStabiliser { rest_length_m: rest[last], ..*s }),
        );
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
        // In place (resized once, each agent's pair written): `extend` of a pair per agent
        // checked the capacity at every agent. `zip` stops at the shorter of the frames and
        // the λ, as the `extend`s did.
        let n_cone = frames.len().min(params.lambda.len());
        rows.cone.resize(2 * n_cone, 0.0);
        for ((c, f), &lambda) in rows.cone.chunks_exact_mut(2).zip(frames).zip(&params.lambda) {
            let [cu, cv] = cone_coef_frame(&cone_x, f, e_x, lambda);
            (c[0], c[1]) = (cu, cv);
        }
        rows.cone_rhs =
            params.k_cone * (cone_x.y_m2 - params.w) + cone_target_term_frame(&cone_x, target, e_x);
        // Rows 1..=2n−3: the rigid links (SPEC §5.2), written in place. The stabiliser acts on
        // edges 0 .. `stabilised` (every edge while caging; the chain's while gripping with
        // `stabilise_chain`; none otherwise), decided once here, not per link.
        let m = graph.edges.len();
        let stabilised = if stabilise {
            m
        } else if stabilise_chain {
            graph.n_chain.min(rest_lengths.len()).min(m)
        } else {
            0
        };
        let stabiliser = LinkStabiliser { kp: params.link_kp, kd: params.link_kd, rest_length_m: 0.0 };
        let stab = |e: usize| {
            (e < stabilised).then(|| LinkStabiliser { rest_length_m: rest_lengths[e], ..stabiliser })
        };
        // To m rows: shorter or longer by the two end braces when the gripping step tries the
        // released graph; pushes where it grows (a `resize` called memset for two rows).
        rows.links.truncate(m);
        while rows.links.len() < m {
            rows.links.push(PairRow::default());
        }
        // On x86-64 two links at a time in lanes (`link_rows_frames2_into`, the same bits as
        // `link_row_frames`), the stabilised edges and the others each a run without a
        // branch per link, a last odd one of each alone; elsewhere (and for the reference,
        // `scalar_links`) one at a time.
        #[cfg(target_arch = "x86_64")]
        if !self.scalar_links {
            let on = Some((&stabiliser, &rest_lengths[..stabilised]));
            link_run(frames, &graph.edges[..stabilised], &mut rows.links[..stabilised], on);
            link_run(frames, &graph.edges[stabilised..], &mut rows.links[stabilised..], None);
        }
        #[cfg(target_arch = "x86_64")]
        let scalar = self.scalar_links;
        #[cfg(not(target_arch = "x86_64"))]
        let scalar = true;
        if scalar {
            for (e, (out, &(i, j))) in rows.links.iter_mut().zip(&graph.edges).enumerate() {
                *out = link_row_frames(frames, i, j, stab(e));
            }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::guidance::rows::link_row_frames;
    use lasso_core::Vec2;
    use lasso_core::formation::{ARC_CENTRE_M, FormationKind, FormationSpec, formation_agents};
    use proptest::prelude::*;

    /// The assembly as it was before the eighth round, the reference: the cone's pairs
    /// `extend`ed one by one, every link row `push`ed one at a time ([`link_row_frames`]) with
    /// the stabiliser decided per link.
    fn reference(
        sys: &mut CagingSystem,
        target: &TargetView,
        graph: &RigidGraph,
        rest_lengths: &[f64],
        params: &CagingParams,
        stabilise: bool,
        stabilise_chain: bool,
    ) -> Result<(), GuidanceError> {
        let frames = &sys.frames;
        let p_x = weighted_sum(&params.lambda, frames.iter().map(|f| f.position));
        let v_x = weighted_sum(&params.lambda, frames.iter().map(|f| f.velocity));
        let los = LineOfSight::between(p_x, v_x, target.position, target.velocity);
        let e_x = los.e_r;
        let cone_x = Cone::of_components(los.r_m, los.v_r_mps, los.v_theta_mps, target.radius_m)?;
        let rows = &mut sys.rows;
        rows.cone.clear();
        for (f, &lambda) in frames.iter().zip(&params.lambda) {
            rows.cone.extend(cone_coef_frame(&cone_x, f, e_x, lambda));
        }
        rows.cone_rhs =
            params.k_cone * (cone_x.y_m2 - params.w) + cone_target_term_frame(&cone_x, target, e_x);
        rows.links.clear();
        for (e, &(i, j)) in graph.edges.iter().enumerate() {
            let on = stabilise || (stabilise_chain && e < graph.n_chain && e < rest_lengths.len());
            let stab = on.then(|| LinkStabiliser {
                kp: params.link_kp,
                kd: params.link_kd,
                rest_length_m: rest_lengths[e],
            });
            rows.links.push(link_row_frames(frames, i, j, stab));
        }
        rows.open_end = open_end_row_frames(frames, &params.open_end);
        sys.los_x = los;
        sys.cone_x = cone_x;
        Ok(())
    }

    /// Every number of the system as bits: cone coefficients and right side, each link row
    /// (i, j, coefficients, right side), the open end.
    type RowBits = (usize, usize, [u64; 5]);

    fn bits(sys: &CagingSystem) -> (Vec<u64>, u64, Vec<RowBits>, RowBits) {
        let row = |p: &PairRow| {
            (p.i, p.j, [p.coef_i[0], p.coef_i[1], p.coef_j[0], p.coef_j[1], p.rhs].map(f64::to_bits))
        };
        let r = &sys.rows;
        (
            r.cone.iter().map(|v| v.to_bits()).collect(),
            r.cone_rhs.to_bits(),
            r.links.iter().map(row).collect(),
            row(&r.open_end),
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 64,
            rng_seed: proptest::test_runner::RngSeed::Fixed(8),
            ..ProptestConfig::default()
        })]

        /// The assembly in place (cone pairs and link rows written into buffers resized once,
        /// the links two at a time in lanes with the stabiliser in the lanes, its edges
        /// decided once) gives the reference's system to the bit: odd and even n, the full
        /// graph and the one without the end braces, the stabiliser off, on every link, on
        /// the chain only, each assembly into a workspace left by a different graph (the
        /// buffers grow and shrink), and the one-at-a-time path (`scalar_links`) too.
        #[test]
        fn the_in_place_assembly_gives_the_reference_bits(
            n in prop_oneof![3usize..=12, 13usize..=200],
            jitter in proptest::collection::vec((-1.0f64..1.0, -1.0f64..1.0, 7.0f64..13.0, -0.3f64..0.3), 200),
            heading in 0.6f64..1.6,
            rest_scale in 0.9f64..1.1,
            mode in 0usize..3,
            released in any::<bool>(),
            scalar_links in any::<bool>(),
        ) {
            let arc = formation_agents(&FormationSpec::new(FormationKind::Arc, n)).unwrap();
            let centre = Vec2::from(ARC_CENTRE_M);
            let frames: Vec<AgentFrame> = arc
                .agents
                .iter()
                .zip(&jitter)
                .enumerate()
                .map(|(i, (a, &(dx, dy, v, h)))| {
                    let p = Vec2::from(a.position_m);
                    let zig = if i % 2 == 0 { 0.35 } else { -0.35 } * arc.spacing_m / arc.radius_m;
                    AgentFrame::of(&AgentKin {
                        position: p + (p - centre) * zig + Vec2::new(dx, dy) * (0.1 * arc.spacing_m),
                        speed_mps: v,
                        heading_rad: heading + h,
                    })
                })
                .collect();
            let target = TargetView {
                position: Vec2::new(150.0, 150.0),
                velocity: Vec2::new(-5.0, 0.5),
                lateral_accel_mps2: 0.5,
                radius_m: 5.0,
            };
            let full = RigidGraph::chain_with_braces(n);
            let graph = if released && n >= 5 { full.without_end_braces() } else { full.clone() };
            let other = if released && n >= 5 { full.clone() } else { full.without_end_braces() };
            let rest: Vec<f64> = full
                .edges
                .iter()
                .map(|&(i, j)| rest_scale * (frames[j].position - frames[i].position).norm())
                .collect();
            let params = CagingParams {
                lambda: vec![1.0 / n as f64; n],
                w: -12.5,
                k_cone: 1.0,
                open_end: OpenEndGains { k1: 1.0, k2: 0.25, desired_rad: -0.2, desired_rate_radps: 0.0 },
                link_kp: 1.0,
                link_kd: 2.0,
            };
            let (stabilise, stabilise_chain) = [(false, false), (true, false), (false, true)][mode];
            let mut want = CagingSystem { frames: frames.clone(), ..CagingSystem::default() };
            reference(&mut want, &target, &graph, &rest, &params, stabilise, stabilise_chain).unwrap();
            let mut got = CagingSystem { frames, scalar_links, ..CagingSystem::default() };
            // First the other graph (the rest lengths of the full graph's chain serve both).
            got.assemble_from_frames(&target, &other, &rest, &params, stabilise, stabilise_chain).unwrap();
            got.assemble_from_frames(&target, &graph, &rest, &params, stabilise, stabilise_chain).unwrap();
            prop_assert_eq!(got.rows.links.len(), graph.edges.len());
            prop_assert_eq!(bits(&got), bits(&want), "n = {}", n);
            prop_assert_eq!(got.los_x, want.los_x);
        }
    }
}
