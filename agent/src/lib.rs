//! # lasso-agent
//!
//! One agent's own mathematics, pure: its unicycle kinematics with the controls held over a
//! step and integrated with RK4 (SPEC §1, §10), its local limits (SPEC §11), and its lidar
//! (SPEC §7) with keyed, portable noise. The agent process and the in-process engine both
//! call [`step`] and [`lidar::scan`].

pub mod kinematics;
pub mod lidar;
pub mod noise;
pub mod process;

pub use kinematics::{AgentLimits, initial_state, step};

use lasso_core::messages::{AgentState, Header, LidarScan, TargetTruth};
use lasso_core::obstacle::Obstacle;
use lasso_core::scenario::Scenario;

/// The agent's lidar configuration from the scenario's `[sensing]` table (validated).
pub fn lidar_config(s: &Scenario) -> Result<lidar::LidarConfig, lidar::LidarConfigError> {
    let mut cfg = lidar::LidarConfig::from_degrees(
        s.sensing.azimuth_step_deg,
        s.sensing.max_range_m,
        s.sensing.range_noise_m,
        s.scenario.seed,
    )?;
    cfg.clutter_per_scan = s.sensing.clutter_per_scan;
    cfg.validate()?;
    Ok(cfg)
}

/// The agent's scan of the world at its current state's tick (SPEC §7, §13): the target and
/// the `obstacles` at t = tick · `dt_s` (the referee's time), plus the scenario's clutter.
/// Writes `out`, header included (sender = agent, tick = the state's tick, `stamp_ns`). An
/// error leaves an empty scan (no points), which fusion counts as a missed fix.
pub fn scan_target(
    cfg: &lidar::LidarConfig,
    state: &AgentState,
    truth: &TargetTruth,
    obstacles: &[Obstacle],
    dt_s: f64,
    stamp_ns: u64,
    out: &mut LidarScan,
) -> Result<lidar::ScanStats, lidar::ScanError> {
    out.header = Header::new(state.agent_id(), state.header.run_id, state.header.tick, stamp_ns);
    lidar::scan_world(
        cfg,
        state.agent_id(),
        state.header.tick,
        state.position(),
        lidar::Disc::new(truth.position(), truth.radius_m),
        obstacles,
        state.header.tick as f64 * dt_s,
        out,
    )
}
