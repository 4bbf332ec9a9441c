//! Target → fusion (and the supervisor): the target's true state.

use super::Header;
use crate::geometry::Vec2;
use crate::kinematics::unicycle_velocity;
use iceoryx2::prelude::ZeroCopySend;

/// The target circle's true state at the start of `header.tick` (SPEC §1). Fusion reads it
/// only in perfect-state mode (and for the truth before feedback starts); the supervisor
/// reads it to detect contact.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("lasso::TargetTruth")]
#[repr(C)]
pub struct TargetTruth {
    /// Sender is [`super::TARGET_ID`].
    pub header: Header,
    /// Centre p_B, m.
    pub position_m: [f64; 2],
    /// Speed V_B, m/s.
    pub speed_mps: f64,
    /// Heading β, rad.
    pub heading_rad: f64,
    /// Lateral acceleration a_B, m/s² (positive turns left: β̇ = a_B / V_B).
    pub lateral_accel_mps2: f64,
    /// Radius R, m.
    pub radius_m: f64,
}

impl TargetTruth {
    /// Centre, m.
    pub fn position(&self) -> Vec2 {
        Vec2::from(self.position_m)
    }

    /// Velocity, m/s.
    pub fn velocity(&self) -> Vec2 {
        unicycle_velocity(self.speed_mps, self.heading_rad)
    }

    /// The f64 fields in the hash order of SPEC §12.
    pub fn hash_fields(&self) -> [f64; 4] {
        [self.position_m[0], self.position_m[1], self.speed_mps, self.heading_rad]
    }
}
