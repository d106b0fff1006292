//! The controller service: the controller core behind the lockstep. At step k it waits for the
//! state sample and the reference of k, and publishes u(k) with the terms of the control law,
//! to the plant at once and to the recorders in batches.

use std::process::ExitCode;

use skidsim_lockstep::batch::Batcher;
use skidsim_lockstep::participant::Stop;
use skidsim_lockstep::service::{serve_participant, ServiceKind};
use skidsim_lockstep::wire::{AnySample, Role, Topic};
use skidsim_model::controller::ControllerInput;
use skidsim_model::core::Core;
use skidsim_model::runner::Cores;

const KIND: ServiceKind = ServiceKind {
    binary: "controller-service",
    about: "skidsim controller service: the paper's kinematic and sliding-mode control law (MODEL.md §8) in lockstep.",
    role: Role::Controller,
    inputs: &[(Topic::State, "plant"), (Topic::Reference, "trajectory")],
    outputs: &[Topic::Control, Topic::ControlRecord],
};

fn main() -> ExitCode {
    serve_participant(
        &KIND,
        |_| Ok(()),
        |p, scenario| {
            let Cores { mut controller, .. } = Cores::new(scenario);
            let mut record = Batcher::new(Topic::ControlRecord);
            // What was computed reaches the recorders, also when the run stops early.
            let mut steps = || -> Result<(), Stop> {
                for k in 0..scenario.steps {
                    for e in p.begin_step(k)? {
                        controller.apply(&e.event);
                    }
                    let AnySample::State(state) = p.receive(Topic::State, k)? else {
                        unreachable!("state topic carries states")
                    };
                    let AnySample::Reference(reference) = p.receive(Topic::Reference, k)? else {
                        unreachable!("reference topic carries references")
                    };
                    let out = controller.step(
                        k,
                        &ControllerInput {
                            measured: state.measured,
                            reference,
                        },
                    );
                    p.publish(Topic::Control, k, &out)?;
                    record.push(p, k, out)?;
                }
                Ok(())
            };
            let result = steps();
            record.flush(p)?;
            result?;
            Ok((scenario.steps, None))
        },
    )
}
