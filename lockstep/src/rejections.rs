//! Rejected messages, logged so that a flood cannot fill a disk: the first few of each reason in
//! full, then at most one line a second saying how many more there were. The counting is the
//! protocol's ([`skidsim_protocol::rejections`]).

use std::time::{Duration, Instant};

pub use skidsim_protocol::rejections::{reason_of, Rejection, RejectionCounts};

/// Rejections of one reason logged in full before they are only counted.
const IN_FULL: u64 = 5;
/// How often the count of the rejections not logged in full is logged.
const SUMMARY_EVERY: Duration = Duration::from_secs(1);

/// The log of one participant's (or the time-master's) rejections.
pub struct RejectionLog {
    /// Whose rejections these are, for the log.
    who: String,
    /// Rejections counted since the last summary line, and when that was.
    unlogged: u64,
    last_summary: Instant,
}

impl RejectionLog {
    pub fn new(who: &str) -> RejectionLog {
        RejectionLog {
            who: who.to_string(),
            unlogged: 0,
            last_summary: Instant::now(),
        }
    }

    /// Logs a rejection of which `seen` of its reason came before; `detail` is made only when
    /// it is logged in full.
    pub fn note(
        &mut self,
        reason: &str,
        seen: u64,
        detail: impl FnOnce() -> String,
        counts: &RejectionCounts,
    ) {
        if seen < IN_FULL {
            tracing::warn!(
                "{}: rejected a message: {reason}: {}{}",
                self.who,
                detail(),
                if seen + 1 == IN_FULL {
                    " (more of this reason are counted, not logged one by one)"
                } else {
                    ""
                }
            );
        } else {
            self.unlogged += 1;
        }
        self.summarise(false, counts);
    }

    /// Logs how many rejections were only counted, at most once every [`SUMMARY_EVERY`], or now
    /// when `now` is set (at the end).
    pub fn summarise(&mut self, now: bool, counts: &RejectionCounts) {
        if self.unlogged > 0 && (now || self.last_summary.elapsed() >= SUMMARY_EVERY) {
            tracing::warn!(
                "{}: rejected {} more message(s) since {:.1?} ago; {} in all: {}",
                self.who,
                self.unlogged,
                self.last_summary.elapsed(),
                counts.total(),
                counts.describe()
            );
            self.unlogged = 0;
            self.last_summary = Instant::now();
        }
    }
}

/// Rejections counted and logged in one place (the time-master's).
pub struct Rejections {
    counts: RejectionCounts,
    log: RejectionLog,
}

impl Rejections {
    pub fn new(who: &str) -> Rejections {
        Rejections {
            counts: RejectionCounts::default(),
            log: RejectionLog::new(who),
        }
    }

    /// Counts a rejected message; `detail` is made only when it is logged.
    pub fn add(&mut self, reason: &'static str, sender: &str, detail: impl FnOnce() -> String) {
        let seen = self.counts.add(reason, sender);
        self.log.note(reason, seen, detail, &self.counts);
    }

    /// Logs the count of those not logged in full, now.
    pub fn summarise(&mut self) {
        self.log.summarise(true, &self.counts);
    }

    pub fn total(&self) -> u64 {
        self.counts.total()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_every_rejection_by_reason_and_sender_but_logs_only_the_first_few_in_full() {
        let mut r = Rejections::new("plant");
        for i in 0..1000 {
            let sender = if i % 2 == 0 { "controller" } else { "mallory" };
            r.add("unauthenticated", sender, || format!("message {i}"));
        }
        r.add("past", "controller", || "late".into());
        assert_eq!(r.total(), 1001);
        assert_eq!(
            r.log.unlogged,
            1000 - IN_FULL,
            "the first of each reason are logged"
        );
        assert_eq!(
            r.counts.describe(),
            "past: 1 from `controller`; unauthenticated: 500 from `controller`, 500 from `mallory`"
        );
        r.summarise();
        assert_eq!(r.log.unlogged, 0, "counted in a summary line");
    }
}
