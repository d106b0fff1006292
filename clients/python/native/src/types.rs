//! The wire types of the protocol and the model as Python classes (`skidsim.wire` re-exports
//! them): a struct is a frozen class holding the Rust value itself, with a keyword
//! constructor, a getter per field, `==` and a repr; an enum of the protocol is a PyO3 complex
//! enum, each variant a subclass (`Event.Terrain(friction=...)`, `isinstance(m,
//! MasterMessage.Grant)`), whose fields hold the Rust values of the variant's. The codec
//! ([`crate::Codec`]) encodes and decodes these values with the Rust types: a value made in
//! Python is checked by its constructor, field by field, as it is converted.
//!
//! A data topic's body, `Data<T>`, is the sample itself, [`Hello`] (the one `HELLO`) or a
//! [`Batch`] of samples.

use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyDict, PyList, PyTuple};
use pyo3::IntoPyObjectExt;
use skidsim_model::{controller, events, faults, noise, plant, state, terrain, trajectory};
use skidsim_protocol::seal::KeyBytes;
use skidsim_protocol::wire::{self, Data};

use crate::values::{Value, V};

/// The field `name` of `class` from its Python value, the error naming the field.
fn field<T: Value>(class: &str, name: &str, obj: &Bound<'_, PyAny>) -> PyResult<T> {
    T::from_py(obj).map_err(|e| {
        let py = obj.py();
        PyErr::from_type(e.get_type(py), format!("{class}.{name}: {}", e.value(py)))
    })
}

/// `Class(field=repr, ...)`.
fn repr(obj: &Bound<'_, PyAny>, class: &str, fields: &[&str]) -> PyResult<String> {
    let fields = fields
        .iter()
        .map(|f| Ok(format!("{f}={}", obj.getattr(*f)?.repr()?)))
        .collect::<PyResult<Vec<_>>>()?;
    Ok(format!("{class}({})", fields.join(", ")))
}

/// A new value of `obj`'s class with the fields of `obj`, but those of `changes`.
fn replaced<'py>(
    obj: &Bound<'py, PyAny>,
    fields: &[&str],
    changes: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let kwargs = PyDict::new(obj.py());
    for f in fields {
        kwargs.set_item(f, obj.getattr(*f)?)?;
    }
    for (name, value) in changes.into_iter().flatten() {
        let name: String = name.extract()?;
        if !fields.contains(&name.as_str()) {
            let class = obj.get_type().name()?;
            return Err(PyTypeError::new_err(format!(
                "{class} has no field `{name}`"
            )));
        }
        kwargs.set_item(name, value)?;
    }
    obj.get_type().call((), Some(&kwargs))
}

/// The numbers of a value in declaration order, flattened (for `as_array`).
trait Flat {
    fn flat(&self, out: &mut Vec<f64>);
}

impl Flat for f64 {
    fn flat(&self, out: &mut Vec<f64>) {
        out.push(*self);
    }
}

impl Flat for u32 {
    fn flat(&self, out: &mut Vec<f64>) {
        out.push(f64::from(*self));
    }
}

impl<const N: usize> Flat for [f64; N] {
    fn flat(&self, out: &mut Vec<f64>) {
        out.extend_from_slice(self);
    }
}

impl<const N: usize> Flat for nalgebra::SVector<f64, N> {
    fn flat(&self, out: &mut Vec<f64>) {
        out.extend(self.iter());
    }
}

/// A numpy array of the flattened numbers of `value`.
fn as_array<'py>(py: Python<'py>, value: &impl Flat) -> PyResult<Bound<'py, PyAny>> {
    let mut out = Vec::new();
    value.flat(&mut out);
    py.import("numpy")?
        .call_method1("array", (PyList::new(py, out)?,))
}

