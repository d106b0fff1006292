//! How the fields of the wire types cross between Rust and Python: [`Value`] converts a Rust
//! value to its Python form and back, checked (a wrong type is a TypeError, an integer out of
//! its range an OverflowError, an array of another length a ValueError).
//!
//! Numbers are ints and floats, strings str, byte strings and keys bytes, arrays and nalgebra
//! vectors tuples of floats, sequences lists, options None or the value, `()` None; the unit
//! enums of the model (links, sides, measurements, noise channels, roles) are the members of
//! the Python enums `skidsim.wire` makes of their tables (iterable, valued by their names, as
//! scenario files and `--participants` name them); the structs and enums of the protocol are
//! the classes of [`crate::types`].

use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyBytes, PyList, PyTuple, PyType};
use pyo3::{Borrowed, IntoPyObject, IntoPyObjectExt};
use skidsim_model::faults::{Link, Measurement, Side};
use skidsim_model::noise::NoiseChannel;
use skidsim_protocol::seal::KEY_BYTES;
use skidsim_protocol::wire::Role;

/// A Rust value's Python form.
pub(crate) trait Value: Sized {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>>;
    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self>;
}

/// A [`Value`] as a field of a complex enum's variant (PyO3 converts those fields itself).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct V<T>(pub T);

impl<'py, T: Value> IntoPyObject<'py> for &V<T> {
    type Target = PyAny;
    type Output = Bound<'py, PyAny>;
    type Error = PyErr;

    fn into_pyobject(self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.0.to_py(py)
    }
}

impl<'a, 'py, T: Value> FromPyObject<'a, 'py> for V<T> {
    type Error = PyErr;

    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        T::from_py(&obj).map(V)
    }
}

macro_rules! extracted {
    ($($t:ty),*) => {$(
        impl Value for $t {
            fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
                self.clone().into_bound_py_any(py)
            }

            fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
                obj.extract()
            }
        }
    )*};
}

extracted!(u32, u64, i64, String, bool);

impl Value for f64 {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.into_bound_py_any(py)
    }

    /// A number (an int too), not a bool.
    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        if obj.is_instance_of::<pyo3::types::PyBool>() {
            return Err(PyTypeError::new_err("expected a number, got a bool"));
        }
        obj.extract()
    }
}

/// `N` floats of any sequence (a list, a tuple, a numpy array).
fn floats<const N: usize>(obj: &Bound<'_, PyAny>) -> PyResult<[f64; N]> {
    let values = obj
        .try_iter()?
        .map(|v| f64::from_py(&v?))
        .collect::<PyResult<Vec<f64>>>()?;
    let n = values.len();
    values
        .try_into()
        .map_err(|_| PyValueError::new_err(format!("needs {N} numbers, got {n}")))
}

impl<const N: usize> Value for [f64; N] {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(PyTuple::new(py, self)?.into_any())
    }

    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        floats(obj)
    }
}

impl<const N: usize> Value for nalgebra::SVector<f64, N> {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(PyTuple::new(py, self.iter())?.into_any())
    }

    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        floats::<N>(obj).map(Self::from)
    }
}

/// Bytes: a `bytes` (or `bytearray`) object, never a str or a list.
fn byte_string(obj: &Bound<'_, PyAny>) -> PyResult<Vec<u8>> {
    if let Ok(b) = obj.cast::<PyBytes>() {
        return Ok(b.as_bytes().to_vec());
    }
    if obj.is_instance_of::<pyo3::types::PyByteArray>() {
        return obj.extract();
    }
    Err(PyTypeError::new_err(format!(
        "expected bytes, got {}",
        obj.get_type().name()?
    )))
}

impl Value for Vec<u8> {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(PyBytes::new(py, self).into_any())
    }

    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        byte_string(obj)
    }
}

impl Value for [u8; KEY_BYTES] {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(PyBytes::new(py, self).into_any())
    }

    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        let bytes = byte_string(obj)?;
        let n = bytes.len();
        bytes
            .try_into()
            .map_err(|_| PyTypeError::new_err(format!("a key must be {KEY_BYTES} bytes, not {n}")))
    }
}

impl<T: Value> Value for Option<T> {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        match self {
            Some(v) => v.to_py(py),
            None => Ok(py.None().into_bound(py)),
        }
    }

    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        if obj.is_none() {
            Ok(None)
        } else {
            T::from_py(obj).map(Some)
        }
    }
}

impl<T: Value> Value for Box<T> {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.as_ref().to_py(py)
    }

    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        T::from_py(obj).map(Box::new)
    }
}

/// A list of the Python forms of `values`.
pub(crate) fn list<'py, T: Value>(py: Python<'py>, values: &[T]) -> PyResult<Bound<'py, PyAny>> {
    let items = values
        .iter()
        .map(|v| v.to_py(py))
        .collect::<PyResult<Vec<_>>>()?;
    Ok(PyList::new(py, items)?.into_any())
}

impl<T: Value> Value for Vec<T> {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        list(py, self)
    }

    /// Any sequence but a str.
    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        if obj.is_instance_of::<pyo3::types::PyString>() {
            return Err(PyTypeError::new_err("expected a list, got a str"));
        }
        obj.try_iter()?.map(|v| T::from_py(&v?)).collect()
    }
}

impl<A: Value, B: Value> Value for (A, B) {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(PyTuple::new(py, [self.0.to_py(py)?, self.1.to_py(py)?])?.into_any())
    }

    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        let (a, b): (Bound<'_, PyAny>, Bound<'_, PyAny>) = obj.extract()?;
        Ok((A::from_py(&a)?, B::from_py(&b)?))
    }
}

impl Value for () {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(py.None().into_bound(py))
    }

    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        if obj.is_none() {
            Ok(())
        } else {
            Err(PyTypeError::new_err("() is encoded from None"))
        }
    }
}

/// The unit enums as the members of their Python enums in `skidsim.wire`, valued by their
/// names: the Python enum itself turns a member or a name into the member.
macro_rules! unit_enum {
    ($($t:ty => $class:literal),* $(,)?) => {$(
        impl Value for $t {
            fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
                static CLASS: PyOnceLock<Py<PyType>> = PyOnceLock::new();
                CLASS.import(py, "skidsim.wire", $class)?.call1((self.name(),))
            }

            fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
                static CLASS: PyOnceLock<Py<PyType>> = PyOnceLock::new();
                let member = CLASS.import(obj.py(), "skidsim.wire", $class)?.call1((obj,))?;
                let name: String = member.getattr("value")?.extract()?;
                crate::variants::<$t>()
                    .into_iter()
                    .find(|v| v.name() == name)
                    .ok_or_else(|| PyValueError::new_err(format!("no {} `{name}`", $class)))
            }
        }
    )*};
}

unit_enum!(
    Link => "Link",
    Side => "Side",
    Measurement => "Measurement",
    NoiseChannel => "NoiseChannel",
    Role => "Role",
);
