"""The wire format of skidsim's lockstep: the Rust types of the messages, their codec, and the
enums, constants and fault flags of the protocol.

Every message is a :class:`Header` (protocol version, run id, source, step, epoch) followed by its
body, in bincode 2's standard encoding as ``protocol/src/wire.rs`` defines it (docs/protocol.md).
The message types are classes of the native module ``skidsim._native`` (built from the protocol
and model crates with PyO3; its stubs are ``skidsim/_native.pyi``): each holds the Rust value
itself, checked field by field when it is made in Python, and the codec of each message type
(:data:`STATE`, :data:`REFERENCE`, :data:`CONTROL`, :data:`FORCE`, :data:`PLANT_RECORD`,
:data:`JOIN_REQUEST`, :data:`JOIN_REPLY`, :data:`READY_REQUEST`, :data:`READY_REPLY`,
:data:`MASTER_MESSAGE`, :data:`PROGRESS`, :data:`SNAPSHOT`), used with :func:`encode` and
:func:`decode`, is the Rust codec: the client accepts and writes exactly what the services do
(the one encoding: an integer in a wider varint form than needed, trailing bytes, an unknown
variant, a bool other than 0 or 1, invalid UTF-8, a length that cannot fit in the message are
refused with :class:`~skidsim.errors.WireError`; messages are limited to
:data:`MAX_MESSAGE_BYTES`). ``codec.to_json`` / ``codec.from_json`` give and read the JSON value
Rust's ``serde_json`` gives of the same type, which is how the time-master's ``status`` reply and
event logs describe events.

A struct is a frozen class with a keyword constructor (``State(q=..., zeta=...)``), a getter per
field, ``==`` and a repr. An enum is a class whose variants are its subclasses:
``Event.Terrain(friction)`` (:class:`Terrain`), ``MasterMessage.Grant(...)`` (:class:`Grant`);
the names below are those of the variants. Arrays and vectors are tuples of floats.

Data topics carry ``Data<T>``: ``Hello`` (a probe of the readiness barrier), ``Sample(T)`` or
``Batch(Vec<T>)``; here a decoded ``Hello`` is :data:`HELLO`, a sample the sample itself, a batch
a :class:`Batch`.

Sealed messages (``protocol/src/seal.rs``): what a participant or the time-master publishes, and
the readiness report and its reply, travel as a frame, the message followed by its
HMAC-SHA256 tag (:data:`TAG_BYTES`) under the sender's key, because Zenoh cannot tell a
subscriber who sent a sample. The join reply gives an instance its own key and the
time-master's (:class:`JoinAccepted`), the readiness reply the keys of every instance in the
run (:class:`ReadyAccepted`). :class:`SealKey` seals and opens frames; an observer holding no
key reads the message with :func:`unsealed` (it trusts the network it reads). The join request
and reply, and the JSON of injections and status, are not sealed.
"""

from __future__ import annotations

import enum
from typing import Any, Dict, List, Optional, Sequence, Tuple

from . import _native
from .errors import WireError

__all__ = [
    "PROTOCOL_VERSION", "MAX_MESSAGE_BYTES", "MASTER_NAME", "BATCH", "KEY_BYTES", "TAG_BYTES",
    "LIMITS", "WireError", "Codec", "Header", "Friction", "State", "Environment", "StateSample",
    "PlantRecord", "Reference", "ControlTerms", "ControllerOutput", "NoiseChannel", "NoiseSpec",
    "Terrain", "Disturbance", "Noise", "Link", "Side", "Measurement", "LinkDelay", "LinkLoss",
    "SensorStuck", "SensorBias", "SensorNoise", "Saturation", "DriveLoss", "JointLimit",
    "Fault", "FaultSlot", "FaultEvent", "ClearFault", "FAULT_FLAGS", "Event", "ScheduledEvent",
    "Role", "JoinRequest", "RunConfig", "JoinAccepted", "JoinRefusedReply", "JoinReply",
    "SenderKey", "ReadyAccepted", "ReadyNotYet", "ReadyRefused", "ReadyReply", "Barrier",
    "Grant", "Finished", "Abort", "Lost", "Recovering", "RestorePoint", "Restore", "Snapshot",
    "MasterMessage", "Progress", "Report", "Hello", "HELLO", "Batch", "samples_of", "Topic",
    "HEADER", "STATE", "PLANT_RECORD", "REFERENCE", "CONTROL", "FORCE", "JOIN_REQUEST",
    "JOIN_REPLY", "READY_REQUEST", "READY_REPLY", "MASTER_MESSAGE", "PROGRESS", "SNAPSHOT",
    "LOST", "REPORT", "RUN_CONFIG", "EVENT", "SCHEDULED_EVENT", "EVENT_LOG", "DATA_CODECS",
    "encode", "decode", "decode_header", "HeaderPrefix", "SealKey", "unsealed", "I64",
    "encode_force_body", "decode_state_fast", "state_sample_from_values", "event_from_json",
    "scheduled_events_from_json", "scheduled_events_to_json", "report_from_json",
]  # fmt: skip

