//! Messages of `lasso bench ipc` only: the raw transport floor the pipeline is compared to.

use super::Header;
use iceoryx2::prelude::ZeroCopySend;

/// A 2 KiB reply of a benchmark worker (the size of an agent's state plus change).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("lasso::BenchReply")]
#[repr(C)]
pub struct BenchReply {
    /// Sender is the worker; tick is the tick answered.
    pub header: Header,
    /// Filler.
    pub data: [u64; 250],
}

impl Default for BenchReply {
    fn default() -> Self {
        BenchReply { header: Header::default(), data: [0; 250] }
    }
}
