//! The avoidance rows (SPEC §13) against finite differences of the true unicycle motion, over
//! random geometries with fixed seeds, and the threat and look-ahead gates.

use super::*;
use crate::guidance::{AgentKin, TargetView};
use lasso_core::obstacle::segment_point_distance_m;
use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use std::f64::consts::PI;

/// The largest finite-difference step, s. Each case scales it down by the geometry's fastest
/// time scale τ (s): h = H min(1, τ / 0.1 s), so h ≤ τ / 100. With one Richardson step the
/// truncation error is O((h/τ)⁴) ≈ 1e-8 of the rate at most, and the rounding error of a
/// second difference of a clearance of tens of metres about ε · 30 m / (h/2)² ≈ 3e-8 m/s²
/// at h = H.
const H: f64 = 1e-3;

/// Relative tolerance of the agent row's ẏ check.
const TOL_AGENT: f64 = 1e-8;
/// Relative tolerance of the miss-distance row's ḃ check: the miss is tens of metres where
/// its rate is a few mm/s, so the difference's truncation (the unicycle integral's
/// quadrature at |t| ≤ h) reaches 2e-8 of the rate.
const TOL_MISS: f64 = 1e-7;
/// Relative tolerance of the link row's ḋ and d̈ checks.
const TOL_LINK: f64 = 1e-6;

/// An agent with constant controls (u_α, u_V).
#[derive(Debug, Clone, Copy)]
struct Mover {
    p: Vec2,
    speed_mps: f64,
    heading_rad: f64,
    u: [f64; 2],
}

impl Mover {
    fn kin(&self) -> AgentKin {
        AgentKin { position: self.p, speed_mps: self.speed_mps, heading_rad: self.heading_rad }
    }

    fn frame(&self) -> AgentFrame {
        AgentFrame::of(&self.kin())
    }

    /// Position and velocity at `t` under the true unicycle dynamics (SPEC §1) with the
    /// controls held: V and α are linear in t, and p is the integral of V(s) (cos α(s),
    /// sin α(s)), by 5-point Gauss–Legendre, exact to rounding for |t| ≤ H at these rates
    /// (the integrand's Taylor terms beyond degree 9 are of order (u_α t)¹⁰).
    fn at(&self, t: f64) -> (Vec2, Vec2) {
        const X: [f64; 5] = [
            0.0,
            -0.538_469_310_105_683_1,
            0.538_469_310_105_683_1,
            -0.906_179_845_938_664,
            0.906_179_845_938_664,
        ];
        const W: [f64; 5] = [
            0.568_888_888_888_888_9,
            0.478_628_670_499_366_5,
            0.478_628_670_499_366_5,
            0.236_926_885_056_189_1,
            0.236_926_885_056_189_1,
        ];
        let vel =
            |s: f64| Vec2::from_angle(self.heading_rad + self.u[0] * s) * (self.speed_mps + self.u[1] * s);
        let mut disp = Vec2::ZERO;
        for (x, w) in X.iter().zip(W) {
            disp += vel(0.5 * t * (x + 1.0)) * (0.5 * t * w);
        }
        (self.p + disp, vel(t))
    }
}

/// An obstacle's centre at `t` (it does not accelerate).
fn obstacle_at(o: &ObstacleView, t: f64) -> Vec2 {
    o.position + o.velocity * t
}

/// The step for a geometry whose fastest time scale is `tau_s`.
fn step_for(tau_s: f64) -> f64 {
    H * (10.0 * tau_s).min(1.0)
}

/// Central first difference with step `h` and one Richardson step.
fn fd1(h: f64, f: impl Fn(f64) -> f64) -> f64 {
    let d = |h: f64| (f(h) - f(-h)) / (2.0 * h);
    (4.0 * d(h / 2.0) - d(h)) / 3.0
}

/// Central second difference with step `h` and one Richardson step.
fn fd2(h: f64, f: impl Fn(f64) -> f64) -> f64 {
    let f0 = f(0.0);
    let d = |h: f64| (f(h) - 2.0 * f0 + f(-h)) / (h * h);
    (4.0 * d(h / 2.0) - d(h)) / 3.0
}

/// The agent's acceleration magnitude under its controls, m/s².
fn accel(m: &Mover) -> f64 {
    (m.speed_mps * m.u[0]).hypot(m.u[1])
}

fn params() -> AvoidParams {
    AvoidParams {
        margin_m: 1.0,
        k_agent: 1.5,
        w_agent_m2: 0.5,
        k1_link: 2.0,
        k2_link: 1.0,
        link_clearance_ref_m: 0.2,
        horizon_s: 4.0,
    }
}

fn random_mover(rng: &mut Xoshiro256PlusPlus, p: Vec2) -> Mover {
    Mover {
        p,
        speed_mps: rng.random_range(3.0..15.0),
        heading_rad: rng.random_range(-PI..PI),
        u: [rng.random_range(-1.0..1.0), rng.random_range(-2.0..2.0)],
    }
}

/// ẏ_io of agent `m` against `o` with the enlarged radius, by finite differences.
fn agent_y_rate(m: &Mover, o: &ObstacleView, p: &AvoidParams) -> f64 {
    let enlarged = o.radius_m + p.margin_m;
    // y depends on the direction of the relative velocity, which turns at |a| / |Δv|. A
    // first difference has little rounding to fear, so h ≤ τ / 1000 here.
    let rel_speed = (o.velocity - m.frame().velocity).norm();
    fd1(H * (rel_speed / (accel(m) + 1e-9)).min(1.0), |t| {
        let (pa, va) = m.at(t);
        let rel = RelativeState::between(pa, va, obstacle_at(o, t), o.velocity);
        Cone::evaluate(&rel, enlarged).unwrap().y_m2
    })
}

/// (predicted −A·U, finite-difference ẏ, scale Σ |c_k u_k|).
fn agent_check(m: &Mover, o: &ObstacleView, row: &AgentObstacleRow) -> (f64, f64, f64) {
    let au = row.coef[0] * m.u[0] + row.coef[1] * m.u[1];
    let scale = (row.coef[0] * m.u[0]).abs() + (row.coef[1] * m.u[1]).abs();
    (-au, agent_y_rate(m, o, &params()), scale)
}

/// A random agent and obstacle; every other one on a collision course (the obstacle placed
/// near the agent's relative path), so that threats are well represented.
fn random_agent_case(rng: &mut Xoshiro256PlusPlus, k: usize) -> (Mover, ObstacleView) {
    let start = Vec2::new(rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0));
    let m = random_mover(rng, start);
    let velocity = Vec2::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
    let radius_m = rng.random_range(0.5..5.0);
    let position = if k.is_multiple_of(2) {
        let rel_v = m.frame().velocity - velocity;
        let side = Vec2::new(-rel_v.y, rel_v.x) * (1.0 / rel_v.norm());
        m.p + rel_v * rng.random_range(0.3..8.0) + side * rng.random_range(-radius_m..radius_m)
    } else {
        m.p + Vec2::from_angle(rng.random_range(-PI..PI)) * rng.random_range(2.0..100.0)
    };
    (m, ObstacleView { position, velocity, radius_m })
}

