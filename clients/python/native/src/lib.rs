//! `skidsim._native`: the protocol crate (`skidsim-protocol`) for the Python client, so that
//! Python encodes and decodes every message with the codec the services use (docs/protocol.md)
//! instead of a copy of it.
//!
//! The wire types are Python classes holding the Rust values ([`types`]); a [`Codec`] of one
//! Rust type encodes and decodes those values with bincode, and gives their JSON value (what
//! `serde_json` gives: the time-master's status reply and event logs) with `serde_json`. The
//! federate's hot paths (a state sample into 29 floats, a force sample's body, a header of a
//! step) have functions of their own that build no such value.
//!
//! Besides the codec: the seal of messages ([`SealKey`], `skidsim_protocol::seal`), the key
//! expressions ([`Keys`]), the constants of the protocol, the wire order and JSON names of its
//! enums (read from the codec itself: variant `i` is what index `i` decodes to), the fault flags
//! and the value ranges of `skidsim_model::limits`.

mod control;
mod model;
mod participant;
mod types;
mod values;

use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyBytes, PyDict, PyList, PyTuple, PyType};
use serde::de::DeserializeOwned;
use serde::Serialize;
use skidsim_model::controller::ControllerOutput;
use skidsim_model::events::{Event, ScheduledEvent};
use skidsim_model::faults::{flags, Link, Measurement, Side};
use skidsim_model::limits;
use skidsim_model::noise::NoiseChannel;
use skidsim_model::trajectory::Reference;
use skidsim_protocol::keys::{self, Keys as RunKeys};
use skidsim_protocol::seal::{self, KEY_BYTES, TAG_BYTES};
use skidsim_protocol::wire::{
    self, Data, Header, HeaderRef, JoinReply, JoinRequest, Lost, MasterMessage, PlantRecord,
    Progress, ReadyReply, Report, Role, RunConfig, Snapshot, StateSample, Topic, WireError,
};
use values::Value;

static WIRE_ERROR: PyOnceLock<Py<PyType>> = PyOnceLock::new();

/// The Python client's `skidsim.errors.WireError` (a ValueError) with `message`.
fn wire_error(py: Python<'_>, message: String) -> PyErr {
    match WIRE_ERROR.import(py, "skidsim.errors", "WireError") {
        Ok(cls) => PyErr::from_type(cls.clone(), message),
        Err(e) => e,
    }
}

fn refused(py: Python<'_>, e: WireError) -> PyErr {
    wire_error(py, e.to_string())
}

/// The header of `bytes`, checked as `wire::decode_header` (the run id only when given).
fn header_of<'a>(
    py: Python<'_>,
    bytes: &'a [u8],
    run: Option<&str>,
) -> PyResult<(HeaderRef<'a>, usize)> {
    match run {
        Some(run) => wire::decode_header_ref(bytes, run),
        None => wire::decode_header_of_any_run(bytes),
    }
    .map_err(|e| refused(py, e))
}

/// The signed integer no message uses today (the Python client's codec of it is tested).
type I64 = i64;
/// The body of a readiness report on `ctl/ready`.
type ReadyRequest = ();
/// An event log (the time-master's `--event-log`, the status reply's events).
type EventLog = Vec<ScheduledEvent>;

/// Runs `$body` with `$t` the Rust type of a body kind.
macro_rules! with_type {
    ($kind:expr, $t:ident => $body:expr) => {
        match $kind {
            Kind::State => {
                type $t = Data<StateSample>;
                $body
            }
            Kind::PlantRecord => {
                type $t = Data<PlantRecord>;
                $body
            }
            Kind::Reference => {
                type $t = Data<Reference>;
                $body
            }
            Kind::Control => {
                type $t = Data<ControllerOutput>;
                $body
            }
            Kind::Force => {
                type $t = Data<[f64; 3]>;
                $body
            }
            Kind::Header => {
                type $t = Header;
                $body
            }
            Kind::JoinRequest => {
                type $t = JoinRequest;
                $body
            }
            Kind::JoinReply => {
                type $t = JoinReply;
                $body
            }
            Kind::ReadyRequest => {
                type $t = ReadyRequest;
                $body
            }
            Kind::ReadyReply => {
                type $t = ReadyReply;
                $body
            }
            Kind::MasterMessage => {
                type $t = MasterMessage;
                $body
            }
            Kind::Progress => {
                type $t = Progress;
                $body
            }
            Kind::Snapshot => {
                type $t = Snapshot;
                $body
            }
            Kind::I64 => {
                type $t = I64;
                $body
            }
            Kind::RunConfig => {
                type $t = RunConfig;
                $body
            }
            Kind::Lost => {
                type $t = Lost;
                $body
            }
            Kind::Report => {
                type $t = Report;
                $body
            }
            Kind::Event => {
                type $t = Event;
                $body
            }
            Kind::ScheduledEvent => {
                type $t = ScheduledEvent;
                $body
            }
            Kind::EventLog => {
                type $t = EventLog;
                $body
            }
        }
    };
}