/// A struct of the protocol or the model as a frozen Python class holding it (see the module
/// doc); `flat` also makes it [`Flat`] with an `as_array` method; `methods { .. }` are more
/// methods of the class.
macro_rules! wire_struct {
    (flat $(#[doc = $doc:literal])* $name:ident($rust:path) { $($field:ident),* $(,)? }
     $(methods { $($extra:tt)* })?) => {
        wire_struct! {
            $(#[doc = $doc])* $name($rust) { $($field),* }
            methods {
                /// Every number in declaration order, flattened, as a numpy array.
                fn as_array<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
                    as_array(py, &self.0)
                }
                $($($extra)*)?
            }
        }

        impl Flat for $rust {
            fn flat(&self, out: &mut Vec<f64>) {
                $(self.$field.flat(out);)*
            }
        }
    };
    ($(#[doc = $doc:literal])* $name:ident($rust:path) { $($field:ident),* $(,)? }
     $(methods { $($extra:tt)* })?) => {
        $(#[doc = $doc])*
        #[pyclass(frozen, eq, module = "skidsim._native")]
        #[derive(Clone, PartialEq)]
        pub(crate) struct $name(pub(crate) $rust);

        #[pymethods]
        impl $name {
            // One argument a field, as the Python constructor takes them.
            #[allow(clippy::too_many_arguments)]
            #[new]
            #[pyo3(signature = ($($field),*))]
            fn new($($field: &Bound<'_, PyAny>),*) -> PyResult<Self> {
                type Inner = $rust;
                Ok($name(Inner {
                    $($field: field(stringify!($name), stringify!($field), $field)?),*
                }))
            }

            $(
                #[getter]
                fn $field<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
                    self.0.$field.to_py(py)
                }
            )*

            fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
                repr(slf.as_any(), stringify!($name), &[$(stringify!($field)),*])
            }

            /// A copy with the fields named in `changes` replaced (as `dataclasses.replace`).
            #[pyo3(signature = (**changes))]
            fn replace<'py>(
                slf: &Bound<'py, Self>,
                changes: Option<&Bound<'py, PyDict>>,
            ) -> PyResult<Bound<'py, PyAny>> {
                replaced(slf.as_any(), &[$(stringify!($field)),*], changes)
            }

            $($($extra)*)?
        }

        impl Value for $rust {
            fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
                Ok(Bound::new(py, $name(self.clone()))?.into_any())
            }

            fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
                Ok(obj.cast::<$name>()?.get().0.clone())
            }
        }
    };
}

wire_struct! {
    /// The envelope every message starts with: protocol version, run id, the sender's name,
    /// the step it belongs to (0 where it has none) and the sender's epoch.
    Header(wire::Header) { protocol, run, source, step, epoch }
}

wire_struct! { flat
    /// Friction coefficients a = (a1 lateral sliding, a2 longitudinal rolling resistance).
    Friction(terrain::Friction) { a1, a2 }
}

wire_struct! { flat
    /// The plant state: q = (x, y, θ, φ1, φ2, q1, q2) and ζ = (η1, η2, η3, q̇1, q̇2).
    State(state::State) { q, zeta }
}

wire_struct! { flat
    /// What the plant integrates with besides its state: the friction and ε on the η1, η2,
    /// η3 rows [N, N, N].
    Environment(plant::Environment) { friction, disturbance }
}

/// The names of a state sample's 29 numbers: the recorded samples' columns of the true and the
/// measured state, then the friction and the disturbance.
fn columns() -> Vec<&'static str> {
    let state = &skidsim_model::sample::Sample::COLUMNS[1..25];
    let env = ["a1", "a2", "eps_eta1", "eps_eta2", "eps_eta3"];
    state.iter().copied().chain(env).collect()
}

