//! Supervisor ↔ a remote host (`lasso host`, issue 13 item 3): the handshake of a run across
//! computers, over the run-independent services `lasso/handshake/offer` and `…/answer`.
//!
//! Its layout is frozen apart from [`super::PROTOCOL_VERSION`]: it is the one message two
//! builds must be able to exchange, so that a host of another build can say so by name.

use super::Header;
use crate::scenario::MAX_AGENTS;
use iceoryx2::prelude::ZeroCopySend;

/// The largest scenario TOML an offer carries, bytes.
pub const MAX_OFFER_TEXT: usize = 32 * 1024;
/// The longest build id, bytes.
pub const MAX_BUILD_ID: usize = 96;

/// What a handshake message is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum HostKind {
    /// Supervisor: the run (id, scenario, mode, build, the agents the host runs).
    Offer = 1,
    /// Supervisor: a clock ping, `t_ns[0]` its send time (t1).
    Ping = 2,
    /// Supervisor: the offset estimated (`clock_offset_ns`); start the run's link and agents.
    Go = 3,
    /// Supervisor: still here (its heartbeat, every 200 ms).
    Alive = 4,
    /// Supervisor: the run is over; stop.
    Bye = 5,
    /// Host: the offer is accepted (same build and protocol, the agents it was told).
    Accept = 11,
    /// Host: the offer is refused; `text` says why.
    Refuse = 12,
    /// Host: a clock pong, `t_ns` = (t1, t2 received, t3 sent).
    Pong = 13,
    /// Host: its link and agents are up and every port on its side is connected.
    Ready = 14,
}

impl HostKind {
    /// The kind of a wire value, if known.
    pub fn of(v: u32) -> Option<HostKind> {
        use HostKind::*;
        [Offer, Ping, Go, Alive, Bye, Accept, Refuse, Pong, Ready].into_iter().find(|k| *k as u32 == v)
    }
}

/// One handshake message, either way. Sender is the supervisor or the host (its index).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("lasso::HostMsg")]
#[repr(C)]
pub struct HostMsg {
    /// Header: run id (0 in a refusal of an unreadable offer), tick = sequence number.
    pub header: Header,
    /// [`HostKind`] as its wire value.
    pub kind: u32,
    /// The remote host's index (host 0 is the supervisor's).
    pub host: u32,
    /// Offer: 1 in real time.
    pub realtime: u32,
    /// Offer: how many of `agent_ids` are valid.
    pub n_ids: u32,
    /// Offer: the spin budget of the hybrid wait, µs.
    pub spin_us: u64,
    /// Offer, real time: `--hold-ms`.
    pub hold_ms: u64,
    /// Offer, real time: `--rt-spin-us`.
    pub rt_spin_us: u64,
    /// Go: the host's clock minus the supervisor's, ns (NTP estimate).
    pub clock_offset_ns: i64,
    /// Ping: (t1, 0, 0); pong: (t1, t2, t3), CLOCK_MONOTONIC of each side, ns.
    pub t_ns: [u64; 3],
    /// Offer: the agents the host runs.
    pub agent_ids: [u32; MAX_AGENTS],
    /// Offer, Accept, Refuse: how many bytes of `build` are valid.
    pub build_len: u32,
    /// Offer, Accept, Refuse: the sender's build id (version and the executable's hash).
    pub build: [u8; MAX_BUILD_ID],
    /// How many bytes of `text` are valid.
    pub text_len: u32,
    /// Offer: the scenario as TOML; Refuse: why.
    pub text: [u8; MAX_OFFER_TEXT],
}

impl Default for HostMsg {
    fn default() -> Self {
        HostMsg {
            header: Header::default(),
            kind: 0,
            host: 0,
            realtime: 0,
            n_ids: 0,
            spin_us: 0,
            hold_ms: 0,
            rt_spin_us: 0,
            clock_offset_ns: 0,
            t_ns: [0; 3],
            agent_ids: [0; MAX_AGENTS],
            build_len: 0,
            build: [0; MAX_BUILD_ID],
            text_len: 0,
            text: [0; MAX_OFFER_TEXT],
        }
    }
}

impl HostMsg {
    /// A message of `kind` with a fresh header.
    pub fn new(kind: HostKind, sender_id: u32, run_id: u64, seq: u64, stamp_ns: u64) -> HostMsg {
        HostMsg {
            header: Header::new(sender_id, run_id, seq, stamp_ns),
            kind: kind as u32,
            ..HostMsg::default()
        }
    }

    /// The kind, if known.
    pub fn kind(&self) -> Option<HostKind> {
        HostKind::of(self.kind)
    }

    /// Sets the text; `None` if it does not fit.
    pub fn set_text(&mut self, text: &str) -> Option<()> {
        let b = text.as_bytes();
        (b.len() <= MAX_OFFER_TEXT).then(|| {
            self.text[..b.len()].copy_from_slice(b);
            self.text_len = b.len() as u32;
        })
    }

    /// The text, if its length is in bounds and it is UTF-8.
    pub fn text(&self) -> Option<&str> {
        let n = self.text_len as usize;
        (n <= MAX_OFFER_TEXT).then(|| std::str::from_utf8(&self.text[..n]).ok()).flatten()
    }

    /// Sets the build id (cut at [`MAX_BUILD_ID`] bytes, on a character boundary).
    pub fn set_build(&mut self, build: &str) {
        let mut n = build.len().min(MAX_BUILD_ID);
        while !build.is_char_boundary(n) {
            n -= 1;
        }
        self.build[..n].copy_from_slice(&build.as_bytes()[..n]);
        self.build_len = n as u32;
    }

    /// The build id, if its length is in bounds and it is UTF-8.
    pub fn build(&self) -> Option<&str> {
        let n = self.build_len as usize;
        (n <= MAX_BUILD_ID).then(|| std::str::from_utf8(&self.build[..n]).ok()).flatten()
    }

    /// The agent ids of an offer, if their count is in bounds.
    pub fn agent_ids(&self) -> Option<&[u32]> {
        let n = self.n_ids as usize;
        (n <= MAX_AGENTS).then(|| &self.agent_ids[..n])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_build_and_ids_out_of_bounds_read_as_none() {
        let mut m = HostMsg::new(HostKind::Offer, 1002, 7, 0, 0);
        m.set_text("[scenario]").unwrap();
        m.set_build("0.1.0 abc");
        assert_eq!(
            (m.text(), m.build(), m.kind()),
            (Some("[scenario]"), Some("0.1.0 abc"), Some(HostKind::Offer))
        );
        assert!(m.set_text(&"x".repeat(MAX_OFFER_TEXT + 1)).is_none());
        m.text_len = MAX_OFFER_TEXT as u32 + 1;
        m.build_len = u32::MAX;
        m.n_ids = MAX_AGENTS as u32 + 1;
        m.kind = 99;
        assert_eq!((m.text(), m.build(), m.agent_ids(), m.kind()), (None, None, None, None));
    }
}
