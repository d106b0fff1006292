//! The plant service: the plant and sensor cores behind the lockstep. At step k it publishes the
//! state sample (true state, measured state, environment) to the controller, waits for u(k),
//! integrates to k+1 and publishes its record of k (the sample, the input it applied, the active
//! faults) to the recorders in batches. With a force federate in the run, its force for step k is
//! ε over that step.

use serde::{Deserialize, Serialize};
use skidsim_lockstep::batch::Batcher;
use skidsim_lockstep::drive::Stepper;
use skidsim_lockstep::participant::{Participant, Stop};
use skidsim_lockstep::poller::Driving;
use skidsim_model::core::Core;
use skidsim_model::events::{Event, ScheduledEvent};
use skidsim_model::plant::{Plant, PlantSnapshot};
use skidsim_model::runner::Cores;
use skidsim_model::scenario::Scenario;
use skidsim_model::sensor::{Sensor, SensorSnapshot};
use skidsim_protocol::snapshot::encode_snapshot;
use skidsim_protocol::wire::{AnySample, PlantRecord, Role, StateSample, Topic};
use skidsim_services::cores;
use skidsim_services::service::ServiceKind;

/// What the service is, for its `main` and for a test that runs it in its own process.
pub const KIND: ServiceKind = ServiceKind {
    binary: "plant-service",
    about: "skidsim plant service: integrates the robot's dynamics (docs/model.md §6) in lockstep.",
    role: Role::Plant,
    inputs: &[(Topic::Control, "controller")],
    driving: Driving::OnArrival,
};

pub struct PlantService {
    plant: Plant,
    sensor: Sensor,
    /// Whether a federate's force is an input of every step.
    forced: bool,
    record: Batcher<PlantRecord>,
}

#[derive(Serialize, Deserialize)]
struct PlantServiceSnapshot {
    plant: PlantSnapshot,
    sensor: SensorSnapshot,
}

impl Stepper for PlantService {
    async fn step(
        &mut self,
        p: &mut Participant,
        k: u64,
        events: &[ScheduledEvent],
    ) -> Result<(), Stop> {
        cores::apply_events(&mut self.plant, events);
        cores::apply_events(&mut self.sensor, events);
        if self.forced {
            let AnySample::Force(force) = p.receive(Topic::Force, k).await? else {
                unreachable!("force topic carries forces")
            };
            self.plant.apply(&Event::Disturbance(force));
        }
        let truth = *self.plant.state();
        if !truth.is_finite() {
            return Err(Stop::Aborted(format!(
                "the plant state is no longer finite at step {k}: the closed loop diverged"
            )));
        }
        let measured = self.sensor.step(k, &truth);
        let sample = StateSample {
            truth,
            measured,
            env: *self.plant.environment(),
        };
        p.publish(Topic::State, k, &sample)?;
        let AnySample::Control(control) = p.receive(Topic::Control, k).await? else {
            unreachable!("control topic carries controls")
        };
        let out = self.plant.step(k, &control.terms.u);
        let faults = self.sensor.faults() | out.faults;
        self.record.push(
            p,
            k,
            PlantRecord {
                sample,
                applied: out.applied,
                faults,
            },
        )
    }

    fn flush(&mut self, p: &mut Participant) -> Result<(), Stop> {
        self.record.flush(p)
    }

    fn snapshot(&mut self) -> Vec<u8> {
        encode_snapshot(&PlantServiceSnapshot {
            plant: self.plant.snapshot(),
            sensor: self.sensor.snapshot(),
        })
    }

    fn restore(&mut self, snapshot: &[u8]) -> Result<(), String> {
        cores::restore_with(&mut self.record, snapshot, |s: PlantServiceSnapshot| {
            self.plant.restore(&s.plant);
            self.sensor.restore(&s.sensor);
        })
    }
}

/// With a force federate in the run, its samples are an input of every step.
pub fn subscribe_force(p: &mut Participant) -> Result<(), Stop> {
    match p.config().force_from.clone() {
        Some(name) => p.add_input(Topic::Force, &name),
        None => Ok(()),
    }
}

/// The service's stepper for the run `p` joined, of `scenario`.
pub fn make(p: &Participant, scenario: &Scenario) -> PlantService {
    let Cores { plant, sensor, .. } = Cores::new(scenario);
    PlantService {
        plant,
        sensor,
        forced: p.config().force_from.is_some(),
        record: Batcher::new(Topic::StateRecord),
    }
}