wire_struct! { flat
    /// The plant's sample at t_k: the true state, the measured state (a sensor fault may act
    /// on any measurement) and the environment of step k. `as_array()` gives the 29 numbers
    /// of `COLUMNS`.
    StateSample(wire::StateSample) { truth, measured, env }
    methods {
        #[classattr]
        #[allow(non_snake_case)]
        fn COLUMNS(py: Python<'_>) -> PyResult<Bound<'_, PyTuple>> {
            PyTuple::new(py, columns())
        }

        /// The sample of the 29 numbers of `COLUMNS`.
        #[staticmethod]
        fn from_values(values: &Bound<'_, PyAny>) -> PyResult<Self> {
            let v: [f64; 29] = Value::from_py(values)?;
            let at = |first: usize| state::State::from_array(std::array::from_fn(|i| v[first + i]));
            Ok(StateSample(wire::StateSample {
                truth: at(0),
                measured: at(12),
                env: plant::Environment {
                    friction: terrain::Friction { a1: v[24], a2: v[25] },
                    disturbance: [v[26], v[27], v[28]],
                },
            }))
        }
    }
}

wire_struct! {
    /// The plant's record of step k: the state sample, the input it applied (u1, u2, τ1, τ2,
    /// after the control link and the actuator faults) and the fault flags of the step.
    PlantRecord(wire::PlantRecord) { sample, applied, faults }
}

wire_struct! { flat
    /// The trajectory's reference at step k.
    Reference(trajectory::Reference) {
        segment, x_d, y_d, xdot_d, ydot_d, xddot_d, yddot_d, xdddot_d, ydddot_d, theta_d, v_d,
        omega_d, vdot_d, omegadot_d, q_rd, qdot_rd, qddot_rd,
    }
}

wire_struct! { flat
    /// The controller's intermediate terms and its output u (docs/model.md §8).
    ControlTerms(controller::ControlTerms) {
        e_x, e_y, e_theta, de_x, de_y, de_theta, v_r, omega_r, vdot_r, omegadot_r, e_q,
        qdot_ref, qddot_ref, zeta_r, zeta_r_dot, e, cstar_zeta_r, yf_ahat, eta3r_dot, tau_star,
        u,
    }
}

wire_struct! { flat
    /// The controller's output at step k: its terms, η3r and â of the step, the measured
    /// state the control law used and the state link's fault flags.
    ControllerOutput(controller::ControllerOutput) { terms, eta3r, ahat, measured, faults }
}

wire_struct! {
    /// A noise channel's standard deviation and seed.
    NoiseSpec(noise::NoiseSpec) { sigma, seed }
}

wire_struct! {
    /// An event and the step from which it applies.
    ScheduledEvent(events::ScheduledEvent) { step, event }
}

wire_struct! {
    /// A participant asks to join: its role, whether it holds the grants at the steps it
    /// requests, and its instance (chosen at random: tells a replacement from the one it
    /// replaces).
    JoinRequest(wire::JoinRequest) { role, blocking, instance }
}

wire_struct! {
    /// What every participant learns of the run at its join.
    RunConfig(wire::RunConfig) {
        scenario_toml, events, steps, window, force_from, checkpoint_every,
    }
    methods {
        /// Whether step k is a checkpoint: every participant snapshots there before computing
        /// it.
        fn is_checkpoint(&self, k: u64) -> bool {
            self.0.is_checkpoint(k)
        }

        /// The first checkpoint at or after step k, or None.
        fn next_checkpoint(&self, k: u64) -> Option<u64> {
            let every = self.0.checkpoint_every;
            let c = k.checked_next_multiple_of(every)?;
            self.0.is_checkpoint(c).then_some(c)
        }
    }
}

wire_struct! {
    /// An instance in the run and its key.
    SenderKey(wire::SenderKey) { name, instance, key }
}

wire_struct! {
    /// A participant's state at a checkpoint step, encoded by its service.
    Snapshot(wire::Snapshot) { state }
}

wire_struct! {
    /// The time-master's instruction to go back to a checkpoint: the epoch the run continues
    /// in, the checkpoint's step, the whole event log, every participant's snapshot and the
    /// instance of each participant that continues the run.
    RestorePoint(wire::RestorePoint) { epoch, step, events, snapshots, instances }
    methods {
        /// The snapshot of `name`, if the checkpoint has one.
        fn snapshot_of<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
            self.0.snapshot_of(name).map(<[u8]>::to_vec).to_py(py)
        }

        /// The instance of `name` that continues the run, if any.
        fn instance_of(&self, name: &str) -> Option<u64> {
            self.0.instance_of(name)
        }
    }
}

wire_struct! {
    /// A participant the run lost, its instance and why.
    Lost(wire::Lost) { name, instance, why }
}

wire_struct! {
    /// A participant's progress (also its heartbeat).
    Progress(wire::Progress) { next_step, request, finished, rejected, digest, conflict }
}

