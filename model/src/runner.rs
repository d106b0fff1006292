//! The in-process runner: the cores of a scenario composed in one loop, with no transport. It is
//! the reference for the distributed runs (same samples, same digest) and for speed.
//!
//! Step k: apply the events scheduled at k; the sensor reads the true state; the trajectory gives
//! the reference; the controller computes u_k (from the state after the state link); the plant
//! integrates to k+1 (with u_k after the control link and the actuators); the sample is recorded.

use serde::{Deserialize, Serialize};

use crate::controller::{Controller, ControllerInput, ControllerSnapshot};
use crate::core::Core;
use crate::events::ScheduledEvent;
use crate::plant::{Environment, Plant, PlantSnapshot};
use crate::sample::Sample;
use crate::scenario::Scenario;
use crate::sensor::{Sensor, SensorSnapshot};
use crate::trajectory::Trajectory;

/// Why a run stopped before its last step.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    #[error(
        "the plant state is no longer finite at step {step} (t = {t} s): the closed loop diverged"
    )]
    Diverged { step: u64, t: f64 },
}

/// The four cores of a scenario, configured from it: what the in-process runner composes and
/// what each service wraps, so both start from the same state.
#[derive(Clone, Debug)]
pub struct Cores {
    pub plant: Plant,
    pub sensor: Sensor,
    pub trajectory: Trajectory,
    pub controller: Controller,
}

impl Cores {
    pub fn new(scenario: &Scenario) -> Self {
        let k = scenario.constants();
        let env = Environment {
            friction: scenario.initial_friction,
            disturbance: [0.0; 3],
        };
        Cores {
            plant: Plant::new(k, scenario.dt, scenario.substeps, scenario.initial, env),
            sensor: Sensor::default(),
            trajectory: scenario.trajectory(),
            controller: Controller::new(
                k,
                scenario.gains,
                scenario.dt,
                scenario.estimate,
                scenario.initial_friction,
                scenario.initial.zeta[2],
            ),
        }
    }
}

/// The composed cores of one run and the position in it.
#[derive(Clone, Debug)]
pub struct InProcessRun {
    scenario: Scenario,
    plant: Plant,
    sensor: Sensor,
    trajectory: Trajectory,
    controller: Controller,
    events: Vec<ScheduledEvent>,
    next_step: u64,
    next_event: usize,
}

/// The whole run's state between two steps. The events are not part of it: a snapshot restored
/// into a run whose events agree before `next_step` (the run itself, or a fork of it with other
/// events from there on) continues that run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSnapshot {
    pub next_step: u64,
    plant: PlantSnapshot,
    sensor: SensorSnapshot,
    controller: ControllerSnapshot,
}

impl InProcessRun {
    /// A run of the scenario with its own events.
    pub fn new(scenario: &Scenario) -> Self {
        Self::with_events(scenario, scenario.events.clone())
    }

    /// A run of the scenario with another event list (a replayed event log): sorted by step,
    /// stable for equal steps.
    pub fn with_events(scenario: &Scenario, mut events: Vec<ScheduledEvent>) -> Self {
        events.sort_by_key(|e| e.step);
        let Cores {
            plant,
            sensor,
            trajectory,
            controller,
        } = Cores::new(scenario);
        InProcessRun {
            scenario: scenario.clone(),
            plant,
            sensor,
            trajectory,
            controller,
            events,
            next_step: 0,
            next_event: 0,
        }
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The events of the run, in step order.
    pub fn events(&self) -> &[ScheduledEvent] {
        &self.events
    }

    /// The next step to compute.
    pub fn next_step(&self) -> u64 {
        self.next_step
    }

    pub fn is_finished(&self) -> bool {
        self.next_step >= self.scenario.steps
    }

    /// Computes the next step and returns its sample, or `None` after the last step.
    pub fn step(&mut self) -> Option<Result<Sample, RunError>> {
        if self.is_finished() {
            return None;
        }
        let k = self.next_step;
        while let Some(e) = self.events.get(self.next_event).filter(|e| e.step <= k) {
            self.plant.apply(&e.event);
            self.sensor.apply(&e.event);
            self.controller.apply(&e.event);
            self.next_event += 1;
        }
        let t = self.scenario.time_of(k);
        let state = *self.plant.state();
        if !state.is_finite() {
            return Some(Err(RunError::Diverged { step: k, t }));
        }
        let measured = self.sensor.step(k, &state);
        let reference = self.trajectory.step(k, &());
        let control = self.controller.step(
            k,
            &ControllerInput {
                measured,
                reference,
            },
        );
        let env = *self.plant.environment();
        let plant = self.plant.step(k, &control.terms.u);
        self.next_step += 1;
        Some(Ok(Sample {
            step: k,
            t,
            state,
            reference,
            control,
            env,
            applied: plant.applied,
            faults: self.sensor.faults() | plant.faults | control.faults,
        }))
    }

    /// Runs to the end, handing every sample to `on_sample`.
    pub fn run_to_end(&mut self, mut on_sample: impl FnMut(&Sample)) -> Result<(), RunError> {
        while let Some(sample) = self.step() {
            on_sample(&sample?);
        }
        Ok(())
    }

    pub fn snapshot(&self) -> RunSnapshot {
        RunSnapshot {
            next_step: self.next_step,
            plant: self.plant.snapshot(),
            sensor: self.sensor.snapshot(),
            controller: self.controller.snapshot(),
        }
    }

    pub fn restore(&mut self, snapshot: &RunSnapshot) {
        self.next_step = snapshot.next_step;
        // Every event below the snapshot's step was applied before it was taken.
        self.next_event = self.events.partition_point(|e| e.step < snapshot.next_step);
        self.plant.restore(&snapshot.plant);
        self.sensor.restore(&snapshot.sensor);
        self.controller.restore(&snapshot.controller);
    }
}
