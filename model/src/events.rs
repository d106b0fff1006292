//! Exogenous events: what may change during a run besides the dynamics (MODEL.md §9; the
//! terrain schedule, the disturbance ε(t), the noise settings).
//!
//! An event scheduled at step s takes effect for the computation of step s and after. The
//! in-process runner and the time-master deliver the same list in the same order, which is what
//! makes a run replayable from its event log.

use serde::{Deserialize, Serialize};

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
}

/// An event and the step from which it applies.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScheduledEvent {
    pub step: u64,
    pub event: Event,
}