wire_struct! {
    /// A participant's final report, as the time-master saw it.
    Report(wire::Report) { name, role, progress }
}

/// What a fault acts on, and so what a `ClearFault` event ends: `kind` is the variant's name
/// (as the `Fault` variants are named), `target` its link, measurement, side, joint number or
/// None (saturation).
#[pyclass(frozen, eq, hash, module = "skidsim._native")]
#[derive(Clone, PartialEq, Eq, Hash)]
pub(crate) struct FaultSlot(faults::FaultSlot);

#[pymethods]
impl FaultSlot {
    #[new]
    #[pyo3(signature = (kind, target=None))]
    fn new(kind: &str, target: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        use faults::FaultSlot as S;
        fn of<T: Value>(kind: &str, target: Option<&Bound<'_, PyAny>>) -> PyResult<T> {
            let target = target
                .ok_or_else(|| PyValueError::new_err(format!("FaultSlot {kind} needs a target")))?;
            field("FaultSlot", "target", target)
        }
        let slot = match kind {
            "LinkDelay" => S::LinkDelay(of(kind, target)?),
            "LinkLoss" => S::LinkLoss(of(kind, target)?),
            "SensorStuck" => S::SensorStuck(of(kind, target)?),
            "SensorBias" => S::SensorBias(of(kind, target)?),
            "SensorNoise" => S::SensorNoise(of(kind, target)?),
            "DriveLoss" => S::DriveLoss(of(kind, target)?),
            "JointLimit" => S::JointLimit(of(kind, target)?),
            "Saturation" if target.is_none() => S::Saturation,
            "Saturation" => {
                return Err(PyValueError::new_err("FaultSlot Saturation has no target"))
            }
            other => return Err(PyValueError::new_err(format!("no fault slot `{other}`"))),
        };
        Ok(FaultSlot(slot))
    }

    #[getter]
    fn kind(&self) -> String {
        let debug = format!("{:?}", self.0);
        debug.split('(').next().unwrap_or_default().to_string()
    }

    #[getter]
    fn target<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        use faults::FaultSlot as S;
        match &self.0 {
            S::LinkDelay(l) | S::LinkLoss(l) => l.to_py(py),
            S::SensorStuck(m) | S::SensorBias(m) | S::SensorNoise(m) => m.to_py(py),
            S::DriveLoss(s) => s.to_py(py),
            S::JointLimit(j) => j.to_py(py),
            S::Saturation => Ok(py.None().into_bound(py)),
        }
    }

    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        repr(slf.as_any(), "FaultSlot", &["kind", "target"])
    }
}

impl Value for faults::FaultSlot {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        Ok(Bound::new(py, FaultSlot(*self))?.into_any())
    }

    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        Ok(obj.cast::<FaultSlot>()?.get().0)
    }
}

/// A Rust enum as the complex enum `$py` that mirrors it variant by variant: [`Value`] converts
/// through it, and its repr names the variant and its fields.
macro_rules! mirrored {
    ($py:ident => $rust:ty) => {
        impl Value for $rust {
            fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
                // (into_pyobject makes the variant's subclass; Bound::new, the base class.)
                $py::from(self).into_bound_py_any(py)
            }

            fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
                Ok(obj.cast::<$py>()?.get().into())
            }
        }
    };
}

/// The repr of a complex enum's variant: `Variant(field=repr, ...)`.
fn variant_repr(obj: &Bound<'_, PyAny>, variant: &str) -> PyResult<String> {
    let names: Vec<String> = obj.getattr("__match_args__")?.extract()?;
    let names: Vec<&str> = names.iter().map(String::as_str).collect();
    repr(obj, variant, &names)
}

