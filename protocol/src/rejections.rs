//! Rejected messages counted by reason and claimed sender: what a participant reports in its
//! progress and what its log summarises. How they are logged is the runtime's.

use std::collections::BTreeMap;

use crate::wire::WireError;

/// The reason counted for a message that did not open or decode.
pub fn reason_of(e: &WireError) -> &'static str {
    match e {
        WireError::Unauthenticated => "unauthenticated",
        WireError::UnknownSender(_) => "unknown sender",
        _ => "undecodable",
    }
}

/// One rejected message: why, who its header names (`?` when it has none), and what it was.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Rejection {
    pub reason: &'static str,
    pub sender: String,
    pub detail: String,
}

#[derive(Clone, Debug, Default)]
pub struct RejectionCounts {
    /// By reason, then by claimed sender.
    counts: BTreeMap<&'static str, BTreeMap<String, u64>>,
    total: u64,
}

impl RejectionCounts {
    /// Counts a rejection; returns how many of its reason were counted before it.
    pub fn add(&mut self, reason: &'static str, sender: &str) -> u64 {
        let of_reason = self.counts.entry(reason).or_default();
        let seen: u64 = of_reason.values().sum();
        *of_reason.entry(sender.to_string()).or_default() += 1;
        self.total += 1;
        seen
    }

    pub fn total(&self) -> u64 {
        self.total
    }

    /// How many of each reason.
    pub fn by_reason(&self) -> BTreeMap<&'static str, u64> {
        self.counts
            .iter()
            .map(|(reason, senders)| (*reason, senders.values().sum()))
            .collect()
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
