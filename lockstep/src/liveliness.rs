//! Liveliness with a grace period. Zenoh withdraws a peer's tokens when the link to it closes and
//! declares them again on the link that replaces it: when two peers open links to each other at
//! the same moment (an explicit connect meeting a gossip autoconnect), one link is closed, and a
//! liveliness subscriber sees a Delete, then a Put, of a token whose owner never went away. In CI
//! a plant stopped that way ("the time-master is gone") 70 ms after it joined a compose run
//! whose time-master was running. A token therefore counts as gone only once it stayed away for
//! [`TOKEN_GRACE`]; a process that really died is noticed that much later.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// How long a vanished token may stay away before its owner counts as gone.
pub const TOKEN_GRACE: Duration = Duration::from_secs(1);

/// Tokens that vanished and have not come back, with the moment each vanished.
#[derive(Debug)]
pub struct Vanished<K: Ord> {
    since: BTreeMap<K, Instant>,
}

impl<K: Ord> Default for Vanished<K> {
    fn default() -> Self {
        Vanished {
            since: BTreeMap::new(),
        }
    }
}

impl<K: Ord + Clone> Vanished<K> {
    /// The token of `key` vanished at `now` (the first Delete counts, repeated ones do not).
    pub fn vanished(&mut self, key: K, now: Instant) {
        self.since.entry(key).or_insert(now);
    }

    /// The token of `key` is declared again: returns how long it was away, if it had vanished.
    pub fn came_back(&mut self, key: &K, now: Instant) -> Option<Duration> {
        self.since
            .remove(key)
            .map(|at| now.saturating_duration_since(at))
    }

    /// Takes the tokens that have been away for the grace period at `now`: their owners are
    /// gone.
    pub fn gone(&mut self, now: Instant) -> Vec<K> {
        self.take_where(|_, at| now.saturating_duration_since(at) >= TOKEN_GRACE)
    }

    /// Takes the vanished tokens that `pick` selects, without waiting out the grace (their
    /// owner is known to be gone, e.g. a new instance of it has come).
    pub fn take_where(&mut self, pick: impl Fn(&K, Instant) -> bool) -> Vec<K> {
        let taken: Vec<K> = self
            .since
            .iter()
            .filter(|(k, at)| pick(k, **at))
            .map(|(k, _)| k.clone())
            .collect();
        for k in &taken {
            self.since.remove(k);
        }
        taken
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_token_that_comes_back_within_the_grace_is_not_gone() {
        let t0 = Instant::now();
        let mut v = Vanished::default();
        v.vanished("plant", t0);
        assert!(v.gone(t0 + TOKEN_GRACE / 2).is_empty());
        assert_eq!(
            v.came_back(&"plant", t0 + TOKEN_GRACE / 2),
            Some(TOKEN_GRACE / 2)
        );
        assert!(v.gone(t0 + TOKEN_GRACE * 3).is_empty());
    }

    #[test]
    fn a_token_away_for_the_grace_is_gone_once() {
        let t0 = Instant::now();
        let mut v = Vanished::default();
        v.vanished("plant", t0);
        // A repeated Delete does not restart the grace.
        v.vanished("plant", t0 + TOKEN_GRACE / 2);
        v.vanished("controller", t0 + TOKEN_GRACE / 2);
        assert_eq!(v.gone(t0 + TOKEN_GRACE), vec!["plant"]);
        assert!(v.gone(t0 + TOKEN_GRACE).is_empty());
        assert_eq!(v.gone(t0 + TOKEN_GRACE * 2), vec!["controller"]);
        assert_eq!(v.came_back(&"plant", t0 + TOKEN_GRACE * 2), None);
    }

    #[test]
    fn a_replaced_token_is_taken_at_once() {
        let t0 = Instant::now();
        let mut v = Vanished::default();
        v.vanished(("plant", 1), t0);
        v.vanished(("controller", 2), t0);
        assert_eq!(v.take_where(|k, _| k.0 == "plant"), vec![("plant", 1)]);
        assert_eq!(v.gone(t0 + TOKEN_GRACE), vec![("controller", 2)]);
    }
}