/// The types a [`Codec`] encodes and decodes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    State,
    PlantRecord,
    Reference,
    Control,
    Force,
    Header,
    JoinRequest,
    JoinReply,
    ReadyRequest,
    ReadyReply,
    MasterMessage,
    Progress,
    Snapshot,
    I64,
    RunConfig,
    Lost,
    Report,
    Event,
    ScheduledEvent,
    EventLog,
}

impl Kind {
    const ALL: [(Kind, &'static str); 20] = [
        (Kind::State, "Data<StateSample>"),
        (Kind::PlantRecord, "Data<PlantRecord>"),
        (Kind::Reference, "Data<Reference>"),
        (Kind::Control, "Data<ControllerOutput>"),
        (Kind::Force, "Data<[f64; 3]>"),
        (Kind::Header, "Header"),
        (Kind::JoinRequest, "JoinRequest"),
        (Kind::JoinReply, "JoinReply"),
        (Kind::ReadyRequest, "()"),
        (Kind::ReadyReply, "ReadyReply"),
        (Kind::MasterMessage, "MasterMessage"),
        (Kind::Progress, "Progress"),
        (Kind::Snapshot, "Snapshot"),
        (Kind::I64, "i64"),
        (Kind::RunConfig, "RunConfig"),
        (Kind::Lost, "Lost"),
        (Kind::Report, "Report"),
        (Kind::Event, "Event"),
        (Kind::ScheduledEvent, "ScheduledEvent"),
        (Kind::EventLog, "Vec<ScheduledEvent>"),
    ];
}

/// The codec of one Rust type, by its name (`Codec("MasterMessage")`; `Codec.KINDS` lists them).
#[pyclass(frozen, module = "skidsim._native")]
struct Codec {
    kind: Kind,
    name: &'static str,
}

fn decode_to_python<'py, T: DeserializeOwned + Serialize + Value>(
    py: Python<'py>,
    bytes: &[u8],
    source: &str,
) -> PyResult<Bound<'py, PyAny>> {
    let body: T = wire::decode_body(bytes, source).map_err(|e| refused(py, e))?;
    body.to_py(py)
}

fn encode_value<T: Serialize + Value>(
    value: &Bound<'_, PyAny>,
    header: Option<HeaderRef<'_>>,
) -> PyResult<Vec<u8>> {
    let body = T::from_py(value)?;
    let out = match header {
        Some(header) => wire::encode(header, &body),
        None => wire::encode_body(&body),
    };
    if out.len() > wire::MAX_MESSAGE_BYTES {
        return Err(PyValueError::new_err(format!(
            "message of {} bytes exceeds {}",
            out.len(),
            wire::MAX_MESSAGE_BYTES
        )));
    }
    Ok(out)
}

/// The JSON value `serde_json` gives of a value, as Python's `json` module reads it.
fn to_json<'py, T: Serialize + Value>(value: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let json = serde_json::to_value(T::from_py(value)?)
        .map_err(|e| PyValueError::new_err(format!("no JSON value: {e}")))?;
    pythonize::pythonize(value.py(), &json)
        .map_err(|e| PyValueError::new_err(format!("cannot convert to Python: {e}")))
}

/// A value from its JSON value, as `serde_json` reads it (ValueError if it is not one).
fn from_json<'py, T: DeserializeOwned + Value>(
    value: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<Bound<'py, PyAny>> {
    let json: serde_json::Value = pythonize::depythonize(value)
        .map_err(|e| PyTypeError::new_err(format!("not a JSON value: {e}")))?;
    let parsed: T = serde_json::from_value(json)
        .map_err(|e| PyValueError::new_err(format!("not a {name}: {e}")))?;
    parsed.to_py(value.py())
}

#[pymethods]
impl Codec {
    #[new]
    fn new(name: &str) -> PyResult<Self> {
        Kind::ALL
            .iter()
            .find(|(_, n)| *n == name)
            .map(|&(kind, name)| Codec { kind, name })
            .ok_or_else(|| PyValueError::new_err(format!("no codec of `{name}`")))
    }

