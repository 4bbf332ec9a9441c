//! The fusion step: every agent's state (and what is known of the target) in, every agent's
//! command out. The in-process engine and the fusion process call exactly this.

use crate::ekf::KnownTargetAccel;
use crate::estimator::{Estimator, EstimatorConfig, Observation};
use crate::guidance::rows::{AgentFrame, LinkStabiliser, OpenEndGains};
use crate::guidance::{
    AgentKin, CagingParams, CagingWorkspace, GripParams, GuidanceError, RigidGraph, TargetView,
    grip_end_agent_framed,
};
use lasso_core::Vec2;
use lasso_core::geometry::HEADING_MEMO_SLOTS;
use lasso_core::kinematics::weighted_sum;
use lasso_core::messages::{
    AgentState, Command, Estimate, FUSION_ID, Header, LidarScan, Phase, TargetTruth, command_flags,
};
use lasso_core::scenario::{BeforeFeedback, Scenario, SensingMode, SolverKind};
use thiserror::Error;

mod avoid;
mod recovery;
pub use avoid::{ACTIVE_SET_ROUNDS, AvoidConfig, AvoidWorkspace, views_at};
pub use recovery::RecoveryError;

/// The most agents for which the gripping phase may release the end braces (see
/// `FusionState::guide`). The limit was set while the released system was solved by the
/// SVD (0.5 ms at n = 32); the structured solver now takes it banded (`solve_banded`,
/// O(n)), but `guidance.solver = "svd"` still solves it densely, and lifting the limit
/// would change what formations above it do, so it stands.
pub const RELEASE_MAX_AGENTS: usize = 32;
/// Fusion's fixed configuration, derived from the scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct FusionConfig {
    /// Number of agents.
    pub n_agents: usize,
    /// Run id stamped on every command.
    pub run_id: u64,
    /// The caging law.
    pub caging: CagingParams,
    /// The grip law.
    pub grip: GripParams,
    /// How the caging system is solved.
    pub solver: SolverKind,
    /// First tick of the gripping phase: ⌈t_grip / dt⌉.
    pub grip_tick: u64,
    /// The gripping law waits for X within this range of the target, m (∞: the clock alone).
    pub grip_range_m: f64,
    /// The gripping law waits, in addition, for y_X − w at most this, m² (∞: no wait).
    pub grip_cone_gate_m2: f64,
    /// `Some(offset)`: the open end's desired bearing is θ_XB + offset (line-of-sight frame).
    pub open_end_los_offset_rad: Option<f64>,
    /// Keep the braces to the end agents in the caging system while gripping
    /// (`guidance.grip_end_braces`; see [`RigidGraph::without_end_braces`]).
    pub grip_end_braces: bool,
    /// Whether the chain links keep their stabiliser while gripping
    /// (`guidance.grip_chain_stabilise`).
    pub grip_chain_stabilise: bool,
    /// Whether the cone row of X holds y_X while X is inside the target's disc
    /// (`guidance.grip_cone_hold_inside`; see [`crate::guidance::CagingSystem::hold_cone`]).
    pub cone_hold_inside: bool,
    /// While gripping, the inner agents' demand above which the end braces are released
    /// (`guidance.grip_brace_release_mps2`; see `FusionState::guide`), m/s².
    pub brace_release_mps2: f64,
    /// Integration step, s.
    pub dt_s: f64,
    /// Perfect state or lidar.
    pub mode: SensingMode,
    /// Whether the estimate drives the guidance (lidar mode).
    pub feedback: bool,
    /// First tick the estimate drives the guidance: ⌈feedback_from_s / dt⌉.
    pub feedback_tick: u64,
    /// What drives the guidance before then.
    pub before_feedback: BeforeFeedback,
    /// Put the true a_B into the filter and the laws (the thesis's choice; off by default).
    pub known_target_accel: bool,
    /// The estimator's configuration.
    pub estimator: EstimatorConfig,
    /// The scenario's obstacles (SPEC §13): the guidance's truth in perfect-state mode.
    pub obstacles: Vec<lasso_core::obstacle::Obstacle>,
    /// The obstacle avoidance (SPEC §13); `None` without obstacles or with
    /// `guidance.avoid_obstacles = false`.
    pub avoid: Option<AvoidConfig>,
}

impl FusionConfig {
    /// The configuration of `scenario` (validated) for run `run_id`.
    pub fn from_scenario(s: &Scenario, run_id: u64) -> FusionConfig {
        let g = &s.guidance;
        FusionConfig {
            n_agents: s.n_agents(),
            run_id,
            caging: CagingParams {
                lambda: s.lambda_weights(),
                w: g.w,
                k_cone: g.k_cone,
                open_end: OpenEndGains {
                    k1: g.k1_open,
                    k2: g.k2_open,
                    desired_rad: g.open_end_deg.to_radians(),
                    desired_rate_radps: 0.0,
                },
                link_kp: g.link_kp,
                link_kd: g.link_kd,
            },
            grip: GripParams {
                k_grip: g.k_grip,
                damping: g.grip_damping,
                damping_below: g.grip_damping_below,
                damping_above_mps2: g.grip_damping_above_mps2,
                max_graze_accel_mps2: g.grip_max_graze_accel_mps2,
                link_exact: g.grip_link_exact,
                outer_side: g.grip_outer_side,
            },
            solver: g.solver,
            grip_tick: s.tick_at(g.t_grip_s),
            grip_range_m: g.grip_range_m,
            grip_cone_gate_m2: g.grip_cone_gate_m2,
            open_end_los_offset_rad: (g.open_end_frame == lasso_core::scenario::OpenEndFrame::LineOfSight)
                .then(|| g.open_end_deg.to_radians()),
            grip_end_braces: g.grip_end_braces,
            grip_chain_stabilise: g.grip_chain_stabilise,
            cone_hold_inside: g.grip_cone_hold_inside,
            brace_release_mps2: g.grip_brace_release_mps2,
            dt_s: s.scenario.dt_s,
            mode: s.sensing.mode,
            feedback: s.estimation.feedback,
            feedback_tick: s.tick_at(s.estimation.feedback_from_s),
            before_feedback: s.estimation.before_feedback,
            known_target_accel: s.estimation.known_target_accel,
            estimator: EstimatorConfig::from_scenario(s),
            obstacles: s.obstacles(),
            avoid: AvoidConfig::from_scenario(s),
        }
    }
}

