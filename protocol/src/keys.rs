//! Key expressions: everything of a run lives under `skidsim/<run-id>/`, so runs never see
//! each other.

use crate::wire::Topic;

/// The keys of one run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Keys {
    run: String,
}

/// A run id that cannot be used as one key chunk.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("run id `{0}` is not allowed: use 1 to 64 characters of A-Z, a-z, 0-9, '-' and '_'")]
pub struct BadRunId(pub String);

impl Keys {
    pub fn new(run: &str) -> Result<Self, BadRunId> {
        let ok = !run.is_empty()
            && run.len() <= 64
            && run
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if ok {
            Ok(Keys {
                run: run.to_string(),
            })
        } else {
            Err(BadRunId(run.to_string()))
        }
    }

    pub fn run(&self) -> &str {
        &self.run
    }

    fn key(&self, rest: &str) -> String {
        format!("skidsim/{}/{rest}", self.run)
    }

    /// Samples of a topic.
    pub fn data(&self, topic: Topic) -> String {
        self.key(&format!("data/{}", topic.name()))
    }

    /// Queryable: join the run.
    pub fn join(&self) -> String {
        self.key("ctl/join")
    }

    /// Queryable: report readiness at the barrier.
    pub fn ready(&self) -> String {
        self.key("ctl/ready")
    }

    /// The time-master's grants and end of run.
    pub fn grant(&self) -> String {
        self.key("ctl/grant")
    }

    /// Participants' progress and heartbeats.
    pub fn progress(&self, name: &str) -> String {
        self.key(&format!("ctl/progress/{name}"))
    }

    pub fn progress_all(&self) -> String {
        self.key("ctl/progress/*")
    }

    /// Queryable on the time-master: submit an event.
    pub fn inject(&self) -> String {
        self.key("inject")
    }

    /// Queryable on the time-master: the run's phase, progress and event log (JSON).
    pub fn status(&self) -> String {
        self.key("status")
    }

    /// A participant's snapshots at checkpoints, for the time-master's store.
    pub fn checkpoint(&self, name: &str) -> String {
        self.key(&format!("ctl/checkpoint/{name}"))
    }

    pub fn checkpoint_all(&self) -> String {
        self.key("ctl/checkpoint/*")
    }

    /// Liveliness token of a live participant's instance (a replacement has the same name and
    /// another instance, so the end of the one is not taken for the end of the other).
    pub fn alive(&self, name: &str, instance: u64) -> String {
        self.key(&format!("alive/{name}/{instance:016x}"))
    }

    /// The tokens of every instance of `name`.
    pub fn alive_of(&self, name: &str) -> String {
        self.key(&format!("alive/{name}/*"))
    }

    pub fn alive_all(&self) -> String {
        self.key("alive/*/*")
    }

    /// The name and instance in a key of [`Keys::alive_all`].
    pub fn parse_alive(key: &str) -> Option<(&str, u64)> {
        let mut chunks = key.rsplit('/');
        let instance = u64::from_str_radix(chunks.next()?, 16).ok()?;
        Some((chunks.next()?, instance))
    }

    /// The name in a key of [`Keys::progress_all`] or [`Keys::checkpoint_all`]: its last chunk.
    pub fn last_chunk(key: &str) -> &str {
        key.rsplit('/').next().unwrap_or(key)
    }
}

/// The time-master's participant name.
pub const MASTER_NAME: &str = "time-master";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_are_single_chunks() {
        assert!(Keys::new("paper-1_a").is_ok());
        for bad in ["", "a/b", "a*", "x".repeat(65).as_str(), "é"] {
            assert!(Keys::new(bad).is_err(), "{bad:?} accepted");
        }
        assert_eq!(
            Keys::new("r1").unwrap().data(Topic::State),
            "skidsim/r1/data/state"
        );
        let alive = Keys::new("r1").unwrap().alive("plant", 0xab);
        assert_eq!(alive, "skidsim/r1/alive/plant/00000000000000ab");
        assert_eq!(Keys::parse_alive(&alive), Some(("plant", 0xab)));
        assert_eq!(Keys::parse_alive("skidsim/r1/alive/plant/zz"), None);
        let alive = Keys::new("r1").unwrap().alive("plant", 0xab);
        assert_eq!(alive, "skidsim/r1/alive/plant/00000000000000ab");
        assert_eq!(Keys::parse_alive(&alive), Some(("plant", 0xab)));
        assert_eq!(Keys::parse_alive("skidsim/r1/alive/plant/zz"), None);
    }
}
