//! skidsim's lockstep protocol over Zenoh 1.x (docs/architecture.md): the wire types in a versioned
//! envelope, the key expressions of a run, the time-master as a pure state machine, and the
//! participant runtime every service uses.

pub mod access;
pub mod batch;
pub mod drive;
pub mod liveliness;
pub mod lost_sample;
pub mod master;
pub mod network;
pub mod participant;
pub mod pingpong;
pub mod poller;
pub mod rejections;
pub mod router;
pub mod termination;
pub mod time_master;
pub mod watch;