/// A broken input contract (not a numerical difficulty, which is handled and flagged).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FusionError {
    /// Not one state per agent of the formation, in agent-id order.
    #[error("expected the states of agents {expected:?} in order, got {got:?}")]
    StatesOutOfOrder {
        /// The formation's ids.
        expected: Vec<u32>,
        /// The ids received.
        got: Vec<u32>,
    },
    /// A scan set that is not one scan per agent, in id order, of this tick.
    #[error("expected the scans of all {expected} agents of the formation for tick {tick}")]
    ScansOutOfOrder {
        /// n.
        expected: usize,
        /// The tick.
        tick: u64,
    },
}

/// Everything fusion consumes at one tick.
#[derive(Debug, Clone, Copy)]
pub struct FusionInput<'a> {
    /// k.
    pub tick: u64,
    /// Every agent's state at k, in id order.
    pub states: &'a [AgentState],
    /// The target's truth at k: the guidance input in perfect mode (and before feedback
    /// with `before_feedback = "truth"`); a_B when `known_target_accel`.
    pub truth: &'a TargetTruth,
    /// Lidar mode, scan ticks: every agent's scan at k, in id order; otherwise empty.
    pub scans: &'a [&'a LidarScan],
    /// Fusion's timestamp for the commands, ns.
    pub stamp_ns: u64,
}

/// What fusion produced for one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct FusionOutput {
    /// One command per agent, in agent-id order.
    pub commands: Vec<Command>,
    /// The phase of this tick.
    pub phase: Phase,
    /// Union of the commands' flags.
    pub flags: u32,
    /// The estimate after this tick (lidar mode).
    pub estimate: Option<Estimate>,
}

impl FusionOutput {
    /// No commands yet (caging, no flags, no estimate): what [`Fusion::step_into`] fills.
    pub fn empty() -> FusionOutput {
        FusionOutput { commands: Vec::new(), phase: Phase::Caging, flags: 0, estimate: None }
    }
}

/// The fusion process's state: the rigid graph, its rest lengths (from the first tick) and
/// the last command of every agent (held when the guidance cannot produce a new one).
#[derive(Debug, Clone, PartialEq)]
pub struct Fusion {
    cfg: FusionConfig,
    /// The ids of the agents in the formation, in chain order (all of 1..=n unless degrade
    /// mode dropped some).
    ids: Vec<u32>,
    /// λ of every agent of the scenario (the survivors' are renormalised from these).
    base_lambda: Vec<f64>,
    graph: RigidGraph,
    /// `graph` without the end braces (the gripping phase's release), made once.
    released: RigidGraph,
    rest_lengths: Option<Vec<f64>>,
    last: Vec<[f64; 2]>,
    estimator: Estimator,
    prev_states: Option<Vec<AgentState>>,
    /// The caging solve's buffers (scratch, reused every step).
    caging: CagingWorkspace,
    /// Scratch: the flags of the tick being planned (a step allocates nothing of its own).
    flags: Vec<u32>,
    /// The obstacle avoidance's buffers (scratch, reused every step).
    avoid: AvoidWorkspace,
    /// Whether the gripping law has started (latched; with `guidance.grip_range_m` the start
    /// depends on the geometry, not on the tick alone).
    grip_started: bool,
    /// The unit vectors (cos α, sin α) of this tick's agents' headings, each with its
    /// heading's bits ([`tangent_of`]), and those of the previous tick's: one `sin_cos` per
    /// agent and tick serves v_X, next tick's a_X and the guidance rows (SPEC §1, §4).
    tangents: Vec<(u64, Vec2)>,
    prev_tangents: Vec<(u64, Vec2)>,
}

/// The unit vector (cos α, sin α) of `heading_rad`: entry `i` of `cache` when it was made
/// from the same bits, else [`heading_tangent`] for a formation of `n` agents (the same
/// bits either way).
#[inline]
fn tangent_of(cache: &[(u64, Vec2)], n: usize, i: usize, heading_rad: f64) -> Vec2 {
    match cache.get(i) {
        Some(&(bits, t)) if bits == heading_rad.to_bits() => t,
        _ => heading_tangent(n, heading_rad),
    }
}

/// The unit vector (cos α, sin α) of a heading in a formation of `n` agents: libm's
/// `sin_cos` through the heading memo up to its slots (where the in-process engine's
/// integrator and referee find it), [`crate::sincos`]'s kernel above (every heading is new
/// at every tick there, and libm's call per agent was 10 % of a step at n = 1024): a pure
/// function of the heading's bits and of which side of the memo's slots n is.
#[inline]
fn heading_tangent(n: usize, heading_rad: f64) -> Vec2 {
    if n <= HEADING_MEMO_SLOTS {
        Vec2::from_heading(heading_rad)
    } else {
        crate::sincos::tangent(heading_rad)
    }
}

