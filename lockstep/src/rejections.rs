//! Rejected messages: counted by reason and claimed sender, and logged so that a flood cannot
//! fill a disk: the first few of each reason in full, then at most one line a second saying how
//! many more there were.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use skidsim_protocol::wire::WireError;

/// Rejections of one reason logged in full before they are only counted.
const IN_FULL: u64 = 5;
/// How often the count of the rejections not logged in full is logged.
const SUMMARY_EVERY: Duration = Duration::from_secs(1);

/// The reason counted for a message that did not open or decode.
pub fn reason_of(e: &WireError) -> &'static str {
    match e {
        WireError::Unauthenticated => "unauthenticated",
        WireError::UnknownSender(_) => "unknown sender",
        _ => "undecodable",
    }
}

pub struct Rejections {
    /// Whose rejections these are, for the log.
    who: String,
    /// By reason, then by claimed sender.
    counts: BTreeMap<&'static str, BTreeMap<String, u64>>,
    total: u64,
    /// Rejections counted since the last summary line, and when that was.
    unlogged: u64,
    last_summary: Instant,
}

impl Rejections {
    pub fn new(who: &str) -> Rejections {
        Rejections {
            who: who.to_string(),
            counts: BTreeMap::new(),
            total: 0,
            unlogged: 0,
            last_summary: Instant::now(),
        }
    }

    /// Counts a rejected message; `detail` is made only when it is logged.
    pub fn add(&mut self, reason: &'static str, sender: &str, detail: impl FnOnce() -> String) {
        let of_reason = self.counts.entry(reason).or_default();
        let seen: u64 = of_reason.values().sum();
        *of_reason.entry(sender.to_string()).or_default() += 1;
        self.total += 1;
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
        self.summarise(false);
    }

    /// Logs how many rejections were only counted, at most once every [`SUMMARY_EVERY`], or now
    /// when `now` is set (at the end).
    pub fn summarise(&mut self, now: bool) {
        if self.unlogged > 0 && (now || self.last_summary.elapsed() >= SUMMARY_EVERY) {
            tracing::warn!(
                "{}: rejected {} more message(s) since {:.1?} ago; {} in all: {}",
                self.who,
                self.unlogged,
                self.last_summary.elapsed(),
                self.total,
                self.describe()
            );
            self.unlogged = 0;
            self.last_summary = Instant::now();
        }
    }

    pub fn total(&self) -> u64 {
        self.total
    }

    /// "reason: n from `sender`, …; …", for the log.
    pub fn describe(&self) -> String {
        self.counts
            .iter()
            .map(|(reason, senders)| {
                let senders: Vec<String> = senders
                    .iter()
                    .map(|(s, n)| format!("{n} from `{s}`"))
                    .collect();
                format!("{reason}: {}", senders.join(", "))
            })
            .collect::<Vec<_>>()
            .join("; ")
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
            r.unlogged,
            1000 - IN_FULL,
            "the first of each reason are logged"
        );
        assert_eq!(
            r.describe(),
            "past: 1 from `controller`; unauthenticated: 500 from `controller`, 500 from `mallory`"
        );
        r.summarise(true);
        assert_eq!(r.unlogged, 0, "counted in a summary line");
    }
}
