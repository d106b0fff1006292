//! The recorder: a participant that subscribes every data topic and rebuilds, step by step, the
//! same [`Sample`] the in-process runner records, so both give the same digest.

use skidsim_model::sample::{RunDigest, Sample};
use skidsim_model::scenario::Scenario;

use crate::participant::{Participant, Stop};
use crate::wire::{AnySample, Topic};

/// The recorder's name and the sources it expects.
pub const RECORDER_INPUTS: [(Topic, &str); 3] = [
    (Topic::StateRecord, "plant"),
    (Topic::Reference, "trajectory"),
    (Topic::ControlRecord, "controller"),
];

/// Records every step of the run in order, handing each sample to `on_sample`; returns the
/// steps recorded and their digest. On a stop, what was recorded so far has been handed over.
pub fn record(
    participant: &mut Participant,
    scenario: &Scenario,
    digest: &mut RunDigest,
    mut on_sample: impl FnMut(&Sample),
) -> Result<u64, Stop> {
    for k in 0..scenario.steps {
        participant.begin_step(k)?;
        let AnySample::PlantRecord(plant) = participant.receive(Topic::StateRecord, k)? else {
            unreachable!("state record topic")
        };
        let AnySample::Reference(reference) = participant.receive(Topic::Reference, k)? else {
            unreachable!("reference topic")
        };
        let AnySample::Control(control) = participant.receive(Topic::ControlRecord, k)? else {
            unreachable!("control topic")
        };
        let sample = Sample {
            step: k,
            t: scenario.time_of(k),
            state: plant.sample.truth,
            reference,
            control: *control,
            env: plant.sample.env,
            applied: plant.applied,
            faults: plant.faults | control.faults,
        };
        digest.add(&sample);
        on_sample(&sample);
    }
    Ok(scenario.steps)
}