/// Above the memo's slots: every entry of `cache` (as long as `states`) whose bits are not
/// its state's heading made again, two headings at a time ([`crate::sincos::tangents_pair`],
/// the same bits as [`heading_tangent`] one at a time); a pair whose headings both kept
/// their bits is left as it is.
fn refresh_wide(cache: &mut [(u64, Vec2)], states: &[AgentState]) {
    debug_assert_eq!(cache.len(), states.len());
    let mut pairs = cache.chunks_exact_mut(2);
    let mut st = states.chunks_exact(2);
    for (e, s) in (&mut pairs).zip(&mut st) {
        let (a, b) = (s[0].heading_rad, s[1].heading_rad);
        if e[0].0 != a.to_bits() || e[1].0 != b.to_bits() {
            let [ta, tb] = crate::sincos::tangents_pair(a, b);
            e[0] = (a.to_bits(), ta);
            e[1] = (b.to_bits(), tb);
        }
    }
    if let ([e], [s]) = (pairs.into_remainder(), st.remainder())
        && e.0 != s.heading_rad.to_bits()
    {
        *e = (s.heading_rad.to_bits(), crate::sincos::tangent(s.heading_rad));
    }
}

/// Fills `cache` with the headings' unit vectors of `states` (id order; [`heading_tangent`]).
fn refresh_tangents(cache: &mut Vec<(u64, Vec2)>, states: &[AgentState]) {
    if states.len() > HEADING_MEMO_SLOTS {
        // Every entry's bits differ from its heading's (the complement): all made again.
        cache.clear();
        cache.extend(states.iter().map(|s| (!s.heading_rad.to_bits(), Vec2::ZERO)));
        refresh_wide(cache, states);
        return;
    }
    cache.clear();
    cache.extend(states.iter().map(|s| (s.heading_rad.to_bits(), Vec2::from_heading(s.heading_rad))));
}

impl Fusion {
    /// A fusion process that has seen nothing yet.
    pub fn new(cfg: FusionConfig) -> Fusion {
        let n = cfg.n_agents;
        Fusion {
            ids: (1..=n as u32).collect(),
            base_lambda: cfg.caging.lambda.clone(),
            graph: RigidGraph::chain_with_braces(n),
            released: RigidGraph::chain_with_braces(n).without_end_braces(),
            rest_lengths: None,
            last: vec![[0.0; 2]; n],
            estimator: Estimator::new(cfg.estimator),
            prev_states: None,
            caging: CagingWorkspace::default(),
            flags: Vec::with_capacity(n),
            avoid: AvoidWorkspace::default(),
            grip_started: false,
            tangents: Vec::with_capacity(n),
            prev_tangents: Vec::with_capacity(n),
            cfg,
        }
    }

    /// The ids of the agents in the formation, chain order.
    pub fn ids(&self) -> &[u32] {
        &self.ids
    }

    /// The configuration.
    pub fn config(&self) -> &FusionConfig {
        &self.cfg
    }

    /// The estimator (lidar mode's merge, fit, EKF, clustering and obstacle tracks).
    pub fn estimator(&self) -> &Estimator {
        &self.estimator
    }

    /// The rigid graph.
    pub fn graph(&self) -> &RigidGraph {
        &self.graph
    }

    /// The phase at `tick` by the clock alone: gripping from `t_grip` on (SPEC §6). With
    /// `guidance.grip_range_m` the gripping law waits, in addition, for X to come within
    /// that range of the target ([`Fusion::grip_gate`]).
    pub fn phase_at(&self, tick: u64) -> Phase {
        if tick >= self.cfg.grip_tick { Phase::Gripping } else { Phase::Caging }
    }

    /// The phase at `tick`, extension of SPEC §6 (issue 14, `guidance.grip_range_m` and
    /// `guidance.grip_cone_gate_m2`): the clock's phase held at caging until X is within the
    /// grip range of the target and the cage has formed (y_X − w at most the gate, SPEC §3–§5:
    /// X on its cone, so that the target will be inside the open end) as the guidance sees it (`view`; without one the range cannot be evaluated, and a phase that
    /// has not started stays caging); the first gripping tick latches the phase. Without the
    /// key (range ∞) the clock decides alone, as the thesis does.
    fn grip_gate(&mut self, tick: u64, agents: &[AgentKin], view: Option<&TargetView>) -> Phase {
        if self.grip_started {
            return Phase::Gripping;
        }
        if self.phase_at(tick) == Phase::Caging {
            return Phase::Caging;
        }
        let (range, gate) = (self.cfg.grip_range_m, self.cfg.grip_cone_gate_m2);
        let within = match view {
            None => range == f64::INFINITY && gate == f64::INFINITY,
            Some(view) => {
                let lambda = &self.cfg.caging.lambda;
                let x = weighted_sum(lambda, agents.iter().map(|a| a.position));
                (view.position - x).norm() <= range
                    && (gate == f64::INFINITY || {
                        // y_X of SPEC §3–§4 (X against the target's disc); undefined: not formed.
                        let v_x = weighted_sum(lambda, agents.iter().map(|a| a.velocity()));
                        let rel = lasso_core::kinematics::RelativeState::between(
                            x,
                            v_x,
                            view.position,
                            view.velocity,
                        );
                        lasso_core::cone::Cone::evaluate(&rel, view.radius_m)
                            .is_ok_and(|c| c.y_m2 - self.cfg.caging.w <= gate)
                    })
            }
        };
        if within {
            self.grip_started = true;
            Phase::Gripping
        } else {
            Phase::Caging
        }
    }