#[test]
fn the_agent_row_matches_a_finite_difference_of_y_over_random_geometries() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(14);
    let (mut checked, mut threats, mut worst) = (0, 0, 0.0f64);
    for k in 0..4000 {
        let (m, o) = random_agent_case(&mut rng, k);
        let row = match agent_obstacle_row(&m.frame(), &o, &params()) {
            Ok(row) => row,
            Err(AvoidError::HeadOn { .. } | AvoidError::NoRelativeVelocity { .. }) => continue,
            Err(e) => panic!("case {k}: {e}"),
        };
        let (pred, fd, scale) = agent_check(&m, &o, &row);
        let err = (pred - fd).abs() / scale.max(1e-12);
        assert!(
            err <= TOL_AGENT,
            "case {k}: −A·U = {pred} but ẏ = {fd} (relative {err:e}) {row:?} {m:?} {o:?}"
        );
        worst = worst.max(err);
        checked += 1;
        threats += usize::from(row.threatens(params().horizon_s));
    }
    eprintln!("agent row: {checked} geometries, {threats} threats, worst relative error {worst:e}");
    assert!(checked >= 3900 && threats >= 900, "{checked} checked, {threats} threats");
}

/// The miss distance on `outward`'s side at `t`, from the geometry alone: the obstacle's
/// position relative to the agent at closest approach, c = d − (d·ê) ê, along the unit
/// normal to Δv on `outward`'s side (−n̂ on a tie, as the row chooses).
fn miss_on_side(m: &Mover, o: &ObstacleView, outward: Vec2, t: f64) -> f64 {
    let (pa, va) = m.at(t);
    let d = obstacle_at(o, t) - pa;
    let dv = o.velocity - va;
    let e = dv * (1.0 / dv.norm());
    let c = d - e * d.dot(e);
    let n_hat = Vec2::new(-e.y, e.x);
    let side = if n_hat.dot(outward) > 0.0 { n_hat } else { n_hat * -1.0 };
    c.dot(side)
}

#[test]
fn the_miss_distance_row_matches_a_finite_difference_of_the_miss_over_random_geometries() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(15);
    let (mut checked, mut threats, mut head_on, mut worst) = (0, 0, 0, 0.0f64);
    for k in 0..4000 {
        let (mut m, mut o) = random_agent_case(&mut rng, k);
        if k % 10 == 0 {
            // Dead on the agent's relative path: V_θ = 0, where the cone form degenerates.
            let rel_v = m.frame().velocity - o.velocity;
            o.position = m.p + rel_v * rng.random_range(0.5..5.0);
            m.u[0] += 1e-3;
        }
        let outward = Vec2::from_angle(rng.random_range(-PI..PI));
        let row = match agent_miss_row(&m.frame(), &o, &params(), outward) {
            Ok(row) => row,
            Err(AvoidError::NoRelativeVelocity { .. }) => continue,
            Err(e) => panic!("case {k}: {e}"),
        };
        let enlarged = o.radius_m + params().margin_m;
        let miss0 = miss_on_side(&m, &o, outward, 0.0);
        assert!(
            (row.miss_m - miss0).abs() <= 1e-9 * (1.0 + miss0.abs()),
            "case {k}: {} vs {miss0}",
            row.miss_m
        );
        let reference = (enlarged * enlarged + params().w_agent_m2).sqrt();
        assert!((row.rhs - params().k_agent * (miss0 - reference)).abs() <= 1e-9 * (1.0 + row.rhs.abs()));
        let rel_speed = (o.velocity - m.frame().velocity).norm();
        let h = H * (rel_speed / (accel(&m) + 1e-9)).min(1.0);
        // The side is chosen by sign(n̂·outward): skip the measure-zero cases where it flips
        // within the difference's steps.
        let side = |t: f64| {
            let dv = o.velocity - m.at(t).1;
            Vec2::new(-dv.y, dv.x).dot(outward) > 0.0
        };
        if side(-h) != side(h) {
            continue;
        }
        let fd = fd1(h, |t| miss_on_side(&m, &o, outward, t));
        let au = row.coef[0] * m.u[0] + row.coef[1] * m.u[1];
        let scale = (row.coef[0] * m.u[0]).abs() + (row.coef[1] * m.u[1]).abs();
        // The difference's own rounding: a few ulps of the miss over the step.
        let rounding = 1e-14 * (1.0 + miss0.abs()) / h;
        let err = (au + fd).abs() / (scale + rounding).max(1e-12);
        assert!(
            err <= TOL_MISS,
            "case {k}: A·U = {au} but −σ ḃ = {} (relative {err:e}) {row:?} {m:?} {o:?}",
            -fd
        );
        worst = worst.max(err);
        checked += 1;
        threats += usize::from(row.threatens(params().horizon_s));
        head_on += usize::from(k % 10 == 0);
    }
    eprintln!("miss row: {checked} geometries, {threats} threats, {head_on} head-on, worst {worst:e}");
    assert!(checked >= 3900 && threats >= 900 && head_on >= 390, "{checked} checked, {threats} threats");
}

/// A random formation of 3 to 8 agents flying roughly one way, as a caging swarm does, with
/// random weights λ summing to 1, and its agents' frames.
fn random_formation(rng: &mut Xoshiro256PlusPlus) -> (Vec<Mover>, Vec<f64>, Vec<AgentFrame>) {
    let n = rng.random_range(3..9);
    let centre = Vec2::new(rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0));
    let heading = rng.random_range(-PI..PI);
    let movers: Vec<Mover> = (0..n)
        .map(|_| {
            let p = centre + Vec2::new(rng.random_range(-15.0..15.0), rng.random_range(-15.0..15.0));
            let mut m = random_mover(rng, p);
            m.heading_rad = heading + rng.random_range(-0.6..0.6);
            m
        })
        .collect();
    let raw: Vec<f64> = (0..n).map(|_| rng.random_range(0.2..1.0)).collect();
    let total: f64 = raw.iter().sum();
    let lambda: Vec<f64> = raw.iter().map(|w| w / total).collect();
    let frames: Vec<AgentFrame> = movers.iter().map(Mover::frame).collect();
    (movers, lambda, frames)
}

/// X = Σ λ_i p_i and v_X = Σ λ_i v_i of `movers` at `t` under their true motion.
fn formation_at(movers: &[Mover], lambda: &[f64], t: f64) -> (Vec2, Vec2) {
    movers.iter().zip(lambda).fold((Vec2::ZERO, Vec2::ZERO), |(x, v), (m, &l)| {
        let (p, vel) = m.at(t);
        (x + p * l, v + vel * l)
    })
}

/// X's signed miss b = (d × Δv) / |Δv| (d = p_o − X, Δv = v_o − v_X) at `t`, from the
/// geometry alone.
fn formation_miss(movers: &[Mover], lambda: &[f64], o: &ObstacleView, t: f64) -> f64 {
    let (x, v_x) = formation_at(movers, lambda, t);
    let dv = o.velocity - v_x;
    (obstacle_at(o, t) - x).cross(dv) / dv.norm()
}

/// A formation row's A·U on X's true motion against −σ ḃ, b by a central difference over a
/// step scaled to that motion: (A·U, −σ ḃ, their relative difference, scaled by the row's
/// terms and the difference's rounding).
fn formation_row_fd_error(
    movers: &[Mover],
    lambda: &[f64],
    o: &ObstacleView,
    coef: &[f64],
    sigma: f64,
    b0: f64,
) -> (f64, f64, f64) {
    let (_, v_x) = formation_at(movers, lambda, 0.0);
    let accel_x = movers.iter().zip(lambda).map(|(m, l)| l * accel(m)).sum::<f64>();
    let h = H * ((o.velocity - v_x).norm() / (accel_x + 1e-9)).min(1.0);
    let fd = fd1(h, |t| formation_miss(movers, lambda, o, t));
    let au: f64 = coef.chunks_exact(2).zip(movers).map(|(c, m)| c[0] * m.u[0] + c[1] * m.u[1]).sum();
    let scale: f64 =
        coef.chunks_exact(2).zip(movers).map(|(c, m)| (c[0] * m.u[0]).abs() + (c[1] * m.u[1]).abs()).sum();
    let rounding = 1e-14 * (1.0 + b0.abs()) / h;
    (au, -sigma * fd, (au + sigma * fd).abs() / (scale + rounding).max(1e-12))
}

