//! The gripping law of an end agent (SPEC §6), one function for agent 1 and agent n.
//!
//! The end agent k with its chain neighbour m solves a 2 × 2 system for its own
//! (u_α,k, u_V,k): graze the target (the cone of agent k with w = 0, ẏ_k = −k_g y_k), and
//! keep r_km (the rigid-link row with the neighbour's caging controls moved to the right
//! side). This is what the thesis's eqs. 2.3.3–2.3.14 solve in closed form; the direct solve
//! detects the singular case (heading straight at the centre) instead of dividing by zero.
//!
//! **The outer side** (`guidance.grip_outer_side`, issue 14; default off, SPEC §6 as
//! printed). The cone row does not pick a side: y_k = r² V_θ² / (V_r² + V_θ²) − R² depends
//! on V_θ², so ẏ_k = −k_g y_k steers the end agent to whichever tangent of the target is
//! nearer its present velocity. In `scenarios/obstacle-field.toml` the avoidance rows
//! turn both end agents inward across their lines of sight to the target (V_θ changes
//! sign), the cone row then holds each on its inner tangent, agent 1 aims to pass the
//! target on agent n's side and agent n on agent 1's, and their paths cross (agents 1 and 4
//! meet at 13.53 s with lidar in closed loop). With the key on, the graze row drives the
//! signed miss distance instead. With q = p_k − p_B, w = v_k − v_B (so r V_θ = q × w, the
//! line of sight of SPEC §2 being −q, −w) the miss distance of the straight relative path
//! is
//!
//! d_k = q × w / |w| = r V_θ / |v_rel|,  y_k = d_k² − R²,
//!
//! positive when the agent goes round the target counter-clockwise. Its rate, with q̇ = w
//! and w × w = 0, is
//!
//! ḋ_k = q × ẇ / |w| − (q × w)(w · ẇ) / |w|³ = g · ẇ,  g = q^⊥ / |w| − d_k w / |w|²,
//!
//! q^⊥ = (−q_y, q_x), and ẇ = a_k − a_B n_B with a_k = u_V t + V u_α n (t = (cos α, sin α),
//! n = (−sin α, cos α); n_B the target's left normal, a_B its lateral acceleration, as in
//! SPEC §6's target term). The row ḋ_k = −k_g (d_k − s_k R) is
//!
//! (V g·n) u_α + (g·t) u_V = −k_g (d_k − s_k R) + a_B g·n_B,
//!
//! with s_k = ±1 the side ([`outer_side`]): the chain's winding W about the target,
//! Σ ∠(p_i − c, p_{i+1} − c); agent n goes on round with sign W and agent 1 back against
//! it, so the two pass the target on opposite sides, each on its own (outer) one, and close
//! the ring behind it. The side is the formation's geometry, not the agent's velocity, so
//! a swing across the line of sight does not change it. Near the goal the two rows agree
//! to first order: ẏ = 2 d ḋ, and the cone row is ḋ = −k_g (d − R)(d + R) / (2d), which for
//! d → s R is −k_g (d − s R)(1 + O(d − s R)); but on the wrong side (sign d = −s) the cone
//! row holds the inner tangent d = −s R, which the signed row drives through d = 0 to s R.
//! The signed row is regular where the cone row is singular: at d = 0 (heading straight at
//! the centre, V_θ = 0) g = q^⊥ / |w| ≠ 0, so no singular test; only |w| = 0 (the agent at
//! the target's velocity, d undefined) is reported, as [`GuidanceError::GripSingular`].
//! The damped solve and its graze cap ([`solve_grip_2x2`], [`saturate_graze`]) take the
//! row as they take the cone row (the cap in acceleration space is the row's own norm).
//!
//! Measured (lidar in closed loop as `tests/obstacles.rs` `in_lidar_closed_loop` builds
//! it, `obstacle-field.toml`, range-noise seeds 1–10): end-agent contact with no obstacle
//! collision in 8 of 10 seeds with 0 clutter returns and 7 of 10 with 50, against 3 and 3
//! with the cone row; perfect state, t_grip 5.8–8.0 s in 0.2 s steps: 12 of 12 in contact
//! (11 by an end agent) against 6 of 12 (the other 6 end agents 1 and n meeting). It costs
//! margin and time there (smallest clearance 0.78 m of the 1 m margin in perfect state,
//! contact at 16.6–28 s instead of 15.3–15.5 s). Tried and not kept: the cone row kept
//! where s_k d_k ≥ R, the signed row only inside the outer tangent (continuous: at
//! s_k d_k = R both rows ask ḋ = 0 and the cone row is the signed one times 2 d_k, which
//! neither the bare nor the damped solve sees): 4 and 8 of 10 seeds, 11 of 12 in the sweep.
//! A switch at sign d_k = s_k would not be continuous: there the cone row is singular.

use super::rows::{
    AgentFrame, LinkStabiliser, cone_coef, cone_coef_frame, cone_target_term, cone_target_term_frame,
    link_row_frames,
};
use super::{AgentKin, GuidanceError, TargetView};
use lasso_core::Vec2;
use lasso_core::cone::{Cone, ConeError};
use lasso_core::kinematics::{LineOfSight, RelativeState};

