//! The individual rows of the guidance systems (SPEC §5, §6).
//!
//! Each row is linear in the controls of the agents it involves. An agent's contribution
//! to a component of its acceleration along a direction at angle θ is, with φ = α − θ
//! (SPEC §2 identity):
//! a·e_r = u_V cos φ − V u_α sin φ and a·e_θ = u_V sin φ + V u_α cos φ.
//! Coefficient pairs below are always ordered (u_α, u_V).

use super::{AgentKin, TargetView};
use lasso_core::Vec2;
use lasso_core::cone::Cone;
use lasso_core::geometry::wrap_angle;
use lasso_core::kinematics::RelativeState;

/// Coefficients (u_α, u_V) of a·e_r for an agent at angle φ = α − θ.
pub fn radial_coef(a: &AgentKin, theta_rad: f64) -> [f64; 2] {
    let (s, c) = (a.heading_rad - theta_rad).sin_cos();
    [-a.speed_mps * s, c]
}

/// Coefficients (u_α, u_V) of a·e_θ for an agent at angle φ = α − θ.
pub fn tangential_coef(a: &AgentKin, theta_rad: f64) -> [f64; 2] {
    let (s, c) = (a.heading_rad - theta_rad).sin_cos();
    [a.speed_mps * c, s]
}

/// Coefficients (u_α, u_V) of one agent's acceleration in ẏ of a cone seen from an observer
/// it belongs to with weight `weight` (SPEC §5 cone row; SPEC §6 with weight 1):
/// weight · (∂y/∂V_θ a·e_θ + ∂y/∂V_r a·e_r). ẏ = target term − this · u.
/// One sin_cos of φ for both gains ([`Cone::lateral_gain`] and [`Cone::longitudinal_gain`]
/// written out with the same arithmetic, so the same result to the bit).
pub fn cone_coef(cone: &Cone, a: &AgentKin, theta_rad: f64, weight: f64) -> [f64; 2] {
    let (s, c) = (a.heading_rad - theta_rad).sin_cos();
    let lateral = cone.dy_dvtheta * c - cone.dy_dvr * s;
    let longitudinal = cone.dy_dvtheta * s + cone.dy_dvr * c;
    [weight * a.speed_mps * lateral, weight * longitudinal]
}

/// The target's known lateral acceleration in ẏ: a_B [∂y/∂V_θ cos(β−θ) − ∂y/∂V_r sin(β−θ)].
pub fn cone_target_term(cone: &Cone, target: &TargetView, theta_rad: f64) -> f64 {
    if target.lateral_accel_mps2 == 0.0 {
        return 0.0;
    }
    target.lateral_accel_mps2 * cone.lateral_gain(target.heading_rad() - theta_rad)
}

/// [`cone_target_term`] from the unit vector e of θ, without an angle: with t_B = v_B / |v_B|
/// (the frame of β = atan2(0, 0) = 0 for a target at rest), cos(β − θ) = t_B·e and
/// sin(β − θ) = e × t_B (SPEC §2 identity), so a_B [∂y/∂V_θ cos(β−θ) − ∂y/∂V_r sin(β−θ)]
/// costs a square root instead of an `atan2` and a `sin_cos`.
pub fn cone_target_term_frame(cone: &Cone, target: &TargetView, e: Vec2) -> f64 {
    if target.lateral_accel_mps2 == 0.0 {
        return 0.0;
    }
    let v = target.velocity;
    let speed = v.dot(v).sqrt();
    let t = if speed > 0.0 { v * (1.0 / speed) } else { Vec2::new(1.0, 0.0) };
    let (c, s) = (t.dot(e), e.x * t.y - e.y * t.x);
    target.lateral_accel_mps2 * (cone.dy_dvtheta * c - cone.dy_dvr * s)
}

/// An agent with its heading's unit vector t = (cos α, sin α), computed once per step so
/// that no row needs a sine or cosine: with e the unit vector at angle θ, cos(α − θ) = t·e
/// and sin(α − θ) = e × t (SPEC §2 identity).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AgentFrame {
    /// Position, m.
    pub position: Vec2,
    /// Velocity V t, m/s.
    pub velocity: Vec2,
    /// Heading unit vector t.
    pub tangent: Vec2,
    /// Speed V, m/s.
    pub speed_mps: f64,
}

