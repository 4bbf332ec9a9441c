//! Checks every process makes of every message before it applies it (issue 5): bad input on
//! the wire is rejected, never applied, and counted by reason.

use super::{
    AgentState, Command, Header, LidarScan, MAX_SCAN_POINTS, PROTOCOL_VERSION, TargetTruth, TickDone,
};

/// Why a message was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(usize)]
pub enum Reject {
    /// A non-finite number in it.
    NonFinite = 0,
    /// Another protocol version.
    WrongVersion = 1,
    /// Another run's id.
    ForeignRun = 2,
    /// A sender that has no business on this channel.
    UnknownSender = 3,
    /// A tick other than the one the receiver is at (stale or out of order).
    StaleTick = 4,
    /// More points than a scan holds.
    OverCapacity = 5,
}

/// Number of reasons.
pub const REJECT_REASONS: usize = 6;

impl Reject {
    /// Every reason, in wire order.
    pub const ALL: [Reject; REJECT_REASONS] = [
        Reject::NonFinite,
        Reject::WrongVersion,
        Reject::ForeignRun,
        Reject::UnknownSender,
        Reject::StaleTick,
        Reject::OverCapacity,
    ];

    /// The JSON name.
    pub fn name(self) -> &'static str {
        match self {
            Reject::NonFinite => "non_finite",
            Reject::WrongVersion => "wrong_version",
            Reject::ForeignRun => "foreign_run",
            Reject::UnknownSender => "unknown_sender",
            Reject::StaleTick => "stale_tick",
            Reject::OverCapacity => "over_capacity",
        }
    }
}

/// Counts of rejected messages by reason (wire order of [`Reject`]).
pub type RejectCounts = [u64; REJECT_REASONS];

/// Adds one rejection.
pub fn count(counts: &mut RejectCounts, r: Reject) {
    counts[r as usize] += 1;
}

/// What a message must offer to be checked.
pub trait Checked {
    /// Its header.
    fn header(&self) -> &Header;
    /// Every number in it finite.
    fn finite(&self) -> bool;
    /// Within its capacity (scans).
    fn within_capacity(&self) -> bool {
        true
    }
}

impl Checked for AgentState {
    fn header(&self) -> &Header {
        &self.header
    }
    fn finite(&self) -> bool {
        self.hash_fields().iter().all(|v| v.is_finite())
    }
}

impl Checked for TargetTruth {
    fn header(&self) -> &Header {
        &self.header
    }
    fn finite(&self) -> bool {
        self.hash_fields().iter().chain([&self.lateral_accel_mps2, &self.radius_m]).all(|v| v.is_finite())
    }
}

impl Checked for Command {
    fn header(&self) -> &Header {
        &self.header
    }
    fn finite(&self) -> bool {
        self.hash_fields().iter().all(|v| v.is_finite())
    }
}

impl Checked for TickDone {
    fn header(&self) -> &Header {
        &self.header
    }
    fn finite(&self) -> bool {
        true
    }
}

impl Checked for LidarScan {
    fn header(&self) -> &Header {
        &self.header
    }
    fn finite(&self) -> bool {
        self.agent_position_m.iter().all(|v| v.is_finite())
            && self.points().iter().all(|p| p[0].is_finite() && p[1].is_finite())
    }
    fn within_capacity(&self) -> bool {
        (self.n_points as usize) <= MAX_SCAN_POINTS
    }
}

/// Checks `msg` in this order: protocol version, run id, sender (`sender`), finite numbers,
/// capacity, and — when `tick` is given — the tick.
pub fn check<T: Checked>(msg: &T, run_id: u64, sender: u32, tick: Option<u64>) -> Result<(), Reject> {
    let h = msg.header();
    if h.protocol_version != PROTOCOL_VERSION {
        return Err(Reject::WrongVersion);
    }
    if h.run_id != run_id {
        return Err(Reject::ForeignRun);
    }
    if h.sender_id != sender {
        return Err(Reject::UnknownSender);
    }
    if !msg.finite() {
        return Err(Reject::NonFinite);
    }
    if !msg.within_capacity() {
        return Err(Reject::OverCapacity);
    }
    if tick.is_some_and(|t| h.tick != t) {
        return Err(Reject::StaleTick);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> AgentState {
        AgentState { header: Header::new(2, 7, 5, 0), ..AgentState::default() }
    }

    #[test]
    fn a_good_message_passes_and_each_kind_of_bad_one_is_named() {
        assert_eq!(check(&state(), 7, 2, Some(5)), Ok(()));
        let mut m = state();
        m.header.protocol_version = 99;
        assert_eq!(check(&m, 7, 2, Some(5)), Err(Reject::WrongVersion));
        assert_eq!(check(&state(), 8, 2, Some(5)), Err(Reject::ForeignRun));
        assert_eq!(check(&state(), 7, 3, Some(5)), Err(Reject::UnknownSender));
        let mut m = state();
        m.speed_mps = f64::NAN;
        assert_eq!(check(&m, 7, 2, Some(5)), Err(Reject::NonFinite));
        assert_eq!(check(&state(), 7, 2, Some(6)), Err(Reject::StaleTick));
        let mut scan = LidarScan { header: Header::new(2, 7, 5, 0), ..LidarScan::default() };
        scan.n_points = (MAX_SCAN_POINTS + 1) as u32;
        assert_eq!(check(&scan, 7, 2, Some(5)), Err(Reject::OverCapacity));
        let mut counts = RejectCounts::default();
        count(&mut counts, Reject::StaleTick);
        assert_eq!(counts[4], 1);
    }
}
