//! The collision-cone function and its partial derivatives (SPEC §3).
//!
//! y = r² V_θ² / (V_θ² + V_r²) − R². y + R² is the squared predicted miss distance; y < 0
//! with V_r < 0 means a collision course if neither party accelerates.

use crate::kinematics::RelativeState;
use thiserror::Error;

/// The cone function at one relative state, with its partials with respect to V_θ and V_r.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Cone {
    /// y, m².
    pub y_m2: f64,
    /// ∂y/∂V_θ, m²/(m/s).
    pub dy_dvtheta: f64,
    /// ∂y/∂V_r, m²/(m/s).
    pub dy_dvr: f64,
}

/// Why the cone function could not be evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum ConeError {
    /// V_θ² + V_r² is (numerically) zero: the pair has no relative velocity, so the
    /// predicted miss distance is undefined (SPEC §3).
    #[error("no relative velocity (|V| = {speed_mps:e} m/s): the collision cone is undefined")]
    NoRelativeVelocity {
        /// The relative speed, m/s.
        speed_mps: f64,
    },
    /// A non-finite input.
    #[error("non-finite relative state")]
    NonFinite,
}

/// Below this relative speed the cone is treated as undefined, m/s.
pub const MIN_RELATIVE_SPEED_MPS: f64 = 1e-9;

impl Cone {
    /// Evaluates y and its partials for the object of radius `radius_m` (SPEC §3).
    pub fn evaluate(rel: &RelativeState, radius_m: f64) -> Result<Cone, ConeError> {
        if !rel.theta_rad.is_finite() {
            return Err(ConeError::NonFinite);
        }
        Cone::of_components(rel.r_m, rel.v_r_mps, rel.v_theta_mps, radius_m)
    }

    /// [`Cone::evaluate`] from r, V_r and V_θ alone (the cone does not depend on the bearing
    /// θ): for a caller that holds the line of sight's unit vector instead of θ. The same
    /// result to the bit.
    pub fn of_components(r: f64, vr: f64, vt: f64, radius_m: f64) -> Result<Cone, ConeError> {
        if !(r.is_finite() && vr.is_finite() && vt.is_finite() && radius_m.is_finite()) {
            return Err(ConeError::NonFinite);
        }
        let v2 = vt * vt + vr * vr;
        if v2.sqrt() < MIN_RELATIVE_SPEED_MPS {
            return Err(ConeError::NoRelativeVelocity { speed_mps: v2.sqrt() });
        }
        let r2 = r * r;
        let v4 = v2 * v2;
        Ok(Cone {
            y_m2: r2 * vt * vt / v2 - radius_m * radius_m,
            dy_dvtheta: 2.0 * r2 * vt * vr * vr / v4,
            dy_dvr: -2.0 * r2 * vt * vt * vr / v4,
        })
    }

    /// The combination ∂y/∂V_θ cos φ − ∂y/∂V_r sin φ, which multiplies a lateral
    /// acceleration at angle φ to the line of sight in ẏ (SPEC §5 cone row).
    pub fn lateral_gain(&self, phi_rad: f64) -> f64 {
        let (s, c) = phi_rad.sin_cos();
        self.dy_dvtheta * c - self.dy_dvr * s
    }

    /// The combination ∂y/∂V_θ sin φ + ∂y/∂V_r cos φ, which multiplies a longitudinal
    /// acceleration at angle φ to the line of sight in ẏ (SPEC §5 cone row).
    pub fn longitudinal_gain(&self, phi_rad: f64) -> f64 {
        let (s, c) = phi_rad.sin_cos();
        self.dy_dvtheta * s + self.dy_dvr * c
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Vec2;
    use proptest::prelude::*;

    fn rel(r: f64, vr: f64, vt: f64) -> RelativeState {
        RelativeState { r_m: r, theta_rad: 0.3, v_r_mps: vr, v_theta_mps: vt }
    }

    proptest! {
        #[test]
        fn partials_match_central_finite_differences(
            r in 1.0f64..300.0, vr in -30.0f64..30.0, vt in -30.0f64..30.0, big_r in 0.5f64..20.0,
        ) {
            prop_assume!(vr.hypot(vt) > 0.5);
            let c = Cone::evaluate(&rel(r, vr, vt), big_r).unwrap();
            let h = 1e-6;
            let y = |vr: f64, vt: f64| Cone::evaluate(&rel(r, vr, vt), big_r).unwrap().y_m2;
            let fd_t = (y(vr, vt + h) - y(vr, vt - h)) / (2.0 * h);
            let fd_r = (y(vr + h, vt) - y(vr - h, vt)) / (2.0 * h);
            let scale = 1.0 + r * r / vr.hypot(vt);
            prop_assert!((fd_t - c.dy_dvtheta).abs() < 1e-5 * scale, "{} vs {}", fd_t, c.dy_dvtheta);
            prop_assert!((fd_r - c.dy_dvr).abs() < 1e-5 * scale, "{} vs {}", fd_r, c.dy_dvr);
        }

        #[test]
        fn y_is_constant_along_a_constant_velocity_pair(
            ox in -50.0f64..50.0, oy in -50.0f64..50.0, tx in 60.0f64..200.0, ty in -100.0f64..100.0,
            vox in -10.0f64..10.0, voy in -10.0f64..10.0, vtx in -10.0f64..10.0, vty in -10.0f64..10.0,
            t in 0.1f64..3.0,
        ) {
            let (vo, vt) = (Vec2::new(vox, voy), Vec2::new(vtx, vty));
            prop_assume!((vt - vo).norm() > 0.5);
            let y_at = |t: f64| {
                let s = RelativeState::between(Vec2::new(ox, oy) + vo * t, vo, Vec2::new(tx, ty) + vt * t, vt);
                Cone::evaluate(&s, 5.0).unwrap().y_m2
            };
            let (y0, y1) = (y_at(0.0), y_at(t));
            prop_assert!((y0 - y1).abs() <= 1e-9 * (1.0 + y0.abs()), "{} vs {}", y0, y1);
        }
    }

    #[test]
    fn zero_relative_velocity_is_an_error_not_a_nan() {
        assert!(matches!(
            Cone::evaluate(&rel(10.0, 0.0, 0.0), 5.0),
            Err(ConeError::NoRelativeVelocity { .. })
        ));
        assert_eq!(Cone::evaluate(&rel(f64::NAN, 1.0, 0.0), 5.0), Err(ConeError::NonFinite));
    }
}