/// A fault of the control loop, from the step of its event on.
#[pyclass(frozen, eq, module = "skidsim._native")]
#[derive(Clone, PartialEq)]
pub(crate) enum Fault {
    /// What arrives at step k was sent at k − steps.
    LinkDelay {
        link: V<faults::Link>,
        steps: V<u32>,
    },
    /// Each message lost with this probability (seeded); the receiver holds the last.
    LinkLoss {
        link: V<faults::Link>,
        probability: V<f64>,
        seed: V<u64>,
    },
    /// The measurement keeps the value it had before the fault.
    SensorStuck { measurement: V<faults::Measurement> },
    /// A constant added to the measurement.
    SensorBias {
        measurement: V<faults::Measurement>,
        bias: V<f64>,
    },
    /// Extra Gaussian noise of standard deviation σ on the measurement (seeded).
    SensorNoise {
        measurement: V<faults::Measurement>,
        sigma: V<f64>,
        seed: V<u64>,
    },
    /// Every actuator's torque clamped to ±limit [N m].
    Saturation { limit: V<f64> },
    /// One side's wheels get no torque.
    DriveLoss { side: V<faults::Side> },
    /// Joint 1 or 2's torque clamped to ±limit [N m].
    JointLimit { joint: V<u32>, limit: V<f64> },
}

impl From<&faults::Fault> for Fault {
    fn from(f: &faults::Fault) -> Self {
        use faults::Fault as F;
        match *f {
            F::LinkDelay { link, steps } => Fault::LinkDelay {
                link: V(link),
                steps: V(steps),
            },
            F::LinkLoss {
                link,
                probability,
                seed,
            } => Fault::LinkLoss {
                link: V(link),
                probability: V(probability),
                seed: V(seed),
            },
            F::SensorStuck { measurement } => Fault::SensorStuck {
                measurement: V(measurement),
            },
            F::SensorBias { measurement, bias } => Fault::SensorBias {
                measurement: V(measurement),
                bias: V(bias),
            },
            F::SensorNoise {
                measurement,
                sigma,
                seed,
            } => Fault::SensorNoise {
                measurement: V(measurement),
                sigma: V(sigma),
                seed: V(seed),
            },
            F::Saturation { limit } => Fault::Saturation { limit: V(limit) },
            F::DriveLoss { side } => Fault::DriveLoss { side: V(side) },
            F::JointLimit { joint, limit } => Fault::JointLimit {
                joint: V(joint),
                limit: V(limit),
            },
        }
    }
}

impl From<&Fault> for faults::Fault {
    fn from(f: &Fault) -> Self {
        use faults::Fault as F;
        match f {
            Fault::LinkDelay { link, steps } => F::LinkDelay {
                link: link.0,
                steps: steps.0,
            },
            Fault::LinkLoss {
                link,
                probability,
                seed,
            } => F::LinkLoss {
                link: link.0,
                probability: probability.0,
                seed: seed.0,
            },
            Fault::SensorStuck { measurement } => F::SensorStuck {
                measurement: measurement.0,
            },
            Fault::SensorBias { measurement, bias } => F::SensorBias {
                measurement: measurement.0,
                bias: bias.0,
            },
            Fault::SensorNoise {
                measurement,
                sigma,
                seed,
            } => F::SensorNoise {
                measurement: measurement.0,
                sigma: sigma.0,
                seed: seed.0,
            },
            Fault::Saturation { limit } => F::Saturation { limit: limit.0 },
            Fault::DriveLoss { side } => F::DriveLoss { side: side.0 },
            Fault::JointLimit { joint, limit } => F::JointLimit {
                joint: joint.0,
                limit: limit.0,
            },
        }
    }
}

mirrored!(Fault => faults::Fault);

/// One change to the world or to a sensor, from the step of its `ScheduledEvent` on.
#[pyclass(frozen, eq, module = "skidsim._native")]
#[derive(Clone, PartialEq)]
pub(crate) enum Event {
    /// The true terrain friction.
    Terrain { friction: V<terrain::Friction> },
    /// ε on the platform rows (η1, η2, η3 equations) [N, N, N].
    Disturbance { force: V<[f64; 3]> },
    /// A noise channel's setting (σ = 0 switches it off).
    Noise {
        channel: V<noise::NoiseChannel>,
        spec: V<noise::NoiseSpec>,
    },
    /// A fault (it replaces an earlier one of the same slot).
    Fault { fault: V<faults::Fault> },
    /// Ends the fault of a slot.
    ClearFault { slot: V<faults::FaultSlot> },
}

