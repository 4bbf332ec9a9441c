//! Agent → fusion: the agent's state, and (in lidar mode) its scan.

use super::Header;
use crate::geometry::Vec2;
use crate::kinematics::{unicycle_accel, unicycle_velocity};
use iceoryx2::prelude::ZeroCopySend;

/// Bits of [`AgentState::limit_flags`]: which of the agent's local limits (SPEC §11) cut
/// the command applied over the step that ended at this state.
pub mod limit_flags {
    /// The acceleration magnitude was scaled down to `max_accel_mps2`.
    pub const ACCEL: u32 = 1;
    /// u_V was cut so the speed stays at or below `max_speed_mps`.
    pub const MAX_SPEED: u32 = 2;
    /// u_V was cut so the speed stays at or above `min_speed_mps`.
    pub const MIN_SPEED: u32 = 4;
    /// The command held non-finite values and was replaced by zero.
    pub const NON_FINITE_COMMAND: u32 = 8;
}

/// One agent's unicycle state at the start of `header.tick` (SPEC §1), and the controls it
/// applied over the step that led here (zero at tick 0).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("lasso::AgentState")]
#[repr(C)]
pub struct AgentState {
    /// Sender is the agent id (1-based).
    pub header: Header,
    /// Position, m.
    pub position_m: [f64; 2],
    /// Speed V, m/s.
    pub speed_mps: f64,
    /// Heading α, rad.
    pub heading_rad: f64,
    /// u_α applied over the previous step after local limits, rad/s.
    pub applied_u_alpha_radps: f64,
    /// u_V applied over the previous step after local limits, m/s².
    pub applied_u_v_mps2: f64,
    /// [`limit_flags`] bits for the previous step.
    pub limit_flags: u32,
    /// Padding, zero.
    pub reserved: u32,
    /// Messages this agent has rejected so far, by reason (wire order of
    /// [`super::validate::Reject`]); not part of the trajectory hash.
    pub rejected: [u64; 6],
}

impl AgentState {
    /// The agent id.
    pub fn agent_id(&self) -> u32 {
        self.header.sender_id
    }

    /// Position as a vector, m.
    pub fn position(&self) -> Vec2 {
        Vec2::from(self.position_m)
    }

    /// Velocity V (cos α, sin α), m/s.
    pub fn velocity(&self) -> Vec2 {
        unicycle_velocity(self.speed_mps, self.heading_rad)
    }

    /// The acceleration the applied controls produce at this state, m/s².
    pub fn applied_accel(&self) -> Vec2 {
        unicycle_accel(self.speed_mps, self.heading_rad, self.applied_u_alpha_radps, self.applied_u_v_mps2)
    }

    /// The f64 fields in the hash order of SPEC §12.
    pub fn hash_fields(&self) -> [f64; 6] {
        [
            self.position_m[0],
            self.position_m[1],
            self.speed_mps,
            self.heading_rad,
            self.applied_u_alpha_radps,
            self.applied_u_v_mps2,
        ]
    }
}

/// Room for every beam of a full revolution (SPEC §7: 1083 beams).
pub const MAX_SCAN_POINTS: usize = 1083;

/// One lidar scan of one agent (SPEC §7). Points are the hits relative to the agent, in the
/// global frame's axes (every lidar is aligned with them), m. Only the first `n_points`
/// entries are meaningful; the rest are zero.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("lasso::LidarScan")]
#[repr(C)]
pub struct LidarScan {
    /// Sender is the agent id; tick is the scan's tick.
    pub header: Header,
    /// The agent's position when it scanned, m.
    pub agent_position_m: [f64; 2],
    /// Number of valid points.
    pub n_points: u32,
    /// Padding, zero.
    pub reserved: u32,
    /// Hit points relative to the agent, m.
    pub points_m: [[f64; 2]; MAX_SCAN_POINTS],
}

impl Default for LidarScan {
    fn default() -> Self {
        LidarScan {
            header: Header::default(),
            agent_position_m: [0.0; 2],
            n_points: 0,
            reserved: 0,
            points_m: [[0.0; 2]; MAX_SCAN_POINTS],
        }
    }
}

impl LidarScan {
    /// The valid points, relative to the agent, m.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points_m[..(self.n_points as usize).min(MAX_SCAN_POINTS)]
    }
}
