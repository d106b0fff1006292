//! What a service's stepper does with the model's cores around their steps: hands them the
//! events of a step, and snapshots and restores them in the protocol's snapshot codec, whatever
//! waits in the service's batch being dropped on a restore (it is computed again).

use serde::{de::DeserializeOwned, Serialize};
use skidsim_lockstep::batch::Batcher;
use skidsim_model::core::Core;
use skidsim_protocol::events::ScheduledEvent;
use skidsim_protocol::snapshot::{decode_snapshot, encode_snapshot};

/// Hands every event that applies from this step on to `core`.
pub fn apply_events(core: &mut impl Core, events: &[ScheduledEvent]) {
    for e in events {
        core.apply(&e.event);
    }
}

/// The snapshot of a service with one core.
pub fn snapshot(core: &impl Core) -> Vec<u8> {
    encode_snapshot(&core.snapshot())
}

/// Restores a service with one core from [`snapshot`]'s bytes and drops what waits in its batch.
pub fn restore<T: Serialize>(
    core: &mut impl Core,
    batch: &mut Batcher<T>,
    bytes: &[u8],
) -> Result<(), String> {
    restore_with(batch, bytes, |state| core.restore(&state))
}

/// Decodes a service's snapshot, hands it to `restore` and drops what waits in its batch.
pub fn restore_with<S: Serialize + DeserializeOwned, T: Serialize>(
    batch: &mut Batcher<T>,
    bytes: &[u8],
    restore: impl FnOnce(S),
) -> Result<(), String> {
    restore(decode_snapshot(bytes)?);
    batch.discard();
    Ok(())
}
