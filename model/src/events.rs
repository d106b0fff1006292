//! Exogenous events: what may change during a run besides the dynamics (docs/model.md §9; the
//! terrain schedule, the disturbance ε(t), the noise settings, the simulated faults of
//! [`crate::faults`]).
//!
//! An event scheduled at step s takes effect for the computation of step s and after. The
//! in-process runner and the time-master deliver the same list in the same order, which is what
//! makes a run replayable from its event log.

use serde::{Deserialize, Serialize};

use crate::faults::{Fault, FaultSlot};
use crate::noise::{NoiseChannel, NoiseSpec};
use crate::terrain::Friction;

/// One change to the world or to a sensor.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Event {
    /// The true terrain friction a = (a1, a2) from this step on.
    Terrain(Friction),
    /// The disturbance ε on the platform rows (η1, η2, η3 equations) from this step on.
    Disturbance([f64; 3]),
    /// A noise channel's setting from this step on (σ = 0 switches it off).
    Noise {
        channel: NoiseChannel,
        spec: NoiseSpec,
    },
    /// A fault from this step on; it replaces an earlier fault of the same slot.
    Fault(Fault),
    /// Ends the fault of the slot from this step on (nothing if none is active).
    ClearFault(FaultSlot),
}

/// An event and the step from which it applies.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScheduledEvent {
    pub step: u64,
    pub event: Event,
}

impl Event {
    /// Checks the event's values against the ranges a scenario file allows for them; the message
    /// names the field, the value and the range. NaN and infinities are rejected.
    pub fn validate(&self) -> Result<(), String> {
        use crate::limits::{out_of_range, MAX_FORCE, MAX_FRICTION, MAX_SIGMA};
        let check = |name: &str, v: f64, lo: f64, hi: f64| match out_of_range(v, lo, hi, "") {
            None => Ok(()),
            Some(why) => Err(format!("{name} = {why}")),
        };
        match self {
            Event::Terrain(a) => {
                check("a1", a.a1, 0.0, MAX_FRICTION)?;
                check("a2", a.a2, 0.0, MAX_FRICTION)
            }
            Event::Disturbance(f) => f
                .iter()
                .enumerate()
                .try_for_each(|(i, v)| check(&format!("force[{i}]"), *v, -MAX_FORCE, MAX_FORCE)),
            Event::Noise { spec, .. } => check("sigma", spec.sigma, 0.0, MAX_SIGMA),
            Event::Fault(fault) => fault.validate().map_err(|e| e.to_string()),
            Event::ClearFault(slot) => slot.validate().map_err(|e| e.to_string()),
        }
    }

    /// For a fault event, the slot it changes and the fault set there (None: cleared), which is
    /// how the cores that own the faults take them.
    pub fn fault_change(&self) -> Option<(FaultSlot, Option<&Fault>)> {
        match self {
            Event::Fault(fault) => Some((fault.slot(), Some(fault))),
            Event::ClearFault(slot) => Some((*slot, None)),
            _ => None,
        }
    }
}

/// Checks every event of a list (an event log read from a file or the network): the message
/// names the event's index and step, and the field, value and allowed range.
pub fn validate_events(events: &[ScheduledEvent]) -> Result<(), String> {
    events.iter().enumerate().try_for_each(|(i, e)| {
        e.event
            .validate()
            .map_err(|why| format!("events[{i}] (step {}): {why}", e.step))
    })
}