    /// Extension of SPEC §5.3 (issue 14, `guidance.open_end_frame = "line_of_sight"`): the
    /// open end's desired bearing follows the line of sight from X to the target,
    /// θ_1n,d = θ_XB + offset, and its rate θ̇_1n,d = V_θ,XB / r_XB (SPEC §2) enters the row's
    /// K₁ θ̇_d term, which SPEC §5.3 carries for exactly this. In the world frame (the
    /// default) the gains stay as configured.
    fn aim_open_end(&mut self, agents: &[AgentKin], view: &TargetView) {
        let Some(offset) = self.cfg.open_end_los_offset_rad else { return };
        let lambda = &self.cfg.caging.lambda;
        let x = weighted_sum(lambda, agents.iter().map(|a| a.position));
        let v_x = weighted_sum(lambda, agents.iter().map(|a| a.velocity()));
        let rel = lasso_core::kinematics::RelativeState::between(x, v_x, view.position, view.velocity);
        if rel.is_finite() && rel.r_m > 0.0 {
            let gains = &mut self.cfg.caging.open_end;
            gains.desired_rad = rel.theta_rad + offset;
            gains.desired_rate_radps = rel.v_theta_mps / rel.r_m;
        }
    }

    /// One fusion step: estimation (lidar mode), then guidance from the truth or the
    /// estimate as the scenario says (SPEC §9), then every agent's command.
    pub fn step(&mut self, input: &FusionInput<'_>) -> Result<FusionOutput, FusionError> {
        let mut out = FusionOutput::empty();
        self.step_into(input, &mut out)?;
        Ok(out)
    }

    /// [`Fusion::step`] into `out`, whose command vector is reused (the in-process engine
    /// calls this every tick, so a step allocates nothing once the vectors have grown). On
    /// error `out` is left as it was.
    pub fn step_into(&mut self, input: &FusionInput<'_>, out: &mut FusionOutput) -> Result<(), FusionError> {
        let (tick, states) = (input.tick, input.states);
        check_states(&self.ids, states)?;
        if self.cfg.mode == SensingMode::Perfect {
            // The tangents made in the commands' own pass over the states.
            self.commands(tick, states, Some(&view_from_truth(input.truth)), input.stamp_ns, out, true);
            return Ok(());
        }
        refresh_tangents(&mut self.tangents, states);
        let n = self.ids.len();
        if !input.scans.is_empty()
            && (input.scans.len() != n
                || input
                    .scans
                    .iter()
                    .zip(&self.ids)
                    .any(|(sc, &id)| sc.header.sender_id != id || sc.header.tick != tick))
        {
            return Err(FusionError::ScansOutOfOrder { expected: n, tick });
        }
        let lambda = &self.cfg.caging.lambda;
        let x = weighted_sum(lambda, states.iter().map(|s| s.position()));
        let v_x = weighted_sum(lambda, states.iter().zip(&self.tangents).map(|(s, &(_, t))| t * s.speed_mps));
        let known = self.cfg.known_target_accel.then_some(KnownTargetAccel {
            accel_mps2: input.truth.lateral_accel_mps2,
            heading_rad: input.truth.heading_rad,
        });
        // Propagate over the step just taken with the acceleration X actually had: each
        // agent's applied controls (reported in its new state) at its previous state.
        if let Some(prev) = &self.prev_states {
            // v_X and a_X at the previous state, one sin_cos per agent for both (SPEC §1, §4).
            let (mut v_x_prev, mut a_x) = (Vec2::ZERO, Vec2::ZERO);
            for (i, ((w, p), s)) in lambda.iter().zip(prev).zip(states).enumerate() {
                let t = tangent_of(&self.prev_tangents, states.len(), i, p.heading_rad);
                let n = Vec2::new(-t.y, t.x);
                v_x_prev += t * p.speed_mps * *w;
                a_x += (t * s.applied_u_v_mps2 + n * (p.speed_mps * s.applied_u_alpha_radps)) * *w;
            }
            self.estimator.predict(self.cfg.dt_s, a_x, v_x_prev, known);
        }
        match self.prev_states.as_mut() {
            Some(prev) => {
                prev.clear();
                prev.extend_from_slice(states);
            }
            None => self.prev_states = Some(states.to_vec()),
        }
        let fix =
            if input.scans.is_empty() { None } else { Some(self.estimator.observe(input.scans, x, v_x)) };
        // SPEC §9: the guidance gets a_B only when it is known — or, extension, estimated.
        let a_b = if self.cfg.known_target_accel {
            input.truth.lateral_accel_mps2
        } else {
            self.estimator.target_accel().unwrap_or(0.0)
        };
        let estimate_view = self.estimator.view(x, v_x, a_b);
        let driving = self.cfg.feedback && tick >= self.cfg.feedback_tick;
        let view = match (driving, self.cfg.before_feedback) {
            (true, _) => estimate_view,
            (false, BeforeFeedback::Truth) => Some(view_from_truth(input.truth)),
            (false, BeforeFeedback::Hold) => None,
        };
        self.commands(tick, states, view.as_ref(), input.stamp_ns, out, false);
        // This tick's states are the next tick's previous ones.
        std::mem::swap(&mut self.tangents, &mut self.prev_tangents);
        let ekf = self.estimator.ekf();
        let (fix_valid, fix) = match fix {
            Some(Observation::Fix(z)) => (1, [z.r_m, z.theta_rad]),
            _ => (0, [0.0; 2]),
        };
        out.estimate = Some(Estimate {
            header: Header::new(FUSION_ID, self.cfg.run_id, tick, input.stamp_ns),
            valid: u32::from(ekf.is_some()),
            fix_valid,
            driving: u32::from(driving && ekf.is_some()),
            reserved: 0,
            fix,
            mean: ekf.map_or([0.0; 4], |e| e.mean()),
            covariance: ekf.map_or([[0.0; 4]; 4], |e| e.covariance()),
            fixes: self.estimator.fixes,
            missed_fixes: self.estimator.missed_fixes,
        });
        Ok(())
    }