impl From<&events::Event> for Event {
    fn from(e: &events::Event) -> Self {
        use events::Event as E;
        match *e {
            E::Terrain(friction) => Event::Terrain {
                friction: V(friction),
            },
            E::Disturbance(force) => Event::Disturbance { force: V(force) },
            E::Noise { channel, spec } => Event::Noise {
                channel: V(channel),
                spec: V(spec),
            },
            E::Fault(fault) => Event::Fault { fault: V(fault) },
            E::ClearFault(slot) => Event::ClearFault { slot: V(slot) },
        }
    }
}

impl From<&Event> for events::Event {
    fn from(e: &Event) -> Self {
        use events::Event as E;
        match e {
            Event::Terrain { friction } => E::Terrain(friction.0),
            Event::Disturbance { force } => E::Disturbance(force.0),
            Event::Noise { channel, spec } => E::Noise {
                channel: channel.0,
                spec: spec.0,
            },
            Event::Fault { fault } => E::Fault(fault.0),
            Event::ClearFault { slot } => E::ClearFault(slot.0),
        }
    }
}

mirrored!(Event => events::Event);

/// The time-master's answer to a join: the run and this instance's keys, or a refusal.
#[pyclass(frozen, eq, module = "skidsim._native")]
#[derive(Clone, PartialEq)]
pub(crate) enum JoinReply {
    /// The run, this instance's own key (everything it sends is sealed with it) and the key of
    /// the time-master's messages.
    Accepted {
        config: V<wire::RunConfig>,
        key: V<KeyBytes>,
        master_key: V<KeyBytes>,
    },
    Refused {
        reason: V<String>,
    },
}

impl From<&wire::JoinReply> for JoinReply {
    fn from(r: &wire::JoinReply) -> Self {
        match r {
            wire::JoinReply::Accepted(a) => JoinReply::Accepted {
                config: V(a.config.clone()),
                key: V(a.key),
                master_key: V(a.master_key),
            },
            wire::JoinReply::Refused(why) => JoinReply::Refused {
                reason: V(why.clone()),
            },
        }
    }
}

impl From<&JoinReply> for wire::JoinReply {
    fn from(r: &JoinReply) -> Self {
        match r {
            JoinReply::Accepted {
                config,
                key,
                master_key,
            } => wire::JoinReply::Accepted(Box::new(wire::Admission {
                config: config.0.clone(),
                key: key.0,
                master_key: master_key.0,
            })),
            JoinReply::Refused { reason } => wire::JoinReply::Refused(reason.0.clone()),
        }
    }
}

mirrored!(JoinReply => wire::JoinReply);

/// The time-master's answer to a readiness report; `ok` only for `Ready`.
#[pyclass(frozen, eq, module = "skidsim._native")]
#[derive(Clone, PartialEq)]
pub(crate) enum ReadyReply {
    /// Ready in this epoch: until the next restore only samples sealed with their sender's
    /// key in `senders` count.
    Ready {
        senders: V<Vec<wire::SenderKey>>,
    },
    /// A participant has not joined yet, or the report is of an epoch the run has left:
    /// report again.
    NotYet {
        reason: V<String>,
    },
    Refused {
        reason: V<String>,
    },
}

impl From<&wire::ReadyReply> for ReadyReply {
    fn from(r: &wire::ReadyReply) -> Self {
        match r {
            wire::ReadyReply::Ready(senders) => ReadyReply::Ready {
                senders: V(senders.clone()),
            },
            wire::ReadyReply::NotYet(why) => ReadyReply::NotYet {
                reason: V(why.clone()),
            },
            wire::ReadyReply::Refused(why) => ReadyReply::Refused {
                reason: V(why.clone()),
            },
        }
    }
}

impl From<&ReadyReply> for wire::ReadyReply {
    fn from(r: &ReadyReply) -> Self {
        match r {
            ReadyReply::Ready { senders } => wire::ReadyReply::Ready(senders.0.clone()),
            ReadyReply::NotYet { reason } => wire::ReadyReply::NotYet(reason.0.clone()),
            ReadyReply::Refused { reason } => wire::ReadyReply::Refused(reason.0.clone()),
        }
    }
}