/// A random formation ([`random_formation`]), its X and v_X at t = 0, and an obstacle of
/// random velocity and radius: `ahead`, on X's relative path within a formation's width;
/// else 20–120 m from X in any direction.
struct FormationCase {
    movers: Vec<Mover>,
    lambda: Vec<f64>,
    frames: Vec<AgentFrame>,
    x: Vec2,
    v_x: Vec2,
    o: ObstacleView,
}

fn formation_case(rng: &mut Xoshiro256PlusPlus, ahead: bool) -> FormationCase {
    let (movers, lambda, frames) = random_formation(rng);
    let (x, v_x) = formation_at(&movers, &lambda, 0.0);
    let velocity = Vec2::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
    let radius_m = rng.random_range(0.5..5.0);
    let rel_v = v_x - velocity;
    let position = if ahead {
        let side = Vec2::new(-rel_v.y, rel_v.x) * (1.0 / rel_v.norm());
        x + rel_v * rng.random_range(0.5..6.0) + side * rng.random_range(-20.0..20.0)
    } else {
        x + Vec2::from_angle(rng.random_range(-PI..PI)) * rng.random_range(20.0..120.0)
    };
    FormationCase { movers, lambda, frames, x, v_x, o: ObstacleView { position, velocity, radius_m } }
}

#[test]
fn the_formation_row_matches_a_finite_difference_of_x_s_miss_over_random_formations() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(16);
    let (mut checked, mut threats, mut worst) = (0, 0, 0.0f64);
    for k in 0..2000u32 {
        // Every other obstacle ahead of X on its relative path, within a formation's width.
        let FormationCase { movers, lambda, frames, x, v_x, o } =
            formation_case(&mut rng, k.is_multiple_of(2));
        let mut coef = vec![0.0; 2 * movers.len()];
        let row = match formation_miss_row(&frames, &lambda, &o, &params(), 4.0, &mut coef) {
            Ok(row) => row,
            Err(AvoidError::NoRelativeVelocity { .. }) => continue,
            Err(e) => panic!("case {k}: {e}"),
        };
        // The row's geometry against the definitions: σ b, and R̄_o + ρ_σ with ρ_σ the
        // largest σ (δ_i × Δv̂) over the agents.
        let b0 = formation_miss(&movers, &lambda, &o, 0.0);
        assert!((row.miss_m - row.sigma * b0).abs() <= 1e-9 * (1.0 + b0.abs()), "case {k}");
        let dv_hat = (o.velocity - v_x) * (1.0 / (o.velocity - v_x).norm());
        let rho = movers.iter().map(|m| row.sigma * (m.p - x).cross(dv_hat)).fold(0.0f64, f64::max);
        let enlarged = o.radius_m + params().margin_m;
        assert!((row.needed_m - (enlarged + rho)).abs() <= 1e-9 * row.needed_m, "case {k}");
        // The side asks the least: the other side's deficit is no smaller.
        let rho_other = movers.iter().map(|m| -row.sigma * (m.p - x).cross(dv_hat)).fold(0.0f64, f64::max);
        assert!(enlarged + rho - row.sigma * b0 <= enlarged + rho_other + row.sigma * b0 + 1e-9, "case {k}");
        let (au, want, err) = formation_row_fd_error(&movers, &lambda, &o, &coef, row.sigma, b0);
        assert!(err <= TOL_MISS, "case {k}: A·U = {au} but −σ ḃ = {want} (relative {err:e}) {row:?}");
        worst = worst.max(err);
        checked += 1;
        threats += usize::from(row.threatens(8.0));
    }
    eprintln!("formation row: {checked} formations, {threats} threats, worst relative error {worst:e}");
    assert!(checked >= 1950 && threats >= 300, "{checked} checked, {threats} threats");
}

#[test]
fn the_formation_row_on_a_given_side_matches_a_finite_difference_of_x_s_miss_on_that_side() {
    // §3b: the row on the side a group takes, here always the side that asks it the more,
    // against −σ ḃ on X's true motion; the deficits and width against the definitions.
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(17);
    let (mut checked, mut flipped_threats, mut worst) = (0, 0, 0.0f64);
    for k in 0..2000u32 {
        let FormationCase { movers, lambda, frames, x, v_x, o } = formation_case(&mut rng, true);
        let n = movers.len();
        let (mut own_coef, mut coef) = (vec![0.0; 2 * n], vec![0.0; 2 * n]);
        let own = match formation_miss_row(&frames, &lambda, &o, &params(), 4.0, &mut own_coef) {
            Ok(row) => row,
            Err(AvoidError::NoRelativeVelocity { .. }) => continue,
            Err(e) => panic!("case {k}: {e}"),
        };
        let sigma = -own.sigma;
        let row =
            formation_miss_row_on(&frames, &lambda, &o, &params(), 4.0, Some(sigma), &mut coef).unwrap();
        assert_eq!(row.sigma, sigma, "case {k}");
        // The same side as asked of the free row gives the free row, to the bit.
        let mut same = vec![0.0; 2 * n];
        let again =
            formation_miss_row_on(&frames, &lambda, &o, &params(), 4.0, Some(own.sigma), &mut same).unwrap();
        assert_eq!((again, &same), (own, &own_coef), "case {k}");
        // Deficits and width from the geometry.
        let b0 = formation_miss(&movers, &lambda, &o, 0.0);
        let dv_hat = (o.velocity - v_x) * (1.0 / (o.velocity - v_x).norm());
        let plus = movers.iter().map(|m| (m.p - x).cross(dv_hat)).fold(0.0f64, f64::max);
        let minus = movers.iter().map(|m| -(m.p - x).cross(dv_hat)).fold(0.0f64, f64::max);
        let enlarged = o.radius_m + params().margin_m;
        let tol = 1e-9 * (1.0 + enlarged + plus + minus + b0.abs());
        assert!((row.deficits_m[0] - (enlarged + plus - b0)).abs() <= tol, "case {k}");
        assert!((row.deficits_m[1] - (enlarged + minus + b0)).abs() <= tol, "case {k}");
        assert!((row.width_m - (plus + minus)).abs() <= tol, "case {k}");
        let rho = if sigma > 0.0 { plus } else { minus };
        assert!((row.needed_m - (enlarged + rho)).abs() <= tol, "case {k}");
        assert!((row.miss_m - sigma * b0).abs() <= tol, "case {k}");
        // On the other side the deficit is the larger: a threat of the free row stays one.
        if own.threatens(8.0) {
            assert!(row.threatens(8.0), "case {k}: {own:?} {row:?}");
            flipped_threats += 1;
        }
        let (au, want, err) = formation_row_fd_error(&movers, &lambda, &o, &coef, sigma, b0);
        assert!(err <= TOL_MISS, "case {k}: A·U = {au} but −σ ḃ = {want} (relative {err:e})");
        worst = worst.max(err);
        checked += 1;
    }
    eprintln!("formation row on a side: {checked} formations, {flipped_threats} threats, worst {worst:e}");
    assert!(checked >= 1950 && flipped_threats >= 300, "{checked} checked, {flipped_threats} threats");
}