    /// The names of the types there is a codec of.
    #[classattr]
    #[allow(non_snake_case)]
    fn KINDS() -> Vec<&'static str> {
        Kind::ALL.iter().map(|(_, n)| *n).collect()
    }

    #[getter]
    fn name(&self) -> &'static str {
        self.name
    }

    /// Decodes a whole message: (header, body). Raises WireError as `wire::decode` refuses
    /// (the run id checked only when given).
    #[pyo3(signature = (data, run=None))]
    fn decode<'py>(
        &self,
        py: Python<'py>,
        data: &[u8],
        run: Option<&str>,
    ) -> PyResult<(types::Header, Bound<'py, PyAny>)> {
        let (header, used) = header_of(py, data, run)?;
        let body =
            with_type!(self.kind, T => decode_to_python::<T>(py, &data[used..], header.source))?;
        Ok((types::Header(header.into()), body))
    }

    /// Decodes a value alone that uses every byte.
    fn decode_body<'py>(&self, py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyAny>> {
        with_type!(self.kind, T => wire::decode_value::<T>(data)
            .map_err(|e| refused(py, e))
            .and_then(|v| v.to_py(py)))
    }

    /// The bytes of a message: the header, then the body; ValueError beyond the size limit.
    fn encode<'py>(
        &self,
        py: Python<'py>,
        header: &Bound<'py, types::Header>,
        value: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let header = HeaderRef::from(&header.get().0);
        let out = with_type!(self.kind, T => encode_value::<T>(value, Some(header)))?;
        Ok(PyBytes::new(py, &out))
    }

    /// The bytes of a value alone.
    fn encode_body<'py>(
        &self,
        py: Python<'py>,
        value: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let out = with_type!(self.kind, T => encode_value::<T>(value, None))?;
        Ok(PyBytes::new(py, &out))
    }

    /// The JSON value of a value (dicts, lists, numbers, strings, None), as `serde_json`
    /// writes it.
    fn to_json<'py>(&self, value: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        with_type!(self.kind, T => to_json::<T>(value))
    }

    /// The value of a JSON value, checked as `serde_json` reads it.
    #[pyo3(name = "from_json")]
    fn of_json<'py>(&self, value: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        with_type!(self.kind, T => from_json::<T>(value, self.name))
    }

    fn __repr__(&self) -> String {
        format!("Codec({:?})", self.name)
    }
}

/// The header alone and the offset of the body.
#[pyfunction]
#[pyo3(signature = (data, run=None))]
fn decode_header(
    py: Python<'_>,
    data: &[u8],
    run: Option<&str>,
) -> PyResult<(types::Header, usize)> {
    let (header, used) = header_of(py, data, run)?;
    Ok((types::Header(header.into()), used))
}

/// A `data/state` message of `run` from `source` as (step, epoch, the 29 numbers of the
/// sample: true state, measured state, friction, disturbance), or (step, epoch, None) for a
/// hello; as strict as the codec. With `seal`, `data` is a frame sealed with that key (the
/// source's), opened first: the federate's check and decode of a step in one call.
#[pyfunction]
#[pyo3(signature = (data, run, source, seal=None))]
fn decode_state_fast<'py>(
    py: Python<'py>,
    data: &[u8],
    run: &str,
    source: &str,
    seal: Option<&Bound<'py, SealKey>>,
) -> PyResult<(u64, u64, Option<Bound<'py, PyTuple>>)> {
    let data = match seal {
        Some(key) => key.get().0.open(data).map_err(|e| refused(py, e))?,
        None => data,
    };
    let (header, used) = header_of(py, data, Some(run))?;
    if header.source != source {
        return Err(wire_error(
            py,
            format!("state from `{}`, expected `{source}`", header.source),
        ));
    }
    let sample = match wire::decode_body::<Data<StateSample>>(&data[used..], source) {
        Ok(Data::Sample(s)) => s,
        Ok(Data::Hello) => return Ok((header.step, header.epoch, None)),
        Ok(Data::Batch(_)) => {
            return Err(wire_error(
                py,
                format!("Data<StateSample>: a batch from `{source}`, not a single sample"),
            ))
        }
        Err(e) => return Err(refused(py, e)),
    };
    let values = state_values(&sample);
    Ok((header.step, header.epoch, Some(PyTuple::new(py, values)?)))
}

