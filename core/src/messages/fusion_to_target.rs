//! Fusion → target (and supervisor): a tick is done.

use super::Header;
use iceoryx2::prelude::ZeroCopySend;

/// Fusion has published every command of `header.tick`: in lockstep this releases the
/// target to the next tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("lasso::TickDone")]
#[repr(C)]
pub struct TickDone {
    /// Sender is [`super::FUSION_ID`].
    pub header: Header,
    /// The phase of that tick (wire value of [`super::Phase`]).
    pub phase: u32,
    /// Union of the commands' flags.
    pub flags: u32,
    /// Messages fusion has rejected so far, by reason (wire order of
    /// [`super::validate::Reject`]).
    pub rejected: [u64; 6],
}
