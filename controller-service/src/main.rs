//! The controller service: the controller core behind the lockstep. At step k it waits for the
//! state sample and the reference of k, and publishes u(k) with the terms of the control law.

use std::process::ExitCode;

use clap::Parser;
use skidsim_lockstep::batch::Batcher;
use skidsim_lockstep::participant::Stop;
use skidsim_lockstep::service::{
    exit_with, init_logging, run_participant, spec, ServiceArgs, EXIT_CODES,
};
use skidsim_lockstep::wire::{AnySample, Role, Topic};
use skidsim_model::controller::ControllerInput;
use skidsim_model::core::Core;
use skidsim_model::runner::Cores;

/// skidsim controller service: the paper's kinematic and sliding-mode control law (MODEL.md §8) in lockstep.
#[derive(Parser)]
#[command(version, after_help = EXIT_CODES)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
    /// Participant name, as the time-master expects it.
    #[arg(long, default_value = "controller")]
    name: String,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging();
    let inputs = [(Topic::State, "plant"), (Topic::Reference, "trajectory")];
    let spec = spec(
        &cli.service,
        &cli.name,
        Role::Controller,
        &inputs,
        &[Topic::Control, Topic::ControlRecord],
    );
    exit_with(
        "controller",
        run_participant(
            &cli.service,
            spec,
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
                        let AnySample::Reference(reference) = p.receive(Topic::Reference, k)?
                        else {
                            unreachable!("reference topic carries references")
                        };
                        let out = controller.step(
                            k,
                            &ControllerInput {
                                measured: state.measured(),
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
        ),
    )
}
