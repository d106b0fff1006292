//! A test fault: a sample that a participant does not send, as if lost in flight with every
//! participant alive, for the tests of stall recovery (docs/faults.md, "Stalls"). Only tests
//! set it: `SKIDSIM_TEST_LOSE_SAMPLE=TOPIC@STEP` loses the sample of TOPIC (a topic's name, as
//! `state`) at STEP in the first epoch, `TOPIC@STEP/every-epoch` in every epoch.

use skidsim_protocol::wire::Topic;

/// The variable that sets it.
pub const VAR: &str = "SKIDSIM_TEST_LOSE_SAMPLE";

#[derive(Clone, Debug, PartialEq)]
pub struct LostSample {
    topic: Topic,
    step: u64,
    every_epoch: bool,
}

impl LostSample {
    /// The fault [`VAR`] sets, if any.
    pub fn from_env() -> Result<Option<LostSample>, String> {
        match std::env::var(VAR) {
            Ok(text) => LostSample::parse(&text).map(Some),
            Err(_) => Ok(None),
        }
    }

    fn parse(text: &str) -> Result<LostSample, String> {
        let bad = || format!("{VAR}={text}: expected TOPIC@STEP or TOPIC@STEP/every-epoch");
        let (sample, every_epoch) = match text.strip_suffix("/every-epoch") {
            Some(sample) => (sample, true),
            None => (text, false),
        };
        let (topic, step) = sample.split_once('@').ok_or_else(bad)?;
        Ok(LostSample {
            topic: *Topic::ALL
                .iter()
                .find(|t| t.name() == topic)
                .ok_or_else(bad)?,
            step: step.parse().map_err(|_| bad())?,
            every_epoch,
        })
    }

    /// Whether the sample of `topic` at `step` in `epoch` is lost.
    pub fn loses(&self, topic: Topic, step: u64, epoch: u64) -> bool {
        topic == self.topic && step == self.step && (self.every_epoch || epoch == 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_sample_and_its_epochs_and_refuses_anything_else() {
        let once = LostSample::parse("state@12000").unwrap();
        assert!(once.loses(Topic::State, 12_000, 0));
        assert!(!once.loses(Topic::State, 12_000, 1));
        assert!(!once.loses(Topic::Control, 12_000, 0));
        assert!(!once.loses(Topic::State, 12_001, 0));
        let always = LostSample::parse("control@5/every-epoch").unwrap();
        assert!(always.loses(Topic::Control, 5, 3));
        for bad in ["state", "nothing@1", "state@x", "state@1/sometimes"] {
            assert!(LostSample::parse(bad).is_err(), "{bad}");
        }
    }
}
