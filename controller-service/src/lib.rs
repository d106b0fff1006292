//! The controller service: the controller core behind the lockstep. At step k it waits for the
//! state sample and the reference of k, and publishes u(k) with the terms of the control law,
//! to the plant at once and to the recorders in batches.

use skidsim_lockstep::batch::Batcher;
use skidsim_lockstep::drive::Stepper;
use skidsim_lockstep::participant::{Participant, Stop};
use skidsim_lockstep::poller::Driving;
use skidsim_model::controller::{Controller, ControllerInput, ControllerOutput};
use skidsim_model::core::Core;
use skidsim_model::events::ScheduledEvent;
use skidsim_model::runner::Cores;
use skidsim_model::scenario::Scenario;
use skidsim_protocol::wire::{AnySample, Role, Topic};
use skidsim_services::cores;
use skidsim_services::service::ServiceKind;

/// What the service is, for its `main` and for a test that runs it in its own process.
pub const KIND: ServiceKind = ServiceKind {
    binary: "controller-service",
    about: "skidsim controller service: the paper's kinematic and sliding-mode control law (docs/model.md §8) in lockstep.",
    role: Role::Controller,
    inputs: &[(Topic::State, "plant"), (Topic::Reference, "trajectory")],
    driving: Driving::OnArrival,
};

pub struct ControllerService {
    controller: Controller,
    record: Batcher<ControllerOutput>,
}

impl Stepper for ControllerService {
    async fn step(
        &mut self,
        p: &mut Participant,
        k: u64,
        events: &[ScheduledEvent],
    ) -> Result<(), Stop> {
        cores::apply_events(&mut self.controller, events);
        let AnySample::State(state) = p.receive(Topic::State, k).await? else {
            unreachable!("state topic carries states")
        };
        let AnySample::Reference(reference) = p.receive(Topic::Reference, k).await? else {
            unreachable!("reference topic carries references")
        };
        let out = self.controller.step(
            k,
            &ControllerInput {
                measured: state.measured,
                reference,
            },
        );
        p.publish(Topic::Control, k, &out)?;
        self.record.push(p, k, out)
    }

    fn flush(&mut self, p: &mut Participant) -> Result<(), Stop> {
        self.record.flush(p)
    }

    fn snapshot(&mut self) -> Vec<u8> {
        cores::snapshot(&self.controller)
    }

    fn restore(&mut self, snapshot: &[u8]) -> Result<(), String> {
        cores::restore(&mut self.controller, &mut self.record, snapshot)
    }
}

/// The service's stepper for the run `p` joined, of `scenario`.
pub fn make(_p: &Participant, scenario: &Scenario) -> ControllerService {
    ControllerService {
        controller: Cores::new(scenario).controller,
        record: Batcher::new(Topic::ControlRecord),
    }
}
