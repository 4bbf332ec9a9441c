//! Relative kinematics of an observer–object pair (SPEC §2) and the virtual point X (SPEC §4).

use crate::geometry::Vec2;

/// The polar relative state of an object T seen from an observer O (SPEC §2):
/// range `r_m`, line-of-sight angle `theta_rad`, and the relative velocity split into its
/// radial `v_r_mps` and tangential `v_theta_mps` components.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RelativeState {
    /// r = |p_T − p_O|, metres.
    pub r_m: f64,
    /// θ = atan2(p_T − p_O), radians.
    pub theta_rad: f64,
    /// V_r = (v_T − v_O)·e_r, m/s.
    pub v_r_mps: f64,
    /// V_θ = (v_T − v_O)·e_θ, m/s.
    pub v_theta_mps: f64,
}

impl RelativeState {
    /// The relative state of T (p_t, v_t) from O (p_o, v_o).
    ///
    /// The line-of-sight frame is d / r with d = p_t − p_o (no `sin_cos` of θ: the unit
    /// vector is already at hand); where r = 0 it is the frame of θ = atan2(0, 0) = 0.
    pub fn between(p_o: Vec2, v_o: Vec2, p_t: Vec2, v_t: Vec2) -> Self {
        Self::between_with_frame(p_o, v_o, p_t, v_t).0
    }

    /// [`RelativeState::between`] with its line-of-sight unit vector e_r = d / r (the
    /// frame of θ = 0 where r = 0), so that a caller needs no `sin_cos` of θ for it.
    pub fn between_with_frame(p_o: Vec2, v_o: Vec2, p_t: Vec2, v_t: Vec2) -> (Self, Vec2) {
        let los = LineOfSight::between(p_o, v_o, p_t, v_t);
        let theta = (p_t - p_o).angle();
        (
            RelativeState {
                r_m: los.r_m,
                theta_rad: theta,
                v_r_mps: los.v_r_mps,
                v_theta_mps: los.v_theta_mps,
            },
            los.e_r,
        )
    }

    /// The unit vectors (e_r, e_θ) of this line of sight.
    pub fn frame(&self) -> (Vec2, Vec2) {
        los_frame(self.theta_rad)
    }

    /// dθ/dt = V_θ / r, rad/s.
    pub fn theta_rate(&self) -> f64 {
        self.v_theta_mps / self.r_m
    }

    /// The time derivatives (V̇_r, V̇_θ) given the relative acceleration a_T − a_O (SPEC §2).
    pub fn velocity_rates(&self, rel_accel: Vec2) -> (f64, f64) {
        let (e_r, e_t) = self.frame();
        let (r, vr, vt) = (self.r_m, self.v_r_mps, self.v_theta_mps);
        (vt * vt / r + rel_accel.dot(e_r), -vt * vr / r + rel_accel.dot(e_t))
    }

    /// All four fields finite.
    pub fn is_finite(&self) -> bool {
        self.r_m.is_finite()
            && self.theta_rad.is_finite()
            && self.v_r_mps.is_finite()
            && self.v_theta_mps.is_finite()
    }
}

/// [`RelativeState`] without the bearing θ: r, V_r, V_θ and the unit vector e_r = d / r,
/// for the callers that need no angle (the collision cone does not depend on θ, and a row's
/// angles are dot and cross products with e_r, SPEC §2 identity): no `atan2`. The same bits
/// as [`RelativeState::between_with_frame`], which is built on it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LineOfSight {
    /// r = |p_T − p_O|, metres.
    pub r_m: f64,
    /// V_r = (v_T − v_O)·e_r, m/s.
    pub v_r_mps: f64,
    /// V_θ = (v_T − v_O)·e_θ, m/s.
    pub v_theta_mps: f64,
    /// e_r = d / r (where r = 0, the frame of θ = atan2(d), as `between` takes it).
    pub e_r: Vec2,
}

impl LineOfSight {
    /// The line of sight of T (p_t, v_t) from O (p_o, v_o).
    pub fn between(p_o: Vec2, v_o: Vec2, p_t: Vec2, v_t: Vec2) -> Self {
        let d = p_t - p_o;
        let dv = v_t - v_o;
        let r = d.norm();
        let (e_r, e_t) = if r > 0.0 {
            let e_r = d * (1.0 / r);
            (e_r, Vec2::new(-e_r.y, e_r.x))
        } else {
            los_frame(d.angle())
        };
        LineOfSight { r_m: r, v_r_mps: dv.dot(e_r), v_theta_mps: dv.dot(e_t), e_r }
    }
}

/// e_r = (cos θ, sin θ), e_θ = (−sin θ, cos θ).
pub fn los_frame(theta_rad: f64) -> (Vec2, Vec2) {
    let (s, c) = theta_rad.sin_cos();
    los_frame_from(s, c)
}

