//! skidsim's protocol, apart from any transport (docs/protocol.md): the wire types in a versioned
//! envelope with their one encoder and decoder, the key expressions of a run, the checks on
//! values received, a participant's protocol state machine without I/O, the `inject` and
//! `status` JSON, who publishes what, and the files a run leaves (saved runs, kept checkpoints,
//! event logs). The Zenoh runtime is `skidsim-lockstep`;
//! the Python client uses this crate through its binding.

pub mod durable;
pub mod inject;
pub mod keys;
pub mod participant;
pub mod rejections;
pub mod saved;
pub mod seal;
pub mod snapshot;
pub mod step_buffer;
pub mod validate;
pub mod wire;

/// The events a run schedules, as its configuration, injections and saved runs carry them: the
/// model's, named here so that the runtime reaches them through the protocol alone.
pub mod events {
    pub use skidsim_model::events::{Event, ScheduledEvent};
}