/// A random link (foot strictly inside, |h| ≥ 0.5 m) and an obstacle.
fn random_link_case(rng: &mut Xoshiro256PlusPlus) -> (Mover, Mover, ObstacleView) {
    let pi = Vec2::new(rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0));
    let e = Vec2::from_angle(rng.random_range(-PI..PI));
    let len = rng.random_range(2.0..30.0);
    let n = Vec2::new(-e.y, e.x);
    let h = rng.random_range(0.5..30.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let position = pi + e * (len * rng.random_range(0.05..0.95)) + n * h;
    let o = ObstacleView {
        position,
        velocity: Vec2::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0)),
        radius_m: rng.random_range(0.5..5.0),
    };
    (random_mover(rng, pi), random_mover(rng, pi + e * len), o)
}

/// The clearance of the link (a, b) from `o` at `t`, by lasso_core's segment distance (the
/// clamped projection, independent of the row's cross product).
fn link_clearance(a: &Mover, b: &Mover, o: &ObstacleView, t: f64) -> f64 {
    segment_point_distance_m(a.at(t).0, b.at(t).0, obstacle_at(o, t)) - (o.radius_m + params().margin_m)
}

/// The step for a link case: the link turns at ω and sweeps its length at |Ḋ| / L, and the
/// agents' velocities turn at |a| / V.
fn link_step(a: &Mover, b: &Mover, o: &ObstacleView) -> f64 {
    let (fa, fb) = (a.frame(), b.frame());
    let len = (fb.position - fa.position).norm();
    let rates = [
        (fb.velocity - fa.velocity).norm() / len,
        (o.velocity - fa.velocity).norm() / len,
        accel(a) / a.speed_mps,
        accel(b) / b.speed_mps,
    ];
    step_for(1.0 / rates.iter().fold(1e-9f64, |x, &y| x.max(y)))
}

/// Whether the foot of the perpendicular stays strictly inside the link over ±h (else the
/// clearance is the end agent's, and the link row does not claim it).
fn foot_stays_inside(a: &Mover, b: &Mover, o: &ObstacleView, h: f64) -> bool {
    [-h, -h / 2.0, h / 2.0, h].iter().all(|&t| {
        let (pa, pb) = (a.at(t).0, b.at(t).0);
        let mu = (obstacle_at(o, t) - pa).dot(pb - pa) / (pb - pa).norm_sq();
        0.0 < mu && mu < 1.0
    })
}

/// (A·U, scale Σ |c_k u_k| + |drift|) of a link row.
fn link_au(a: &Mover, b: &Mover, row: &LinkObstacleRow) -> (f64, f64) {
    let terms =
        [row.coef_i[0] * a.u[0], row.coef_i[1] * a.u[1], row.coef_j[0] * b.u[0], row.coef_j[1] * b.u[1]];
    (terms.iter().sum(), terms.iter().map(|x| x.abs()).sum::<f64>() + row.drift_mps2.abs())
}

#[test]
fn the_link_row_matches_finite_differences_of_the_clearance_over_random_geometries() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(13);
    let (mut checked, mut threats, mut worst_rate, mut worst_accel) = (0, 0, 0.0f64, 0.0f64);
    for k in 0..4000 {
        let (a, b, o) = random_link_case(&mut rng);
        let Ok(LinkFoot::Inside(row)) = link_obstacle_row(&a.frame(), &b.frame(), &o, &params()) else {
            panic!("case {k}: the foot was placed inside the link");
        };
        let h = link_step(&a, &b, &o);
        if !foot_stays_inside(&a, &b, &o, h) {
            continue;
        }
        let d0 = link_clearance(&a, &b, &o, 0.0);
        assert!(
            (row.clearance_m - d0).abs() <= 1e-12 * (1.0 + d0.abs()),
            "case {k}: d = {} vs {d0}",
            row.clearance_m
        );
        let rate = fd1(h, |t| link_clearance(&a, &b, &o, t));
        let rate_scale =
            (b.frame().velocity - a.frame().velocity).norm() + (o.velocity - a.frame().velocity).norm();
        let err = (row.clearance_rate_mps - rate).abs() / rate_scale;
        assert!(
            err <= TOL_LINK,
            "case {k}: ḋ = {} but finite difference {rate} {row:?} {a:?} {b:?} {o:?}",
            row.clearance_rate_mps
        );
        worst_rate = worst_rate.max(err);
        let (au, scale) = link_au(&a, &b, &row);
        let accel = fd2(h, |t| link_clearance(&a, &b, &o, t));
        let err = (row.drift_mps2 - au - accel).abs() / scale;
        assert!(
            err <= TOL_LINK,
            "case {k}: σκ − A·U = {} but d̈ = {accel} (relative {err:e})",
            row.drift_mps2 - au
        );
        worst_accel = worst_accel.max(err);
        threats += usize::from(row.threatens(params().link_clearance_ref_m, params().horizon_s));
        checked += 1;
    }
    eprintln!(
        "link row: {checked} geometries, {threats} threats, worst relative error ḋ {worst_rate:e}, d̈ {worst_accel:e}"
    );
    assert!(checked >= 3900 && threats >= 200, "{checked} checked, {threats} threats");
}

/// The law the link row asks for, d̈ = −K₁ ḋ − K₂ (d − d_ref), holds for any controls that
/// satisfy the row: here the minimum-norm ones, applied to the true motion.
#[test]
fn controls_that_satisfy_the_link_row_give_its_second_order_law() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
    let p = params();
    let mut checked = 0;
    for k in 0..1000 {
        let (mut a, mut b, o) = random_link_case(&mut rng);
        let Ok(LinkFoot::Inside(row)) = link_obstacle_row(&a.frame(), &b.frame(), &o, &p) else { panic!() };
        let c = [row.coef_i[0], row.coef_i[1], row.coef_j[0], row.coef_j[1]];
        let norm_sq: f64 = c.iter().map(|x| x * x).sum();
        let u: Vec<f64> = c.iter().map(|x| x * row.rhs / norm_sq).collect();
        (a.u, b.u) = ([u[0], u[1]], [u[2], u[3]]);
        // Beyond 1e3 m/s² the engine declares divergence (SPEC §11) and never applies a law.
        if accel(&a).max(accel(&b)) > lasso_core::DIVERGENCE_ACCEL_MPS2 {
            continue;
        }
        checked += 1;
        let h = link_step(&a, &b, &o);
        if !foot_stays_inside(&a, &b, &o, h) {
            continue;
        }
        let accel = fd2(h, |t| link_clearance(&a, &b, &o, t));
        let law =
            -p.k1_link * row.clearance_rate_mps - p.k2_link * (row.clearance_m - p.link_clearance_ref_m);
        let scale =
            row.rhs.abs() + row.drift_mps2.abs() + u.iter().zip(c).map(|(u, c)| (u * c).abs()).sum::<f64>();
        assert!(
            (accel - law).abs() <= TOL_LINK * scale,
            "case {k}: d̈ = {accel}, law {law}, h {h:e}, u {u:?}"
        );
    }
    assert!(checked >= 800, "{checked} checked");
}