/// `x.sin_cos()`, returned in registers. Inlined into [`AgentFrame::of`], libm's sincos
/// wrote sine and cosine straight into the frame being built, 8 bytes each, and the
/// velocity's packed multiply read them back in one 16-byte load: a store-forwarding stall
/// per agent (`perf annotate` of the caging assembly at n = 1024). Out of line, the two are
/// read back one by one. The same values to the bit.
#[inline(never)]
fn sin_cos_in_registers(x: f64) -> (f64, f64) {
    x.sin_cos()
}

impl AgentFrame {
    /// The frame of `a`: one sin_cos.
    pub fn of(a: &AgentKin) -> AgentFrame {
        let (s, c) = sin_cos_in_registers(a.heading_rad);
        AgentFrame::with_tangent(a, Vec2::new(c, s))
    }

    /// The frame of `a` whose heading's unit vector (cos α, sin α) is already at hand.
    pub fn with_tangent(a: &AgentKin, tangent: Vec2) -> AgentFrame {
        AgentFrame { position: a.position, velocity: tangent * a.speed_mps, tangent, speed_mps: a.speed_mps }
    }

    /// (cos φ, sin φ) with φ = α − θ, θ the angle of the unit vector `e`.
    #[inline]
    pub fn phi(&self, e: Vec2) -> (f64, f64) {
        (self.tangent.dot(e), e.x * self.tangent.y - e.y * self.tangent.x)
    }
}

/// [`cone_coef`] from a frame and the unit vector e of θ, without a sine or cosine.
pub fn cone_coef_frame(cone: &Cone, f: &AgentFrame, e: Vec2, weight: f64) -> [f64; 2] {
    let (c, s) = f.phi(e);
    let lateral = cone.dy_dvtheta * c - cone.dy_dvr * s;
    let longitudinal = cone.dy_dvtheta * s + cone.dy_dvr * c;
    [weight * f.speed_mps * lateral, weight * longitudinal]
}

/// The pair (i, j) of frames: d = p_j − p_i, its length r, unit vectors e_r and e_θ, and
/// the relative velocity's components V_r, V_θ (SPEC §2), with one square root and one
/// division (1 / r).
struct Pair {
    d: Vec2,
    r: f64,
    inv_r: f64,
    e_r: Vec2,
    v_r: f64,
    v_t: f64,
}

fn pair_frames(a: &AgentFrame, b: &AgentFrame) -> Pair {
    let d = b.position - a.position;
    let r = d.dot(d).sqrt();
    let inv_r = 1.0 / r;
    let e_r = d * inv_r;
    let e_t = Vec2::new(-e_r.y, e_r.x);
    let dv = b.velocity - a.velocity;
    Pair { d, r, inv_r, e_r, v_r: dv.dot(e_r), v_t: dv.dot(e_t) }
}

/// [`link_row`] from the agents' frames.
///
/// Inlined: called out of line, it returned its row through the stack field by field, and
/// the caller's push read it back in 16-byte loads, a store-forwarding stall per link (the
/// largest single cost of the caging assembly at n = 1024 in `perf annotate`).
#[inline(always)]
pub fn link_row_frames(frames: &[AgentFrame], i: usize, j: usize, stab: Option<LinkStabiliser>) -> PairRow {
    let (fi, fj) = (&frames[i], &frames[j]);
    let p = pair_frames(fi, fj);
    let radial = |f: &AgentFrame| {
        let (c, s) = f.phi(p.e_r);
        [-f.speed_mps * s, c]
    };
    let (ri, rj) = (radial(fi), radial(fj));
    let mut rhs = -p.v_t * p.v_t * p.inv_r;
    if let Some(s) = stab {
        rhs += -s.kd * p.v_r - s.kp * (p.r - s.rest_length_m);
    }
    PairRow { i, j, coef_i: [-ri[0], -ri[1]], coef_j: rj, rhs }
}

