//! The recorder: a participant that subscribes every data topic and rebuilds, step by step, the
//! same [`Sample`] the in-process runner records, so both give the same digest.
//!
//! After a restore the steps from the checkpoint on arrive a second time: they are not handed
//! over again but compared with what was recorded the first time, so a recovery that would
//! change the result is caught at the step where it differs.

use std::time::Duration;

use skidsim_lockstep::drive::Stepper;
use skidsim_lockstep::participant::{Participant, ParticipantSpec, Stop};
use skidsim_model::events::ScheduledEvent;
use skidsim_model::sample::{RunDigest, Sample};
use skidsim_model::scenario::Scenario;
use skidsim_protocol::snapshot::{decode_snapshot, encode_snapshot};
use skidsim_protocol::wire::{AnySample, Role, Topic};

/// The recorder's name and the sources it expects.
pub const RECORDER_INPUTS: [(Topic, &str); 3] = [
    (Topic::StateRecord, "plant"),
    (Topic::Reference, "trajectory"),
    (Topic::ControlRecord, "controller"),
];

/// The recorder's participant name.
pub const RECORDER_NAME: &str = "recorder";

/// The recorder participant's specification.
pub fn recorder_spec(join_timeout: Duration) -> ParticipantSpec {
    ParticipantSpec {
        name: RECORDER_NAME.into(),
        role: Role::Recorder,
        blocking: false,
        inputs: RECORDER_INPUTS
            .iter()
            .map(|(t, s)| (*t, s.to_string()))
            .collect(),
        outputs: vec![],
        join_timeout,
        stall_timeout: Duration::from_secs(30),
    }
}

/// What a recorder's sink does before a checkpoint: makes what it was handed durable enough that
/// a resume from that checkpoint finds it, or says why it cannot.
pub type OnFlush = Box<dyn FnMut() -> Result<(), String> + Send>;

/// Records every step of the run in order, handing each sample to `on_sample` once.
pub struct Recorder<F: FnMut(&Sample)> {
    scenario: Scenario,
    digest: RunDigest,
    /// Steps below this have been handed over.
    recorded: u64,
    /// The samples since the checkpoint before the last one (a restore goes back to the last
    /// complete checkpoint, which may be either), to compare with their second computation.
    kept: std::collections::VecDeque<Sample>,
    /// The step of the last checkpoint this recorder passed.
    last_checkpoint: u64,
    on_sample: F,
    on_flush: Option<OnFlush>,
}

impl<F: FnMut(&Sample)> Recorder<F> {
    pub fn new(scenario: &Scenario, on_sample: F) -> Self {
        Recorder {
            scenario: scenario.clone(),
            digest: RunDigest::new(),
            recorded: 0,
            kept: Default::default(),
            last_checkpoint: 0,
            on_sample,
            on_flush: None,
        }
    }

    /// Calls `on_flush` before every checkpoint (and at the end): the checkpoint waits for it,
    /// and its error aborts the run.
    pub fn on_flush(mut self, on_flush: OnFlush) -> Self {
        self.on_flush = Some(on_flush);
        self
    }

    /// A recorder that joins a resumed run: the steps below `from` were recorded by an earlier
    /// process (and are handed to the sink from its file), so they are neither expected nor
    /// handed over here.
    pub fn resuming(scenario: &Scenario, from: u64, on_sample: F) -> Self {
        Recorder {
            recorded: from,
            last_checkpoint: from,
            ..Recorder::new(scenario, on_sample)
        }
    }
}

impl<F: FnMut(&Sample) + Send> Stepper for Recorder<F> {
    async fn step(
        &mut self,
        p: &mut Participant,
        k: u64,
        _: &[ScheduledEvent],
    ) -> Result<(), Stop> {
        let AnySample::PlantRecord(plant) = p.receive(Topic::StateRecord, k).await? else {
            unreachable!("state record topic")
        };
        let AnySample::Reference(reference) = p.receive(Topic::Reference, k).await? else {
            unreachable!("reference topic")
        };
        let AnySample::Control(control) = p.receive(Topic::ControlRecord, k).await? else {
            unreachable!("control topic")
        };
        // The summary accumulates errors per segment: a segment the scenario does not have
        // cannot be the trajectory's, and is refused rather than indexed.
        let segments = self.scenario.segments.len();
        if reference.segment == 0 || reference.segment as usize > segments {
            return Err(Stop::Aborted(format!(
                "the reference of step {k} names trajectory segment {}, the scenario has {segments}",
                reference.segment
            )));
        }
        let sample = Sample {
            step: k,
            t: self.scenario.time_of(k),
            state: plant.sample.truth,
            reference,
            control: *control,
            env: plant.sample.env,
            applied: plant.applied,
            faults: plant.faults | control.faults,
        };
        if k < self.recorded {
            // The kept samples are consecutive steps: step k is at its offset from the first.
            let first = self
                .kept
                .front()
                .and_then(|f| k.checked_sub(f.step))
                .and_then(|i| self.kept.get(i as usize));
            let same = |a: &Sample| {
                a.values()
                    .iter()
                    .zip(sample.values())
                    .all(|(x, y)| x.to_bits() == y.to_bits())
            };
            if first.is_some_and(|first| !same(first)) {
                return Err(Stop::Aborted(format!(
                    "step {k}, computed again after a restore, differs from its first computation"
                )));
            }
            return Ok(());
        }
        self.digest.add(&sample);
        (self.on_sample)(&sample);
        self.kept.push_back(sample);
        self.recorded = k + 1;
        Ok(())
    }

    fn flush(&mut self, _: &mut Participant) -> Result<(), Stop> {
        match self.on_flush.as_mut().map(|f| f()) {
            Some(Err(why)) => Err(Stop::Aborted(format!("the recorder's output: {why}"))),
            _ => Ok(()),
        }
    }

    fn snapshot(&mut self) -> Vec<u8> {
        let before_last = self.last_checkpoint;
        while self.kept.front().is_some_and(|s| s.step < before_last) {
            self.kept.pop_front();
        }
        self.last_checkpoint = self.recorded;
        encode_snapshot(&self.recorded)
    }

    fn restore(&mut self, snapshot: &[u8]) -> Result<(), String> {
        let step: u64 = decode_snapshot(snapshot)?;
        if step > self.recorded {
            return Err(format!(
                "the checkpoint of step {step} is beyond the {} steps recorded here",
                self.recorded
            ));
        }
        Ok(())
    }

    fn digest(&self) -> Option<String> {
        Some(self.digest.hex())
    }
}
