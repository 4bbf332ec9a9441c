//! The hybrid wait of a receiving role (spin, then block in `ppoll` on its iceoryx2 event),
//! and why it does not use iceoryx2's own `timed_wait` (issue 10).

use super::{Ipc, RunContext, TransportError, event, fail, monotonic_ns};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use std::time::{Duration, Instant};

/// The longest single block: a waiter re-checks its condition at least this often, for
/// conditions that change without an event (a subscriber that leaves, say).
const MAX_BLOCK: Duration = Duration::from_millis(20);

/// The hybrid wait of a receiving role: check, spin for up to `spin`, then block on the
/// role's event until notified or a deadline (NOTES.md measured 24 µs per lockstep tick
/// this way on 2 cores, against 72–97 µs blocking only).
///
/// **Blocking is `ppoll` on the listener's socket, not iceoryx2's `timed_wait`.** The
/// latter sets `SO_RCVTIMEO`, which the kernel rounds to its scheduler tick: on this machine
/// a 0.5 ms time-out returned after 12 ms (median of 20), an 8.5 ms one after 19.5 ms. A
/// real-time period that waits "until the next boundary" that way starts up to two ticks
/// late — the deadline misses of issue 10. `ppoll` sleeps on an hrtimer (1 µs slack in the
/// control processes, see [`crate::rt::apply`]) and wakes the moment the event fires.
///
/// **Spinning** is `sched_yield` under the normal policy (it lets the other processes on
/// the core run). Under SCHED_FIFO it is a plain poll of at most [`crate::rt::FIFO_SPIN_CAP`]:
/// `sched_yield` would not yield to the lower-priority supervisor or load.
pub struct Waiter {
    listener: Listener<Ipc>,
    spin: Duration,
    fifo: bool,
}

impl Waiter {
    /// The waiter of `role` with a spin budget of `spin`.
    pub fn new(
        node: &Node<Ipc>,
        ctx: &RunContext,
        role: &str,
        spin: Duration,
    ) -> Result<Waiter, TransportError> {
        let listener =
            io!(event(node, ctx, role)?.listener_builder().create(), format!("listener of {role}"))?;
        Ok(Waiter { listener, spin, fifo: false })
    }

    /// Tells the waiter that its process runs under SCHED_FIFO (see the type's docs).
    pub fn set_fifo(&mut self, fifo: bool) {
        self.fifo = fifo;
    }

    /// Waits until `ready()` returns `Some` or the monotonic clock reaches `deadline_ns`.
    pub fn wait_until<R>(&self, deadline_ns: u64, ready: impl FnMut() -> Option<R>) -> Option<R> {
        let now = monotonic_ns();
        self.wait(Duration::from_nanos(deadline_ns.saturating_sub(now)), ready)
    }

    /// As [`Waiter::wait_until`] with a spin budget of `spin` for this call.
    pub fn wait_until_with_spin<R>(
        &self,
        deadline_ns: u64,
        spin: Duration,
        ready: impl FnMut() -> Option<R>,
    ) -> Option<R> {
        let now = monotonic_ns();
        self.wait_with_spin(Duration::from_nanos(deadline_ns.saturating_sub(now)), spin, ready)
    }

    /// Waits until `ready()` returns `Some`, or `timeout` passes (`None`).
    pub fn wait<R>(&self, timeout: Duration, ready: impl FnMut() -> Option<R>) -> Option<R> {
        self.wait_with_spin(timeout, self.spin, ready)
    }

    /// As [`Waiter::wait`] with a spin budget of `spin` for this call: real time spins where
    /// it expects a message soon (an agent right after it sent its state), since a blocked
    /// process on an idle vCPU takes 70–90 µs to wake here.
    pub fn wait_with_spin<R>(
        &self,
        timeout: Duration,
        spin: Duration,
        mut ready: impl FnMut() -> Option<R>,
    ) -> Option<R> {
        if let Some(r) = ready() {
            return Some(r);
        }
        let start = Instant::now();
        let spin = if self.fifo { spin.min(crate::rt::FIFO_SPIN_CAP) } else { spin }.min(timeout);
        while start.elapsed() < spin {
            if self.fifo {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
            if let Some(r) = ready() {
                return Some(r);
            }
        }
        loop {
            let _ = self.listener.try_wait(|_| {});
            if let Some(r) = ready() {
                return Some(r);
            }
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                return None;
            }
            self.block(left.min(MAX_BLOCK));
        }
    }

    /// Blocks until the role's event fires or `timeout` passes (hrtimer precision).
    fn block(&self, timeout: Duration) {
        use iceoryx2_bb_posix::file_descriptor::FileDescriptorBased;
        use nix::poll::{PollFd, PollFlags, ppoll};
        use std::os::fd::BorrowedFd;
        // SAFETY: the descriptor belongs to `self.listener`, which outlives this call; it is
        // only polled, never closed or read here.
        let fd = unsafe { BorrowedFd::borrow_raw(self.listener.file_descriptor().native_handle()) };
        let mut fds = [PollFd::new(fd, PollFlags::POLLIN)];
        let ts = nix::sys::time::TimeSpec::from_duration(timeout);
        // EINTR or an error only ends this block early: the caller re-checks and re-blocks.
        let _ = ppoll(&mut fds, Some(ts), None);
    }
}