/// [`link_row_frames`] of two links at once on x86-64, in the two lanes of one SSE2
/// register (lane 0 the first link, lane 1 the second), written into `out[0]` and `out[1]`
/// in place: each lane runs the scalar function's operations in its order and
/// parenthesisation ([`pair_frames`], `phi`, the radial coefficients, the right side), so
/// the same bits; the square root and the division 1 / r of both links are one instruction
/// each. With `stab` (both links stabilised, `rest` their rest lengths) the stabiliser's
/// term is made in the lanes too, rhs + (−k_d V_r − k_p (r − r₀)) in [`link_row_frames`]'s
/// order. Why in place and in the lanes: the caller's pushes of 56-byte rows (a length and
/// capacity check each, the row built on the stack first) and a scalar stabiliser per link
/// after the lanes were taken apart were a fifth of the caging assembly at n = 1024
/// (eighth round, README).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub fn link_rows_frames2_into(
    frames: &[AgentFrame],
    links: [(usize, usize); 2],
    stab: Option<(&LinkStabiliser, [f64; 2])>,
    out: &mut [PairRow],
) {
    use crate::simd::F2;
    let l = link_lanes2(frames, links);
    let mut rhs = l.rhs;
    if let Some((s, [r0, r1])) = stab {
        rhs = rhs + (-F2::splat(s.kd) * l.v_r - F2::splat(s.kp) * (l.r - F2::new(r0, r1)));
    }
    let (ci_0, ci_1) = F2::interleave(l.ci[0], l.ci[1]);
    let (cj_0, cj_1) = F2::interleave(l.cj[0], l.cj[1]);
    let rhs = rhs.to_array();
    let [(i0, j0), (i1, j1)] = links;
    let (o0, o1) = match out {
        [o0, o1, ..] => (o0, o1),
        _ => return,
    };
    (o0.i, o0.j, o0.rhs) = (i0, j0, rhs[0]);
    ci_0.store_pair(&mut o0.coef_i);
    cj_0.store_pair(&mut o0.coef_j);
    (o1.i, o1.j, o1.rhs) = (i1, j1, rhs[1]);
    ci_1.store_pair(&mut o1.coef_i);
    cj_1.store_pair(&mut o1.coef_j);
}

/// The lanes of [`link_rows_frames2_into`]: (u_α, u_V) coefficients of agents i and j, the right
/// side without the stabiliser, r and V_r, lane k link k.
#[cfg(target_arch = "x86_64")]
struct LinkLanes2 {
    ci: [crate::simd::F2; 2],
    cj: [crate::simd::F2; 2],
    rhs: crate::simd::F2,
    r: crate::simd::F2,
    v_r: crate::simd::F2,
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn link_lanes2(frames: &[AgentFrame], links: [(usize, usize); 2]) -> LinkLanes2 {
    use crate::simd::F2;
    let [(i0, j0), (i1, j1)] = links;
    let (fi, fj) = ([&frames[i0], &frames[i1]], [&frames[j0], &frames[j1]]);
    let lanes = |f: [&AgentFrame; 2], get: fn(&AgentFrame) -> f64| F2::new(get(f[0]), get(f[1]));
    let (pix, piy) = (lanes(fi, |f| f.position.x), lanes(fi, |f| f.position.y));
    let (pjx, pjy) = (lanes(fj, |f| f.position.x), lanes(fj, |f| f.position.y));
    let (vix, viy) = (lanes(fi, |f| f.velocity.x), lanes(fi, |f| f.velocity.y));
    let (vjx, vjy) = (lanes(fj, |f| f.velocity.x), lanes(fj, |f| f.velocity.y));
    // pair_frames: d, r = √(d · d), 1 / r, e_r = d / r, e_t = (−e_r,y, e_r,x), V_r, V_t.
    let (dx, dy) = (pjx - pix, pjy - piy);
    let r = (dx * dx + dy * dy).sqrt();
    let inv_r = r.recip();
    let (erx, ery) = (dx * inv_r, dy * inv_r);
    let (dvx, dvy) = (vjx - vix, vjy - viy);
    let v_r = dvx * erx + dvy * ery;
    let v_t = dvx * -ery + dvy * erx;
    // radial: (cos φ, sin φ) = (t · e_r, e_r,x t_y − e_r,y t_x), [−V sin φ, cos φ].
    let radial = |f: [&AgentFrame; 2]| {
        let (tx, ty) = (lanes(f, |f| f.tangent.x), lanes(f, |f| f.tangent.y));
        let c = tx * erx + ty * ery;
        let s = erx * ty - ery * tx;
        [-lanes(f, |f| f.speed_mps) * s, c]
    };
    let (ri, rj) = (radial(fi), radial(fj));
    let rhs = -v_t * v_t * inv_r;
    LinkLanes2 { ci: [-ri[0], -ri[1]], cj: rj, rhs, r, v_r }
}

/// [`open_end_row`] from the agents' frames (one atan2, for the bearing's error).
pub fn open_end_row_frames(frames: &[AgentFrame], gains: &OpenEndGains) -> PairRow {
    let (i, j) = (0, frames.len() - 1);
    let (fi, fj) = (&frames[i], &frames[j]);
    let p = pair_frames(fi, fj);
    let theta = p.d.y.atan2(p.d.x);
    let tangential = |f: &AgentFrame| {
        let (c, s) = f.phi(p.e_r);
        [f.speed_mps * c, s]
    };
    let (ti, tj) = (tangential(fi), tangential(fj));
    let (r, vr, vt) = (p.r, p.v_r, p.v_t);
    let rhs = vt * (2.0 * vr / r - gains.k1) - r * gains.k2 * wrap_angle(theta - gains.desired_rad)
        + r * gains.k1 * gains.desired_rate_radps;
    PairRow { i, j, coef_i: [-ti[0], -ti[1]], coef_j: tj, rhs }
}

/// A row over the controls of two agents i and j.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PairRow {
    /// 0-based index of the first agent.
    pub i: usize,
    /// 0-based index of the second agent.
    pub j: usize,
    /// Coefficients (u_α, u_V) of agent i.
    pub coef_i: [f64; 2],
    /// Coefficients (u_α, u_V) of agent j.
    pub coef_j: [f64; 2],
    /// Right side.
    pub rhs: f64,
}