#: The protocol version this client speaks (``skidsim_protocol::wire::PROTOCOL_VERSION``).
PROTOCOL_VERSION: int = _native.PROTOCOL_VERSION
#: The largest message a decoder accepts (``skidsim_protocol::wire::MAX_MESSAGE_BYTES``).
MAX_MESSAGE_BYTES: int = _native.MAX_MESSAGE_BYTES
#: The time-master's participant name (``skidsim_protocol::keys::MASTER_NAME``).
MASTER_NAME: str = _native.MASTER_NAME
#: Samples per batch on the batched topics (``skidsim_protocol::wire::BATCH``).
BATCH: int = _native.BATCH
#: Bytes of a key (``skidsim_protocol::seal::KEY_BYTES``).
KEY_BYTES: int = _native.KEY_BYTES
#: Bytes of the tag that ends a sealed frame (``skidsim_protocol::seal::TAG_BYTES``).
TAG_BYTES: int = _native.TAG_BYTES
#: The value ranges of scenarios, events and faults (``skidsim_model::limits``): ``MAX_FRICTION``,
#: ``MAX_SIGMA``, ``MAX_FORCE`` [N], ``MAX_TORQUE`` [N m], ``MAX_BIAS``, ``MAX_DELAY_STEPS``,
#: ``MAX_DURATION`` [s], ``MAX_DT`` [s], ``MAX_SUBSTEPS``, ``MAX_GAIN``, ``MAX_POSITION`` [m],
#: ``MAX_SPEED``.
LIMITS: Dict[str, float] = dict(_native.LIMITS)
#: The bits of the ``faults`` sample column and of the records' ``faults``: which faults were
#: active at the step, and whether a link lost its message at the step
#: (``skidsim_model::faults::flags``).
FAULT_FLAGS: Dict[str, int] = dict(_native.FAULT_FLAGS)


def _enum(name: str, table: Sequence[Tuple[str, str, str]], doc: str,
          mixin: Optional[type] = str) -> Any:
    """A Python enum of a Rust one from its table in the binding (Rust variant, name, JSON
    name), members in wire order: ``StateRecord`` is ``STATE_RECORD = "record/state"``. The
    native classes give and take the members of these enums where the Rust types have the
    enum (iterable, and valued by the names scenario files and ``--participants`` use)."""
    def constant(variant: str) -> str:
        return "".join("_" + c if c.isupper() and i and not variant[i - 1].isupper() else c
                       for i, c in enumerate(variant)).upper()
    members = [(constant(variant), value) for variant, value, _ in table]
    cls = enum.Enum(name, members, module=__name__, qualname=name, type=mixin)  # type: ignore[misc]
    cls.__doc__ = doc
    return cls


Topic = _enum("Topic", _native.TOPICS, """The data topics, under ``skidsim/<run>/data/``:
``STATE`` ("state"), ``REFERENCE``, ``CONTROL``, ``FORCE``, ``STATE_RECORD`` ("record/state": the
plant's records, :class:`PlantRecord`, in batches, for recorders) and ``CONTROL_RECORD``
("record/control": the controller's outputs again, in batches).""")
Role = _enum("Role", _native.ROLES, """The participants' roles (the values are the names
``--participants`` uses: ``PLANT`` = "plant", ``CONTROLLER``, ``TRAJECTORY``, ``RECORDER``,
``FEDERATE``).""", mixin=None)
NoiseChannel = _enum("NoiseChannel", _native.NOISE_CHANNELS, """The noise channels
(docs/model.md §9): ``ETA1`` and ``ETA2``, additive noise on the measured η1, η2 [m/s];
``ETA3R``, noise n3 on the η3r integration [m/s²].""")
Link = _enum("Link", _native.LINKS, """A link of the control loop: ``STATE``, the measured
state, plant → controller; ``CONTROL``, the input u, controller → plant.""")
Side = _enum("Side", _native.SIDES, """A side of the platform: the right wheels take u1, the left
ones u2.""")
Measurement = _enum("Measurement", _native.MEASUREMENTS, """What the sensor measures: each entry
of the state (q, ζ), named as the sample columns (``X`` = "x" … ``DQ2`` = "dq2").""")

