//! The samples of one input topic waiting for their step, in a window that starts at the next
//! step to be consumed: a sample is stored and taken in place. (A map of steps to samples moved
//! its samples around its nodes on inserts and removals: docs/speed.md.)
//!
//! Of the steps consumed last it keeps a fingerprint, so that a sample arriving after another
//! of its step was used can be told a repeat (harmless) from a different one (the run used a
//! sample its producer did not make, or the producer is not deterministic).

use std::collections::hash_map::RandomState;
use std::collections::VecDeque;
use std::hash::BuildHasher;

use crate::wire::{encode_body_into, AnySample};

/// Samples by step, from [`StepBuffer::next`] on.
#[derive(Debug)]
pub struct StepBuffer {
    /// The next step to be consumed: samples of earlier steps are from the past.
    next: u64,
    /// The sample of step `next + i` at `i`, if it has arrived.
    slots: VecDeque<Option<AnySample>>,
    /// The fingerprints of the steps before `next`, the last at the back (None: skipped).
    consumed: VecDeque<Option<u64>>,
    /// How many consumed steps are remembered.
    remember: usize,
    /// Keyed at random, so that no sender can aim at a fingerprint.
    hasher: RandomState,
    scratch: Vec<u8>,
}

impl StepBuffer {
    /// A buffer that remembers the last `remember` steps consumed.
    pub fn new(remember: usize) -> StepBuffer {
        StepBuffer {
            next: 0,
            slots: VecDeque::new(),
            consumed: VecDeque::with_capacity(remember),
            remember,
            hasher: RandomState::new(),
            scratch: Vec::with_capacity(512),
        }
    }

    pub fn next(&self) -> u64 {
        self.next
    }

    pub fn contains(&self, k: u64) -> bool {
        self.get(k).is_some()
    }

    /// The sample of step k, if it has arrived and is not consumed.
    pub fn get(&self, k: u64) -> Option<&AnySample> {
        self.slots.get(self.index(k)?)?.as_ref()
    }

    /// Stores the sample of step k. The caller has refused steps from the past and beyond its
    /// window (which bounds the buffer's length), so a past step is not stored.
    pub fn insert(&mut self, k: u64, sample: AnySample) {
        let Some(i) = self.index(k) else {
            debug_assert!(false, "step {k} is from the past (next {})", self.next);
            return;
        };
        if self.slots.len() <= i {
            self.slots.resize_with(i + 1, || None);
        }
        self.slots[i] = Some(sample);
    }

    /// Takes the sample of step k if it has arrived; the steps up to k are then consumed.
    pub fn take(&mut self, k: u64) -> Option<AnySample> {
        let i = self.index(k)?;
        let sample = self.slots.get_mut(i)?.take()?;
        for _ in 0..i {
            let skipped = self.slots.pop_front().flatten();
            let print = skipped.as_ref().map(|s| self.fingerprint(s));
            self.remember_consumed(print);
        }
        self.slots.pop_front();
        let print = self.fingerprint(&sample);
        self.remember_consumed(Some(print));
        self.next = k + 1;
        Some(sample)
    }

    /// Whether `sample` differs from the one consumed at step k, if that one is remembered.
    pub fn differs_from_consumed(&mut self, k: u64, sample: &AnySample) -> Option<bool> {
        let back = usize::try_from(self.next.checked_sub(k)?).ok()?;
        let i = self.consumed.len().checked_sub(back)?;
        let print = (*self.consumed.get(i)?)?;
        Some(self.fingerprint(sample) != print)
    }

    /// Drops every sample and starts again at step k (a restore).
    pub fn reset(&mut self, k: u64) {
        self.slots.clear();
        self.consumed.clear();
        self.next = k;
    }

    fn remember_consumed(&mut self, print: Option<u64>) {
        if self.consumed.len() == self.remember {
            self.consumed.pop_front();
        }
        if self.remember > 0 {
            self.consumed.push_back(print);
        }
    }

    fn fingerprint(&mut self, sample: &AnySample) -> u64 {
        self.scratch.clear();
        match sample {
            AnySample::State(s) => encode_body_into(s, &mut self.scratch),
            AnySample::PlantRecord(r) => encode_body_into(r, &mut self.scratch),
            AnySample::Reference(r) => encode_body_into(r, &mut self.scratch),
            AnySample::Control(c) => encode_body_into(c.as_ref(), &mut self.scratch),
            AnySample::Force(f) => encode_body_into(f, &mut self.scratch),
        }
        self.hasher.hash_one(&self.scratch)
    }

    fn index(&self, k: u64) -> Option<usize> {
        usize::try_from(k.checked_sub(self.next)?).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn force(x: f64) -> AnySample {
        AnySample::Force([x, 0.0, 0.0])
    }

    #[test]
    fn samples_are_taken_by_step_in_any_arrival_order() {
        let mut b = StepBuffer::new(8);
        b.insert(2, force(2.0));
        b.insert(0, force(0.0));
        assert!(b.contains(2) && b.contains(0) && !b.contains(1));
        assert_eq!(b.take(0), Some(force(0.0)));
        assert_eq!(b.next(), 1);
        assert_eq!(b.take(1), None, "step 1 has not arrived");
        assert_eq!(b.next(), 1, "a missing sample consumes nothing");
        b.insert(1, force(1.0));
        assert_eq!(b.take(1), Some(force(1.0)));
        assert_eq!(b.take(2), Some(force(2.0)));
        assert_eq!(b.next(), 3);
    }

    #[test]
    fn taking_a_later_step_consumes_the_skipped_ones() {
        let mut b = StepBuffer::new(8);
        b.insert(0, force(0.0));
        b.insert(3, force(3.0));
        assert_eq!(b.take(3), Some(force(3.0)));
        assert_eq!(b.next(), 4);
        assert!(!b.contains(0), "step 0 is in the past now");
    }

    #[test]
    fn a_consumed_step_tells_a_repeat_from_a_different_sample() {
        let mut b = StepBuffer::new(2);
        for k in 0..3 {
            b.insert(k, force(k as f64));
            b.take(k);
        }
        assert_eq!(b.differs_from_consumed(2, &force(2.0)), Some(false));
        assert_eq!(b.differs_from_consumed(1, &force(9.0)), Some(true));
        assert_eq!(b.differs_from_consumed(0, &force(9.0)), None, "forgotten");
        assert_eq!(
            b.differs_from_consumed(3, &force(3.0)),
            None,
            "not consumed"
        );
        b.insert(5, force(5.0));
        b.take(5);
        assert_eq!(b.differs_from_consumed(4, &force(4.0)), None, "skipped");
    }

    #[test]
    fn a_reset_drops_everything_and_moves_the_start() {
        let mut b = StepBuffer::new(8);
        b.insert(5, force(5.0));
        b.reset(3);
        assert_eq!(b.next(), 3);
        assert!(!b.contains(5));
        b.insert(3, force(3.0));
        assert_eq!(b.take(3), Some(force(3.0)));
    }
}