/// A fixed, generic geometry: agent row and link row, neither degenerate.
fn generic() -> (Mover, Mover, ObstacleView) {
    let a = Mover { p: Vec2::new(0.0, 0.0), speed_mps: 10.0, heading_rad: 0.3, u: [0.4, -0.8] };
    let b = Mover { p: Vec2::new(12.0, -3.0), speed_mps: 8.0, heading_rad: 0.6, u: [-0.3, 1.1] };
    let o = ObstacleView { position: Vec2::new(20.0, 9.0), velocity: Vec2::new(-1.0, 0.5), radius_m: 2.0 };
    (a, b, o)
}

#[test]
fn a_deliberately_wrong_sign_fails_the_same_checks() {
    let (a, b, o) = generic();
    let mut row = agent_obstacle_row(&a.frame(), &o, &params()).unwrap();
    let (pred, fd, scale) = agent_check(&a, &o, &row);
    assert!((pred - fd).abs() <= TOL_AGENT * scale, "the right row passes: {pred} vs {fd}");
    row.coef[0] = -row.coef[0];
    let (pred, fd, scale) = agent_check(&a, &o, &row);
    assert!((pred - fd).abs() > 1e3 * TOL_AGENT * scale, "a flipped u_α coefficient still passed");

    let o_link = ObstacleView { position: Vec2::new(5.0, 4.0), ..o };
    let Ok(LinkFoot::Inside(row)) = link_obstacle_row(&a.frame(), &b.frame(), &o_link, &params()) else {
        panic!()
    };
    let accel = fd2(link_step(&a, &b, &o_link), |t| link_clearance(&a, &b, &o_link, t));
    let (au, scale) = link_au(&a, &b, &row);
    assert!((row.drift_mps2 - au - accel).abs() <= TOL_LINK * scale, "the right row passes");
    let mut flipped = row;
    flipped.coef_j[0] = -flipped.coef_j[0];
    let (au, scale) = link_au(&a, &b, &flipped);
    assert!((row.drift_mps2 - au - accel).abs() > 1e3 * TOL_LINK * scale, "a flipped u_α,j still passed");
    let (au, scale) = link_au(&a, &b, &row);
    assert!(
        accel.abs() > 1e3 * TOL_LINK * scale && (-au - accel).abs() > 1e3 * TOL_LINK * scale,
        "the drift matters"
    );
}

fn straight(p: Vec2, speed_mps: f64, heading_rad: f64) -> AgentFrame {
    AgentFrame::of(&AgentKin { position: p, speed_mps, heading_rad })
}

#[test]
fn a_free_field_gives_no_rows() {
    let frames: Vec<AgentFrame> =
        (0..4).map(|i| straight(Vec2::new(0.0, 10.0 * i as f64), 10.0, 0.0)).collect();
    assert_eq!(avoidance_rows(&frames, &[], &params()).count(), 0);
    // Obstacles behind the formation, beside it, and far ahead outside the horizon.
    let field = [
        ObstacleView { position: Vec2::new(-20.0, 15.0), velocity: Vec2::ZERO, radius_m: 3.0 },
        ObstacleView { position: Vec2::new(30.0, 60.0), velocity: Vec2::ZERO, radius_m: 3.0 },
        ObstacleView { position: Vec2::new(500.0, 12.0), velocity: Vec2::ZERO, radius_m: 3.0 },
    ];
    let rows: Vec<_> = avoidance_rows(&frames, &field, &params()).collect();
    assert!(rows.is_empty(), "{rows:?}");
}

#[test]
fn obstacles_ahead_inside_the_horizon_enter_the_rows_of_what_they_threaten() {
    // Four agents abreast at x = 0, y = 0, 10, 20, 30, all moving +x at 10 m/s.
    let frames: Vec<AgentFrame> =
        (0..4).map(|i| straight(Vec2::new(0.0, 10.0 * i as f64), 10.0, 0.0)).collect();
    // 20 m ahead, 0.5 m off agent 2's path (0-based 1): t_ca = 2 s < 4 s. It lies in the
    // sweep of the link from agent 2 to agent 3 too (foot at μ = 0.05, closing at 10 m/s).
    let ahead = [ObstacleView { position: Vec2::new(20.0, 10.5), velocity: Vec2::ZERO, radius_m: 2.0 }];
    let rows: Vec<_> = avoidance_rows(&frames, &ahead, &params()).collect::<Result<_, _>>().unwrap();
    assert!(
        matches!(
            rows.as_slice(),
            [AvoidRow::Agent { agent: 1, obstacle: 0, .. }, AvoidRow::Link { first: 1, obstacle: 0, .. }]
        ),
        "{rows:?}"
    );
    // Midway between agents 1 and 2, 5 m ahead of their link and closing at 3 m/s: only
    // the link (the agents' predicted miss distances are 5 m > R̄_o = 1.5 m).
    let closing =
        [ObstacleView { position: Vec2::new(5.0, 5.0), velocity: Vec2::new(7.0, 0.0), radius_m: 0.5 }];
    let rows: Vec<_> = avoidance_rows(&frames, &closing, &params()).collect::<Result<_, _>>().unwrap();
    assert!(matches!(rows.as_slice(), [AvoidRow::Link { first: 0, obstacle: 0, .. }]), "{rows:?}");
    // The same obstacle drawing away from the link (ḋ > 0) is no threat at all.
    let opening = [ObstacleView { velocity: Vec2::new(13.0, 0.0), ..closing[0] }];
    assert_eq!(avoidance_rows(&frames, &opening, &params()).count(), 0);
}

#[test]
fn an_agent_moving_away_is_no_threat_whatever_y() {
    let o = ObstacleView { position: Vec2::new(5.0, 0.3), velocity: Vec2::ZERO, radius_m: 2.0 };
    let away = agent_obstacle_row(&straight(Vec2::ZERO, 10.0, PI), &o, &params()).unwrap();
    assert!(away.y_m2 < 0.0 && away.v_r_mps > 0.0 && !away.threatens(params().horizon_s), "{away:?}");
    let toward = agent_obstacle_row(&straight(Vec2::ZERO, 10.0, 0.0), &o, &params()).unwrap();
    assert!(toward.threatens(params().horizon_s), "{toward:?}");
    // The look-ahead: the same course from 200 m out, t_ca ≈ 20 s, does not enter yet.
    let far = ObstacleView { position: Vec2::new(200.0, 0.3), ..o };
    let early = agent_obstacle_row(&straight(Vec2::ZERO, 10.0, 0.0), &far, &params()).unwrap();
    assert!(early.y_m2 < 0.0 && early.v_r_mps < 0.0 && (early.time_to_closest_s - 20.0).abs() < 1e-3);
    assert!(!early.threatens(params().horizon_s));
}