/// The 29 numbers of a state sample's columns: true state, measured state, friction,
/// disturbance.
fn state_values(sample: &StateSample) -> [f64; 29] {
    let mut values = [0.0; 29];
    values[..12].copy_from_slice(&sample.truth.to_array());
    values[12..24].copy_from_slice(&sample.measured.to_array());
    values[24] = sample.env.friction.a1;
    values[25] = sample.env.friction.a2;
    values[26..].copy_from_slice(&sample.env.disturbance);
    values
}

/// The body of a force sample, `Data::Sample([fx, fy, fz])`.
#[pyfunction]
fn encode_force_body<'py>(
    py: Python<'py>,
    force: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyBytes>> {
    let f: [f64; 3] = match force.extract::<(f64, f64, f64)>() {
        Ok((x, y, z)) => [x, y, z],
        Err(_) => force.extract()?,
    };
    let mut out = Vec::with_capacity(25);
    wire::encode_body_into(&Data::Sample(f), &mut out);
    Ok(PyBytes::new(py, &out))
}

/// A participant's key (`skidsim_protocol::seal::SealKey`): `seal(message)` appends the tag,
/// `open(frame)` checks it and gives the message back (WireError if it is not this key's).
#[pyclass(frozen, module = "skidsim._native")]
struct SealKey(seal::SealKey);

#[pymethods]
impl SealKey {
    #[new]
    fn new(key: &[u8]) -> PyResult<Self> {
        let bytes: &seal::KeyBytes = key.try_into().map_err(|_| {
            PyValueError::new_err(format!("a key has {KEY_BYTES} bytes, not {}", key.len()))
        })?;
        Ok(SealKey(seal::SealKey::new(bytes)))
    }

    /// The frame of `message`: the message, then its tag.
    fn seal<'py>(&self, py: Python<'py>, message: &[u8]) -> Bound<'py, PyBytes> {
        PyBytes::new(py, &self.0.seal(message.to_vec()))
    }

    /// The message of a frame sealed with this key.
    fn open<'py>(&self, py: Python<'py>, frame: &[u8]) -> PyResult<Bound<'py, PyBytes>> {
        let message = self.0.open(frame).map_err(|e| refused(py, e))?;
        Ok(PyBytes::new(py, message))
    }

    fn __repr__(&self) -> &'static str {
        // The key itself is a secret: never in a log.
        "SealKey(..)"
    }
}

/// The message of a sealed frame, unchecked: for an observer, which holds no key.
#[pyfunction]
fn unsealed<'py>(py: Python<'py>, frame: &[u8]) -> PyResult<Bound<'py, PyBytes>> {
    let message = seal::unsealed(frame).map_err(|e| refused(py, e))?;
    Ok(PyBytes::new(py, message))
}

/// A participant's header bytes but for the step, encoded once: `message(step, body)` equals
/// the encoding of the header of `step` followed by `body`, sealed with `seal` if given: the
/// fast path of a participant that publishes at every step. Immutable: `in_epoch` gives the
/// prefix of another epoch (with the same seal).
#[pyclass(frozen, module = "skidsim._native")]
struct HeaderPrefix {
    #[pyo3(get)]
    run: String,
    #[pyo3(get)]
    source: String,
    #[pyo3(get)]
    epoch: u64,
    /// The header up to its step.
    head: Vec<u8>,
    /// The epoch's encoding, after the step.
    tail: Vec<u8>,
    seal: Option<seal::SealKey>,
}

impl HeaderPrefix {
    fn write(&self, step: u64, body: &[u8]) -> Vec<u8> {
        let mut out =
            Vec::with_capacity(self.head.len() + 9 + self.tail.len() + body.len() + TAG_BYTES);
        out.extend_from_slice(&self.head);
        wire::encode_body_into(&step, &mut out);
        out.extend_from_slice(&self.tail);
        out.extend_from_slice(body);
        out
    }

    fn with(run: String, source: String, epoch: u64, seal: Option<seal::SealKey>) -> Self {
        let header = HeaderRef {
            protocol: wire::PROTOCOL_VERSION,
            run: &run,
            source: &source,
            step: 0,
            epoch,
        };
        let mut head = wire::encode_body(&header);
        let tail = wire::encode_body(&epoch);
        // The step and the epoch are the header's last fields; step 0 is one byte.
        head.truncate(head.len() - tail.len() - 1);
        HeaderPrefix {
            run,
            source,
            epoch,
            head,
            tail,
            seal,
        }
    }
}

