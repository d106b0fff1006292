//! Batches of consecutive samples for the batched topics: fewer messages for whoever is not on
//! the loop's critical path (recorders, observers) and for references sent ahead.

use serde::Serialize;

use crate::participant::{Participant, Stop};
use skidsim_protocol::wire::{Topic, BATCH};

/// Consecutive samples waiting to be published on one topic.
pub struct Batcher<T> {
    topic: Topic,
    first: u64,
    items: Vec<T>,
}

impl<T: Serialize> Batcher<T> {
    pub fn new(topic: Topic) -> Self {
        Batcher {
            topic,
            first: 0,
            items: Vec::with_capacity(BATCH),
        }
    }

    /// Adds the sample of step k (steps must follow each other) and publishes a full batch.
    pub fn push(&mut self, p: &Participant, k: u64, item: T) -> Result<(), Stop> {
        if self.items.is_empty() {
            self.first = k;
        }
        debug_assert_eq!(
            self.first + self.items.len() as u64,
            k,
            "batched steps must be consecutive"
        );
        self.items.push(item);
        if self.items.len() >= BATCH {
            self.flush(p)?;
        }
        Ok(())
    }

    /// Drops what is waiting (after a restore, it is computed again).
    pub fn discard(&mut self) {
        self.items.clear();
    }

    /// Publishes what is waiting.
    pub fn flush(&mut self, p: &Participant) -> Result<(), Stop> {
        p.publish_batch(self.topic, self.first, &self.items)?;
        self.items.clear();
        Ok(())
    }
}