/// The pair's relative state (agent j seen from agent i).
pub fn pair_state(agents: &[AgentKin], i: usize, j: usize) -> RelativeState {
    let (a, b) = (&agents[i], &agents[j]);
    RelativeState::between(a.position, a.velocity(), b.position, b.velocity())
}

/// The optional link stabiliser −k_d V_r − k_p (r − r₀) of SPEC §5 (caging only).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkStabiliser {
    /// k_p, 1/s².
    pub kp: f64,
    /// k_d, 1/s.
    pub kd: f64,
    /// Rest length r₀, m.
    pub rest_length_m: f64,
}

/// Rigid-link row (SPEC §5.2): (a_j − a_i)·e_r = −V_θ,ij² / r_ij (+ stabiliser), which holds
/// V̇_r,ij at zero (or at the stabiliser's value). Symmetric in i and j.
pub fn link_row(agents: &[AgentKin], i: usize, j: usize, stab: Option<LinkStabiliser>) -> PairRow {
    let frames = [AgentFrame::of(&agents[i]), AgentFrame::of(&agents[j])];
    PairRow { i, j, ..link_row_frames(&frames, 0, 1, stab) }
}

/// Gains of the open-end row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpenEndGains {
    /// K₁, 1/s.
    pub k1: f64,
    /// K₂, 1/s².
    pub k2: f64,
    /// θ_1n,d, rad.
    pub desired_rad: f64,
    /// θ̇_1n,d, rad/s (0 for a fixed desired bearing).
    pub desired_rate_radps: f64,
}

/// Open-end row (SPEC §5.3):
/// (a_n − a_1)·e_θ = V_θ (2 V_r / r − K₁) − r K₂ wrap(θ − θ_d) + r K₁ θ̇_d,
/// which gives θ̈ = −K₁ θ̇ − K₂ (θ − θ_d) + K₁ θ̇_d for the bearing from the first agent to
/// the last.
pub fn open_end_row(agents: &[AgentKin], gains: &OpenEndGains) -> PairRow {
    let frames = [AgentFrame::of(&agents[0]), AgentFrame::of(&agents[agents.len() - 1])];
    PairRow { i: 0, j: agents.len() - 1, ..open_end_row_frames(&frames, gains) }
}