#[test]
fn degenerate_geometries_are_errors_not_nans() {
    let p = params();
    // The agent moves with the obstacle: V_r² + V_θ² = 0.
    let with = ObstacleView { position: Vec2::new(3.0, 1.0), velocity: Vec2::new(10.0, 0.0), radius_m: 2.0 };
    let agent = straight(Vec2::ZERO, 10.0, 0.0);
    assert!(matches!(agent_obstacle_row(&agent, &with, &p), Err(AvoidError::NoRelativeVelocity { .. })));
    let rows: Vec<_> = avoidance_rows(&[agent], &[with], &p).collect();
    assert!(
        matches!(rows.as_slice(), [Err(AvoidFailure { agent: 0, link: false, obstacle: 0, .. })]),
        "{rows:?}"
    );
    // Dead ahead: the head-on singularity.
    let ahead = ObstacleView { position: Vec2::new(20.0, 0.0), velocity: Vec2::ZERO, radius_m: 2.0 };
    assert!(matches!(agent_obstacle_row(&agent, &ahead, &p), Err(AvoidError::HeadOn { .. })));
    // ... but straight away from it is simply no threat.
    assert!(!agent_obstacle_row(&straight(Vec2::ZERO, 10.0, PI), &ahead, &p).unwrap().threatens(p.horizon_s));
    let on_centre = ObstacleView { position: Vec2::ZERO, ..ahead };
    assert_eq!(agent_obstacle_row(&agent, &on_centre, &p), Err(AvoidError::AtCentre));
    let nan = ObstacleView { radius_m: f64::NAN, ..ahead };
    assert_eq!(agent_obstacle_row(&agent, &nan, &p), Err(AvoidError::NonFinite));
    // Links: zero length, centre on the rope, non-finite.
    let b = straight(Vec2::new(10.0, 0.0), 10.0, 0.0);
    assert_eq!(link_obstacle_row(&agent, &agent, &ahead, &p), Err(AvoidError::DegenerateLink));
    let on_rope = ObstacleView { position: Vec2::new(4.0, 0.0), ..ahead };
    assert_eq!(link_obstacle_row(&agent, &b, &on_rope, &p), Err(AvoidError::CentreOnLink));
    assert_eq!(link_obstacle_row(&agent, &b, &nan, &p), Err(AvoidError::NonFinite));
}

#[test]
fn a_foot_outside_the_link_hands_over_to_the_end_agent() {
    let (a, b) = (straight(Vec2::ZERO, 10.0, 0.0), straight(Vec2::new(10.0, 0.0), 10.0, 0.0));
    let o = |x: f64| ObstacleView { position: Vec2::new(x, 3.0), velocity: Vec2::ZERO, radius_m: 1.0 };
    assert_eq!(link_obstacle_row(&a, &b, &o(-2.0), &params()), Ok(LinkFoot::AtAgent(LinkEnd::First)));
    assert_eq!(link_obstacle_row(&a, &b, &o(12.0), &params()), Ok(LinkFoot::AtAgent(LinkEnd::Second)));
    assert!(matches!(link_obstacle_row(&a, &b, &o(5.0), &params()), Ok(LinkFoot::Inside(_))));
}

/// Integrates one agent under the agent row alone (minimum-norm controls while it threatens,
/// none otherwise) past a static obstacle on its path; returns the smallest gap to the true
/// disc (R_o, not R̄_o).
fn pass_obstacle(avoid: bool) -> f64 {
    let p = params();
    let o = ObstacleView { position: Vec2::new(40.0, 0.5), velocity: Vec2::ZERO, radius_m: 2.0 };
    let mut m = Mover { p: Vec2::ZERO, speed_mps: 10.0, heading_rad: 0.0, u: [0.0; 2] };
    let dt = 1e-3;
    let mut closest = f64::INFINITY;
    for _ in 0..8000 {
        m.u = [0.0; 2];
        if avoid {
            let row = agent_obstacle_row(&m.frame(), &o, &p).unwrap();
            if row.threatens(p.horizon_s) {
                let norm_sq = row.coef[0] * row.coef[0] + row.coef[1] * row.coef[1];
                m.u = [row.coef[0] * row.rhs / norm_sq, row.coef[1] * row.rhs / norm_sq];
            }
        }
        let (pos, vel) = m.at(dt);
        (m.p, m.speed_mps, m.heading_rad) = (pos, vel.norm(), vel.angle());
        closest = closest.min((m.p - o.position).norm() - o.radius_m);
    }
    closest
}

#[test]
fn the_agent_row_alone_steers_an_agent_clear_of_an_obstacle_on_its_path() {
    let without = pass_obstacle(false);
    assert!(without < 0.0, "the uncontrolled agent hits the disc (gap {without} m)");
    let with = pass_obstacle(true);
    assert!(with > 0.5 * params().margin_m, "the avoiding agent keeps most of the margin (gap {with} m)");
}

/// V_r of the target seen from X = Σ λ_i p_i, both on their true motion at `t`.
fn closing_speed_at(movers: &[Mover], lambda: &[f64], target: &Mover, t: f64) -> f64 {
    let (x, v_x) = formation_at(movers, lambda, t);
    let (p_b, v_b) = target.at(t);
    let d = p_b - x;
    (v_b - v_x).dot(d * (1.0 / d.norm()))
}

#[test]
fn the_closing_row_matches_a_finite_difference_of_x_s_closing_speed_over_random_formations() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(17);
    let (mut checked, mut threats, mut worst) = (0, 0, 0.0f64);
    for k in 0..2000u32 {
        let (movers, lambda, frames) = random_formation(&mut rng);
        // The target: constant speed, turning at a_B / V_B (SPEC §1), 10 to 200 m off.
        let (x, _) = formation_at(&movers, &lambda, 0.0);
        let speed_b = rng.random_range(1.0..10.0);
        let a_b = if k.is_multiple_of(3) { 0.0 } else { rng.random_range(-2.0..2.0) };
        let target = Mover {
            p: x + Vec2::from_angle(rng.random_range(-PI..PI)) * rng.random_range(10.0..200.0),
            speed_mps: speed_b,
            heading_rad: rng.random_range(-PI..PI),
            u: [a_b / speed_b, 0.0],
        };
        let (p_b, v_b) = target.at(0.0);
        let view = TargetView { position: p_b, velocity: v_b, lateral_accel_mps2: a_b, radius_m: 5.0 };
        let mut coef = vec![0.0; 2 * movers.len()];
        // K_c = 0, V_c = 0: the right side is −(V_θ² / r + a_B·e_r), the drift of V̇_r.
        let row = closing_row(&frames, &lambda, &view, 0.0, 0.0, &mut coef).expect("a regular geometry");
        let v_r0 = closing_speed_at(&movers, &lambda, &target, 0.0);
        assert!((row.v_r_mps - v_r0).abs() <= 1e-9 * (1.0 + v_r0.abs()), "case {k}");
        // V̇_r = V_θ² / r + a_B·e_r + A·U on the true motion.
        let accel_x = movers.iter().zip(&lambda).map(|(m, l)| l * accel(m)).sum::<f64>() + a_b.abs();
        let rel = (v_b - formation_at(&movers, &lambda, 0.0).1).norm();
        let h = H * (rel / (accel_x + 1e-9)).min(1.0);
        let fd = fd1(h, |t| closing_speed_at(&movers, &lambda, &target, t));
        let au: f64 = coef.chunks_exact(2).zip(&movers).map(|(c, m)| c[0] * m.u[0] + c[1] * m.u[1]).sum();
        let scale: f64 = coef
            .chunks_exact(2)
            .zip(&movers)
            .map(|(c, m)| (c[0] * m.u[0]).abs() + (c[1] * m.u[1]).abs())
            .sum::<f64>()
            + row.rhs.abs();
        let rounding = 1e-14 * (1.0 + v_r0.abs()) / h;
        let err = (au - row.rhs - fd).abs() / (scale + rounding).max(1e-12);
        assert!(err <= TOL_MISS, "case {k}: A·U − rhs = {} but V̇_r = {fd} (relative {err:e})", au - row.rhs);
        worst = worst.max(err);
        // With K_c and V_c the right side moves by −K_c (V_r + V_c), nothing else.
        let (v_c, k_c) = (rng.random_range(0.0..8.0), rng.random_range(0.1..3.0));
        let mut coef2 = vec![0.0; 2 * movers.len()];
        let gated = closing_row(&frames, &lambda, &view, v_c, k_c, &mut coef2).expect("a regular geometry");
        assert_eq!(coef, coef2, "case {k}");
        let expected = row.rhs - k_c * (v_r0 + v_c);
        assert!((gated.rhs - expected).abs() <= 1e-12 * (1.0 + expected.abs()), "case {k}");
        assert_eq!(gated.threatens(), v_r0 > -v_c, "case {k}");
        threats += usize::from(gated.threatens());
        checked += 1;
    }
    eprintln!("closing row: {checked} formations, {threats} threats, worst relative error {worst:e}");
    assert!(checked == 2000 && (300..=1900).contains(&threats), "{checked} checked, {threats} threats");
}