/// [`los_frame`] from a kept (sin θ, cos θ): e_r = (cos θ, sin θ), e_θ = (−sin θ, cos θ)
/// (the same bits as `los_frame(θ)` when `(sin, cos)` is `θ.sin_cos()`).
#[inline]
pub fn los_frame_from(sin: f64, cos: f64) -> (Vec2, Vec2) {
    (Vec2::new(cos, sin), Vec2::new(-sin, cos))
}

/// A unicycle's velocity V (cos α, sin α) (SPEC §1).
pub fn unicycle_velocity(speed_mps: f64, heading_rad: f64) -> Vec2 {
    Vec2::from_heading(heading_rad) * speed_mps
}

/// A unicycle's acceleration a = u_V t + V u_α n (SPEC §1).
pub fn unicycle_accel(speed_mps: f64, heading_rad: f64, u_alpha_radps: f64, u_v_mps2: f64) -> Vec2 {
    let (s, c) = crate::geometry::heading_sin_cos(heading_rad);
    let t = Vec2::new(c, s);
    let n = Vec2::new(-s, c);
    t * u_v_mps2 + n * (speed_mps * u_alpha_radps)
}

/// The weighted sum Σ λ_i v_i; `weights` and `values` have the same length (SPEC §4).
pub fn weighted_sum(weights: &[f64], values: impl IntoIterator<Item = Vec2>) -> Vec2 {
    let mut acc = Vec2::ZERO;
    for (w, v) in weights.iter().zip(values) {
        acc += v * *w;
    }
    acc
}

/// The weights λ of a formation that is only the agents `ids` (1-based) of one with
/// weights `base`: theirs, renormalised to sum to 1 (SPEC §4; degrade mode).
pub fn weights_of(base: &[f64], ids: &[u32]) -> Vec<f64> {
    let w: Vec<f64> = ids.iter().map(|&id| base[(id - 1) as usize]).collect();
    let total: f64 = w.iter().sum();
    w.iter().map(|x| x / total).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_weights_of_a_subset_are_renormalised() {
        assert_eq!(weights_of(&[0.25; 4], &[1, 2, 4]), vec![1.0 / 3.0; 3]);
        let w = weights_of(&[0.1, 0.2, 0.3, 0.4], &[2, 4]);
        assert!((w[0] + w[1] - 1.0).abs() < 1e-15, "{w:?}");
        assert!((w[1] / w[0] - 2.0).abs() < 1e-12, "{w:?}");
    }

    #[test]
    fn thesis_initial_geometry_gives_the_reported_range_and_closing_speed() {
        // SPEC §10: agents at (13.6, ±13.6), (5, ±8.6), all 10 m/s at 65°; B at (150, 150),
        // 5 m/s at 180°.
        let ps = [Vec2::new(13.6, 13.6), Vec2::new(5.0, 8.6), Vec2::new(5.0, -8.6), Vec2::new(13.6, -13.6)];
        let w = [0.25; 4];
        let v = unicycle_velocity(10.0, 65f64.to_radians());
        let x = weighted_sum(&w, ps);
        let rel = RelativeState::between(
            x,
            v,
            Vec2::new(150.0, 150.0),
            unicycle_velocity(5.0, std::f64::consts::PI),
        );
        assert!((rel.r_m - 205.66).abs() < 0.01, "r = {}", rel.r_m);
        assert!((rel.v_r_mps + 12.922).abs() < 0.002, "V_r = {}", rel.v_r_mps);
        assert!((rel.v_theta_mps - 0.529).abs() < 0.01, "V_θ = {}", rel.v_theta_mps);
    }

    #[test]
    fn velocity_rates_match_a_finite_difference_of_the_motion() {
        let (po, vo, ao) = (Vec2::new(1.0, 2.0), Vec2::new(3.0, -1.0), Vec2::new(0.3, 0.7));
        let (pt, vt, at) = (Vec2::new(20.0, 9.0), Vec2::new(-2.0, 1.5), Vec2::new(-0.4, 0.1));
        let h = 1e-5;
        let at_time = |t: f64| {
            RelativeState::between(
                po + vo * t + ao * (0.5 * t * t),
                vo + ao * t,
                pt + vt * t + at * (0.5 * t * t),
                vt + at * t,
            )
        };
        let (s0, s1, sm) = (at_time(0.0), at_time(h), at_time(-h));
        let (dvr, dvt) = s0.velocity_rates(at - ao);
        assert!(((s1.v_r_mps - sm.v_r_mps) / (2.0 * h) - dvr).abs() < 1e-6);
        assert!(((s1.v_theta_mps - sm.v_theta_mps) / (2.0 * h) - dvt).abs() < 1e-6);
        assert!(((s1.r_m - sm.r_m) / (2.0 * h) - s0.v_r_mps).abs() < 1e-6);
        assert!(((s1.theta_rad - sm.theta_rad) / (2.0 * h) - s0.theta_rate()).abs() < 1e-6);
    }
}