/// The grip law's gain and the extension that takes over where the bare law fails.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripParams {
    /// k_g, 1/s.
    pub k_grip: f64,
    /// λ₀, the largest damping of the damped solve (0: the bare 2 × 2, exactly as SPEC §6
    /// prints it, everywhere).
    pub damping: f64,
    /// s₀: the row-angle sine below which the system is damped whatever it asks, in (0, 1].
    pub damping_below: f64,
    /// a₀: the bare solution's acceleration above which the system is damped, m/s².
    pub damping_above_mps2: f64,
    /// Largest acceleration the graze row alone may ask for once the bare law has failed,
    /// m/s² (∞: unsaturated).
    pub max_graze_accel_mps2: f64,
    /// Whether the damped solve keeps the link row exact and damps the graze row alone
    /// (`guidance.grip_link_exact`; false: both rows damped, [`solve_grip_2x2`]).
    pub link_exact: bool,
    /// Whether the graze row is the signed outer-side row of the module documentation
    /// (`guidance.grip_outer_side`; false: the cone row of SPEC §6, ẏ_k = −k_g y_k).
    pub outer_side: bool,
}

impl GripParams {
    /// The undamped law of SPEC §6.
    pub fn exact(k_grip: f64) -> GripParams {
        GripParams {
            k_grip,
            damping: 0.0,
            damping_below: 1.0,
            damping_above_mps2: f64::INFINITY,
            max_graze_accel_mps2: f64::INFINITY,
            link_exact: false,
            outer_side: false,
        }
    }
}

/// |det| of the 2 × 2 system below this fraction of the product of its row norms is singular.
pub const GRIP_SINGULAR_RATIO: f64 = 1e-9;

/// Controls (u_α, u_V) of end agent `k` (0-based) whose chain neighbour is `m`, given the
/// neighbour's caging controls `u_m`.
pub fn grip_end_agent(
    agents: &[AgentKin],
    target: &TargetView,
    k: usize,
    m: usize,
    u_m: [f64; 2],
    params: &GripParams,
) -> Result<[f64; 2], GuidanceError> {
    grip_end_agent_framed(agents, None, target, k, m, u_m, params, None)
}

/// [`grip_end_agent`] with the agents' frames already made (`frames[i]` =
/// [`AgentFrame::of`] of agent i, as the caging assembly leaves them): neither the rows
/// nor the velocity then need a sine or cosine of their own (the graze row's angles are the
/// frame's dot and cross products with the line of sight's unit vector, SPEC §2 identity),
/// which moves the result by rounding only (tested). `None`, or frames of another length,
/// computes the rows from the angles as SPEC §6 writes them.
#[allow(clippy::too_many_arguments)]
pub fn grip_end_agent_framed(
    agents: &[AgentKin],
    frames: Option<&[AgentFrame]>,
    target: &TargetView,
    k: usize,
    m: usize,
    u_m: [f64; 2],
    params: &GripParams,
    stab: Option<LinkStabiliser>,
) -> Result<[f64; 2], GuidanceError> {
    let (c, y) = grip_rows_framed(agents, frames, target, k, m, u_m, params, stab)?;
    let u = solve_grip_2x2(agents[k].speed_mps, c, y, params)
        .map_err(|ratio| GuidanceError::GripSingular { agent: k + 1, ratio })?;
    if u.iter().all(|v| v.is_finite()) {
        Ok(u)
    } else {
        Err(GuidanceError::NonFinite { what: "grip solution" })
    }
}

