//! The validated configuration of a run: its settings and its scheduled events, whatever
//! format it was written in (the TOML scenario file is read by the `skidsim-scenario` crate).
//! Times in seconds become steps once, by `step = round(t / dt)` (half away from zero).

use std::fmt;

use crate::controller::{FrictionEstimate, Gains};
use crate::events::ScheduledEvent;
use crate::params::Constants;
use crate::state::State;
use crate::terrain::Friction;
use crate::trajectory::{Path as TrajectoryPath, SegmentSpec, Trajectory};

/// A validated scenario: the run's configuration and its scheduled events.
#[derive(Clone, Debug, PartialEq)]
pub struct Scenario {
    pub name: String,
    pub description: String,
    /// Number of control steps; samples are recorded for k = 0 .. steps − 1.
    pub steps: u64,
    pub dt: f64,
    pub substeps: u32,
    pub initial: State,
    pub gains: Gains,
    pub estimate: FrictionEstimate,
    /// The terrain at step 0.
    pub initial_friction: Friction,
    pub arm_reference: [f64; 2],
    pub segments: Vec<SegmentSpec>,
    /// Events after the initial conditions, in step order (stable for equal steps).
    pub events: Vec<ScheduledEvent>,
    /// Steps between coordinated checkpoints of a distributed run; 0 for none.
    pub checkpoint_every: u64,
}

impl Scenario {
    /// Converts a time in seconds to the step it falls on: round(t / dt), half away from zero.
    pub fn step_of(&self, t: f64) -> u64 {
        step_of(t, self.dt)
    }

    /// t_k = k Δt, by multiplication.
    pub fn time_of(&self, k: u64) -> f64 {
        k as f64 * self.dt
    }

    /// The settings in which `other` differs from this scenario, the name, the description and
    /// the events aside, each as "key (A's value in A, B's in B)" with the file's key.
    pub fn setting_differences(&self, other: &Scenario) -> Vec<String> {
        fn check<T: PartialEq + fmt::Debug>(out: &mut Vec<String>, key: &str, a: T, b: T) {
            if a != b {
                let short = |v: &T| {
                    let text = format!("{v:?}");
                    match text.char_indices().nth(100) {
                        Some((i, _)) => format!("{}…", &text[..i]),
                        None => text,
                    }
                };
                out.push(format!("{key} ({} in A, {} in B)", short(&a), short(&b)));
            }
        }
        // Destructured so that a new setting cannot be left out of the comparison.
        let Scenario {
            name: _,
            description: _,
            steps,
            dt,
            substeps,
            initial,
            gains,
            estimate,
            initial_friction,
            arm_reference,
            segments,
            events: _,
            checkpoint_every,
        } = self;
        let b = other;
        let mut out = Vec::new();
        check(&mut out, "dt", dt, &b.dt);
        check(
            &mut out,
            "duration",
            self.time_of(*steps),
            b.time_of(b.steps),
        );
        check(&mut out, "substeps", substeps, &b.substeps);
        check(
            &mut out,
            "initial.q",
            initial.q.as_slice(),
            b.initial.q.as_slice(),
        );
        check(
            &mut out,
            "initial.zeta",
            initial.zeta.as_slice(),
            b.initial.zeta.as_slice(),
        );
        check(&mut out, "controller.kd", gains.kd, b.gains.kd);
        check(&mut out, "controller.k", gains.k, b.gains.k);
        check(&mut out, "controller.k1", gains.k1, b.gains.k1);
        check(&mut out, "controller.k2", gains.k2, b.gains.k2);
        check(&mut out, "controller.kx", gains.kx, b.gains.kx);
        check(&mut out, "controller.lambda", gains.lambda, b.gains.lambda);
        check(&mut out, "controller.ahat", estimate, &b.estimate);
        check(&mut out, "trajectory.arm", arm_reference, &b.arm_reference);
        let segments_of = |segments: &[SegmentSpec]| -> Vec<_> {
            segments
                .iter()
                .map(|s| (s.from_time, s.start, s.piece))
                .collect()
        };
        check(
            &mut out,
            "trajectory.segments",
            segments_of(segments),
            segments_of(&b.segments),
        );
        check(
            &mut out,
            "terrain (at t = 0)",
            initial_friction,
            &b.initial_friction,
        );
        check(
            &mut out,
            "checkpoint_every",
            self.time_of(*checkpoint_every),
            b.time_of(b.checkpoint_every),
        );
        out
    }

    /// Whether `other` is the same run as this one up to step `k`: every setting equal (the
    /// name and description aside) and the same events before `k`. A run forked at `k` from a
    /// checkpoint of this one then computes the same steps below `k` as `other` run from step 0.
    /// The error names what differs.
    pub fn same_run_before(&self, other: &Scenario, k: u64) -> Result<(), String> {
        let differences = self.setting_differences(other);
        if !differences.is_empty() {
            return Err(format!(
                "the scenarios differ in {}",
                differences.join(", ")
            ));
        }
        same_events_before(&self.events, &other.events, k)
    }

    pub fn trajectory(&self) -> Trajectory {
        Trajectory::new(
            TrajectoryPath::new(&self.segments),
            self.arm_reference,
            self.dt,
        )
    }

    pub fn constants(&self) -> Constants {
        Constants::default()
    }
}

/// round(t / dt), half away from zero: the step a time falls on.
pub fn step_of(t: f64, dt: f64) -> u64 {
    (t / dt).round() as u64
}

/// Whether two event lists (in step order) hold the same events before step `k`; the error
/// names the first one that differs.
pub fn same_events_before(
    a: &[ScheduledEvent],
    b: &[ScheduledEvent],
    k: u64,
) -> Result<(), String> {
    let before = |events: &[ScheduledEvent]| events.iter().take_while(|e| e.step < k).count();
    let (a, b) = (&a[..before(a)], &b[..before(b)]);
    match a.iter().zip(b).position(|(x, y)| x != y) {
        Some(i) => Err(format!(
            "their events differ before step {k}: {:?} at step {} against {:?} at step {}",
            a[i].event, a[i].step, b[i].event, b[i].step
        )),
        None if a.len() != b.len() => {
            let (more, extra) = if a.len() > b.len() {
                ("first", &a[b.len()])
            } else {
                ("second", &b[a.len()])
            };
            Err(format!(
                "their events differ before step {k}: only the {more} has {:?} at step {}",
                extra.event, extra.step
            ))
        }
        None => Ok(()),
    }
}
