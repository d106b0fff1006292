//! The plant service: the plant and sensor cores behind the lockstep. At step k it publishes the
//! state sample (true state, measured state, environment) to the controller, waits for u(k),
//! integrates to k+1 and publishes its record of k (the sample, the input it applied, the active
//! faults) to the recorders in batches. With a force federate in the run, its force for step k is
//! ε over that step.

use std::process::ExitCode;

use skidsim_lockstep::batch::Batcher;
use skidsim_lockstep::participant::{Participant, Stop};
use skidsim_lockstep::service::{serve_participant, ServiceKind};
use skidsim_lockstep::wire::{AnySample, PlantRecord, Role, StateSample, Topic};
use skidsim_model::core::Core;
use skidsim_model::events::Event;
use skidsim_model::runner::Cores;

const KIND: ServiceKind = ServiceKind {
    binary: "plant-service",
    about: "skidsim plant service: integrates the robot's dynamics (MODEL.md §6) in lockstep.",
    role: Role::Plant,
    inputs: &[(Topic::Control, "controller")],
    outputs: &[Topic::State, Topic::StateRecord],
};

/// With a force federate in the run, its samples are an input of every step.
fn subscribe_force(p: &mut Participant) -> Result<(), Stop> {
    match p.config().force_from.clone() {
        Some(name) => p.add_input(Topic::Force, &name),
        None => Ok(()),
    }
}

fn main() -> ExitCode {
    serve_participant(&KIND, subscribe_force, |p, scenario| {
        let force_from = p.config().force_from.clone();
        let Cores {
            mut plant,
            mut sensor,
            ..
        } = Cores::new(scenario);
        let mut record = Batcher::new(Topic::StateRecord);
        // What was computed reaches the recorders, also when the run stops early.
        let mut steps = || -> Result<(), Stop> {
            for k in 0..scenario.steps {
                for e in p.begin_step(k)? {
                    plant.apply(&e.event);
                    sensor.apply(&e.event);
                }
                if force_from.is_some() {
                    let AnySample::Force(force) = p.receive(Topic::Force, k)? else {
                        unreachable!("force topic carries forces")
                    };
                    plant.apply(&Event::Disturbance(force));
                }
                let truth = *plant.state();
                if !truth.is_finite() {
                    return Err(Stop::Aborted(format!(
                        "the plant state is no longer finite at step {k}: the closed loop diverged"
                    )));
                }
                let measured = sensor.step(k, &truth);
                let sample = StateSample {
                    truth,
                    measured,
                    env: *plant.environment(),
                };
                p.publish(Topic::State, k, &sample)?;
                let AnySample::Control(control) = p.receive(Topic::Control, k)? else {
                    unreachable!("control topic carries controls")
                };
                let out = plant.step(k, &control.terms.u);
                let faults = sensor.faults() | out.faults;
                record.push(
                    p,
                    k,
                    PlantRecord {
                        sample,
                        applied: out.applied,
                        faults,
                    },
                )?;
            }
            Ok(())
        };
        let result = steps();
        record.flush(p)?;
        result?;
        Ok((scenario.steps, None))
    })
}
