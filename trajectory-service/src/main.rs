//! The trajectory service: publishes the reference of every granted step, in batches. It needs
//! no input, so it runs ahead of the loop up to the grant's horizon.

use std::process::ExitCode;

use clap::Parser;
use skidsim_lockstep::batch::Batcher;
use skidsim_lockstep::service::{
    exit_with, init_logging, run_participant, spec, ServiceArgs, EXIT_CODES,
};
use skidsim_lockstep::wire::{Role, Topic};
use skidsim_model::core::Core;
use skidsim_model::runner::Cores;

/// skidsim trajectory service: the desired path and arm reference (MODEL.md §7) in lockstep.
#[derive(Parser)]
#[command(version, after_help = EXIT_CODES)]
struct Cli {
    #[command(flatten)]
    service: ServiceArgs,
    /// Participant name, as the time-master expects it.
    #[arg(long, default_value = "trajectory")]
    name: String,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging();
    let spec = spec(
        &cli.service,
        &cli.name,
        Role::Trajectory,
        &[],
        &[Topic::Reference],
    );
    exit_with(
        "trajectory",
        run_participant(
            &cli.service,
            spec,
            |_| Ok(()),
            |p, scenario| {
                let Cores { mut trajectory, .. } = Cores::new(scenario);
                let mut batch = Batcher::new(Topic::Reference);
                for k in 0..scenario.steps {
                    for e in p.begin_step(k)? {
                        trajectory.apply(&e.event);
                    }
                    batch.push(p, k, trajectory.step(k, &()))?;
                    // The next step needs a grant: whatever waits goes out before waiting.
                    if k + 1 >= p.horizon() {
                        batch.flush(p)?;
                    }
                }
                batch.flush(p)?;
                Ok((scenario.steps, None))
            },
        ),
    )
}