/// The two rows of end agent `k`'s grip system (SPEC §6), coefficients of (u_α, u_V) and
/// right sides: the graze row first, then the link to `m` with the neighbour's controls
/// `u_m` moved to the right side. Errors where [`grip_end_agent`] would (the cone, and
/// heading straight at the centre). With the agents' frames as [`grip_end_agent_framed`]
/// takes them (`None`: from the angles): the rows that function solves, for a caller that
/// adds rows of its own (the avoiding grip). `stab`: the link row's stabiliser
/// −k_d V_r − k_p (r − r₀) (SPEC §5; `None`, as SPEC §6 has it: none while gripping), which
/// `guidance.grip_chain_stabilise` keeps on the chain link (k, m) that carries the rope.
///
/// Inlined: called out of line it returned its rows through the stack, written 8 bytes
/// at a time and read back by the caller 16 bytes at a time (a store-forwarding stall per
/// end agent, the largest single cost of `Fusion::commands` at n = 4 in `perf annotate`).
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn grip_rows_framed(
    agents: &[AgentKin],
    frames: Option<&[AgentFrame]>,
    target: &TargetView,
    k: usize,
    m: usize,
    u_m: [f64; 2],
    params: &GripParams,
    stab: Option<LinkStabiliser>,
) -> Result<([[f64; 2]; 2], [f64; 2]), GuidanceError> {
    let ag = &agents[k];
    // The frames, when given, serve the velocity (the same bits as `ag.velocity()`: both
    // are V (cos α, sin α) from one sin_cos), the rows' angles (cos and sin of α − θ as dot
    // and cross products with the line of sight's unit vector, SPEC §2 identity) and the
    // link row: no sine or cosine of its own here.
    let pair = match frames {
        Some(f) if f.len() == agents.len() => Some([f[k], f[m]]),
        _ => None,
    };
    // The line of sight from the agent to the target: with the frames, r, V_r, V_θ and
    // e_r = d / r without the bearing θ (no atan2; the cone does not depend on θ).
    let (r, v_r, v_t, e_r, theta) = match &pair {
        Some(p) => {
            let los = LineOfSight::between(ag.position, p[0].velocity, target.position, target.velocity);
            (los.r_m, los.v_r_mps, los.v_theta_mps, los.e_r, None)
        }
        None => {
            let (rel, e_r) = RelativeState::between_with_frame(
                ag.position,
                ag.velocity(),
                target.position,
                target.velocity,
            );
            (rel.r_m, rel.v_r_mps, rel.v_theta_mps, e_r, Some(rel.theta_rad))
        }
    };
    if theta.is_some_and(|t| !t.is_finite()) {
        return Err(ConeError::NonFinite.into());
    }
    let cone = Cone::of_components(r, v_r, v_t, target.radius_m)?;
    // Row 2: keep r_km; no stabiliser in the gripping phase (SPEC §6) unless `stab`.
    let link_row = |pair: Option<[AgentFrame; 2]>| {
        let pair = pair.unwrap_or_else(|| [AgentFrame::of(ag), AgentFrame::of(&agents[m])]);
        let link = link_row_frames(&pair, 0, 1, stab);
        (link.coef_i, link.rhs - (link.coef_j[0] * u_m[0] + link.coef_j[1] * u_m[1]))
    };
    if params.outer_side {
        // `guidance.grip_outer_side`: the signed graze row (module documentation), regular
        // where the cone row is singular (V_θ → 0), so no singular test here.
        let frame = pair.map_or_else(|| AgentFrame::of(ag), |p| p[0]);
        let side = outer_side(agents, target.position, k, m);
        let (c1, y1) = outer_graze_row(&frame, target, side, params.k_grip)
            .ok_or(GuidanceError::GripSingular { agent: k + 1, ratio: 0.0 })?;
        let (c2, y2) = link_row(pair);
        return Ok(([c1, c2], [y1, y2]));
    }
    // Heading straight at the centre (V_θ → 0) makes the graze row vanish like V_θ while its
    // right side stays near −k_g R²: the controls would grow like 1/V_θ.
    // A plain square root, not hypot: the speeds are finite (the cone checked them) and far
    // from overflow, and this only decides the singular case.
    let v_rel = (v_r * v_r + v_t * v_t).sqrt();
    if v_t.abs() <= GRIP_SINGULAR_RATIO * v_rel {
        return Err(GuidanceError::GripSingular { agent: k + 1, ratio: v_t.abs() / v_rel });
    }
    // Row 1: graze, w = 0. With the frames, from e_r = d / r (r > 0: the cone is defined)
    // instead of θ's sine and cosine; without, from θ as SPEC §6 writes it.
    let (c1, target_term) = match (&pair, theta) {
        (Some(p), _) => (cone_coef_frame(&cone, &p[0], e_r, 1.0), cone_target_term_frame(&cone, target, e_r)),
        (None, theta) => {
            let theta = theta.unwrap_or_default();
            (cone_coef(&cone, ag, theta, 1.0), cone_target_term(&cone, target, theta))
        }
    };
    let y1 = params.k_grip * cone.y_m2 + target_term;
    let (c2, y2) = link_row(pair);
    Ok(([c1, c2], [y1, y2]))
}

/// The side s_k = ±1 on which end agent `k` (chain neighbour `m`) passes the target centred
/// at `centre`, for the signed graze row (module documentation): the sign of the angular
/// momentum about the target that carries the end agent on along the chain's own winding
/// about it, away from the other end. The chain's winding W = Σ_i ∠(p_i − c, p_{i+1} − c)
/// (i = 1 … n − 1, each angle signed in (−π, π]): agent n goes on with sign W, agent 1 back
/// against it, so the two always pass on opposite sides, and the side is set by the
/// formation's geometry, not by the agent's velocity. W = 0 (the centre on the chain's
/// line, outside it) counts as positive.
pub fn outer_side(agents: &[AgentKin], centre: Vec2, k: usize, m: usize) -> f64 {
    let winding: f64 = agents
        .windows(2)
        .map(|p| {
            let (a, b) = (p[0].position - centre, p[1].position - centre);
            a.cross(b).atan2(a.dot(b))
        })
        .sum();
    let along = if winding >= 0.0 { 1.0 } else { -1.0 };
    if k > m { along } else { -along }
}

/// The signed graze row of the end agent with frame `f` on side `side` (±1): coefficients
/// of (u_α, u_V) and right side of ḋ = −k_g (d − s R) (module documentation, the derivation).
/// `None` when the relative velocity vanishes (d undefined) or the row is not finite.
pub fn outer_graze_row(
    f: &AgentFrame,
    target: &TargetView,
    side: f64,
    k_grip: f64,
) -> Option<([f64; 2], f64)> {
    let q = f.position - target.position;
    let w = f.velocity - target.velocity;
    let w2 = w.dot(w);
    let wn = w2.sqrt();
    if wn.is_nan() || wn <= 0.0 {
        return None;
    }
    let d = q.cross(w) / wn;
    // g = ∂d/∂w: ḋ = g · (a_k − a_B).
    let g = Vec2::new(-q.y, q.x) * (1.0 / wn) - w * (d / w2);
    let t = f.tangent;
    let normal = Vec2::new(-t.y, t.x);
    let coef = [f.speed_mps * g.dot(normal), g.dot(t)];
    let target_term = if target.lateral_accel_mps2 == 0.0 {
        0.0
    } else {
        let v = target.velocity;
        let speed = v.dot(v).sqrt();
        let tb = if speed > 0.0 { v * (1.0 / speed) } else { Vec2::new(1.0, 0.0) };
        target.lateral_accel_mps2 * g.dot(Vec2::new(-tb.y, tb.x))
    };
    let rhs = -k_grip * (d - side * target.radius_m) + target_term;
    (coef.iter().all(|c| c.is_finite()) && rhs.is_finite()).then_some((coef, rhs))
}

