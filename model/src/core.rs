//! The shape every stateful part of the simulation has: a pure core, stepped by the integer
//! step k, with no I/O, no globals and no wall clock. The in-process runner and the services wrap
//! the same cores, so the in-process run is the reference the distributed runs are compared to.

use serde::{de::DeserializeOwned, Serialize};

use crate::events::Event;

pub trait Core {
    /// What the core needs to compute step k.
    type Input;
    /// What it produces for step k.
    type Output;
    /// Everything needed to continue a run exactly from between two steps.
    type Snapshot: Clone + Serialize + DeserializeOwned;

    /// Computes step k from its inputs.
    fn step(&mut self, k: u64, input: &Self::Input) -> Self::Output;

    /// Takes an exogenous event into account from the next step on; events that do not concern
    /// this core are ignored.
    fn apply(&mut self, event: &Event);

    fn snapshot(&self) -> Self::Snapshot;

    fn restore(&mut self, snapshot: &Self::Snapshot);
}
