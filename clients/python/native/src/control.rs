//! The controller's sample from a Python component's flat values, encoded here: building it as
//! `skidsim.wire` dataclasses and converting those costs more than the law itself
//! (docs/components.md, Speed).

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use skidsim_model::controller::{ControlTerms, ControllerOutput};
use skidsim_model::state::State;
use skidsim_model::terrain::Friction;
use skidsim_model::{Vec5, Vec7};
use skidsim_protocol::wire::{self, Data};

/// How many values [`output`] takes: u (u1, u2, u_v, τ1, τ2), e_x, e_y, e_θ, e_q1, e_q2, η3r,
/// â1, â2, the measured q (7) and ζ (5).
pub const CONTROL_VALUES: usize = 25;

/// The output of one step; the terms a component does not give are NaN (absent).
fn output(v: &[f64; CONTROL_VALUES]) -> ControllerOutput {
    let nan5 = Vec5::repeat(f64::NAN);
    let terms = ControlTerms {
        e_x: v[5],
        e_y: v[6],
        e_theta: v[7],
        e_q: [v[8], v[9]],
        u: Vec5::new(v[0], v[1], v[2], v[3], v[4]),
        de_x: f64::NAN,
        de_y: f64::NAN,
        de_theta: f64::NAN,
        v_r: f64::NAN,
        omega_r: f64::NAN,
        vdot_r: f64::NAN,
        omegadot_r: f64::NAN,
        qdot_ref: [f64::NAN; 2],
        qddot_ref: [f64::NAN; 2],
        zeta_r: nan5,
        zeta_r_dot: nan5,
        e: nan5,
        cstar_zeta_r: nan5,
        yf_ahat: nan5,
        eta3r_dot: f64::NAN,
        tau_star: nan5,
    };
    ControllerOutput {
        terms,
        eta3r: v[10],
        ahat: Friction::new(v[11], v[12]),
        measured: State {
            q: Vec7::from_column_slice(&v[13..20]),
            zeta: Vec5::from_column_slice(&v[20..25]),
        },
        faults: 0,
    }
}

/// The body of a `Data<ControllerOutput>`: one sample, or (`batch`) the samples of
/// consecutive steps; each item the [`CONTROL_VALUES`] values of [`output`].
#[pyfunction]
fn encode_control_body<'py>(
    py: Python<'py>,
    items: Vec<[f64; CONTROL_VALUES]>,
    batch: bool,
) -> PyResult<Bound<'py, PyBytes>> {
    let bytes = match (batch, items.as_slice()) {
        (false, [one]) => wire::encode_body(&Data::Sample(output(one))),
        (false, _) => {
            return Err(PyValueError::new_err(
                "one sample, or batch=True for several",
            ))
        }
        (true, _) => wire::encode_body(&Data::Batch(items.iter().map(output).collect())),
    };
    if bytes.len() > wire::MAX_MESSAGE_BYTES {
        return Err(PyValueError::new_err(format!(
            "message of {} bytes exceeds {}",
            bytes.len(),
            wire::MAX_MESSAGE_BYTES
        )));
    }
    Ok(PyBytes::new(py, &bytes))
}

/// Adds these to the module, as `skidsim._native.control`.
pub fn register(parent: &Bound<'_, PyModule>) -> PyResult<()> {
    let m = PyModule::new(parent.py(), "control")?;
    m.add("CONTROL_VALUES", CONTROL_VALUES)?;
    m.add_function(wrap_pyfunction!(encode_control_body, &m)?)?;
    parent.add_submodule(&m)
}