#[test]
fn the_closing_row_refuses_x_on_the_target_s_centre() {
    let m = Mover { p: Vec2::new(1.0, 2.0), speed_mps: 5.0, heading_rad: 0.3, u: [0.0; 2] };
    let view = TargetView {
        position: Vec2::new(1.0, 2.0),
        velocity: Vec2::new(5.0, 0.0),
        lateral_accel_mps2: 0.1,
        radius_m: 5.0,
    };
    let mut coef = vec![0.0; 2];
    assert_eq!(closing_row(&[m.frame()], &[1.0], &view, 3.0, 1.0, &mut coef), Err(AvoidError::AtCentre));
}

#[test]
fn the_open_end_floor_rows_match_a_finite_difference_of_the_open_end_s_length() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(18);
    let (mut checked, mut threats, mut worst) = (0, 0, 0.0f64);
    let length = |a: &Mover, b: &Mover, t: f64| (b.at(t).0 - a.at(t).0).norm();
    for k in 0..4000u32 {
        let p1 = Vec2::new(rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0));
        let first = random_mover(&mut rng, p1);
        let pn = p1 + Vec2::from_angle(rng.random_range(-PI..PI)) * rng.random_range(2.0..40.0);
        let last = random_mover(&mut rng, pn);
        let view = TargetView {
            position: first.p + Vec2::new(rng.random_range(-60.0..60.0), rng.random_range(-60.0..60.0)),
            velocity: Vec2::from_angle(rng.random_range(-PI..PI)) * rng.random_range(0.0..8.0),
            lateral_accel_mps2: 0.0,
            radius_m: 5.0,
        };
        let (min_m, k1, k2) =
            (rng.random_range(2.0..15.0), rng.random_range(0.5..3.0), rng.random_range(0.2..2.0));
        let rows = mouth_rows(&first.frame(), &last.frame(), &view, min_m, k1, k2).expect("a regular pair");
        // The geometry against its definitions.
        let r0 = length(&first, &last, 0.0);
        assert!((rows.length_m - r0).abs() <= 1e-12 * r0, "case {k}");
        let mid = |t: f64| (first.at(t).0 + last.at(t).0) * 0.5;
        let rho = |t: f64| (view.position + view.velocity * t - mid(t)).norm();
        assert!((rows.target_to_mouth_m - rho(0.0)).abs() <= 1e-9 * (1.0 + rho(0.0)), "case {k}");
        let tau = (last.at(0.0).1 - first.at(0.0).1).norm() / (accel(&first) + accel(&last) + 1e-9);
        let h = step_for(tau.min(0.1));
        let rate = fd1(h, |t| length(&first, &last, t));
        assert!(
            (rows.rate_mps - rate).abs() <= 1e-7 * (1.0 + rate.abs()),
            "case {k}: {} vs {rate}",
            rows.rate_mps
        );
        let rho_rate = fd1(h, rho);
        assert!(
            (rows.target_to_mouth_rate_mps - rho_rate).abs() <= 1e-6 * (1.0 + rho_rate.abs()),
            "case {k}"
        );
        // r̈ = V_θ² / r − (A_1·U_1 + A_n·U_n) on the true motion.
        let second = fd2(h, |t| length(&first, &last, t));
        let au = rows.coef_first[0] * first.u[0]
            + rows.coef_first[1] * first.u[1]
            + rows.coef_last[0] * last.u[0]
            + rows.coef_last[1] * last.u[1];
        let v_t2 = 2.0 * rows.rhs - k1 * rows.rate_mps - k2 * (rows.length_m - min_m);
        let scale = accel(&first) + accel(&last) + v_t2.abs();
        let rounding = 1e-15 * (1.0 + r0) / (h * h / 4.0);
        let err = (v_t2 - au - second).abs() / (scale + rounding);
        assert!(
            err <= TOL_LINK,
            "case {k}: V_θ²/r − A·U = {} but r̈ = {second} (relative {err:e})",
            v_t2 - au
        );
        worst = worst.max(err);
        // V_θ² / r from the definition: the right side holds the pair's law and nothing else.
        let dv = last.at(0.0).1 - first.at(0.0).1;
        let e = (last.p - first.p) * (1.0 / r0);
        let v_t = e.cross(dv);
        assert!((v_t2 - v_t * v_t / r0).abs() <= 1e-9 * (1.0 + v_t2.abs()), "case {k}");
        // The threat: the target farther than r_min, the open end closing on r_min within the
        // horizon, and sooner than the target comes in.
        let (gap, approach) = (r0 - min_m, rho(0.0) - min_m);
        let sooner = rows.target_to_mouth_rate_mps >= 0.0
            || gap / -rows.rate_mps < approach / -rows.target_to_mouth_rate_mps;
        let expected =
            approach > 0.0 && rows.rate_mps < 0.0 && gap <= -rows.rate_mps * 4.0 && (gap < 0.0 || sooner);
        assert_eq!(rows.threatens(min_m, 4.0), expected, "case {k}: {rows:?}");
        threats += usize::from(expected);
        checked += 1;
    }
    eprintln!("open-end floor: {checked} pairs, {threats} threats, worst relative error {worst:e}");
    assert!(checked == 4000 && threats >= 200, "{checked} checked, {threats} threats");
}

