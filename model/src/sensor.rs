//! The sensor between plant and controller: the measured state is the true state with additive
//! Gaussian noise on the wheel velocities η1 and η2 (docs/model.md §9), and the sensor faults of
//! [`crate::faults`] on any measurement.

use serde::{Deserialize, Serialize};

use crate::core::Core;
use crate::events::Event;
use crate::faults::SensorFaults;
use crate::noise::{NoiseChannel, NoiseSlot};
use crate::state::State;

/// The sensor core; its state is its noise generators and its faults.
#[derive(Clone, Debug, Default)]
pub struct Sensor {
    snapshot: SensorSnapshot,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SensorSnapshot {
    eta1: NoiseSlot,
    eta2: NoiseSlot,
    faults: SensorFaults,
}

impl Sensor {
    /// The [`crate::faults::flags`] of the sensor faults set.
    pub fn faults(&self) -> u32 {
        self.snapshot.faults.flags()
    }
}

impl Core for Sensor {
    /// The true state at t_k.
    type Input = State;
    /// The measured state at t_k.
    type Output = State;
    type Snapshot = SensorSnapshot;

    fn step(&mut self, _k: u64, truth: &State) -> State {
        let mut measured = *truth;
        measured.zeta[0] += self.snapshot.eta1.draw();
        measured.zeta[1] += self.snapshot.eta2.draw();
        self.snapshot.faults.measure(&measured)
    }

    fn apply(&mut self, event: &Event) {
        if let Some((slot, fault)) = event.fault_change() {
            self.snapshot.faults.apply(slot, fault);
        }
        match *event {
            Event::Noise {
                channel: NoiseChannel::Eta1,
                spec,
            } => self.snapshot.eta1.set(spec),
            Event::Noise {
                channel: NoiseChannel::Eta2,
                spec,
            } => self.snapshot.eta2.set(spec),
            _ => {}
        }
    }

    fn snapshot(&self) -> SensorSnapshot {
        self.snapshot.clone()
    }

    fn restore(&mut self, snapshot: &SensorSnapshot) {
        self.snapshot = snapshot.clone();
    }
}