# The wire types: classes of the native module.
Codec = _native.Codec
Header = _native.Header
Friction = _native.Friction
State = _native.State
Environment = _native.Environment
StateSample = _native.StateSample
PlantRecord = _native.PlantRecord
Reference = _native.Reference
ControlTerms = _native.ControlTerms
ControllerOutput = _native.ControllerOutput
NoiseSpec = _native.NoiseSpec
Fault = _native.Fault
LinkDelay = Fault.LinkDelay
LinkLoss = Fault.LinkLoss
SensorStuck = Fault.SensorStuck
SensorBias = Fault.SensorBias
SensorNoise = Fault.SensorNoise
Saturation = Fault.Saturation
DriveLoss = Fault.DriveLoss
JointLimit = Fault.JointLimit
FaultSlot = _native.FaultSlot
Event = _native.Event
Terrain = Event.Terrain
Disturbance = Event.Disturbance
Noise = Event.Noise
FaultEvent = Event.Fault
ClearFault = Event.ClearFault
ScheduledEvent = _native.ScheduledEvent
JoinRequest = _native.JoinRequest
RunConfig = _native.RunConfig
JoinReply = _native.JoinReply
JoinAccepted = JoinReply.Accepted
JoinRefusedReply = JoinReply.Refused
SenderKey = _native.SenderKey
ReadyReply = _native.ReadyReply
ReadyAccepted = ReadyReply.Ready
ReadyNotYet = ReadyReply.NotYet
ReadyRefused = ReadyReply.Refused
Snapshot = _native.Snapshot
RestorePoint = _native.RestorePoint
Lost = _native.Lost
Progress = _native.Progress
Report = _native.Report
MasterMessage = _native.MasterMessage
Barrier = MasterMessage.Barrier
Grant = MasterMessage.Grant
Finished = MasterMessage.Finished
Abort = MasterMessage.Abort
Recovering = MasterMessage.Recovering
Restore = MasterMessage.Restore
Hello = _native.Hello
#: The ``Data::Hello`` value.
HELLO = _native.HELLO
Batch = _native.Batch

HEADER = Codec("Header")
#: ``Data<StateSample>`` on ``data/state``.
STATE = Codec("Data<StateSample>")
#: ``Data<PlantRecord>`` on ``data/record/state``.
PLANT_RECORD = Codec("Data<PlantRecord>")
#: ``Data<Reference>`` on ``data/reference``.
REFERENCE = Codec("Data<Reference>")
#: ``Data<ControllerOutput>`` on ``data/control`` and ``data/record/control``.
CONTROL = Codec("Data<ControllerOutput>")
#: ``Data<[f64; 3]>`` on ``data/force``.
FORCE = Codec("Data<[f64; 3]>")
JOIN_REQUEST = Codec("JoinRequest")
JOIN_REPLY = Codec("JoinReply")
#: The body of a readiness report (``()``, None).
READY_REQUEST = Codec("()")
READY_REPLY = Codec("ReadyReply")
MASTER_MESSAGE = Codec("MasterMessage")
PROGRESS = Codec("Progress")
#: A participant's snapshot at a checkpoint (``Snapshot``).
SNAPSHOT = Codec("Snapshot")
LOST = Codec("Lost")
REPORT = Codec("Report")
RUN_CONFIG = Codec("RunConfig")
EVENT = Codec("Event")
SCHEDULED_EVENT = Codec("ScheduledEvent")
#: An event log: the ``status`` reply's ``events``, the time-master's ``--event-log`` file.
EVENT_LOG = Codec("Vec<ScheduledEvent>")
#: A signed 64-bit integer (zigzag varint); no message uses one today.
I64 = Codec("i64")