#[pymethods]
impl HeaderPrefix {
    #[new]
    #[pyo3(signature = (run, source, epoch=0, seal=None))]
    fn new(run: String, source: String, epoch: u64, seal: Option<&Bound<'_, SealKey>>) -> Self {
        HeaderPrefix::with(run, source, epoch, seal.map(|k| k.get().0.clone()))
    }

    /// The prefix of the same run, source and seal in another epoch.
    fn in_epoch(&self, epoch: u64) -> Self {
        HeaderPrefix::with(
            self.run.clone(),
            self.source.clone(),
            epoch,
            self.seal.clone(),
        )
    }

    /// Whether its messages are sealed.
    #[getter]
    fn sealed(&self) -> bool {
        self.seal.is_some()
    }

    /// The encoded header of `step` (never sealed: it is no message).
    fn header<'py>(&self, py: Python<'py>, step: u64) -> Bound<'py, PyBytes> {
        PyBytes::new(py, &self.write(step, &[]))
    }

    /// A whole message: the header of `step`, then the encoded body, then the tag if sealed.
    fn message<'py>(&self, py: Python<'py>, step: u64, body: &[u8]) -> Bound<'py, PyBytes> {
        let message = self.write(step, body);
        match &self.seal {
            Some(key) => PyBytes::new(py, &key.seal(message)),
            None => PyBytes::new(py, &message),
        }
    }

    fn __repr__(&self) -> String {
        let seal = if self.seal.is_some() {
            ", seal=SealKey(..)"
        } else {
            ""
        };
        format!(
            "HeaderPrefix({:?}, {:?}, {}{seal})",
            self.run, self.source, self.epoch
        )
    }
}

/// The key expressions of one run (`skidsim_protocol::keys::Keys`).
#[pyclass(frozen, module = "skidsim._native")]
struct Keys(RunKeys);

fn topic_named(name: &str) -> PyResult<Topic> {
    Topic::ALL
        .into_iter()
        .find(|t| t.name() == name)
        .ok_or_else(|| PyValueError::new_err(format!("no topic `{name}`")))
}

#[pymethods]
impl Keys {
    #[new]
    fn new(run: &str) -> PyResult<Self> {
        RunKeys::new(run)
            .map(Keys)
            .map_err(|e| PyValueError::new_err(e.to_string()))
    }

    #[getter]
    fn run(&self) -> &str {
        self.0.run()
    }

    fn data(&self, topic: &str) -> PyResult<String> {
        Ok(self.0.data(topic_named(topic)?))
    }

    fn join(&self) -> String {
        self.0.join()
    }

    fn ready(&self) -> String {
        self.0.ready()
    }

    fn grant(&self) -> String {
        self.0.grant()
    }

    fn progress(&self, name: &str) -> String {
        self.0.progress(name)
    }

    fn progress_all(&self) -> String {
        self.0.progress_all()
    }

    fn inject(&self) -> String {
        self.0.inject()
    }

    fn status(&self) -> String {
        self.0.status()
    }

    fn checkpoint(&self, name: &str) -> String {
        self.0.checkpoint(name)
    }

    fn checkpoint_all(&self) -> String {
        self.0.checkpoint_all()
    }

    fn alive(&self, name: &str, instance: u64) -> String {
        self.0.alive(name, instance)
    }

    fn alive_of(&self, name: &str) -> String {
        self.0.alive_of(name)
    }

    fn alive_all(&self) -> String {
        self.0.alive_all()
    }

    /// The (name, instance) of a key of `alive_all`, or None.
    #[staticmethod]
    fn parse_alive(key: &str) -> Option<(String, u64)> {
        RunKeys::parse_alive(key).map(|(name, instance)| (name.to_string(), instance))
    }

    #[staticmethod]
    fn last_chunk(key: &str) -> String {
        RunKeys::last_chunk(key).to_string()
    }
}

/// Whether `name` can be one key chunk (as a run id must be): `Keys::new`'s rule.
#[pyfunction]
fn is_key_chunk(name: &str) -> bool {
    RunKeys::new(name).is_ok()
}

/// The variants of a unit-only enum in wire order, read from the codec: variant `i` is what the
/// index `i` decodes to.
fn variants<T: DeserializeOwned + Serialize>() -> Vec<T> {
    (0u32..)
        .map_while(|i| wire::decode_value::<T>(&wire::encode_body(&i)).ok())
        .collect()
}

