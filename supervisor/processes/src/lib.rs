//! # lasso-processes
//!
//! The processes: the engagement as a swarm of operating-system processes over iceoryx2.
//! [`launch`] starts a run (spawns the agents, the target and fusion, and stops and cleans
//! up after them), `supervise` referees it tick by tick with the world's referee and
//! recovers from deaths, [`faults`] says which process is killed when and what a death
//! means, and [`rogue`] is the bad-input process of the tests. The [`children`] are the
//! swarm's processes: their options, names, spawning and handshake.
//!
//! Imports run one way: launch → supervise → children, faults; the world lies below.

pub mod children;
pub mod faults;
pub mod hosts;
pub mod launch;
pub mod remote;
pub mod rogue;
mod supervise;
