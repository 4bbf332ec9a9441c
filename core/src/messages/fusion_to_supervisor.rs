//! Fusion → supervisor: what fusion believes about the target (lidar mode).

use super::Header;
use iceoryx2::prelude::ZeroCopySend;

/// The EKF's view of the target relative to X after tick `header.tick` (SPEC §9).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("lasso::Estimate")]
#[repr(C)]
pub struct Estimate {
    /// Sender is [`super::FUSION_ID`].
    pub header: Header,
    /// 1 when the filter has been initialised (the mean and covariance mean something).
    pub valid: u32,
    /// 1 when this tick's scans gave a fix.
    pub fix_valid: u32,
    /// 1 when the estimate (not the truth) drove this tick's guidance.
    pub driving: u32,
    /// Padding, zero.
    pub reserved: u32,
    /// The fix (r_X, θ_X): m, rad.
    pub fix: [f64; 2],
    /// The mean (r_X m, θ_X rad, V_r,X m/s, V_θ,X m/s).
    pub mean: [f64; 4],
    /// The covariance of the mean.
    pub covariance: [[f64; 4]; 4],
    /// Fixes so far.
    pub fixes: u64,
    /// Scan ticks without a fix so far.
    pub missed_fixes: u64,
}

impl Estimate {
    /// The standard deviations of the four components.
    pub fn sigmas(&self) -> [f64; 4] {
        [0, 1, 2, 3].map(|i| self.covariance[i][i].max(0.0).sqrt())
    }
}