#: The codec of each data topic.
DATA_CODECS: Dict[Topic, Codec] = {
    Topic.STATE: STATE,
    Topic.REFERENCE: REFERENCE,
    Topic.CONTROL: CONTROL,
    Topic.FORCE: FORCE,
    Topic.STATE_RECORD: PLANT_RECORD,
    Topic.CONTROL_RECORD: CONTROL,
}
assert set(DATA_CODECS) == set(Topic), "a topic without a codec"


def _bytes(data: Any) -> bytes:
    return data if type(data) is bytes else bytes(data)


def encode(header: Header, body: Any, codec: Codec) -> bytes:
    """The bytes of a message: the header, then the body in ``codec``; ValueError beyond
    :data:`MAX_MESSAGE_BYTES`."""
    return codec.encode(header, body)


def decode_header(data: bytes, run: Optional[str] = None) -> Tuple[Header, int]:
    """Decodes the header alone; returns it and the offset of the body.

    Raises :class:`WireError` for a message beyond the size limit, a malformed header, another
    protocol version or (when ``run`` is given) another run id.
    """
    return _native.decode_header(_bytes(data), run)


def decode(data: bytes, codec: Codec, run: Optional[str] = None) -> Tuple[Header, Any]:
    """Decodes a whole message: the header (checked as :func:`decode_header`), then a body in
    ``codec`` that must use every remaining byte."""
    return codec.decode(_bytes(data), run)


def samples_of(header: Header, body: Any) -> List[Tuple[int, Any]]:
    """The (step, sample) pairs of a decoded data message: none for a hello, one for a sample,
    consecutive steps from the header's for a :class:`Batch`."""
    if body is HELLO:
        return []
    if isinstance(body, Batch):
        return [(header.step + i, s) for i, s in enumerate(body.items)]
    return [(header.step, body)]


#: A key (``skidsim_protocol::seal::SealKey``): ``SealKey(key_bytes)``; ``key.seal(message)`` is
#: the frame (the message, then its tag), ``key.open(frame)`` the message of a frame sealed with
#: this key (:class:`WireError` otherwise: forged, altered, or another sender's).
SealKey = _native.SealKey

#: ``unsealed(frame)``: the message of a sealed frame, its tag not checked (for an observer).
unsealed = _native.unsealed

#: The constant part of a participant's headers, encoded once: the fast path of a participant
#: that publishes a message at every step. ``HeaderPrefix(run, source, epoch=0, seal=None)``;
#: ``prefix.message(step, body_bytes)`` equals ``encode(Header(PROTOCOL_VERSION, run, source,
#: step, epoch), body, codec)`` when ``body_bytes`` is the body's encoding, sealed with ``seal``
#: (a :class:`SealKey`) if given; ``prefix.header(step)`` is the header alone. A prefix is
#: immutable: a participant that changes epoch makes a new one (``prefix.in_epoch(epoch)``,
#: sealed alike).
HeaderPrefix = _native.HeaderPrefix

#: ``encode_force_body((fx, fy, fz))``: the body of a force sample, ``Data::Sample([fx, fy, fz])``.
encode_force_body = _native.encode_force_body

#: ``decode_state_fast(data, run, source, seal=None)``: a ``data/state`` message from ``source``
#: as (step, epoch, the 29 numbers of :attr:`StateSample.COLUMNS`), or (step, epoch, None) for a
#: hello; as strict as :func:`decode` (``data`` must be :class:`bytes`). With ``seal`` (the
#: source's :class:`SealKey`) ``data`` is a frame, opened first. The caller compares the epoch
#: with its own.
decode_state_fast = _native.decode_state_fast

#: The :class:`StateSample` of the 29 numbers of :attr:`StateSample.COLUMNS`.
state_sample_from_values = StateSample.from_values

#: An event from its serde JSON value (``{"Terrain": {"a1": .., "a2": ..}}`` …).
event_from_json = EVENT.from_json
#: A list of scheduled events from JSON (the ``status`` reply's ``events``, or an event log file
#: the time-master wrote with ``--event-log``).
scheduled_events_from_json = EVENT_LOG.from_json
#: The JSON value of scheduled events, as the time-master writes an event log.
scheduled_events_to_json = EVENT_LOG.to_json
#: A participant report from its serde JSON value (the ``status`` reply's participants).
report_from_json = REPORT.from_json