/// Saturates the graze row's right side `y` so that the row, on its own, asks for at most
/// `max_accel` (m/s²) of acceleration from an agent at `speed_mps`.
///
/// Extension of SPEC §6 and §11 (the singular case SPEC §6 names: V_θ,k → 0, heading
/// straight at the centre). There y_k = −R² is the minimum of y over the direction of
/// v_rel, so ∂y/∂(direction) and with it the graze row vanish like V_θ while its right side
/// stays near −k_g R²: the demanded turn grows like 1/V_θ (a command of 346 m/s² at the first
/// grip tick of the thesis case with a_B = −0.7294, where agent 4 was caged onto the centre,
/// V_θ,4 ≈ 0). Capping the demand turns the agent off the centre line at a bounded rate;
/// within a tick or two the row is well scaled. The minimum acceleration meeting the row
/// alone is |y| / |c| with c the row in acceleration space (u_α column over V), so the cap
/// is |y| ≤ max_accel |c|. It acts only inside the damped branch of [`solve_grip_2x2`]:
/// a bare solution meets the graze row, so it asks at least |y| / |c|, and a row asking
/// more than the cap engages the damping already when the cap is above a₀.
pub fn saturate_graze(c: [f64; 2], y: f64, speed_mps: f64, max_accel: f64) -> f64 {
    saturate_graze_norm((c[0] / speed_mps).hypot(c[1]), y, max_accel)
}

/// [`saturate_graze`] for the row's norm |c| in acceleration space already at hand (the
/// damped branch of [`solve_grip_2x2`] has it as its square root of the sum of squares,
/// a rounding away from the hypot, which would be a second libm call on its chain).
fn saturate_graze_norm(norm: f64, y: f64, max_accel: f64) -> f64 {
    let cap = max_accel * norm;
    if norm.is_finite() && y.abs() > cap { cap.copysign(y) } else { y }
}

/// Solves the grip system rows `c` (coefficients of (u_α, u_V)) · u = `y` of an agent at
/// speed `speed_mps`; `Err(ratio)` when it is singular. `y[0]` is the graze row's.
///
/// Extension of SPEC §6 and §11 ("a singular 2 × 2 grip system … detected and handled").
/// The graze row depends on the agent's acceleration only through its component normal to
/// the relative velocity v_rel (y depends on v_rel's direction alone), the link row through
/// its component along the link. When the link to the neighbour turns perpendicular to
/// v_rel, both rows ask for the same acceleration component, generically with different
/// values: no control satisfies both, and the exact solution grows like 1/sin of the angle
/// between the rows. A target that turns away from the swarm (a_B < 0 in the thesis
/// geometry) brings the end agents there some 16 s into the grip phase; the exact law then
/// slows the agent to the target's speed, v_rel vanishes, the cone flips and the command
/// exceeds the divergence limit.
///
/// So the bare solution is computed first, and kept, to the bit, unless it fails: unless it
/// asks for more than a₀ (`damping_above_mps2`) of acceleration, or the rows' angle sine s
/// (in acceleration space: a_lat = V u_α, a_lon = u_V, both m/s²) is below s₀
/// (`damping_below`), or the system is singular. Then the rows are normalised in
/// acceleration space, the graze demand is capped ([`saturate_graze`]), and the system is
/// solved by damped least squares a = Âᵀ (Â Âᵀ + λ² I)⁻¹ b, the singularity-robust inverse
/// of Nakamura & Hanafusa (1986), with its damping tied to what the bare law asks: λ² is the
/// larger of λ₀² (1 − (s / s₀)²) below s₀ and the least λ² that brings the demand down to
/// a₀ ([`demand_damping`], at most λ₀²). Both are 0 on the boundary of that region, so the
/// command is continuous across it; inside, the demand is at most a₀ unless λ₀ is not
/// enough, and near the singular geometry it stays bounded (at most about |b| / (2λ₀)),
/// both rows met in the least-squares sense. The well-posed engagements of the shipped
/// scenarios ask at most about 4 m/s² of the bare law with s ≥ 0.08 (n = 3 is the tightest),
/// so with a₀ = 10 m/s² and s₀ = 0.02 they run the bare law of SPEC §6 throughout.
pub fn solve_grip_2x2(
    speed_mps: f64,
    c: [[f64; 2]; 2],
    y: [f64; 2],
    params: &GripParams,
) -> Result<[f64; 2], f64> {
    let det = c[0][0] * c[1][1] - c[0][1] * c[1][0];
    // Plain square roots, not hypot, where a norm only decides (the singular test, the
    // demand's threshold): the rows are far from overflow, and a non-finite one is caught
    // either way (NaN ratio: singular; an infinite demand: damped).
    let norm = |a: f64, b: f64| (a * a + b * b).sqrt();
    let scale = norm(c[0][0], c[0][1]) * norm(c[1][0], c[1][1]);
    let ratio = if scale > 0.0 { det.abs() / scale } else { 0.0 };
    let singular = ratio.is_nan() || ratio <= GRIP_SINGULAR_RATIO;
    let bare = (!singular)
        .then(|| [(y[0] * c[1][1] - c[0][1] * y[1]) / det, (c[0][0] * y[1] - c[1][0] * y[0]) / det]);
    if params.damping <= 0.0 || speed_mps.is_nan() || speed_mps <= 0.0 {
        return bare.ok_or(ratio);
    }
    // Row-angle sine and the bare demand in acceleration space (the u_α column times V).
    let accel = |row: [f64; 2]| [row[0] / speed_mps, row[1]];
    let (a0, a1) = (accel(c[0]), accel(c[1]));
    let (n0, n1) = (norm(a0[0], a0[1]), norm(a1[0], a1[1]));
    let sine = if n0 > 0.0 && n1 > 0.0 { (a0[0] * a1[1] - a0[1] * a1[0]).abs() / (n0 * n1) } else { 0.0 };
    let demand = bare.map_or(f64::INFINITY, |u| norm(speed_mps * u[0], u[1]));
    if sine >= params.damping_below && demand <= params.damping_above_mps2 {
        // Well posed: the bare law, to the bit.
        return bare.ok_or(ratio);
    }
    if !(n0 > 0.0 && n1 > 0.0 && n0.is_finite() && n1.is_finite()) {
        return Err(ratio);
    }
    // n0 is |c₀| in acceleration space, finite (checked above).
    let y0 = saturate_graze_norm(n0, y[0], params.max_graze_accel_mps2);
    let (r0, r1) = ([a0[0] / n0, a0[1] / n0], [a1[0] / n1, a1[1] / n1]);
    let (b0, b1) = (y0 / n0, y[1] / n1);
    let cross = r0[0] * r1[0] + r0[1] * r1[1];
    let lambda0_2 = params.damping * params.damping;
    let by_angle = if sine < params.damping_below {
        lambda0_2 * (1.0 - (sine / params.damping_below).powi(2))
    } else {
        0.0
    };
    let by_demand = demand_damping(cross, [b0, b1], params.damping_above_mps2).min(lambda0_2);
    let lambda2 = by_angle.max(by_demand);
    // (Â Âᵀ + λ² I) w = b, then a = Âᵀ w.
    let d = 1.0 + lambda2;
    let m_det = d * d - cross * cross;
    if m_det.is_nan() || m_det <= 0.0 {
        return Err(ratio);
    }
    if params.link_exact {
        // `guidance.grip_link_exact`: the link carries the rope and cannot stretch, so it is
        // met exactly, a = b₁ r̂₁ + t n̂ with n̂ ⟂ r̂₁, and the graze row is damped along n̂
        // alone: t minimises (r̂₀·a − b₀)² + λ² t², t = g (b₀ − c b₁) / (g² + λ²) with
        // g = r̂₀·n̂ (|g| the rows' sine, c their cosine). Held as equals in the damped
        // solve above, the graze took part of the link's place at every damped tick, and
        // without the stabiliser while gripping (SPEC §5) the link rate V_r so made stays.
        let nn = [-r1[1], r1[0]];
        let g = r0[0] * nn[0] + r0[1] * nn[1];
        let t = g * (b0 - cross * b1) / (g * g + lambda2);
        if !t.is_finite() {
            return Err(ratio);
        }
        let a = [b1 * r1[0] + t * nn[0], b1 * r1[1] + t * nn[1]];
        return Ok([a[0] / speed_mps, a[1]]);
    }
    let w0 = (d * b0 - cross * b1) / m_det;
    let w1 = (d * b1 - cross * b0) / m_det;
    let a = [r0[0] * w0 + r1[0] * w1, r0[1] * w0 + r1[1] * w1];
    Ok([a[0] / speed_mps, a[1]])
}

