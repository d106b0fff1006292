//! The participant core (`skidsim_protocol::participant`) for the Python federate: the same
//! state machine the Rust services run, so the federate's shell only moves frames between it
//! and eclipse-zenoh and keeps its Python conveniences.
//!
//! Values cross as the wire types of [`crate::types`]; the federate's hot paths (a frame in, a
//! state sample out as 29 numbers, a sealed message out of an encoded body) build no such
//! value.

use std::sync::{Mutex, MutexGuard};

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyTuple};
use skidsim_protocol::participant::{join_request, CoreStop, ParticipantCore};
use skidsim_protocol::wire::{self, AnySample, JoinReply, MasterMessage, Role, Topic};

use super::{refused, state_values, topic_named, HeaderPrefix};
use crate::values::{self, Value};

/// A verdict of the core as Python sees it: (kind, value).
type Verdict<'py> = (&'static str, Bound<'py, PyAny>);

/// The state machine and the header of its epoch, encoded once.
struct Inner {
    core: ParticipantCore,
    prefix: HeaderPrefix,
}

impl Inner {
    /// Keeps the header prefix in the core's epoch (a restore moves it).
    fn follow_epoch(&mut self) {
        if self.prefix.epoch != self.core.epoch() {
            self.prefix = self.prefix.in_epoch(self.core.epoch());
        }
    }
}

/// One participant instance's protocol state (`ParticipantCore`); thread-safe, as Zenoh's
/// callbacks and the federate's own thread both call it.
#[pyclass(frozen, module = "skidsim._native", name = "ParticipantCore")]
pub(crate) struct Core(Mutex<Inner>);

fn role_named(name: &str) -> PyResult<Role> {
    super::variants::<Role>()
        .into_iter()
        .find(|r| r.name() == name)
        .ok_or_else(|| PyValueError::new_err(format!("no role `{name}`")))
}

/// A stop as (kind, value): ("finished", reports), ("aborted", why), ("refused", why),
/// ("restoring", step), ("replaced", name), ("conflict", what).
fn stop<'py>(
    py: Python<'py>,
    core: &mut ParticipantCore,
    stop: CoreStop,
) -> PyResult<Verdict<'py>> {
    Ok(match stop {
        CoreStop::Finished => ("finished", core.take_final_reports().to_py(py)?),
        CoreStop::Aborted(why) => ("aborted", why.into_pyobject(py)?.into_any()),
        CoreStop::Refused(why) => ("refused", why.into_pyobject(py)?.into_any()),
        CoreStop::Restoring(k) => ("restoring", k.into_pyobject(py)?.into_any()),
        CoreStop::Replaced(name) => ("replaced", name.into_pyobject(py)?.into_any()),
        CoreStop::Conflict(what) => ("conflict", what.into_pyobject(py)?.into_any()),
    })
}

fn sample_to_python<'py>(py: Python<'py>, sample: &AnySample) -> PyResult<Bound<'py, PyAny>> {
    match sample {
        AnySample::State(s) => s.to_py(py),
        AnySample::PlantRecord(r) => r.to_py(py),
        AnySample::Reference(r) => r.to_py(py),
        AnySample::Control(c) => c.to_py(py),
        AnySample::Force(f) => f.to_py(py),
    }
}

