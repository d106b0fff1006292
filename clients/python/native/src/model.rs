//! What a Python component needs of the model (docs/components.md): the transcendental
//! functions every core uses, so that a law written in Python can match the Rust one bit for
//! bit; the robot's constants; the plant's integrator, for a Python plant that integrates as
//! the plant service does; a scenario file validated by the scenario crate, as the services
//! read it; and scenario files written, and their fault tables checked, by the scenario crate.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use skidsim_model::controller::FrictionEstimate;
use skidsim_model::params::Constants;
use skidsim_model::plant::{integrate_period, Environment};
use skidsim_model::state::State;
use skidsim_model::terrain::Friction;
use skidsim_model::trajectory::Piece;
use skidsim_model::trig;
use skidsim_model::{Vec5, Vec7};

/// (sin x, cos x) as the model computes them (the pure-Rust `libm`).
#[pyfunction]
fn sin_cos(x: f64) -> (f64, f64) {
    trig::sin_cos(x)
}

/// tanh x as the model computes it.
#[pyfunction]
fn tanh(x: f64) -> f64 {
    trig::tanh(x)
}

/// atan2(y, x) as the model computes it.
#[pyfunction]
fn atan2(y: f64, x: f64) -> f64 {
    trig::atan2(y, x)
}

/// √(x² + y²) as the trajectory computes an arc's radius (`f64::hypot`).
#[pyfunction]
fn hypot(x: f64, y: f64) -> f64 {
    x.hypot(y)
}

/// The state after one control period, as the plant service integrates it (docs/model.md §6:
/// `substeps` RK4 steps of dt / substeps): from (q, ζ), with the input (u1, u2, τ1, τ2) [N m],
/// the friction (a1, a2) and the disturbance ε [N] held over the period; the robot's
/// constants are the model's.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn integrate(
    q: [f64; 7],
    zeta: [f64; 5],
    u: [f64; 4],
    friction: (f64, f64),
    disturbance: [f64; 3],
    dt: f64,
    substeps: u32,
) -> PyResult<([f64; 7], [f64; 5])> {
    if !(dt > 0.0 && dt.is_finite()) || substeps == 0 {
        return Err(PyValueError::new_err(format!(
            "dt = {dt} s and substeps = {substeps}: both must be positive"
        )));
    }
    let state = State {
        q: Vec7::from_column_slice(&q),
        zeta: Vec5::from_column_slice(&zeta),
    };
    let env = Environment {
        friction: Friction::new(friction.0, friction.1),
        disturbance,
    };
    // u_v, the virtual input, has no actuator: the plant ignores it.
    let u = Vec5::new(u[0], u[1], 0.0, u[2], u[3]);
    let next = integrate_period(&Constants::default(), &state, &u, &env, dt, substeps);
    let mut q = [0.0; 7];
    let mut zeta = [0.0; 5];
    q.copy_from_slice(next.q.as_slice());
    zeta.copy_from_slice(next.zeta.as_slice());
    Ok((q, zeta))
}

/// The robot's constants (docs/model.md §1), by their names in `skidsim_model::params::Constants`.
#[pyfunction]
fn constants(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let k = Constants::default();
    let d = PyDict::new(py);
    for (name, value) in [
        ("m_b", k.m_b),
        ("i_b", k.i_b),
        ("i_k", k.i_k),
        ("j1", k.j1),
        ("m2", k.m2),
        ("ell", k.ell),
        ("i_r", k.i_r),
        ("c", k.c),
        ("r", k.r),
        ("a_front", k.a_front),
        ("b_rear", k.b_rear),
        ("g", k.g),
        ("m_tot", k.m_tot),
        ("normal_load", k.normal_load),
        ("eps_s", k.eps_s),
    ] {
        d.set_item(name, value)?;
    }
    Ok(d)
}

