//! The step loop every participant runs: steps its service's cores in order, takes the
//! snapshots of the checkpoints, goes back to a checkpoint when the time-master restores one,
//! and reports the end. A service only says how to compute a step and how to snapshot and
//! restore itself ([`Stepper`]).

use std::future::Future;
use std::sync::mpsc::channel;

use crate::participant::{Participant, Stop, TICK};
use crate::poller::{run_here, Driving};
use skidsim_protocol::events::ScheduledEvent;
use skidsim_protocol::wire::Report;

/// A service's cores behind the lockstep.
pub trait Stepper {
    /// Computes step k: takes its inputs from `p`, publishes its outputs. `events` are those
    /// that apply from step k on, in order. It is polled where its inputs arrive
    /// ([`crate::poller`]): it may wait for them (`.await`), never block.
    fn step(
        &mut self,
        p: &mut Participant,
        k: u64,
        events: &[ScheduledEvent],
    ) -> impl Future<Output = Result<(), Stop>> + Send;

    /// Publishes whatever waits in batches: before a checkpoint (nothing may be in flight
    /// across the cut) and at the end, also an early one (what was computed reaches the
    /// recorders).
    fn flush(&mut self, p: &mut Participant) -> Result<(), Stop>;

    /// The service's state at a checkpoint, after [`Stepper::flush`].
    fn snapshot(&mut self) -> Vec<u8>;

    /// Goes back to a snapshot of [`Stepper::snapshot`]; whatever waits unpublished is dropped
    /// (it is computed again).
    fn restore(&mut self, snapshot: &[u8]) -> Result<(), String>;

    /// At the end: the digest of what it recorded (the recorder).
    fn digest(&self) -> Option<String> {
        None
    }
}

/// Passes the barrier and runs the steps of the run to the end, through any number of restores,
/// polled as `driving` says; returns every participant's final report.
pub fn drive<S: Stepper + Send + 'static>(
    mut p: Participant,
    mut stepper: S,
    steps: u64,
    driving: Driving,
) -> Result<Vec<Report>, Stop> {
    let poller = p.poller();
    p.set_driving(driving);
    let mut from = 0;
    let mut restored = None;
    loop {
        p.barrier()?;
        if let Some((step, snapshot)) = p.take_restored() {
            stepper.restore(&snapshot).map_err(|why| {
                Stop::Aborted(format!(
                    "`{}` cannot restore its snapshot of step {step}: {why}",
                    p.name()
                ))
            })?;
            from = step;
            restored = Some(step);
        }
        let name = p.name().to_string();
        let (done, outcome) = channel();
        let epoch = Box::pin(async move {
            let ended = run_epoch(&mut p, &mut stepper, from, restored, steps).await;
            let _ = done.send((p, stepper, ended));
        });
        match driving {
            Driving::OnArrival => poller.run_on_arrival(epoch, TICK),
            Driving::OnThread => run_here(epoch),
        }
        let Ok((back, stepper_back, ended)) = outcome.try_recv() else {
            return Err(Stop::Aborted(format!("a step of `{name}` panicked")));
        };
        (p, stepper) = (back, stepper_back);
        match ended {
            Err(Stop::Restoring(_)) => continue,
            other => return other,
        }
    }
}

/// Steps `from..steps` and waits for the end of the run.
async fn run_epoch(
    p: &mut Participant,
    stepper: &mut impl Stepper,
    from: u64,
    restored: Option<u64>,
    steps: u64,
) -> Result<Vec<Report>, Stop> {
    run_steps(p, stepper, from, restored, steps).await?;
    p.finish(steps, stepper.digest()).await
}

/// Steps `from..steps`, snapshotting at checkpoints (but the one just restored, which the
/// time-master has); flushes at the end unless a restore interrupted (what waits is then
/// computed again).
async fn run_steps(
    p: &mut Participant,
    stepper: &mut impl Stepper,
    from: u64,
    restored: Option<u64>,
    steps: u64,
) -> Result<(), Stop> {
    let stepped = async {
        for k in from..steps {
            if p.config().is_checkpoint(k) && restored != Some(k) {
                stepper.flush(p)?;
                p.checkpoint(k, stepper.snapshot())?;
            }
            let events = p.begin_step(k).await?;
            stepper.step(p, k, &events).await?;
        }
        Ok(())
    };
    match stepped.await {
        Err(restoring @ Stop::Restoring(_)) => Err(restoring),
        result => {
            let flushed = stepper.flush(p);
            result.and(flushed)
        }
    }
}