    /// The guidance alone: commands for `tick` from the agents' states (id order) and the
    /// target as the guidance sees it (`None`: no estimate, every agent holds its course).
    pub fn step_with_view(
        &mut self,
        tick: u64,
        states: &[AgentState],
        target: Option<&TargetView>,
        stamp_ns: u64,
    ) -> Result<FusionOutput, FusionError> {
        let mut out = FusionOutput::empty();
        self.step_with_view_into(tick, states, target, stamp_ns, &mut out)?;
        Ok(out)
    }

    /// [`Fusion::step_with_view`] into `out`, whose command vector is reused (no allocation
    /// once it has grown; what the guidance benches measure).
    pub fn step_with_view_into(
        &mut self,
        tick: u64,
        states: &[AgentState],
        target: Option<&TargetView>,
        stamp_ns: u64,
        out: &mut FusionOutput,
    ) -> Result<(), FusionError> {
        check_states(&self.ids, states)?;
        self.commands(tick, states, target, stamp_ns, out, true);
        Ok(())
    }

    /// [`Fusion::step_with_view`] on states already checked, into `out` (its estimate is
    /// reset to `None`). `refresh`: this tick's tangents are made here ([`refresh_tangents`]'s
    /// values, one `sin_cos` per agent); otherwise the caller has made them.
    ///
    /// The agents as the guidance sees them, their frames, the tangents (with `refresh`) and
    /// the commands' input stamp (the latest of the states') are each one tight pass over
    /// slices (`extend` of an iterator of known length, no `push`): one fused loop of
    /// pushes into vectors behind `self` reloaded their lengths and capacities at every
    /// agent and cost more than the passes (eighth round, README). The same values, each
    /// from the same operations. With `refresh` an agent's tangent is [`heading_tangent`] of its heading
    /// (the same bits whichever way): kept from the last step when its heading has the
    /// same bits, else through the heading memo ([`lasso_core::geometry::heading_sin_cos`])
    /// up to the memo's 16 slots, where the in-process engine's integrator and referee then
    /// find it, and from [`crate::sincos`]'s two-lane kernel above, two agents at a time in
    /// a pass before this one ([`refresh_wide`]; n headings through 16 slots: the memo
    /// would only evict its own entries).
    fn commands(
        &mut self,
        tick: u64,
        states: &[AgentState],
        target: Option<&TargetView>,
        stamp_ns: u64,
        out: &mut FusionOutput,
        refresh: bool,
    ) {
        let n = self.ids.len();
        let mut agents = std::mem::take(&mut self.caging.agents);
        agents.clear();
        agents.reserve(states.len());
        // The guidance rows' frames, from the headings' unit vectors of this tick.
        let frames = &mut self.caging.system.frames;
        frames.clear();
        frames.reserve(states.len());
        // Above the memo's slots the memo only evicts itself (n headings through 16 slots),
        // and its lookup and store are a cost per agent: the two-lane kernel instead
        // (`heading_tangent`), in a pass of its own before the states' pass.
        let memo = states.len() <= HEADING_MEMO_SLOTS;
        if refresh {
            // Every entry a true pair (heading 0's, until overwritten below; libm's and the
            // kernel's (cos 0, sin 0) are the same bits, (1, 0)).
            self.tangents.resize(states.len(), (0.0f64.to_bits(), Vec2::from_angle(0.0)));
            if !memo {
                refresh_wide(&mut self.tangents, states);
            }
        }
        // Up to the memo's slots, this tick's entries (above them `refresh_wide` has made
        // every entry already). The entry of the last step made from the same bits is kept
        // (the same value): an agent whose heading did not change (a state seen again, a
        // benchmark's fixed state) costs no sin_cos at any n.
        if refresh && memo {
            for (entry, s) in self.tangents.iter_mut().zip(states) {
                let bits = s.heading_rad.to_bits();
                if entry.0 != bits {
                    *entry = (bits, Vec2::from_heading(s.heading_rad));
                }
            }
        }
        // The agents, then their frames, each in one `extend` of an iterator of known length
        // (no `push` per agent, which reloaded each vector's length and capacity through
        // `self` at every agent): the same values from the same operations.
        agents.extend(states.iter().map(|s| AgentKin {
            position: s.position(),
            speed_mps: s.speed_mps,
            heading_rad: s.heading_rad,
        }));
        if refresh {
            frames.extend(
                agents.iter().zip(&self.tangents).map(|(a, entry)| AgentFrame::with_tangent(a, entry.1)),
            );
        } else {
            let tangents = &self.tangents;
            frames.extend(agents.iter().enumerate().map(|(i, a)| {
                AgentFrame::with_tangent(a, tangent_of(tangents, states.len(), i, a.heading_rad))
            }));
        }
        let input_stamp_ns = states.iter().fold(0, |m: u64, s| m.max(s.header.stamp_ns));
        if self.rest_lengths.is_none() {
            self.rest_lengths = Some(
                self.graph
                    .edges
                    .iter()
                    .map(|&(i, j)| (agents[j].position - agents[i].position).norm())
                    .collect(),
            );
        }
        let phase = self.grip_gate(tick, &agents, target);
        let mut flags = std::mem::take(&mut self.flags);
        flags.clear();
        flags.resize(n, 0);
        self.update_obstacle_views(tick);
        match target {
            None => {
                // SPEC §9: before the filter is initialised there is no estimate; hold course.
                self.last.iter_mut().for_each(|u| *u = [0.0; 2]);
                flags.iter_mut().for_each(|f| *f |= command_flags::NO_ESTIMATE);
            }
            Some(view) => {
                self.aim_open_end(&agents, view);
                self.guide(&agents, view, phase, &mut flags)
            }
        }
        // One header for all, the agents' fields from zipped slices (indexed through `self`,
        // every field was loaded again at every command: `perf annotate` at n = 1024).
        let header = Header::new(FUSION_ID, self.cfg.run_id, tick, stamp_ns);
        let phase_u32 = phase as u32;
        out.commands.clear();
        out.commands.extend(self.ids.iter().zip(&flags).zip(&self.last).map(
            |((&agent_id, &flags), last)| Command {
                header,
                agent_id,
                phase: phase_u32,
                flags,
                reserved: 0,
                input_stamp_ns,
                u_alpha_radps: last[0],
                u_v_mps2: last[1],
            },
        ));
        out.phase = phase;
        out.flags = flags.iter().fold(0, |a, f| a | f);
        out.estimate = None;
        (self.caging.agents, self.flags) = (agents, flags);
    }