mirrored!(ReadyReply => wire::ReadyReply);

/// The time-master's messages on `ctl/grant`.
#[pyclass(frozen, eq, module = "skidsim._native")]
#[derive(Clone, PartialEq)]
pub(crate) enum MasterMessage {
    /// The master is waiting at the readiness barrier (sent periodically until step 0).
    Barrier {},
    /// Every participant may compute the steps below `horizon`; `events` were injected since
    /// the previous grant, numbered from `first_event` in the run's log.
    Grant {
        horizon: V<u64>,
        first_event: V<u64>,
        events: V<Vec<events::ScheduledEvent>>,
    },
    /// The run is over; carries every participant's final report.
    Finished { reports: V<Vec<wire::Report>> },
    /// The run failed; every participant stops.
    Abort { reason: V<String> },
    /// Participants were lost: no grants until their replacements joined.
    Recovering { lost: V<Vec<wire::Lost>> },
    /// Go back to a checkpoint (sent periodically until every participant is ready again).
    Restore { point: V<wire::RestorePoint> },
}

impl From<&wire::MasterMessage> for MasterMessage {
    fn from(m: &wire::MasterMessage) -> Self {
        use wire::MasterMessage as M;
        match m {
            M::Barrier => MasterMessage::Barrier {},
            M::Grant {
                horizon,
                first_event,
                events,
            } => MasterMessage::Grant {
                horizon: V(*horizon),
                first_event: V(*first_event),
                events: V(events.clone()),
            },
            M::Finished(reports) => MasterMessage::Finished {
                reports: V(reports.clone()),
            },
            M::Abort(why) => MasterMessage::Abort {
                reason: V(why.clone()),
            },
            M::Recovering(lost) => MasterMessage::Recovering {
                lost: V(lost.clone()),
            },
            M::Restore(point) => MasterMessage::Restore {
                point: V(point.as_ref().clone()),
            },
        }
    }
}

impl From<&MasterMessage> for wire::MasterMessage {
    fn from(m: &MasterMessage) -> Self {
        use wire::MasterMessage as M;
        match m {
            MasterMessage::Barrier {} => M::Barrier,
            MasterMessage::Grant {
                horizon,
                first_event,
                events,
            } => M::Grant {
                horizon: horizon.0,
                first_event: first_event.0,
                events: events.0.clone(),
            },
            MasterMessage::Finished { reports } => M::Finished(reports.0.clone()),
            MasterMessage::Abort { reason } => M::Abort(reason.0.clone()),
            MasterMessage::Recovering { lost } => M::Recovering(lost.0.clone()),
            MasterMessage::Restore { point } => M::Restore(Box::new(point.0.clone())),
        }
    }
}

mirrored!(MasterMessage => wire::MasterMessage);

/// The Python methods of the complex enums: the repr of a variant (`Variant(field=repr,
/// ...)`), and `methods { .. }`.
macro_rules! enum_methods {
    ($($py:ident { $($variant:ident),* } $(methods { $($extra:tt)* })?;)*) => {$(
        #[pymethods]
        impl $py {
            fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
                let variant = match slf.get() {
                    $($py::$variant { .. } => stringify!($variant),)*
                };
                variant_repr(slf.as_any(), variant)
            }

            $($($extra)*)?
        }
    )*};
}

enum_methods! {
    Fault {
        LinkDelay, LinkLoss, SensorStuck, SensorBias, SensorNoise, Saturation, DriveLoss,
        JointLimit
    };
    Event { Terrain, Disturbance, Noise, Fault, ClearFault };
    JoinReply { Accepted, Refused };
    ReadyReply { Ready, NotYet, Refused } methods {
    #[getter]
    fn ok(&self) -> bool {
        matches!(self, ReadyReply::Ready { .. })
    }

    /// The key of each sender, by name (none but for `Ready`).
    fn keys<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let keys = PyDict::new(py);
        if let ReadyReply::Ready { senders } = self {
            for s in &senders.0 {
                keys.set_item(&s.name, s.key.to_py(py)?)?;
            }
        }
        Ok(keys)
    }
    };
    MasterMessage { Barrier, Grant, Finished, Abort, Recovering, Restore } methods {
    /// Of `Finished`: the recorder's digest of the run, if a recorder reported one.
    #[getter]
    fn digest(&self) -> Option<String> {
        match self {
            MasterMessage::Finished { reports } => {
                reports.0.iter().find_map(|r| r.progress.digest.clone())
            }
            _ => None,
        }
    }
    };
}

