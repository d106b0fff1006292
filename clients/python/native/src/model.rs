//! What a Python component needs of the model (docs/components.md): the transcendental
//! functions every core uses, so that a law written in Python can match the Rust one bit for
//! bit; the robot's constants; and a scenario file validated by the scenario crate, as the
//! services read it.

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use skidsim_model::controller::FrictionEstimate;
use skidsim_model::params::Constants;
use skidsim_model::trig;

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
/// (steps) and `events` (how many the scenario schedules).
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
    d.set_item("events", s.events.len())?;
    Ok(d)
}

/// Adds these functions to the module, as `skidsim._native.model`.
pub fn register(parent: &Bound<'_, PyModule>) -> PyResult<()> {
    let m = PyModule::new(parent.py(), "model")?;
    m.add_function(wrap_pyfunction!(sin_cos, &m)?)?;
    m.add_function(wrap_pyfunction!(tanh, &m)?)?;
    m.add_function(wrap_pyfunction!(constants, &m)?)?;
    m.add_function(wrap_pyfunction!(scenario, &m)?)?;
    parent.add_submodule(&m)
}