    /// Updates `self.last` with the new commands where the guidance can produce them, and
    /// flags the agents that hold their last command instead (SPEC §11).
    ///
    /// While gripping, the caging system of SPEC §5 still holds the braces (1, 3) and
    /// (n − 2, n), although the end agents follow their grip law (SPEC §6), which keeps only
    /// the chain link to their neighbour. When an end agent swings collinear with its two
    /// neighbours, that triangle's three link rows turn linearly dependent with generically
    /// inconsistent right sides, and the minimum-norm controls of the inner agents grow
    /// like 1/sin of the triangle's angle (σ_min/σ_max of the row-normalised A from 5e-3 to
    /// 2e-4 within 0.2 s in n6 after a kill of agent 2). Extension of SPEC §5/§6 (issue 11
    /// item 3), in the spirit of SPEC §5's "the braces to the end agents must give way":
    /// the SPEC system is solved first and kept, to the bit, unless it fails — rank-deficient,
    /// or asking an inner agent (the agents that keep their caging controls) for more than
    /// `brace_release_mps2` of acceleration. Only then are the two end braces released for
    /// that tick and the system solved without them; if that fails too, the SPEC outcome
    /// stands. With `grip_end_braces = false` they are released at every gripping tick.
    ///
    /// The released graph (2n − 5 links) is banded as well: the structured solver takes it
    /// with `solve_banded` (O(n)); the SVD solver's dense solve is O(n³), 3.9 ms at n = 64,
    /// seconds at n = 300. The release is tried only up to [`RELEASE_MAX_AGENTS`]; above,
    /// the SPEC outcome stands.
    ///
    /// Obstacles (SPEC §13, `step/avoid.rs`): at a tick where an avoidance row threatens,
    /// the solution above is checked against the rows; those it violates enter the
    /// prioritised solve (`guidance/prioritised.rs`) and its solution replaces it. While
    /// gripping at such a tick the release is not tried: where the SPEC system fails, the
    /// prioritised solve (braces last, dependent ones given up) runs in its place, so that
    /// no tick with an obstacle goes through the SVD (which allocates). A tick where no
    /// row threatens is solved exactly as without obstacles.
    fn guide(&mut self, agents: &[AgentKin], view: &TargetView, phase: Phase, flags: &mut [u32]) {
        let n = agents.len();
        let rest = self.rest_lengths.as_deref().unwrap_or(&[]);
        let gripping = phase == Phase::Gripping;
        let cfg = &self.cfg;
        let ws = &mut self.caging;
        let solve = |ws: &mut CagingWorkspace, graph: &RigidGraph| {
            ws.system
                .assemble_from_frames(
                    view,
                    graph,
                    rest,
                    &cfg.caging,
                    !gripping,
                    gripping && cfg.grip_chain_stabilise,
                )
                .and_then(|()| {
                    // `guidance.grip_cone_hold_inside`: X inside the target's disc, the cone
                    // row holds y_X (CagingSystem::hold_cone).
                    if cfg.cone_hold_inside && ws.system.los_x.r_m < view.radius_m {
                        ws.system.hold_cone(view);
                    }
                    ws.system.solve_into(cfg.solver, &mut ws.structured, &mut ws.u)
                })
        };
        // SPEC §13: the avoidance rows that threaten at this tick (step/avoid.rs).
        let threats = cfg.avoid.as_ref().is_some_and(|acfg| {
            let x = weighted_sum(&cfg.caging.lambda, agents.iter().map(|a| a.position));
            Self::avoid_threats(&mut self.avoid, acfg, agents, x, &cfg.caging.lambda, view)
        });
        let mut release_by_avoidance = false;
        let caging = if !gripping {
            solve(ws, &self.graph)
        } else if !cfg.grip_end_braces {
            solve(ws, &self.released)
        } else {
            let spec = solve(ws, &self.graph);
            let well_posed = spec.is_ok() && inner_demand_mps2(agents, &ws.u) <= cfg.brace_release_mps2;
            if threats && !well_posed {
                // Where an obstacle threatens, the prioritised solve (its braces last, the
                // dependent ones given up) stands in for the released system's SVD.
                release_by_avoidance = true;
                spec
            } else if n > RELEASE_MAX_AGENTS || well_posed {
                spec
            } else {
                match solve(ws, &self.released) {
                    Ok(()) => Ok(()),
                    // Released, it fails too: the SPEC outcome stands (solved again, so that
                    // the workspace holds it; this costs a solve only where both fail).
                    Err(_) => solve(ws, &self.graph),
                }
            }
        };
        // SPEC §13: the avoidance rows that threaten and that this solution violates enter a
        // prioritised solve (step/avoid.rs); otherwise the solution above stands, to the bit.
        let avoided = threats
            && !matches!(caging, Err(GuidanceError::Cone(_)))
            && Self::avoid_caging(&mut self.avoid, n, ws, caging.is_ok(), release_by_avoidance, flags);
        if let (Err(e), false) = (&caging, avoided) {
            let flag = match e {
                GuidanceError::Cone(_) => command_flags::CONE_UNDEFINED,
                _ => command_flags::CAGING_SINGULAR,
            };
            flags.iter_mut().for_each(|f| *f |= flag);
            return;
        }
        let u = &ws.u;
        let held = [self.last[0], self.last[n - 1]];
        for (i, last) in self.last.iter_mut().enumerate() {
            *last = [u[2 * i], u[2 * i + 1]];
        }
        if phase == Phase::Gripping {
            for (end, (k, m)) in [(0, 1), (n - 1, n - 2)].into_iter().enumerate() {
                // The neighbour's caging controls (SPEC §6), never a grip result.
                let u_m = [u[2 * m], u[2 * m + 1]];
                // The caging assembly's frames of these agents: no sine or cosine in the link row.
                let frames = Some(&ws.system.frames[..]);
                // `guidance.grip_chain_stabilise`: the chain link (k, m), edge min(k, m) of
                // the chain, keeps its stabiliser (SPEC §5) while gripping.
                let stab = (self.cfg.grip_chain_stabilise).then(|| rest.get(k.min(m))).flatten().map(
                    |&rest_length_m| LinkStabiliser {
                        kp: self.cfg.caging.link_kp,
                        kd: self.cfg.caging.link_kd,
                        rest_length_m,
                    },
                );
                let grip = grip_end_agent_framed(agents, frames, view, k, m, u_m, &self.cfg.grip, stab).ok();
                let avoided = self.cfg.avoid.as_ref().and_then(|acfg| {
                    Self::avoid_grip(
                        &mut self.avoid,
                        acfg,
                        &self.cfg.grip,
                        agents,
                        frames,
                        view,
                        k,
                        m,
                        u_m,
                        grip,
                        stab,
                    )
                });
                match (avoided, grip) {
                    (Some(uk), _) => {
                        self.last[k] = uk;
                        flags[k] |= command_flags::AVOIDING;
                    }
                    (None, Some(uk)) => self.last[k] = uk,
                    (None, None) => {
                        self.last[k] = held[end];
                        flags[k] |= command_flags::GRIP_SINGULAR;
                    }
                }
            }
        }
    }
}