/// A data topic's readiness probe (`Data::Hello`): one value, `HELLO`.
#[pyclass(frozen, module = "skidsim._native")]
pub(crate) struct Hello;

#[pymethods]
impl Hello {
    fn __repr__(&self) -> &'static str {
        "HELLO"
    }
}

static HELLO: PyOnceLock<Py<Hello>> = PyOnceLock::new();

/// The one [`Hello`].
pub(crate) fn hello<'py>(py: Python<'py>) -> PyResult<&'py Bound<'py, Hello>> {
    HELLO
        .get_or_try_init(py, || Py::new(py, Hello))
        .map(|h| h.bind(py))
}

/// `Data::Batch`: the samples of consecutive steps, the first of the header's step.
#[pyclass(frozen, module = "skidsim._native")]
pub(crate) struct Batch {
    #[pyo3(get)]
    items: Py<PyList>,
}

#[pymethods]
impl Batch {
    #[new]
    fn new(items: &Bound<'_, PyAny>) -> PyResult<Self> {
        let list = PyList::empty(items.py());
        for item in items.try_iter()? {
            list.append(item?)?;
        }
        Ok(Batch {
            items: list.unbind(),
        })
    }

    fn __eq__(&self, py: Python<'_>, other: &Bound<'_, PyAny>) -> PyResult<bool> {
        match other.cast::<Batch>() {
            Ok(other) => self.items.bind(py).eq(other.get().items.bind(py)),
            Err(_) => Ok(false),
        }
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        Ok(format!("Batch({})", self.items.bind(py).repr()?))
    }
}

impl<T: Value> Value for Data<T> {
    fn to_py<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        match self {
            Data::Hello => Ok(hello(py)?.clone().into_any()),
            Data::Sample(s) => s.to_py(py),
            Data::Batch(items) => {
                let items = crate::values::list(py, items)?
                    .cast_into::<PyList>()?
                    .unbind();
                Ok(Bound::new(py, Batch { items })?.into_any())
            }
        }
    }

    fn from_py(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        if obj.is_instance_of::<Hello>() {
            return Ok(Data::Hello);
        }
        if let Ok(batch) = obj.cast::<Batch>() {
            return Value::from_py(batch.get().items.bind(obj.py()).as_any()).map(Data::Batch);
        }
        T::from_py(obj).map(Data::Sample)
    }
}

/// The classes of this module, for its registration.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Header>()?;
    m.add_class::<Friction>()?;
    m.add_class::<State>()?;
    m.add_class::<Environment>()?;
    m.add_class::<StateSample>()?;
    m.add_class::<PlantRecord>()?;
    m.add_class::<Reference>()?;
    m.add_class::<ControlTerms>()?;
    m.add_class::<ControllerOutput>()?;
    m.add_class::<NoiseSpec>()?;
    m.add_class::<ScheduledEvent>()?;
    m.add_class::<JoinRequest>()?;
    m.add_class::<RunConfig>()?;
    m.add_class::<SenderKey>()?;
    m.add_class::<Snapshot>()?;
    m.add_class::<RestorePoint>()?;
    m.add_class::<Lost>()?;
    m.add_class::<Progress>()?;
    m.add_class::<Report>()?;
    m.add_class::<FaultSlot>()?;
    m.add_class::<Fault>()?;
    m.add_class::<Event>()?;
    m.add_class::<JoinReply>()?;
    m.add_class::<ReadyReply>()?;
    m.add_class::<MasterMessage>()?;
    m.add_class::<Hello>()?;
    m.add_class::<Batch>()?;
    m.add("HELLO", hello(m.py())?)?;
    Ok(())
}
