//! The four scenarios of docs/model.md §11, run to the end in process: the virtual force stays zero,
//! exact friction and the robust K track the path, the paper's printed gains stay bounded.
//!
//! Each scenario is run once per test binary and its record shared by the tests.

mod common;

use std::sync::OnceLock;

use skidsim_model::runner::InProcessRun;

/// What the tests read of one step.
struct Row {
    t: f64,
    e_x: f64,
    e_y: f64,
    e_theta: f64,
    e_q: [f64; 2],
    u: [f64; 5],
}

/// A whole run: one row per step, and whether every recorded value was finite.
struct Record {
    rows: Vec<Row>,
    all_finite: bool,
}

const SCENARIOS: [&str; 4] = [
    "paper",
    "paper-disturbed",
    "paper-exact-friction",
    "paper-robust",
];

fn record(name: &str) -> &'static Record {
    static RECORDS: [OnceLock<Record>; SCENARIOS.len()] = [const { OnceLock::new() }; 4];
    let index = SCENARIOS.iter().position(|&n| n == name).expect("known");
    RECORDS[index].get_or_init(|| {
        let sc = common::scenario(name);
        let mut rows = Vec::with_capacity(sc.steps as usize);
        let mut all_finite = true;
        InProcessRun::new(&sc)
            .run_to_end(|s| {
                all_finite &= s.values().iter().all(|v| v.is_finite());
                let c = &s.control.terms;
                rows.push(Row {
                    t: s.t,
                    e_x: c.e_x,
                    e_y: c.e_y,
                    e_theta: c.e_theta,
                    e_q: c.e_q,
                    u: c.u.into(),
                });
            })
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(rows.len() as u64, sc.steps, "{name}: every step recorded");
        Record { rows, all_finite }
    })
}

impl Record {
    fn window(&self, from: f64, to: f64) -> impl Iterator<Item = &Row> {
        self.rows.iter().filter(move |r| r.t >= from && r.t < to)
    }

    /// The largest platform position error √(e_x² + e_y²) [m] over [from, to).
    fn max_position_error(&self, from: f64, to: f64) -> f64 {
        self.window(from, to)
            .map(|r| r.e_x.hypot(r.e_y))
            .fold(0.0, f64::max)
    }

    /// The RMS platform position error [m] over [from, to).
    fn rms_position_error(&self, from: f64, to: f64) -> f64 {
        let (sum, n) = self.window(from, to).fold((0.0, 0usize), |(s, n), r| {
            (s + r.e_x * r.e_x + r.e_y * r.e_y, n + 1)
        });
        (sum / n as f64).sqrt()
    }

    fn max_heading_error(&self, from: f64, to: f64) -> f64 {
        self.window(from, to)
            .map(|r| r.e_theta.abs())
            .fold(0.0, f64::max)
    }

    fn max_arm_error(&self, from: f64, to: f64) -> f64 {
        self.window(from, to)
            .map(|r| r.e_q[0].abs().max(r.e_q[1].abs()))
            .fold(0.0, f64::max)
    }
}

/// A window of the run and the bounds a tracking scenario must keep in it.
struct Bound {
    from: f64,
    to: f64,
    /// Platform position error [m], largest or RMS.
    position: f64,
    /// Heading error [rad], largest.
    heading: f64,
}

fn assert_tracks(name: &str, rms: bool, bounds: &[Bound]) {
    let r = record(name);
    for b in bounds {
        let position = if rms {
            r.rms_position_error(b.from, b.to)
        } else {
            r.max_position_error(b.from, b.to)
        };
        let heading = r.max_heading_error(b.from, b.to);
        let what = if rms { "RMS" } else { "max" };
        assert!(
            position <= b.position,
            "{name}: {what} position error {position:.4} m > {} m over [{}, {}) s",
            b.position,
            b.from,
            b.to
        );
        assert!(
            heading <= b.heading,
            "{name}: heading error {heading:.4} rad > {} rad over [{}, {}) s",
            b.heading,
            b.from,
            b.to
        );
    }
}

/// u_v = τ*_3 is zero by the choice of η̇3r; what is left is the round-off of a sum of terms of
/// the size of the torques. Measured: max |u_v| = 4.5e-13 (paper, disturbed, robust) and
/// 1.1e-13 (exact) against max |u| ≈ 1.06e3, about 2 ε max |u|.
#[test]
fn virtual_force_is_zero_to_round_off() {
    for name in SCENARIOS {
        let r = record(name);
        let largest = |i: usize| r.rows.iter().map(|row| row.u[i].abs()).fold(0.0, f64::max);
        let u_max = [0, 1, 3, 4].map(largest).into_iter().fold(0.0, f64::max);
        let u_v = largest(2);
        assert!(u_max > 100.0, "{name}: the torques are {u_max}");
        assert!(
            u_v <= 16.0 * f64::EPSILON * u_max,
            "{name}: max |u_v| = {u_v:e} against max |u| = {u_max:e}"
        );
    }
}

/// â = a: the platform converges within 3 s of the start and of the curvature jump at 30 s,
/// and within 4 s of the heading turn at 61.5 s. On the circle a steady offset of about 4 cm
/// and 0.04 rad remains (the lateral skid the unicycle law ignores).
#[test]
fn exact_friction_tracks_the_path() {
    assert_tracks(
        "paper-exact-friction",
        false,
        &[
            // Measured: 2.9 cm, 0.0064 rad.
            Bound {
                from: 3.0,
                to: 30.0,
                position: 0.04,
                heading: 0.01,
            },
            // Measured: 4.3 cm, 0.039 rad (the steady offset).
            Bound {
                from: 33.0,
                to: 61.5,
                position: 0.05,
                heading: 0.05,
            },
            // Measured: 2.1 cm, 0.023 rad.
            Bound {
                from: 65.5,
                to: 100.0,
                position: 0.03,
                heading: 0.03,
            },
        ],
    );
}

/// K = diag(2000, 2000, 2000, 10, 10) above the robustness bound: RMS errors of centimetres
/// within 3 s of the start and of each switch.
#[test]
fn robust_gain_tracks_the_path() {
    assert_tracks(
        "paper-robust",
        true,
        &[
            // Measured: RMS 0.85 cm, 0.0021 rad.
            Bound {
                from: 3.0,
                to: 30.0,
                position: 0.012,
                heading: 0.005,
            },
            // Measured: RMS 3.0 cm, 0.029 rad.
            Bound {
                from: 33.0,
                to: 61.5,
                position: 0.035,
                heading: 0.035,
            },
            // Measured: RMS 1.2 cm, 0.0082 rad.
            Bound {
                from: 64.5,
                to: 100.0,
                position: 0.015,
                heading: 0.012,
            },
        ],
    );
}

/// With the printed gains (K = 10, far below the robustness bound) the platform does not
/// converge but stays in a bounded limit cycle, noisy or not, while the arm tracks.
#[test]
fn paper_gains_stay_bounded() {
    for name in ["paper", "paper-disturbed"] {
        let r = record(name);
        assert!(r.all_finite, "{name}: a recorded value is not finite");
        // Measured: 3.32 m (both).
        let position = r.max_position_error(0.0, 100.0);
        assert!(position <= 4.0, "{name}: position error {position} m");
        // Measured: 0.030 rad (paper), 0.040 rad (disturbed), at the switch at 61.5 s.
        let arm = r.max_arm_error(5.0, 100.0);
        assert!(arm <= 0.1, "{name}: arm error {arm} rad after 5 s");
    }
}