/// The least λ² ≥ 0 at which the damped solution a = Âᵀ (Â Âᵀ + λ² I)⁻¹ b of a normalised
/// 2 × 2 system (unit rows at cosine `cross`, right side `b`) asks at most `limit` m/s²:
/// 0 when the bare solution does.
///
/// With Â Âᵀ = [[1, c], [c, 1]], eigenvalues g± = 1 ± c on (1, ±1)/√2,
/// |a(λ²)|² = Σ g± b±² / (g± + λ²)², which falls monotonically in λ². This is the secular
/// function of a trust-region step (Moré & Sorensen 1983): 1 / |a(λ²)| is concave and
/// nearly linear (exactly linear when one term vanishes), so Newton's method on
/// ψ(λ²) = 1 / |a(λ²)| − 1 / limit from λ² = 0, where ψ < 0, climbs monotonically to the
/// root and converges quadratically: at most 10 steps to rounding level over 200 000
/// random systems (cosines to ±(1 − 10⁻⁶), right sides 10⁻² … 10³, limits 10⁻² … 30),
/// against 50 bisections before, whose result it matches to 4e-11 relative (the bisection
/// was the less precise: its bracket's resolution is absolute). It stops when a step no
/// longer moves λ² (or after [`DEMAND_NEWTON_STEPS`]): deterministic, no allocation.
pub fn demand_damping(cross: f64, b: [f64; 2], limit: f64) -> f64 {
    let bp2 = 0.5 * (b[0] + b[1]).powi(2);
    let bm2 = 0.5 * (b[0] - b[1]).powi(2);
    let (gp, gm) = (1.0 + cross, 1.0 - cross);
    let (cp, cm) = (gp * bp2, gm * bm2);
    let demand2 = |l2: f64| cp / (gp + l2).powi(2) + cm / (gm + l2).powi(2);
    let limit2 = limit * limit;
    if demand2(0.0).is_nan() || demand2(0.0) <= limit2 {
        return 0.0;
    }
    // Start at a lower bound of the root instead of 0, where ψ ≤ 0 still; Newton then
    // climbs from there as from 0 (monotonically), in fewer steps. Three bounds, the
    // largest taken: |a(λ²)|² ≥ (cp + cm) / (g_max + λ²)², so λ*² ≥ √(cp + cm) / limit −
    // g_max; and each term alone is at most limit² at the root, so λ*² ≥ √cp / limit − g₊
    // and λ*² ≥ √cm / limit − g₋ (the root itself when the other term vanishes). Near the
    // singular geometry one term dominates (g₊ or g₋ near 0), and its bound is within a
    // few percent of the root: one Newton step fewer (three instead of four in the
    // guidance bench's arc at n = 4).
    let inv_limit = 1.0 / limit;
    let by_sum = (cp + cm).sqrt() * inv_limit - gp.max(gm);
    let by_terms = (cp.sqrt() * inv_limit - gp).max(cm.sqrt() * inv_limit - gm);
    let mut l2 = by_sum.max(by_terms).max(0.0);
    for _ in 0..DEMAND_NEWTON_STEPS {
        let (ep, em) = (1.0 / (gp + l2), 1.0 / (gm + l2));
        let (tp, tm) = (cp * ep * ep, cm * em * em);
        let f = tp + tm;
        // d|a|²/dλ² = −2 Σ g b² / (g + λ²)³; the Newton step −ψ / ψ' = 2 f (|a| / limit − 1) / (−f').
        let slope = 2.0 * (tp * ep + tm * em);
        // 1 / slope and the square root side by side, 1 / limit taken once: two
        // divisions fewer on the loop's chain of dependent operations.
        let step = (2.0 * f / slope) * (f.sqrt() * inv_limit - 1.0);
        let next = l2 + step;
        // No progress (or a NaN): converged.
        if next.is_nan() || next <= l2 {
            break;
        }
        l2 = next;
        // Quadratic convergence: after a step below 10⁻⁹ λ² the error left is of order
        // (10⁻⁹)² λ², below rounding; another step would not move λ² (the test below
        // compares with the bisection).
        if step <= DEMAND_NEWTON_TOLERANCE * l2 {
            break;
        }
    }
    l2
}

