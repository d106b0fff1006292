//! The samples of one input topic waiting for their step, in a window that starts at the next
//! step to be consumed: a sample is stored and taken in place. (A map of steps to samples moved
//! its samples around its nodes on inserts and removals: docs/speed.md.)

use std::collections::VecDeque;

use skidsim_protocol::wire::AnySample;

/// Samples by step, from [`StepBuffer::next`] on.
#[derive(Debug, Default)]
pub struct StepBuffer {
    /// The next step to be consumed: samples of earlier steps are from the past.
    next: u64,
    /// The sample of step `next + i` at `i`, if it has arrived.
    slots: VecDeque<Option<AnySample>>,
}

impl StepBuffer {
    pub fn next(&self) -> u64 {
        self.next
    }

    pub fn contains(&self, k: u64) -> bool {
        self.index(k)
            .and_then(|i| self.slots.get(i))
            .is_some_and(Option::is_some)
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
        self.slots.drain(..=i);
        self.next = k + 1;
        Some(sample)
    }

    /// Drops every sample and starts again at step k (a restore).
    pub fn reset(&mut self, k: u64) {
        self.slots.clear();
        self.next = k;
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
        let mut b = StepBuffer::default();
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
        let mut b = StepBuffer::default();
        b.insert(0, force(0.0));
        b.insert(3, force(3.0));
        assert_eq!(b.take(3), Some(force(3.0)));
        assert_eq!(b.next(), 4);
        assert!(!b.contains(0), "step 0 is in the past now");
    }

    #[test]
    fn a_reset_drops_everything_and_moves_the_start() {
        let mut b = StepBuffer::default();
        b.insert(5, force(5.0));
        b.reset(3);
        assert_eq!(b.next(), 3);
        assert!(!b.contains(5));
        b.insert(3, force(3.0));
        assert_eq!(b.take(3), Some(force(3.0)));
    }
}