/// The distance floor (§6): ḋ = V_r and d̈ = V_θ² / ρ − A·U on the true unicycle motion,
/// against finite differences of d = |p_o − p_i| − R̄_o, over random geometries; the right
/// side holds the floor's law and nothing else; and the threat is "inside the enlarged disc".
#[test]
fn the_distance_floor_matches_finite_differences_of_the_distance_over_random_geometries() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(19);
    let p = params();
    let (mut checked, mut inside, mut worst) = (0, 0, 0.0f64);
    for k in 0..4000u32 {
        let (m, o) = random_agent_case(&mut rng, k as usize);
        let (k1, k2) = (rng.random_range(0.5..12.0), rng.random_range(0.2..36.0));
        let row = agent_distance_row(&m.frame(), &o, &p, k1, k2).expect("a regular geometry");
        let dist = |t: f64| (obstacle_at(&o, t) - m.at(t).0).norm() - (o.radius_m + p.margin_m);
        let d0 = dist(0.0);
        assert!((row.distance_m - d0).abs() <= 1e-12 * (1.0 + d0.abs()), "case {k}");
        let rel_speed = (o.velocity - m.frame().velocity).norm();
        let rho = d0 + o.radius_m + p.margin_m;
        let h = step_for((rho / (rel_speed + 1e-9)).min(m.speed_mps / (accel(&m) + 1e-9)));
        let rate = fd1(h, dist);
        assert!(
            (row.distance_rate_mps - rate).abs() <= 1e-7 * (1.0 + rel_speed),
            "case {k}: ḋ = {} but finite difference {rate}",
            row.distance_rate_mps
        );
        let second = fd2(h, dist);
        let terms = [row.coef[0] * m.u[0], row.coef[1] * m.u[1]];
        let au: f64 = terms.iter().sum();
        // The rounding of a Richardson second difference of a distance ρ: about 21 ε ρ / h²
        // at worst, 4e-7 m/s² for ρ = 80 m at h = 1 ms (the obstacle 2–100 m off).
        let rounding = 21.0 * f64::EPSILON * (1.0 + rho) / (h * h);
        let scale = terms.iter().map(|x| x.abs()).sum::<f64>() + row.drift_mps2.abs();
        let err = ((row.drift_mps2 - au - second).abs() - rounding).max(0.0) / scale;
        assert!(
            err <= TOL_LINK,
            "case {k}: V_θ²/ρ − A·U = {} but d̈ = {second} (relative {err:e})",
            row.drift_mps2 - au
        );
        worst = worst.max((row.drift_mps2 - au - second).abs() / (scale + rounding));
        // The right side is the floor's law: A·U ≤ rhs ⟺ d̈ ≥ −K₁ ḋ − K₂ (d − d_ref).
        let law = row.drift_mps2 + k1 * rate + k2 * (d0 - p.link_clearance_ref_m);
        assert!((row.rhs - law).abs() <= 1e-6 * (1.0 + law.abs()), "case {k}: {} vs {law}", row.rhs);
        assert_eq!(row.threatens(p.link_clearance_ref_m), d0 < p.link_clearance_ref_m, "case {k}");
        inside += usize::from(row.threatens(p.link_clearance_ref_m));
        checked += 1;
    }
    eprintln!("distance floor: {checked} geometries, {inside} inside, worst relative error d̈ {worst:e}");
    assert!(inside >= 20, "{inside} geometries inside the enlarged disc");
}

/// Controls that hold the floor as an equality give its law on the true motion, and a wrong
/// sign of the coefficients breaks it: d̈ = −K₁ ḋ − K₂ (d − d_ref) for the minimum-norm U.
#[test]
fn controls_on_the_distance_floor_give_its_second_order_law() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(20);
    let p = params();
    let (k1, k2) = (12.0, 36.0);
    for k in 0..500u32 {
        let (mut m, o) = random_agent_case(&mut rng, 2 * k as usize);
        let row = agent_distance_row(&m.frame(), &o, &p, k1, k2).expect("a regular geometry");
        let n2 = row.coef[0] * row.coef[0] + row.coef[1] * row.coef[1];
        m.u = [row.coef[0] * row.rhs / n2, row.coef[1] * row.rhs / n2];
        let dist = |m: &Mover, t: f64| (obstacle_at(&o, t) - m.at(t).0).norm() - (o.radius_m + p.margin_m);
        let rel_speed = (o.velocity - m.frame().velocity).norm();
        let rho = row.distance_m + o.radius_m + p.margin_m;
        let h = step_for((rho / (rel_speed + 1e-9)).min(m.speed_mps / (accel(&m) + 1e-9)));
        let (d, rate, second) = (dist(&m, 0.0), fd1(h, |t| dist(&m, t)), fd2(h, |t| dist(&m, t)));
        let want = -k1 * rate - k2 * (d - p.link_clearance_ref_m);
        let scale = 1.0 + want.abs() + accel(&m) + 32.0 * f64::EPSILON * (1.0 + rho) / (h * h);
        assert!((second - want).abs() <= 1e-5 * scale, "case {k}: d̈ = {second}, law {want}");
        let mut wrong = m;
        wrong.u = [-m.u[0], -m.u[1]];
        let second = fd2(h, |t| dist(&wrong, t));
        if row.rhs.abs() > 1.0 {
            assert!((second - want).abs() > 1e-3 * scale, "case {k}: a flipped sign also gave the law");
        }
    }
}

/// The stopping gain (§7): integrating d̈ = −2ω ḋ − ω² (d − d_ref), ω re-evaluated at every
/// step as the row does, from random entry states (outside d_ref, closing) never carries d
/// below d_ref with c = 1, and does with c = 2.5 (§7: c ≥ 2 crosses); §2's fixed gain
/// follows its closed form, on the campaign's state too (run 6214589042339750664: e = 0.47 m,
/// ė = −3.6 m/s: e_min ≈ −0.99 m).
#[test]
fn the_stopping_gain_never_carries_a_closing_link_past_its_reference() {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(21);
    let least = |k2: f64, stop: f64, e0: f64, v0: f64| {
        let (mut e, mut v, dt) = (e0, v0, 1e-4);
        let mut min = e;
        for _ in 0..200_000 {
            let w = link_stop_omega(k2, stop, 36.0, e, v);
            // Semi-implicit Euler on the law the row asks.
            v += dt * (-2.0 * w * v - w * w * e);
            e += dt * v;
            min = min.min(e);
        }
        min
    };
    let fixed = least(1.0, 0.0, 0.47, -3.6);
    assert!((fixed + 0.99).abs() < 0.01, "§2's gain from the campaign's state: {fixed}");
    assert!(least(1.0, 1.0, 0.47, -3.6) >= -1e-3, "the stopping gain from the campaign's state");
    for k in 0..200 {
        let e0 = rng.random_range(0.05..3.0);
        let v0 = -rng.random_range(0.1..8.0);
        let k2 = rng.random_range(0.25..16.0);
        let min = least(k2, 1.0, e0, v0);
        // The integration's own error: O(dt) of the state, far below a centimetre.
        assert!(min >= -1e-3 * (1.0 + e0), "case {k}: e₀ {e0}, ė₀ {v0}, K₂ {k2}: e_min {min}");
        // Where the stopping term binds from the start (ω₀ = −ė₀/e₀ > √K₂), c = 2.5 crosses.
        if -v0 / e0 > 2.0 * k2.sqrt() {
            assert!(least(k2, 2.5, e0, v0) < -1e-2, "case {k}: c = 2.5 should cross d_ref");
        }
        // §2's fixed gain against its closed form: e_min = (a / ω) e^(−1 + ω e₀ / a) with
        // a = ė₀ + ω e₀ < 0, none below 0 otherwise.
        let (w, a) = (k2.sqrt(), v0 + k2.sqrt() * e0);
        let fixed = least(k2, 0.0, e0, v0);
        if a < 0.0 {
            let closed = (a / w) * (-1.0 + w * e0 / a).exp();
            assert!((fixed - closed).abs() <= 1e-3 * (1.0 + e0), "case {k}: {fixed} against {closed}");
        } else {
            assert!(fixed >= -1e-3 * (1.0 + e0), "case {k}: {fixed}");
        }
    }
    // Opening or inside d_ref: §2's gain, or the floor's inside.
    assert_eq!(link_stop_omega(4.0, 1.0, 36.0, 1.0, 0.5), 2.0);
    assert_eq!(link_stop_omega(4.0, 1.0, 36.0, -0.1, -0.5), 6.0);
    assert_eq!(link_stop_omega(4.0, 0.0, 36.0, -0.1, -0.5), 2.0);
}
