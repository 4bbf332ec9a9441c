//! A carrier that wraps the zenoh carrier to inject the faults of the tests and the radio
//! emulation (issue 13 items 1 and 6). Every call goes to the wrapped carrier; only the
//! frames of the run's tick data — agents' states, scans and commands, the target's truth —
//! can be touched, never the control, the reports or the start probes.
//!
//! - **Drop every k-th frame** (`lasso link --drop-every K`, tests only): the k-th, 2k-th, …
//!   frame this link *sends* on each tick-data channel is not sent, as if the carrier had
//!   lost it (its 64-frame inbox overflowing, zenoh's Drop congestion control). It is what
//!   lockstep's end-to-end recovery (`lasso_processes::hosts`) must survive.
//! - **Radio** (`lasso run --link-delay-ms D --link-loss P`, real time only): every frame
//!   sent on a tick-data channel is dropped with probability P, by a keyed draw from the
//!   run's seed, the channel's name and the frame's index on it (so a run's losses are
//!   reproducible), and the others are held for D ms: queued with their due time and sent
//!   by the first `send` or `receive` of the channel at or after it (the tunnel calls
//!   `receive` on every channel at every propagate). The link's spin never waits on a
//!   frame; it only polls again by the earliest due time ([`next_due`]).

use iceoryx2_bb_elementary::generation::Generation;
use iceoryx2_link_backend::service_description::ServiceDescriptor;
use iceoryx2_link_backend::{Reactive, WakeHandle};
use iceoryx2_link_carrier::{Announcement, Carrier, Channel, Frame, Offer};
use std::collections::VecDeque;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// Frames this process's link dropped on purpose (its stats on the way out).
pub static DROPPED: AtomicU64 = AtomicU64::new(0);
/// Frames this process's link delayed (its stats on the way out).
pub static DELAYED: AtomicU64 = AtomicU64::new(0);
/// The earliest due time of a held frame, ns after [`epoch`] (`u64::MAX`: none). The link's
/// loop is single-threaded: it resets this before a propagate, and every channel's calls
/// during it lower it to its queue's front.
static NEXT_DUE_NS: AtomicU64 = AtomicU64::new(u64::MAX);

fn epoch() -> Instant {
    static EPOCH: OnceLock<Instant> = OnceLock::new();
    *EPOCH.get_or_init(Instant::now)
}

fn ns_since_epoch(t: Instant) -> u64 {
    u64::try_from(t.saturating_duration_since(epoch()).as_nanos()).unwrap_or(u64::MAX - 1)
}

/// Forgets the earliest due time; called by the link right before a propagate.
pub fn reset_next_due() {
    NEXT_DUE_NS.store(u64::MAX, Ordering::Relaxed);
}

/// How long until the earliest held frame is due (`None`: none held), after a propagate.
pub fn next_due() -> Option<Duration> {
    let due = NEXT_DUE_NS.load(Ordering::Relaxed);
    (due != u64::MAX).then(|| Duration::from_nanos(due.saturating_sub(ns_since_epoch(Instant::now()))))
}

/// The faults a link injects.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Faults {
    /// Drop every k-th frame sent on each tick-data channel (`None`: none).
    pub drop_every: Option<u64>,
    /// Radio: hold every tick-data frame this long before sending it.
    pub delay: Duration,
    /// Radio: the probability a tick-data frame is dropped, in [0, 1).
    pub loss: f64,
    /// Radio: the seed of the loss draws (the run's seed).
    pub seed: u64,
}

/// SplitMix64's finaliser: a keyed draw's bits.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// FNV-1a of a channel's name, its key.
fn name_key(name: &str) -> u64 {
    name.bytes().fold(0xCBF2_9CE4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01B3))
}

/// The keyed uniform draw in [0, 1) of frame `index` on the channel keyed `key`.
pub fn loss_draw(seed: u64, key: u64, index: u64) -> f64 {
    let bits = mix(mix(mix(seed) ^ key) ^ index);
    (bits >> 11) as f64 / (1u64 << 53) as f64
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
    /// The key of the loss draws (the service's name).
    key: u64,
    /// Held frames (header and payload as one buffer, the header's length) and their due
    /// time, in order: the delay is fixed, so the front is due first.
    held: VecDeque<(Instant, Vec<u8>, usize)>,
}

