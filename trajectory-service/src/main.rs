//! The trajectory service: publishes the reference of every granted step, in batches. It needs
//! no input, so it runs ahead of the loop up to the grant's horizon.

use std::process::ExitCode;

use skidsim_lockstep::batch::Batcher;
use skidsim_lockstep::service::{serve_participant, ServiceKind};
use skidsim_lockstep::wire::{Role, Topic};
use skidsim_model::core::Core;
use skidsim_model::runner::Cores;

const KIND: ServiceKind = ServiceKind {
    binary: "trajectory-service",
    about:
        "skidsim trajectory service: the desired path and arm reference (MODEL.md §7) in lockstep.",
    role: Role::Trajectory,
    inputs: &[],
};

fn main() -> ExitCode {
    serve_participant(
        &KIND,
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
    )
}