/// Most Newton steps of [`demand_damping`] (it converges in at most about 10).
pub const DEMAND_NEWTON_STEPS: usize = 50;

/// [`demand_damping`] stops once a Newton step is below this fraction of λ².
pub const DEMAND_NEWTON_TOLERANCE: f64 = 1e-9;

#[cfg(test)]
mod tests {
    use super::*;

    /// Two rows in (u_α, u_V) whose acceleration-space directions are at angles 0 and ψ, with
    /// lengths like the grip system's (graze row ~ r²/|v|, link row ~ 1).
    fn rows(speed: f64, psi: f64) -> [[f64; 2]; 2] {
        let dir = |a: f64, n: f64| [n * a.cos() * speed, n * a.sin()];
        [dir(0.4, 250.0), dir(0.4 + psi, 1.0)]
    }

    /// Damped by the row angle alone (below s = 0.3), as the law was before its damping was
    /// tied to the bare demand.
    fn damped() -> GripParams {
        GripParams {
            k_grip: 1.0,
            damping: 0.3,
            damping_below: 0.3,
            damping_above_mps2: f64::INFINITY,
            max_graze_accel_mps2: f64::INFINITY,
            link_exact: false,
            outer_side: false,
        }
    }

    /// The shipped defaults.
    fn defaults() -> GripParams {
        GripParams {
            k_grip: 1.0,
            damping: 0.3,
            damping_below: 0.02,
            damping_above_mps2: 10.0,
            max_graze_accel_mps2: 50.0,
            link_exact: false,
            outer_side: false,
        }
    }

    #[test]
    fn with_the_link_exact_the_damped_solve_meets_the_link_row_and_damps_the_graze_alone() {
        // A demand above a₀ (the link row asks 40 m/s² of its own) and rows near parallel:
        // both damping branches engage.
        let (speed, y) = (7.0, [120.0, 40.0]);
        let exact_link = GripParams { link_exact: true, ..defaults() };
        for psi in [0.01f64, -0.05, 0.3, 1.0, 2.5] {
            let c = rows(speed, psi);
            let link = |u: [f64; 2]| c[1][0] * u[0] + c[1][1] * u[1] - y[1];
            let both = solve_grip_2x2(speed, c, y, &defaults()).unwrap();
            let kept = solve_grip_2x2(speed, c, y, &exact_link).unwrap();
            assert!(link(both).abs() > 1e-3, "ψ = {psi}: the damped solve gives up part of the link");
            assert!(link(kept).abs() < 1e-9 * y[1].abs(), "ψ = {psi}: {}", link(kept));
            // The graze row's residual is no larger than the link-free damping allows: its
            // acceleration along the link's normal is bounded by the undamped one.
            let graze = |u: [f64; 2]| c[0][0] * u[0] + c[0][1] * u[1] - y[0];
            let bare = solve_grip_2x2(speed, c, y, &GripParams::exact(1.0)).unwrap();
            assert!(graze(bare).abs() < 1e-6 * y[0].abs());
            assert!((speed * kept[0]).hypot(kept[1]) <= (speed * bare[0]).hypot(bare[1]) + 1e-9);
        }
        // Well posed (demand ≤ a₀, rows apart): the bare law to the bit, either way.
        let (c, y) = (rows(9.0, 1.0), [12.0, -0.7]);
        assert_eq!(solve_grip_2x2(9.0, c, y, &exact_link), solve_grip_2x2(9.0, c, y, &defaults()));
    }

    #[test]
    fn the_graze_demand_is_capped_only_where_it_exceeds_the_limit() {
        // A well-scaled row asking for 1 m/s²: untouched, to the bit.
        let c = [250.0 * 9.0, 40.0];
        let norm = (c[0] / 9.0f64).hypot(c[1]);
        assert_eq!(saturate_graze(c, norm, 9.0, 50.0), norm);
        assert_eq!(saturate_graze(c, -norm, 9.0, 50.0), -norm);
        // Heading nearly at the centre: the row is tiny, the demand huge; capped at 50 m/s²
        // with its sign kept.
        let tiny = [1e-3 * 9.0, 2e-4];
        let n = (tiny[0] / 9.0f64).hypot(tiny[1]);
        let y = saturate_graze(tiny, -25.0, 9.0, 50.0);
        assert!((y + 50.0 * n).abs() < 1e-15, "{y}");
        assert_eq!(saturate_graze(tiny, -25.0, 9.0, f64::INFINITY), -25.0);
    }

