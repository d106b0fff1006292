//! The trajectory service: publishes the reference of every granted step, in batches. It needs
//! no input, so it runs ahead of the loop up to the grant's horizon.

use skidsim_lockstep::batch::Batcher;
use skidsim_lockstep::drive::Stepper;
use skidsim_lockstep::participant::{Participant, Stop};
use skidsim_lockstep::poller::Driving;
use skidsim_model::core::Core;
use skidsim_model::events::ScheduledEvent;
use skidsim_model::runner::Cores;
use skidsim_model::scenario::Scenario;
use skidsim_model::trajectory::{Reference, Trajectory};
use skidsim_protocol::wire::{Role, Topic};
use skidsim_services::cores;
use skidsim_services::service::ServiceKind;

/// What the service is, for its `main` and for a test that runs it in its own process.
pub const KIND: ServiceKind = ServiceKind {
    binary: "trajectory-service",
    about:
        "skidsim trajectory service: the desired path and arm reference (docs/model.md §7) in lockstep.",
    role: Role::Trajectory,
    inputs: &[],
    // It computes up to a grant's window of steps at once: in its own thread, so that Zenoh's
    // receiving thread stays free meanwhile, and so that its burst of batches, which can fill its
    // link's queue, waits there and not inside a callback on a thread that also sends.
    driving: Driving::OnThread,
};

pub struct TrajectoryService {
    trajectory: Trajectory,
    batch: Batcher<Reference>,
}

impl Stepper for TrajectoryService {
    async fn step(
        &mut self,
        p: &mut Participant,
        k: u64,
        events: &[ScheduledEvent],
    ) -> Result<(), Stop> {
        cores::apply_events(&mut self.trajectory, events);
        self.batch.push(p, k, self.trajectory.step(k, &()))?;
        // The next step needs a grant: whatever waits goes out before waiting.
        if k + 1 >= p.horizon() {
            self.batch.flush(p)?;
        }
        Ok(())
    }

    fn flush(&mut self, p: &mut Participant) -> Result<(), Stop> {
        self.batch.flush(p)
    }

    fn snapshot(&mut self) -> Vec<u8> {
        cores::snapshot(&self.trajectory)
    }

    fn restore(&mut self, snapshot: &[u8]) -> Result<(), String> {
        cores::restore(&mut self.trajectory, &mut self.batch, snapshot)
    }
}

/// The service's stepper for the run `p` joined, of `scenario`.
pub fn make(_p: &Participant, scenario: &Scenario) -> TrajectoryService {
    TrajectoryService {
        trajectory: Cores::new(scenario).trajectory,
        batch: Batcher::new(Topic::Reference),
    }
}