/// The largest acceleration √((V u_α)² + u_V²) the caging solution `u` asks of an inner
/// agent 2 … n − 1 (the agents that keep their caging controls while gripping, SPEC §6), m/s².
fn inner_demand_mps2(agents: &[AgentKin], u: &[f64]) -> f64 {
    let n = agents.len();
    // The largest square, then one square root (no hypot per agent: the controls are
    // finite, checked by the solve, and far from overflow).
    let square = |i: usize| {
        let (a, b) = (agents[i].speed_mps * u[2 * i], u[2 * i + 1]);
        a * a + b * b
    };
    (1..n.saturating_sub(1)).map(square).fold(0.0, f64::max).sqrt()
}

fn check_states(ids: &[u32], states: &[AgentState]) -> Result<(), FusionError> {
    if states.len() != ids.len() || states.iter().zip(ids).any(|(s, &id)| s.agent_id() != id) {
        return Err(FusionError::StatesOutOfOrder {
            expected: ids.to_vec(),
            got: states.iter().map(|s| s.agent_id()).collect(),
        });
    }
    Ok(())
}

/// The target as the guidance sees it in perfect-state mode: the truth, with its a_B.
pub fn view_from_truth(truth: &TargetTruth) -> TargetView {
    TargetView {
        position: truth.position(),
        velocity: truth.velocity(),
        lateral_accel_mps2: truth.lateral_accel_mps2,
        radius_m: truth.radius_m,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lasso_core::formation::{FormationKind, FormationSpec, formation_scenario};
    use rand::rngs::Xoshiro256PlusPlus;
    use rand::{RngExt, SeedableRng};

    impl Fusion {
        /// The guidance step as it was before `commands` made the tangents in its own pass:
        /// [`refresh_tangents`] (every heading through the memo), then the commands from
        /// them. The reference of the test below.
        fn step_with_view_reference(
            &mut self,
            tick: u64,
            states: &[AgentState],
            target: Option<&TargetView>,
            out: &mut FusionOutput,
        ) {
            check_states(&self.ids, states).unwrap();
            refresh_tangents(&mut self.tangents, states);
            self.commands(tick, states, target, 0, out, false);
        }
    }

    fn command_bits(out: &FusionOutput) -> Vec<(u32, u32, u32, u64, u64, u64)> {
        out.commands
            .iter()
            .map(|c| {
                (
                    c.agent_id,
                    c.phase,
                    c.flags,
                    c.input_stamp_ns,
                    c.u_alpha_radps.to_bits(),
                    c.u_v_mps2.to_bits(),
                )
            })
            .collect()
    }

    fn tangent_bits(t: &[(u64, Vec2)]) -> Vec<(u64, u64, u64)> {
        t.iter().map(|&(b, v)| (b, v.x.to_bits(), v.y.to_bits())).collect()
    }

    /// Which sine and cosine the tangents take (`heading_tangent`): libm's through the memo
    /// up to the memo's 16 slots, [`crate::sincos`]'s kernel above, the pair pass's bits
    /// those of one heading at a time (odd and even n); above the slots some tangent differs
    /// from libm's at n = 130 (so the kernel, not libm, was taken).
    #[test]
    fn the_tangents_are_libm_s_up_to_the_memo_s_slots_and_the_kernel_s_above() {
        for n in [5usize, 16, 17, 18, 33, 130] {
            let states: Vec<AgentState> = (0..n)
                .map(|i| AgentState { heading_rad: 0.37 * i as f64 - 2.0, ..AgentState::default() })
                .collect();
            let mut cache = Vec::new();
            refresh_tangents(&mut cache, &states);
            assert_eq!(cache.len(), n);
            let mut differs = false;
            for (s, &(b, t)) in states.iter().zip(&cache) {
                assert_eq!(b, s.heading_rad.to_bits());
                let libm = Vec2::from_angle(s.heading_rad);
                let want = if n <= HEADING_MEMO_SLOTS { libm } else { crate::sincos::tangent(s.heading_rad) };
                assert_eq!((t.x.to_bits(), t.y.to_bits()), (want.x.to_bits(), want.y.to_bits()), "n = {n}");
                differs |= (t.x.to_bits(), t.y.to_bits()) != (libm.x.to_bits(), libm.y.to_bits());
            }
            if n <= HEADING_MEMO_SLOTS {
                assert!(!differs, "n = {n}");
            }
            if n == 130 {
                // 130 headings over 48 rad: libm and the kernel part in some last bit.
                assert!(differs, "n = {n}");
            }
        }
    }

    /// The commands' single pass (tangents kept where a heading's bits did not change, the
    /// memo up to its 16 slots, the two-lane kernel above) gives the bits of the old path: every command,
    /// every flag and every tangent, at n below, at and above the memo's slots, through
    /// caging and gripping ticks, with headings that change, that stay, and states seen
    /// again after others.
    #[test]
    fn the_commands_single_pass_gives_the_old_path_s_bits() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(12);
        for n in [3usize, 4, 5, 15, 16, 17, 33, 130] {
            let (s, _) = formation_scenario(&FormationSpec::new(FormationKind::Arc, n)).unwrap();
            let cfg = FusionConfig::from_scenario(&s, 7);
            let grip_tick = cfg.grip_tick;
            let (mut new, mut old) = (Fusion::new(cfg.clone()), Fusion::new(cfg));
            let (mut out_new, mut out_old) = (FusionOutput::empty(), FusionOutput::empty());
            let view = TargetView {
                position: Vec2::new(150.0, 150.0),
                velocity: Vec2::new(-5.0, 0.0),
                lateral_accel_mps2: 0.5,
                radius_m: 5.0,
            };
            let mut states: Vec<AgentState> = s
                .agents
                .iter()
                .enumerate()
                .map(|(i, a)| AgentState {
                    header: Header::new((i + 1) as u32, 0, 0, 0),
                    position_m: a.position_m,
                    speed_mps: a.speed_mps,
                    heading_rad: a.heading_deg.to_radians(),
                    ..AgentState::default()
                })
                .collect();
            let first = states.clone();
            let mut compared = 0;
            for (step, tick) in
                [0, 1, 2, 3, grip_tick, grip_tick + 1, grip_tick + 2, grip_tick + 3].into_iter().enumerate()
            {
                // Step 3: the first states again (every heading back to bits seen steps
                // earlier); otherwise half the headings change by up to 0.3 rad, a quarter by
                // one ulp, the rest stay.
                if step == 3 {
                    states.clone_from(&first);
                } else if step > 0 {
                    for st in &mut states {
                        match rng.random_range(0..4) {
                            0 | 1 => st.heading_rad += rng.random_range(-0.3..0.3),
                            // One ulp: the same sine and cosine, mostly, but other bits.
                            2 => st.heading_rad = f64::from_bits(st.heading_rad.to_bits() + 1),
                            _ => {}
                        }
                        st.header.stamp_ns = rng.random_range(0..1_000_000);
                    }
                }
                for st in &mut states {
                    st.header.tick = tick;
                }
                new.step_with_view_into(tick, &states, Some(&view), 0, &mut out_new).unwrap();
                old.step_with_view_reference(tick, &states, Some(&view), &mut out_old);
                assert_eq!(command_bits(&out_new), command_bits(&out_old), "n = {n}, tick {tick}");
                assert_eq!(
                    (out_new.phase, out_new.flags),
                    (out_old.phase, out_old.flags),
                    "n = {n}, tick {tick}"
                );
                assert_eq!(tangent_bits(&new.tangents), tangent_bits(&old.tangents), "n = {n}, tick {tick}");
                compared += 1;
            }
            assert_eq!(compared, 8);
        }
    }
}