    #[test]
    fn away_from_the_singular_geometry_the_damped_solve_is_the_exact_one_to_the_bit() {
        let y = [12.0, -0.7];
        for psi in [0.31f64, 0.5, 1.0, 1.5, 2.0, -0.4, 2.8] {
            let c = rows(9.0, psi);
            assert!(psi.sin().abs() >= 0.3);
            let exact = solve_grip_2x2(9.0, c, y, &GripParams::exact(1.0)).unwrap();
            assert_eq!(solve_grip_2x2(9.0, c, y, &damped()).unwrap(), exact, "ψ = {psi}");
            // And it solves both rows.
            for (row, yi) in c.iter().zip(y) {
                assert!((row[0] * exact[0] + row[1] * exact[1] - yi).abs() < 1e-9 * (1.0 + yi.abs()));
            }
        }
    }

    #[test]
    fn near_the_singular_geometry_the_damped_command_stays_bounded_and_continuous() {
        let (speed, y) = (7.0, [12.0, -0.7]);
        let accel = |u: [f64; 2]| (speed * u[0]).hypot(u[1]);
        let mut prev: Option<[f64; 2]> = None;
        let mut worst_exact = 0.0f64;
        // ψ sweeps through 0: the rows turn parallel and the exact solution blows up.
        for i in -200..=200 {
            let psi = i as f64 * 1e-3;
            let c = rows(speed, psi);
            if let Ok(u) = solve_grip_2x2(speed, c, y, &GripParams::exact(1.0)) {
                worst_exact = worst_exact.max(accel(u));
            }
            let u = solve_grip_2x2(speed, c, y, &damped()).unwrap();
            // |a| ≤ |b| / (2λ) at the worst, with b the normalised right side.
            let b = (y[0] / 250.0).hypot(y[1]);
            assert!(accel(u) <= b / (2.0 * 0.3) + 1e-9, "ψ = {psi}: |a| = {}", accel(u));
            if let Some(p) = prev {
                assert!(accel([u[0] - p[0], u[1] - p[1]]) < 0.05, "jump at ψ = {psi}: {p:?} → {u:?}");
            }
            prev = Some(u);
        }
        assert!(worst_exact > 100.0, "the exact law should blow up here: {worst_exact}");
    }

    #[test]
    fn the_damping_fades_out_continuously_at_the_threshold() {
        let (speed, y) = (10.0, [3.0, 0.4]);
        let psi0 = 0.3f64.asin();
        let c_in = rows(speed, psi0 - 1e-9);
        let c_out = rows(speed, psi0 + 1e-9);
        let u_in = solve_grip_2x2(speed, c_in, y, &damped()).unwrap();
        let u_out = solve_grip_2x2(speed, c_out, y, &damped()).unwrap();
        assert!((u_in[0] - u_out[0]).abs() < 1e-6 && (u_in[1] - u_out[1]).abs() < 1e-6, "{u_in:?} {u_out:?}");
    }

    #[test]
    fn without_damping_an_exactly_singular_system_is_reported() {
        let c = rows(10.0, 0.0);
        assert!(solve_grip_2x2(10.0, c, [1.0, 1.0], &GripParams::exact(1.0)).is_err());
        assert!(solve_grip_2x2(10.0, c, [1.0, 1.0], &damped()).is_ok());
    }

    #[test]
    fn a_bare_solution_within_the_demand_limit_is_kept_to_the_bit_at_a_small_row_angle() {
        // sin ψ between the default s₀ (0.02) and the old one (0.3): the n = 3 engagement's
        // geometry, where the old damping moved contact from 13.33 to 14.10 s.
        let (speed, y) = (9.0, [12.0, -0.7]);
        let accel = |u: [f64; 2]| (speed * u[0]).hypot(u[1]);
        let mut checked = 0;
        for psi in [0.03f64, 0.05, 0.08, 0.15, 0.25, -0.1] {
            let c = rows(speed, psi);
            let exact = solve_grip_2x2(speed, c, y, &GripParams::exact(1.0)).unwrap();
            if accel(exact) <= 10.0 {
                assert_eq!(solve_grip_2x2(speed, c, y, &defaults()).unwrap(), exact, "ψ = {psi}");
                assert_ne!(solve_grip_2x2(speed, c, y, &damped()).unwrap(), exact, "ψ = {psi}");
                checked += 1;
            }
        }
        assert!(checked >= 4, "only {checked} geometries within the limit");
    }

    #[test]
    fn beyond_the_demand_limit_the_command_asks_the_limit_and_is_continuous_across_it() {
        let speed = 8.0;
        let accel = |u: [f64; 2]| (speed * u[0]).hypot(u[1]);
        let c = rows(speed, 0.1);
        let y_of = |scale: f64| [12.0 * scale, -0.7 * scale];
        let bare_of = |scale: f64| solve_grip_2x2(speed, c, y_of(scale), &GripParams::exact(1.0));
        // Scale the right side so that the bare demand crosses a₀ = 10 m/s².
        let at_limit = 10.0 / accel(bare_of(1.0).unwrap());
        let below = solve_grip_2x2(speed, c, y_of(at_limit * (1.0 - 1e-9)), &defaults()).unwrap();
        let above = solve_grip_2x2(speed, c, y_of(at_limit * (1.0 + 1e-9)), &defaults()).unwrap();
        assert_eq!(below, bare_of(at_limit * (1.0 - 1e-9)).unwrap());
        assert!(accel([above[0] - below[0], above[1] - below[1]]) < 1e-6, "{below:?} → {above:?}");
        // Three times beyond: brought back to the limit.
        let far = solve_grip_2x2(speed, c, y_of(3.0 * at_limit), &defaults()).unwrap();
        assert!((accel(far) - 10.0).abs() < 1e-6, "|a| = {}", accel(far));
    }