/// An enum's table: (Rust variant name, the name the Python client gives it, serde JSON name)
/// for each variant in wire order.
fn table<'py, T: DeserializeOwned + Serialize + std::fmt::Debug>(
    py: Python<'py>,
    name: impl Fn(&T) -> String,
) -> PyResult<Bound<'py, PyList>> {
    let rows = variants::<T>()
        .iter()
        .map(|v| {
            let json = match serde_json::to_value(v) {
                Ok(serde_json::Value::String(json)) => json,
                _ => return Err(PyValueError::new_err(format!("{v:?} has no JSON name"))),
            };
            Ok((format!("{v:?}"), name(v), json))
        })
        .collect::<PyResult<Vec<_>>>()?;
    PyList::new(py, rows)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("PROTOCOL_VERSION", wire::PROTOCOL_VERSION)?;
    m.add("MAX_MESSAGE_BYTES", wire::MAX_MESSAGE_BYTES)?;
    m.add("MASTER_NAME", keys::MASTER_NAME)?;
    m.add("BATCH", wire::BATCH)?;
    m.add("KEY_BYTES", KEY_BYTES)?;
    m.add("TAG_BYTES", TAG_BYTES)?;
    m.add("TOPICS", table::<Topic>(py, |t| t.name().to_string())?)?;
    m.add("ROLES", table::<Role>(py, |r| r.name().to_string())?)?;
    m.add("LINKS", table::<Link>(py, |l| l.name().to_string())?)?;
    m.add("SIDES", table::<Side>(py, |s| s.name().to_string())?)?;
    m.add(
        "MEASUREMENTS",
        table::<Measurement>(py, |x| x.name().to_string())?,
    )?;
    m.add(
        "NOISE_CHANNELS",
        table::<NoiseChannel>(py, |c| c.name().to_string())?,
    )?;
    let fault_flags = PyDict::new(py);
    for (name, bit) in [
        ("state_delay", flags::STATE_DELAY),
        ("state_loss", flags::STATE_LOSS),
        ("control_delay", flags::CONTROL_DELAY),
        ("control_loss", flags::CONTROL_LOSS),
        ("sensor_stuck", flags::SENSOR_STUCK),
        ("sensor_bias", flags::SENSOR_BIAS),
        ("sensor_noise", flags::SENSOR_NOISE),
        ("saturation", flags::SATURATION),
        ("drive_loss_right", flags::DRIVE_LOSS_RIGHT),
        ("drive_loss_left", flags::DRIVE_LOSS_LEFT),
        ("joint1_limit", flags::JOINT1_LIMIT),
        ("joint2_limit", flags::JOINT2_LIMIT),
        ("state_lost", flags::STATE_LOST),
        ("control_lost", flags::CONTROL_LOST),
    ] {
        fault_flags.set_item(name, bit)?;
    }
    m.add("FAULT_FLAGS", fault_flags)?;
    let ranges = PyDict::new(py);
    ranges.set_item("MAX_DURATION", limits::MAX_DURATION)?;
    ranges.set_item("MAX_DT", limits::MAX_DT)?;
    ranges.set_item("MAX_SUBSTEPS", limits::MAX_SUBSTEPS)?;
    ranges.set_item("MAX_GAIN", limits::MAX_GAIN)?;
    ranges.set_item("MAX_FRICTION", limits::MAX_FRICTION)?;
    ranges.set_item("MAX_SIGMA", limits::MAX_SIGMA)?;
    ranges.set_item("MAX_FORCE", limits::MAX_FORCE)?;
    ranges.set_item("MAX_POSITION", limits::MAX_POSITION)?;
    ranges.set_item("MAX_SPEED", limits::MAX_SPEED)?;
    ranges.set_item("MAX_DELAY_STEPS", limits::MAX_DELAY_STEPS)?;
    ranges.set_item("MAX_BIAS", limits::MAX_BIAS)?;
    ranges.set_item("MAX_TORQUE", limits::MAX_TORQUE)?;
    m.add("LIMITS", ranges)?;
    m.add_class::<Codec>()?;
    m.add_class::<HeaderPrefix>()?;
    m.add_class::<SealKey>()?;
    m.add_class::<Keys>()?;
    m.add_class::<participant::Core>()?;
    types::register(m)?;
    m.add_function(wrap_pyfunction!(decode_header, m)?)?;
    m.add_function(wrap_pyfunction!(decode_state_fast, m)?)?;
    m.add_function(wrap_pyfunction!(encode_force_body, m)?)?;
    m.add_function(wrap_pyfunction!(is_key_chunk, m)?)?;
    m.add_function(wrap_pyfunction!(unsealed, m)?)?;
    control::register(m)?;
    model::register(m)?;
    Ok(())
}