/// The settings of scenario text, validated as the services validate it (a ValueError with the
/// scenario crate's message otherwise): `name`, `description`, `steps`, `dt`, `substeps`,
/// `initial` (`q`, `zeta`), `gains` (`kd`, `k`, `k1`, `k2`, `kx`, `lambda`), `ahat` (a pair, or
/// None for the exact estimate), `initial_friction`, `arm_reference`, `checkpoint_every`
/// (steps), `segments` (the trajectory's, in order: `from_step`, `from_time` [s], `start`
/// (a point, or None: where the previous one ends), `kind` ("line" with `velocity`, "arc" with
/// `center` and `rate`)) and `events` (how many the scenario schedules).
#[pyfunction]
fn scenario<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyDict>> {
    let s = skidsim_scenario::parse(text).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let d = PyDict::new(py);
    d.set_item("name", &s.name)?;
    d.set_item("description", &s.description)?;
    d.set_item("steps", s.steps)?;
    d.set_item("dt", s.dt)?;
    d.set_item("substeps", s.substeps)?;
    let initial = PyDict::new(py);
    initial.set_item("q", s.initial.q.iter().copied().collect::<Vec<f64>>())?;
    initial.set_item("zeta", s.initial.zeta.iter().copied().collect::<Vec<f64>>())?;
    d.set_item("initial", initial)?;
    let g = &s.gains;
    let gains = PyDict::new(py);
    gains.set_item("kd", g.kd.to_vec())?;
    gains.set_item("k", g.k.to_vec())?;
    gains.set_item("k1", g.k1)?;
    gains.set_item("k2", g.k2)?;
    gains.set_item("kx", g.kx)?;
    gains.set_item("lambda", g.lambda.to_vec())?;
    d.set_item("gains", gains)?;
    match s.estimate {
        FrictionEstimate::Fixed(a) => d.set_item("ahat", (a.a1, a.a2))?,
        FrictionEstimate::Exact => d.set_item("ahat", py.None())?,
    }
    d.set_item(
        "initial_friction",
        (s.initial_friction.a1, s.initial_friction.a2),
    )?;
    d.set_item("arm_reference", s.arm_reference.to_vec())?;
    d.set_item("checkpoint_every", s.checkpoint_every)?;
    let segments = s
        .segments
        .iter()
        .map(|spec| {
            let seg = PyDict::new(py);
            seg.set_item("from_step", spec.from_step)?;
            seg.set_item("from_time", spec.from_time)?;
            seg.set_item("start", spec.start.map(|p| (p[0], p[1])))?;
            match spec.piece {
                Piece::Line { velocity } => {
                    seg.set_item("kind", "line")?;
                    seg.set_item("velocity", (velocity[0], velocity[1]))?;
                }
                Piece::Arc { center, rate } => {
                    seg.set_item("kind", "arc")?;
                    seg.set_item("center", (center[0], center[1]))?;
                    seg.set_item("rate", rate)?;
                }
            }
            Ok(seg)
        })
        .collect::<PyResult<Vec<_>>>()?;
    d.set_item("segments", segments)?;
    d.set_item("events", s.events.len())?;
    Ok(d)
}

/// The TOML text of a scenario document given as JSON, written by the scenario crate (a
/// ValueError with its message if it cannot be): the one writer of the scenario files the
/// client makes.
#[pyfunction]
fn scenario_toml(json: &str) -> PyResult<String> {
    skidsim_scenario::to_toml(json).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// Why a `[[faults]]` table given as JSON is refused, as the scenario crate checks it (its kind,
/// the kind's parameters and their ranges, `from` and `to`; the fields named under `key`), or
/// None.
#[pyfunction]
fn fault_table_error(json: &str, key: &str) -> Option<String> {
    skidsim_scenario::check_fault_table(json, key)
        .err()
        .map(|e| e.to_string())
}

/// Adds these functions to the module, as `skidsim._native.model`.
pub fn register(parent: &Bound<'_, PyModule>) -> PyResult<()> {
    let m = PyModule::new(parent.py(), "model")?;
    m.add_function(wrap_pyfunction!(sin_cos, &m)?)?;
    m.add_function(wrap_pyfunction!(tanh, &m)?)?;
    m.add_function(wrap_pyfunction!(atan2, &m)?)?;
    m.add_function(wrap_pyfunction!(hypot, &m)?)?;
    m.add_function(wrap_pyfunction!(integrate, &m)?)?;
    m.add_function(wrap_pyfunction!(constants, &m)?)?;
    m.add_function(wrap_pyfunction!(scenario, &m)?)?;
    m.add_function(wrap_pyfunction!(scenario_toml, &m)?)?;
    m.add_function(wrap_pyfunction!(fault_table_error, &m)?)?;
    parent.add_submodule(&m)
}