    #[test]
    fn the_framed_grip_law_equals_the_angle_form_to_rounding_level() {
        use crate::guidance::AgentKin;
        use lasso_core::Vec2;
        let mut worst = 0.0f64;
        for step in 0..400 {
            let t = step as f64 * 0.37;
            let agents: Vec<AgentKin> = (0..4)
                .map(|i| AgentKin {
                    position: Vec2::new(
                        50.0 + 7.0 * i as f64 + 3.0 * (t + i as f64).sin(),
                        80.0 - 4.0 * i as f64,
                    ),
                    speed_mps: 9.0 + (0.3 * t + i as f64).cos(),
                    heading_rad: 0.7 + 0.4 * (0.11 * t * (1 + i) as f64).sin(),
                })
                .collect();
            let target = TargetView {
                position: Vec2::new(100.0 + 40.0 * (0.05 * t).cos(), 125.0 + 30.0 * (0.07 * t).sin()),
                velocity: Vec2::from_angle(4.0 + 0.1 * t) * 5.0,
                lateral_accel_mps2: 0.5 * (0.2 * t).cos(),
                radius_m: 5.0,
            };
            let frames: Vec<AgentFrame> = agents.iter().map(AgentFrame::of).collect();
            for params in [GripParams::exact(1.0), defaults()] {
                for (k, m) in [(0, 1), (3, 2)] {
                    let u_m = [0.01 * t.sin(), 0.3 * t.cos()];
                    let plain = grip_end_agent(&agents, &target, k, m, u_m, &params);
                    let framed =
                        grip_end_agent_framed(&agents, Some(&frames), &target, k, m, u_m, &params, None);
                    match (plain, framed) {
                        (Ok(a), Ok(b)) => {
                            let scale = a[0].abs().max(a[1].abs()).max(1e-3);
                            worst = worst.max((a[0] - b[0]).abs().max((a[1] - b[1]).abs()) / scale);
                        }
                        (a, b) => assert_eq!(a.is_ok(), b.is_ok(), "step {step}: {a:?} against {b:?}"),
                    }
                }
            }
        }
        assert!(worst <= 1e-11, "largest relative difference {worst:e}");
        assert!(worst > 0.0, "the two forms round differently somewhere");
    }

    #[test]
    fn the_demand_damping_is_zero_within_the_limit_and_meets_it_beyond() {
        assert_eq!(demand_damping(0.3, [1.0, 2.0], 10.0), 0.0);
        for (cross, b) in [(0.99f64, [3.0, -2.0]), (-0.999, [0.5, 0.4]), (0.0, [30.0, 0.0])] {
            let l2 = demand_damping(cross, b, 1.0);
            assert!(l2 > 0.0);
            // The damped demand at l2, computed directly.
            let d = 1.0 + l2;
            let det = d * d - cross * cross;
            let w = [(d * b[0] - cross * b[1]) / det, (d * b[1] - cross * b[0]) / det];
            let a2 = w[0] * w[0] + w[1] * w[1] + 2.0 * cross * w[0] * w[1];
            assert!((a2.sqrt() - 1.0).abs() < 1e-9, "cross {cross}: |a| = {}", a2.sqrt());
        }
    }

    #[test]
    fn the_demand_damping_is_the_least_that_meets_the_limit_to_rounding_level() {
        // Cosines up to ±(1 − 1e-6), right sides over five decades, limits over three.
        // |a(λ²)| in the eigenbasis of Â Âᵀ (the w form of the test above cancels to 1e-10
        // at a cosine of 1 − 1e-6, so it cannot check rounding level).
        let demand = |cross: f64, b: [f64; 2], l2: f64| {
            let (gp, gm) = (1.0 + cross, 1.0 - cross);
            let (bp, bm) = ((b[0] + b[1]) / 2f64.sqrt(), (b[0] - b[1]) / 2f64.sqrt());
            (gp * bp * bp / ((gp + l2) * (gp + l2)) + gm * bm * bm / ((gm + l2) * (gm + l2))).sqrt()
        };
        let mut damped = 0;
        for (i, cross) in [-0.999_999f64, -0.9, -0.3, 0.0, 0.5, 0.99, 0.999_999].into_iter().enumerate() {
            for (j, scale) in [1e-2f64, 1.0, 30.0, 1e3].into_iter().enumerate() {
                let b = [scale * (0.3 + i as f64), scale * (1.7 - j as f64)];
                for limit in [1e-2f64, 0.5, 10.0] {
                    let l2 = demand_damping(cross, b, limit);
                    if l2 == 0.0 {
                        assert!(demand(cross, b, 0.0) <= limit * (1.0 + 1e-12));
                        continue;
                    }
                    damped += 1;
                    let a = demand(cross, b, l2);
                    assert!(
                        (a / limit - 1.0).abs() < 1e-12,
                        "cross {cross}, b {b:?}, limit {limit}: |a| = {a}"
                    );
                    assert!(demand(cross, b, l2 * (1.0 - 1e-9)) > limit, "not the least: {l2}");
                }
            }
        }
        assert!(damped >= 40, "only {damped} damped cases");
    }
}
