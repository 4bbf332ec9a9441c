//! A carrier that wraps the zenoh carrier to inject the faults of the tests and the radio
//! emulation (issue 13 items 1 and 6). Every call goes to the wrapped carrier; only the
//! frames of the run's tick data — agents' states, scans and commands, the target's truth —
//! can be touched, never the control, the reports or the start probes.
//!
//! - **Drop every k-th frame** (`lasso link --drop-every K`, tests only): the k-th, 2k-th, …
//!   frame this link *sends* on each tick-data channel is not sent, as if the carrier had
//!   lost it (its 64-frame inbox overflowing, zenoh's Drop congestion control). It is what
//!   lockstep's end-to-end recovery (`lasso_processes::hosts`) must survive.

use iceoryx2_bb_elementary::generation::Generation;
use iceoryx2_link_backend::service_description::ServiceDescriptor;
use iceoryx2_link_backend::{Reactive, WakeHandle};
use iceoryx2_link_carrier::{Announcement, Carrier, Channel, Frame, Offer};
use std::sync::atomic::{AtomicU64, Ordering};

/// Frames this process's link dropped on purpose (its stats on the way out).
pub static DROPPED: AtomicU64 = AtomicU64::new(0);

/// The faults a link injects.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Faults {
    /// Drop every k-th frame sent on each tick-data channel (`None`: none).
    pub drop_every: Option<u64>,
}

/// Whether service `name` (`lasso/<id>/agent/3/state`) carries tick data.
pub fn is_tick_data(name: &str) -> bool {
    let agent_io = name.contains("/agent/")
        && (name.ends_with("/state") || name.ends_with("/scan") || name.ends_with("/command"));
    agent_io || name.ends_with("/target/truth")
}

/// The wrapped carrier.
pub struct Faulty<C> {
    inner: C,
    faults: Faults,
}

impl<C> Faulty<C> {
    /// `inner` with `faults`.
    pub fn new(inner: C, faults: Faults) -> Self {
        Faulty { inner, faults }
    }
}

/// One service's channel of a [`Faulty`] carrier.
pub struct FaultyChannel<Ch> {
    inner: Ch,
    /// Only tick-data channels are touched.
    touched: bool,
    faults: Faults,
    sent: u64,
}

impl<C: Carrier> Carrier for Faulty<C> {
    type AnnouncementError = C::AnnouncementError;
    type ListError = C::ListError;
    type ChannelError = C::ChannelError;
    type Channel = FaultyChannel<C::Channel>;

    fn announce(&mut self, announcement: Announcement) -> Result<(), Self::AnnouncementError> {
        self.inner.announce(announcement)
    }

    fn generation(&self) -> Generation {
        self.inner.generation()
    }

    fn offers(&self, callback: &mut dyn FnMut(Offer)) -> Result<(), Self::ListError> {
        self.inner.offers(callback)
    }

    fn open_channel(&mut self, descriptor: &ServiceDescriptor) -> Result<Self::Channel, Self::ChannelError> {
        let touched = is_tick_data(descriptor.name.as_str());
        Ok(FaultyChannel {
            inner: self.inner.open_channel(descriptor)?,
            touched,
            faults: self.faults,
            sent: 0,
        })
    }
}

impl<C: Reactive> Reactive for Faulty<C> {
    fn attach(&mut self, wake: WakeHandle) {
        self.inner.attach(wake);
    }
}

impl<Ch: Channel> Channel for FaultyChannel<Ch> {
    type Error = Ch::Error;

    fn send(&mut self, frame: Frame<'_>) -> Result<(), Self::Error> {
        if self.touched {
            self.sent += 1;
            if self.faults.drop_every.is_some_and(|k| k > 0 && self.sent.is_multiple_of(k)) {
                DROPPED.fetch_add(1, Ordering::Relaxed);
                return Ok(());
            }
        }
        self.inner.send(frame)
    }

    fn receive<R>(&mut self, on_frame: impl FnOnce(&[u8]) -> R) -> Result<Option<R>, Self::Error> {
        self.inner.receive(on_frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_tick_data_is_touched() {
        assert!(is_tick_data("lasso/00ab/agent/3/state"));
        assert!(is_tick_data("lasso/00ab/agent/12/scan"));
        assert!(is_tick_data("lasso/00ab/agent/1/command"));
        assert!(is_tick_data("lasso/00ab/target/truth"));
        assert!(!is_tick_data("lasso/00ab/supervisor/control"));
        assert!(!is_tick_data("lasso/00ab/agents/report"));
        assert!(!is_tick_data("lasso/00ab/link/probe/2"));
    }
}
