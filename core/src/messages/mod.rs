//! Wire messages, one file per direction (STYLE §4).
//!
//! Every message is a fixed-size `#[repr(C)]` value type with no heap, pointer or `String`
//! inside, so it can be loaned from iceoryx2 shared memory and written in place. Every one
//! starts with a [`Header`]: protocol version, run id, sender id, tick and a monotonic
//! timestamp. The in-process engine and the processes exchange exactly these structs.

mod agent_to_fusion;
mod agent_to_supervisor;
mod bench;
mod fusion_to_agent;
mod fusion_to_supervisor;
mod fusion_to_target;
mod handshake;
mod header;
mod recovery;
mod supervisor_to_all;
mod target_to_fusion;
pub mod validate;

pub use agent_to_fusion::{AgentState, LidarScan, MAX_SCAN_POINTS, limit_flags};
pub use agent_to_supervisor::LatencyReport;
pub use bench::BenchReply;
pub use fusion_to_agent::{Command, Phase, command_flags};
pub use fusion_to_supervisor::Estimate;
pub use fusion_to_target::TickDone;
pub use handshake::{HostKind, HostMsg, MAX_BUILD_ID, MAX_OFFER_TEXT};
pub use header::{FUSION_ID, Header, PROTOCOL_VERSION, SUPERVISOR_ID, TARGET_ID};
pub use recovery::{FusionCheckpoint, MAX_EDGES, Resume, ResumeRole, resume_flags};
pub use supervisor_to_all::{Control, ControlKind};
pub use target_to_fusion::TargetTruth;