impl Core {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[pymethods]
impl Core {
    /// The join request of an instance, unsealed (it has no key yet).
    #[staticmethod]
    fn join_request<'py>(
        py: Python<'py>,
        run: &str,
        name: &str,
        role: &str,
        blocking: bool,
        instance: u64,
    ) -> PyResult<Bound<'py, PyBytes>> {
        let role = role_named(role)?;
        Ok(PyBytes::new(
            py,
            &join_request(run, name, role, blocking, instance),
        ))
    }

    /// The core of an instance from the time-master's join reply (a frame of `run`); inputs
    /// as (topic, source) pairs. Raises WireError for a reply that does not decode; a refusal
    /// is returned as (None, why).
    #[staticmethod]
    fn accept(
        py: Python<'_>,
        run: &str,
        name: &str,
        instance: u64,
        inputs: Vec<(String, String)>,
        reply: &[u8],
    ) -> PyResult<(Option<Core>, Option<String>)> {
        let (_, reply) = wire::decode::<JoinReply>(reply, run).map_err(|e| refused(py, e))?;
        let inputs = inputs
            .iter()
            .map(|(t, s)| Ok((topic_named(t)?, s.clone())))
            .collect::<PyResult<Vec<_>>>()?;
        match ParticipantCore::accept(run, name, instance, inputs, reply) {
            Ok(core) => {
                let prefix = HeaderPrefix::with(run.to_string(), name.to_string(), 0, None);
                Ok((Some(Core(Mutex::new(Inner { core, prefix }))), None))
            }
            Err(CoreStop::Refused(why)) => Ok((None, Some(why))),
            Err(other) => Ok((None, Some(other.to_string()))),
        }
    }

    fn add_input(&self, topic: &str, source: &str) -> PyResult<()> {
        self.lock().core.add_input(topic_named(topic)?, source);
        Ok(())
    }

    /// The run's configuration (a `RunConfig`).
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.lock().core.config().to_py(py)
    }

    #[getter]
    fn epoch(&self) -> u64 {
        self.lock().core.epoch()
    }

    /// The next step it will compute, as its progress says.
    #[getter]
    fn next_step(&self) -> u64 {
        self.lock().core.progress().next_step
    }

    #[getter]
    fn horizon(&self) -> u64 {
        self.lock().core.horizon()
    }

    /// A sealed message of this participant: the header of `step` in its epoch, then `body`
    /// (an encoded body).
    fn message<'py>(&self, py: Python<'py>, step: u64, body: &[u8]) -> Bound<'py, PyBytes> {
        let inner = self.lock();
        let frame = inner.core.sealer().seal(inner.prefix.write(step, body));
        PyBytes::new(py, &frame)
    }

    fn hello<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        PyBytes::new(py, &self.lock().core.hello())
    }

    fn snapshot_frame<'py>(
        &self,
        py: Python<'py>,
        step: u64,
        state: Vec<u8>,
    ) -> Bound<'py, PyBytes> {
        PyBytes::new(py, &self.lock().core.snapshot_frame(step, state))
    }

    fn progress_frame<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        PyBytes::new(py, &self.lock().core.progress_frame())
    }

    /// The progress it reports (a `Progress`).
    fn progress<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        self.lock().core.progress().to_py(py)
    }

    fn set_next_step(&self, step: u64) {
        self.lock().core.set_next_step(step);
    }

    fn request(&self, step: u64) {
        self.lock().core.request(step);
    }

    #[pyo3(signature = (steps_done, digest=None))]
    fn finish(&self, steps_done: u64, digest: Option<String>) {
        self.lock().core.finish(steps_done, digest);
    }

    fn ready_to_report(&self) -> bool {
        self.lock().core.ready_to_report()
    }

    fn ready_report<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        PyBytes::new(py, &self.lock().core.ready_report())
    }

    /// The sealed reply to the readiness report: True once accepted in this epoch, False to
    /// report again; a refusal or a reply that does not open is returned as a stop or raised.
    fn on_ready_reply<'py>(
        &self,
        py: Python<'py>,
        frame: &[u8],
    ) -> PyResult<(bool, Option<Verdict<'py>>)> {
        let mut inner = self.lock();
        let reply = inner
            .core
            .open_ready_reply(frame)
            .map_err(|e| refused(py, e))?;
        match inner.core.on_ready_reply(reply) {
            Ok(accepted) => Ok((accepted, None)),
            Err(s) => Ok((false, Some(stop(py, &mut inner.core, s)?))),
        }
    }

    fn barrier_passed(&self) -> bool {
        self.lock().core.barrier_passed()
    }

    fn heard_master(&self) -> bool {
        self.lock().core.heard_master()
    }

    fn inputs_not_heard(&self) -> Vec<&'static str> {
        self.lock().core.inputs_not_heard()
    }

    /// A data frame of `topic`: None, ("hello", topic) for a valid hello, or a stop
    /// (("conflict", what)).
    fn on_data<'py>(
        &self,
        py: Python<'py>,
        topic: &str,
        frame: &[u8],
    ) -> PyResult<Option<Verdict<'py>>> {
        let topic = topic_named(topic)?;
        let mut inner = self.lock();
        match inner.core.on_data(topic, frame) {
            Ok(None) => Ok(None),
            Ok(Some(t)) => Ok(Some(("hello", t.name().into_pyobject(py)?.into_any()))),
            Err(s) => Ok(Some(stop(py, &mut inner.core, s)?)),
        }
    }

    /// A frame on the grant key: None (rejected, or of an older epoch), ("barrier", None),
    /// ("grant", horizon), ("recovering", lost), ("restore", None) for a repeated restore, or a
    /// stop.
    fn on_master<'py>(&self, py: Python<'py>, frame: &[u8]) -> PyResult<Option<Verdict<'py>>> {
        let mut inner = self.lock();
        let result = inner.core.on_master(frame);
        inner.follow_epoch();
        let none = || py.None().into_bound(py);
        Ok(match result {
            Ok(None) => None,
            Ok(Some(MasterMessage::Barrier)) => Some(("barrier", none())),
            Ok(Some(MasterMessage::Grant { horizon, .. })) => {
                Some(("grant", horizon.into_pyobject(py)?.into_any()))
            }
            Ok(Some(MasterMessage::Recovering(lost))) => Some(("recovering", lost.to_py(py)?)),
            Ok(Some(MasterMessage::Restore(_))) => Some(("restore", none())),
            // The core makes stops of these.
            Ok(Some(MasterMessage::Finished(_) | MasterMessage::Abort(_))) => None,
            Err(s) => Some(stop(py, &mut inner.core, s)?),
        })
    }

    fn has(&self, topic: &str, step: u64) -> PyResult<bool> {
        Ok(self.lock().core.has(topic_named(topic)?, step))
    }

    /// Takes the sample of `topic` for `step`  if it has arrived.
    fn take<'py>(
        &self,
        py: Python<'py>,
        topic: &str,
        step: u64,
    ) -> PyResult<Option<Bound<'py, PyAny>>> {
        let sample = self.lock().core.take(topic_named(topic)?, step);
        sample.map(|s| sample_to_python(py, &s)).transpose()
    }

    /// Takes the state sample of `step` as the 29 numbers of its columns (true state, measured
    /// state, friction, disturbance), if it has arrived.
    fn take_state_values<'py>(
        &self,
        py: Python<'py>,
        step: u64,
    ) -> PyResult<Option<Bound<'py, PyTuple>>> {
        let Some(AnySample::State(sample)) = self.lock().core.take(Topic::State, step) else {
            return Ok(None);
        };
        Ok(Some(PyTuple::new(py, state_values(&sample))?))
    }

    /// The first step of `topic` not consumed.
    fn next_of(&self, topic: &str) -> PyResult<Option<u64>> {
        Ok(self.lock().core.next_of(topic_named(topic)?))
    }

    /// The events that apply from `step` on, not yet returned.
    fn due_events<'py>(&self, py: Python<'py>, step: u64) -> PyResult<Bound<'py, PyAny>> {
        let due = self.lock().core.due_events(step);
        due.to_py(py)
    }

    /// How many events the run's log holds so far: a cheap test of whether it changed.
    fn event_count(&self) -> usize {
        self.lock().core.event_log().len()
    }

    /// Every event of the run's log known so far, in log order.
    fn event_log<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        values::list(py, self.lock().core.event_log())
    }

    fn lost<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        values::list(py, self.lock().core.lost())
    }

    /// The rejections so far by reason.
    fn rejections<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let counts = PyDict::new(py);
        for (reason, n) in self.lock().core.rejections().by_reason() {
            counts.set_item(reason, n)?;
        }
        Ok(counts)
    }

    /// The rejections since the last call as (reason, sender, detail), for the log.
    fn take_rejections(&self) -> Vec<(&'static str, String, String)> {
        self.lock()
            .core
            .take_rejections()
            .into_iter()
            .map(|(r, _)| (r.reason, r.sender, r.detail))
            .collect()
    }

    /// The checkpoint the run went back to and this participant's snapshot of it, once.
    fn take_restored<'py>(&self, py: Python<'py>) -> Option<(u64, Bound<'py, PyBytes>)> {
        self.lock()
            .core
            .take_restored()
            .map(|(k, state)| (k, PyBytes::new(py, &state)))
    }
}