impl<Ch: Channel> FaultyChannel<Ch> {
    /// Sends the held frames that are due, then registers the front's due time.
    fn flush(&mut self) -> Result<(), Ch::Error> {
        let now = Instant::now();
        while self.held.front().is_some_and(|(due, _, _)| *due <= now) {
            if let Some((_, bytes, h)) = self.held.pop_front() {
                let (header, payload) = bytes.split_at(h);
                self.inner.send(Frame { header, payload })?;
            }
        }
        if let Some((due, _, _)) = self.held.front() {
            NEXT_DUE_NS.fetch_min(ns_since_epoch(*due), Ordering::Relaxed);
        }
        Ok(())
    }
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
            key: name_key(descriptor.name.as_str()),
            held: VecDeque::new(),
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
            if self.faults.loss > 0.0 && loss_draw(self.faults.seed, self.key, self.sent) < self.faults.loss {
                DROPPED.fetch_add(1, Ordering::Relaxed);
                return self.flush();
            }
            if !self.faults.delay.is_zero() {
                DELAYED.fetch_add(1, Ordering::Relaxed);
                let due = Instant::now() + self.faults.delay;
                self.held.push_back((due, frame.to_bytes(), frame.header.len()));
                return self.flush();
            }
        }
        self.inner.send(frame)
    }

    fn receive<R>(&mut self, on_frame: impl FnOnce(&[u8]) -> R) -> Result<Option<R>, Self::Error> {
        if !self.held.is_empty() {
            self.flush()?;
        }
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

    /// A channel that records what is sent through it.
    #[derive(Default)]
    struct Recorder {
        sent: Vec<(Instant, Vec<u8>)>,
    }

    impl Channel for Recorder {
        type Error = std::fmt::Error;
        fn send(&mut self, frame: Frame<'_>) -> Result<(), Self::Error> {
            self.sent.push((Instant::now(), frame.to_bytes()));
            Ok(())
        }
        fn receive<R>(&mut self, _: impl FnOnce(&[u8]) -> R) -> Result<Option<R>, Self::Error> {
            Ok(None)
        }
    }

    fn channel(touched: bool, faults: Faults) -> FaultyChannel<Recorder> {
        FaultyChannel {
            inner: Recorder::default(),
            touched,
            faults,
            sent: 0,
            key: name_key("lasso/00ab/agent/1/state"),
            held: VecDeque::new(),
        }
    }

    #[test]
    fn delayed_frames_are_held_until_due_then_sent_in_order_and_control_is_never_held() {
        let delay = Duration::from_millis(30);
        let faults = Faults { delay, ..Faults::default() };
        let mut ch = channel(true, faults);
        let t0 = Instant::now();
        for b in [1u8, 2, 3] {
            ch.send(Frame { header: &[b], payload: &[b, b] }).unwrap();
        }
        reset_next_due();
        ch.receive(|_| ()).unwrap();
        // Held, unless the machine stalled past the due time meanwhile.
        if t0.elapsed() < delay {
            assert!(ch.inner.sent.is_empty(), "nothing is sent before it is due");
            assert!(next_due().is_some_and(|d| d <= delay), "the link is told when to poll again");
        }
        std::thread::sleep(delay);
        ch.receive(|_| ()).unwrap();
        let bytes: Vec<&[u8]> = ch.inner.sent.iter().map(|(_, b)| b.as_slice()).collect();
        assert_eq!(bytes, [&[1u8, 1, 1][..], &[2, 2, 2], &[3, 3, 3]], "all sent, in order, intact");
        assert!(ch.inner.sent.iter().all(|(t, _)| t.duration_since(t0) >= delay), "none before its due time");
        assert!(ch.held.is_empty());
        let mut control = channel(false, Faults { loss: 0.99, ..faults });
        control.send(Frame { header: &[9], payload: &[] }).unwrap();
        assert_eq!(control.inner.sent.len(), 1, "a control frame goes out at once, never lost");
    }

    #[test]
    fn the_loss_drops_the_keyed_draws_below_p_and_no_other_frame() {
        let faults = Faults { loss: 0.3, seed: 11, ..Faults::default() };
        let mut ch = channel(true, faults);
        for i in 0..1000u32 {
            ch.send(Frame { header: &[], payload: &i.to_le_bytes() }).unwrap();
        }
        let kept: Vec<u32> =
            ch.inner.sent.iter().map(|(_, b)| u32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        let expected: Vec<u32> =
            (0..1000u32).filter(|&i| loss_draw(11, ch.key, u64::from(i) + 1) >= 0.3).collect();
        assert_eq!(kept, expected);
        assert!((650..750).contains(&kept.len()), "{} of 1000 kept at P = 0.3", kept.len());
    }

    #[test]
    fn loss_draws_are_keyed_uniform_and_reproducible() {
        let key = name_key("lasso/00ab/agent/3/state");
        let draws: Vec<f64> = (0..20_000).map(|i| loss_draw(7, key, i)).collect();
        assert!(draws.iter().all(|&u| (0.0..1.0).contains(&u)));
        let mean = draws.iter().sum::<f64>() / draws.len() as f64;
        assert!((mean - 0.5).abs() < 0.01, "mean {mean}");
        let below = draws.iter().filter(|&&u| u < 0.1).count() as f64 / draws.len() as f64;
        assert!((below - 0.1).abs() < 0.01, "P(u < 0.1) = {below}");
        assert_eq!(loss_draw(7, key, 5), loss_draw(7, key, 5));
        assert_ne!(loss_draw(7, key, 5), loss_draw(8, key, 5));
        assert_ne!(loss_draw(7, key, 5), loss_draw(7, name_key("lasso/00ab/agent/4/state"), 5));
    }
}
