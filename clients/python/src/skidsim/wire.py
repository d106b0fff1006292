"""The wire format of skidsim's lockstep, on the codec of the services.

Every message is a :class:`Header` (protocol version, run id, source, step, epoch) followed by its
body, in bincode 2's standard encoding as ``protocol/src/wire.rs`` defines it (docs/protocol.md).
This module does not encode a byte itself: the native module ``skidsim._native``, built from the
protocol crate with PyO3, encodes and decodes every message with the Rust codec, so the client
accepts and writes exactly what the services do (the one encoding: an integer in a wider varint
form than needed, trailing bytes, an unknown variant, a bool other than 0 or 1, invalid UTF-8, a
length that cannot fit in the message are refused with :class:`~skidsim.errors.WireError`;
messages are limited to :data:`MAX_MESSAGE_BYTES`). The constants, the topics, roles and the
other enums (in their wire order) and the fault flags come from the binding as well.

Here are the Python values of the messages (frozen dataclasses) and, for each message type, a
codec (:data:`STATE`, :data:`REFERENCE`, :data:`CONTROL`, :data:`FORCE`, :data:`PLANT_RECORD`,
:data:`JOIN_REQUEST`, :data:`JOIN_REPLY`, :data:`READY_REQUEST`, :data:`READY_REPLY`,
:data:`MASTER_MESSAGE`, :data:`PROGRESS`, :data:`SNAPSHOT`), used with :func:`encode` and
:func:`decode`. A codec converts a value to and from the serde value of its Rust type: the
native module's form of it, and the JSON value Rust's ``serde_json`` gives for the same type
(``codec.to_json`` / ``codec.from_json``), which is how the time-master's ``status`` reply and
event logs describe events.

Data topics carry ``Data<T>``: ``Hello`` (a probe of the readiness barrier), ``Sample(T)`` or
``Batch(Vec<T>)``; here a decoded ``Hello`` is :data:`HELLO`, a batch a :class:`Batch`.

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
from dataclasses import dataclass, fields
from typing import (
    Any,
    Dict,
    Generic,
    List,
    Optional,
    Sequence,
    Tuple,
    Type,
    TypeVar,
    Union,
    cast,
)

import numpy as np

from . import _native
from .errors import WireError

__all__ = [
    "PROTOCOL_VERSION",
    "MAX_MESSAGE_BYTES",
    "MASTER_NAME",
    "BATCH",
    "KEY_BYTES",
    "TAG_BYTES",
    "LIMITS",
    "WireError",
    "Codec",
    "Header",
    "Friction",
    "State",
    "Environment",
    "StateSample",
    "PlantRecord",
    "Reference",
    "ControlTerms",
    "ControllerOutput",
    "NoiseChannel",
    "NoiseSpec",
    "Terrain",
    "Disturbance",
    "Noise",
    "Link",
    "Side",
    "Measurement",
    "LinkDelay",
    "LinkLoss",
    "SensorStuck",
    "SensorBias",
    "SensorNoise",
    "Saturation",
    "DriveLoss",
    "JointLimit",
    "Fault",
    "FaultSlot",
    "FaultEvent",
    "ClearFault",
    "FAULT_FLAGS",
    "Event",
    "ScheduledEvent",
    "Role",
    "JoinRequest",
    "RunConfig",
    "JoinAccepted",
    "JoinRefusedReply",
    "JoinReply",
    "SenderKey",
    "ReadyAccepted",
    "ReadyNotYet",
    "ReadyRefused",
    "ReadyReply",
    "Barrier",
    "Grant",
    "Finished",
    "Abort",
    "Lost",
    "Recovering",
    "RestorePoint",
    "Restore",
    "Snapshot",
    "MasterMessage",
    "Progress",
    "Report",
    "Hello",
    "HELLO",
    "Batch",
    "samples_of",
    "Topic",
    "HEADER",
    "STATE",
    "PLANT_RECORD",
    "REFERENCE",
    "CONTROL",
    "FORCE",
    "JOIN_REQUEST",
    "JOIN_REPLY",
    "READY_REQUEST",
    "READY_REPLY",
    "MASTER_MESSAGE",
    "PROGRESS",
    "SNAPSHOT",
    "LOST",
    "REPORT",
    "EVENT",
    "SCHEDULED_EVENT",
    "DATA_CODECS",
    "encode",
    "decode",
    "decode_header",
    "HeaderPrefix",
    "SealKey",
    "unsealed",
    "I64",
    "encode_force_body",
    "decode_state_fast",
    "state_sample_from_values",
    "event_from_json",
    "scheduled_events_from_json",
    "scheduled_events_to_json",
    "report_from_json",
]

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

T = TypeVar("T")


def _check_int(value: Any, bits: int, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{what} must be an integer, not {type(value).__name__}")
    v = int(value)
    if not 0 <= v < 1 << bits:
        raise ValueError(f"{what} = {v} is out of range for a u{bits}")
    return v


def _check_float(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TypeError(f"{what} must be a number, not {type(value).__name__}")
    return float(value)


def _bytes(data: Any) -> bytes:
    return data if type(data) is bytes else bytes(data)


def _enum(name: str, table: Sequence[Tuple[str, str, str]], doc: str,
          mixin: Optional[type] = str) -> Any:
    """A Python enum of a Rust one from its table in the binding (Rust variant, name, JSON
    name), members in wire order: ``StateRecord`` is ``STATE_RECORD = "record/state"``."""
    def constant(variant: str) -> str:
        return "".join("_" + c if c.isupper() and i and not variant[i - 1].isupper() else c
                       for i, c in enumerate(variant)).upper()
    members = [(constant(variant), value) for variant, value, _ in table]
    cls = enum.Enum(name, members, module=__name__, qualname=name, type=mixin)  # type: ignore[misc]
    cls.__doc__ = doc
    cls._json_names = [json for _, _, json in table]  # type: ignore[attr-defined]
    return cls


# ---------------------------------------------------------------------------------------------
# Codecs: between the Python values and the serde values of the Rust types


class Codec(Generic[T]):
    """Converts one type between its Python value and its serde value: the JSON value
    (``to_json`` / ``from_json``, checked) or the native module's (``dump(value, json=False)`` /
    ``load(value, check=False)``, which is the JSON value but for bytes, kept as bytes, and NaN
    or infinities, which JSON cannot carry). The codec of a message type also encodes and
    decodes its bytes (``encode_body`` / ``decode_body``) with the native codec."""

    name: str = "value"

    def dump(self, value: T, json: bool) -> Any:
        raise NotImplementedError

    def load(self, value: Any, check: bool) -> T:
        raise NotImplementedError

    def to_json(self, value: T) -> Any:
        return self.dump(value, True)

    def from_json(self, value: Any) -> T:
        return self.load(value, True)


class _UInt(Codec[int]):
    def __init__(self, bits: int, name: str) -> None:
        self.bits = bits
        self.name = name

    def dump(self, value: int, json: bool) -> Any:
        return _check_int(value, self.bits, self.name)

    def load(self, value: Any, check: bool) -> int:
        return _check_int(value, self.bits, self.name) if check else cast(int, value)


class _I64(Codec[int]):
    name = "i64"

    def dump(self, value: int, json: bool) -> Any:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise TypeError(f"{self.name} must be an integer")
        if not -(1 << 63) <= int(value) < 1 << 63:
            raise ValueError(f"{self.name} = {value} is out of range for an i64")
        return int(value)

    def load(self, value: Any, check: bool) -> int:
        return self.dump(value, True) if check else cast(int, value)


class _Float(Codec[float]):
    def __init__(self, name: str = "f64") -> None:
        self.name = name

    def dump(self, value: float, json: bool) -> Any:
        return _check_float(value, self.name)

    def load(self, value: Any, check: bool) -> float:
        return _check_float(value, self.name) if check else cast(float, value)


class _Bool(Codec[bool]):
    def __init__(self, name: str = "bool") -> None:
        self.name = name

    def dump(self, value: bool, json: bool) -> Any:
        if not isinstance(value, (bool, np.bool_)):
            raise TypeError(f"{self.name} must be a bool")
        return bool(value)

    def load(self, value: Any, check: bool) -> bool:
        if check and not isinstance(value, bool):
            raise TypeError(f"{self.name} must be a bool")
        return cast(bool, value)


class _Str(Codec[str]):
    def __init__(self, name: str = "string") -> None:
        self.name = name

    def dump(self, value: str, json: bool) -> Any:
        if not isinstance(value, str):
            raise TypeError(f"{self.name} must be a str, not {type(value).__name__}")
        return value

    def load(self, value: Any, check: bool) -> str:
        return self.dump(value, True) if check else cast(str, value)


class _Bytes(Codec[bytes]):
    """``Vec<u8>``: Python bytes; JSON: a list of integers 0..=255."""

    def __init__(self, name: str = "bytes") -> None:
        self.name = name

    def dump(self, value: bytes, json: bool) -> Any:
        if not isinstance(value, (bytes, bytearray, memoryview)):
            raise TypeError(f"{self.name} must be bytes, not {type(value).__name__}")
        return list(bytes(value)) if json else bytes(value)

    def load(self, value: Any, check: bool) -> bytes:
        if check and not (isinstance(value, list) and all(
                isinstance(b, int) and not isinstance(b, bool) and 0 <= b < 256 for b in value)):
            raise TypeError(f"{self.name} must be a list of integers 0..=255")
        return bytes(value)


class _Key(Codec[bytes]):
    """A key, ``[u8; KEY_BYTES]``: Python bytes of that length; JSON: a list of integers."""

    name = "key"

    def dump(self, value: bytes, json: bool) -> Any:
        if not isinstance(value, (bytes, bytearray)) or len(value) != KEY_BYTES:
            raise TypeError(f"a key must be {KEY_BYTES} bytes")
        return list(value)

    def load(self, value: Any, check: bool) -> bytes:
        key = _Bytes(self.name).load(value, check)
        if check and len(key) != KEY_BYTES:
            raise ValueError(f"a key has {KEY_BYTES} bytes, not {len(key)}")
        return key


class _Tuple(Codec[Tuple[Any, ...]]):
    """A Rust tuple: its items in order; JSON: a list."""

    def __init__(self, items: Sequence[Codec[Any]], name: str) -> None:
        self.items = list(items)
        self.name = name

    def dump(self, value: Tuple[Any, ...], json: bool) -> Any:
        vals = tuple(value)
        if len(vals) != len(self.items):
            raise ValueError(f"{self.name} has {len(self.items)} items, got {len(vals)}")
        return [c.dump(v, json) for c, v in zip(self.items, vals)]

    def load(self, value: Any, check: bool) -> Tuple[Any, ...]:
        if check and (not isinstance(value, (list, tuple)) or len(value) != len(self.items)):
            raise TypeError(f"{self.name} must be a list of {len(self.items)} items")
        return tuple(c.load(v, check) for c, v in zip(self.items, value))


class _Unit(Codec[None]):
    name = "()"

    def dump(self, value: None, json: bool) -> Any:
        if value is not None:
            raise TypeError("() is encoded from None")
        return None

    def load(self, value: Any, check: bool) -> None:
        if value is not None:
            raise TypeError("() is null in JSON")
        return None


class _FloatArray(Codec[Tuple[float, ...]]):
    """``[f64; N]`` or an nalgebra vector: N floats, a tuple."""

    def __init__(self, n: int, name: str) -> None:
        self.n = n
        self.name = name

    def dump(self, value: Sequence[float], json: bool) -> Any:
        vals = [_check_float(v, self.name) for v in value]
        if len(vals) != self.n:
            raise ValueError(f"{self.name} needs {self.n} numbers, got {len(vals)}")
        return vals

    def load(self, value: Any, check: bool) -> Tuple[float, ...]:
        if not check:
            return tuple(value)
        vals = tuple(_check_float(v, self.name) for v in value)
        if len(vals) != self.n:
            raise ValueError(f"{self.name} needs {self.n} numbers, got {len(vals)}")
        return vals


class _Seq(Codec[List[T]]):
    def __init__(self, item: Codec[T], name: str) -> None:
        self.item = item
        self.name = name

    def dump(self, value: Sequence[T], json: bool) -> Any:
        return [self.item.dump(v, json) for v in value]

    def load(self, value: Any, check: bool) -> List[T]:
        if check and not isinstance(value, list):
            raise TypeError(f"{self.name} must be a list")
        return [self.item.load(v, check) for v in value]


class _Option(Codec[Optional[T]]):
    def __init__(self, item: Codec[T], name: str) -> None:
        self.item = item
        self.name = name

    def dump(self, value: Optional[T], json: bool) -> Any:
        return None if value is None else self.item.dump(value, json)

    def load(self, value: Any, check: bool) -> Optional[T]:
        return None if value is None else self.item.load(value, check)


class _Struct(Codec[T]):
    """A dataclass whose fields are a Rust struct's, in order; a dict of its fields."""

    def __init__(self, cls: Type[T], codecs: Sequence[Tuple[str, Codec[Any]]]) -> None:
        self.cls = cls
        self.fields = list(codecs)
        self.name = cls.__name__
        declared = [f.name for f in fields(cast(Any, cls))]
        assert declared == [n for n, _ in self.fields], (cls, declared)

    def dump(self, value: T, json: bool) -> Any:
        if not isinstance(value, self.cls):
            raise TypeError(f"expected a {self.name}, got {type(value).__name__}")
        return {n: c.dump(getattr(value, n), json) for n, c in self.fields}

    def load(self, value: Any, check: bool) -> T:
        if not check:
            return self.cls(*[c.load(value[n], False) for n, c in self.fields])
        if not isinstance(value, dict):
            raise TypeError(f"{self.name} must be a JSON object")
        unknown = set(value) - {n for n, _ in self.fields}
        if unknown:
            raise ValueError(f"{self.name}: unknown fields {sorted(unknown)}")
        try:
            return self.cls(*[c.load(value[n], True) for n, c in self.fields])
        except KeyError as e:
            raise ValueError(f"{self.name}: missing field {e}") from None


E = TypeVar("E", bound=enum.Enum)


class _UnitEnum(Codec[E]):
    """A Rust enum of unit variants as a Python :class:`enum.Enum` made by :func:`_enum`."""

    def __init__(self, cls: Type[E]) -> None:
        self.cls = cls
        self.name = cls.__name__
        self.json = dict(zip(cls, cast(Any, cls)._json_names))
        self.members = {j: m for m, j in self.json.items()}

    def dump(self, value: E, json: bool) -> Any:
        return self.json[self.cls(value)]

    def load(self, value: Any, check: bool) -> E:
        try:
            return self.members[value]
        except (KeyError, TypeError):
            raise ValueError(f"{self.name}: unknown variant {value!r}") from None


class _Variant:
    """One variant of a tagged union: unit (no fields), newtype (one field, serialised as its
    inner value) or struct (named fields)."""

    def __init__(self, json_name: str, cls: type, kind: str,
                 codec: Optional[Codec[Any]] = None) -> None:
        assert kind in ("unit", "newtype", "struct")
        self.json_name = json_name
        self.cls = cls
        self.kind = kind
        self.codec = codec
        if kind == "newtype":
            (self.field,) = [f.name for f in fields(cast(Any, cls))]


class _Union(Codec[Any]):
    """A Rust enum as one Python class per variant: ``"Variant"`` or ``{"Variant": value}``."""

    def __init__(self, name: str, variants: Sequence[_Variant]) -> None:
        self.name = name
        self.by_class = {v.cls: v for v in variants}
        self.by_name = {v.json_name: v for v in variants}

    def dump(self, value: Any, json: bool) -> Any:
        v = self.by_class.get(type(value))
        if v is None:
            raise TypeError(f"{self.name}: {type(value).__name__} is not one of "
                            f"{[c.__name__ for c in self.by_class]}")
        if v.kind == "unit":
            return v.json_name
        assert v.codec is not None
        inner = getattr(value, v.field) if v.kind == "newtype" else value
        return {v.json_name: v.codec.dump(inner, json)}

    def load(self, value: Any, check: bool) -> Any:
        if isinstance(value, str):
            name, inner, unit = value, None, True
        elif isinstance(value, dict) and len(value) == 1:
            ((name, inner),) = value.items()
            unit = False
        else:
            raise ValueError(f"{self.name}: {value!r} is not an externally tagged variant")
        v = self.by_name.get(name)
        if v is None:
            raise ValueError(f"{self.name}: unknown variant {name!r}")
        if v.kind == "unit":
            return v.cls()
        if unit:
            raise ValueError(f"{self.name}: variant {name} needs a value")
        assert v.codec is not None
        inner_value = v.codec.load(inner, check)
        return v.cls(inner_value) if v.kind == "newtype" else inner_value


class _Wire(Codec[T]):
    """The codec of a message type: its conversion, and the native codec of its Rust type."""

    def __init__(self, rust: str, conversion: Codec[T]) -> None:
        self.native = _native.Codec(rust)
        self.conversion = conversion
        self.name = rust

    def dump(self, value: T, json: bool) -> Any:
        return self.conversion.dump(value, json)

    def load(self, value: Any, check: bool) -> T:
        return self.conversion.load(value, check)

    def encode_body(self, value: T) -> bytes:
        """The bytes of a value alone (no header)."""
        return cast(bytes, self.native.encode_body(self.conversion.dump(value, False)))

    def decode_body(self, data: bytes) -> T:
        """Decodes a value that must use every byte."""
        return self.conversion.load(self.native.decode_body(_bytes(data)), False)


# ---------------------------------------------------------------------------------------------
# The message types


@dataclass(frozen=True)
class Header:
    """The envelope every message starts with."""

    protocol: int
    run: str
    #: The sending participant's name.
    source: str
    #: The step the message belongs to (0 where it has none).
    step: int
    #: The run's epoch the sender is in: 0 from the start, one more after each restore from a
    #: checkpoint (a message of another epoch than the receiver's is not used).
    epoch: int


@dataclass(frozen=True)
class Friction:
    """Friction coefficients a = (a1 lateral sliding, a2 longitudinal rolling resistance)."""

    a1: float
    a2: float


@dataclass(frozen=True)
class State:
    """The plant state: q = (x, y, θ, φ1, φ2, q1, q2) and ζ = (η1, η2, η3, q̇1, q̇2)."""

    q: Tuple[float, ...]
    zeta: Tuple[float, ...]

    def as_array(self) -> "np.ndarray[Any, np.dtype[np.float64]]":
        """The 12-vector (q, ζ)."""
        return np.array(self.q + self.zeta, dtype=np.float64)


@dataclass(frozen=True)
class Environment:
    """What the plant integrates with besides its state, held over a period."""

    friction: Friction
    #: ε on the η1, η2, η3 rows [N, N, N].
    disturbance: Tuple[float, float, float]


@dataclass(frozen=True)
class StateSample:
    """The plant's sample at t_k: the true state, the measured state (what the sensor sends the
    controller: a sensor fault may act on any measurement) and the environment of step k."""

    truth: State
    measured: State
    env: Environment

    #: The names of :meth:`as_array`'s entries.
    COLUMNS = (
        "x", "y", "theta", "phi1", "phi2", "q1", "q2", "eta1", "eta2", "eta3", "dq1", "dq2",
        "x_meas", "y_meas", "theta_meas", "phi1_meas", "phi2_meas", "q1_meas", "q2_meas",
        "eta1_meas", "eta2_meas", "eta3_meas", "dq1_meas", "dq2_meas",
        "a1", "a2", "eps_eta1", "eps_eta2", "eps_eta3",
    )  # fmt: skip

    def as_array(self) -> "np.ndarray[Any, np.dtype[np.float64]]":
        """The 29 numbers of :attr:`COLUMNS`: the true state (12), the measured state (12), the
        true friction (a1, a2) and the disturbance ε (3)."""
        return np.array(
            self.truth.q
            + self.truth.zeta
            + self.measured.q
            + self.measured.zeta
            + (self.env.friction.a1, self.env.friction.a2)
            + tuple(self.env.disturbance),
            dtype=np.float64,
        )


@dataclass(frozen=True)
class PlantRecord:
    """The plant's record of step k on ``record/state``: the state sample, the input it applied
    (u1, u2, τ1, τ2: the controller's after the control link and the actuator faults) and the
    :data:`FAULT_FLAGS` of its sensor, control link and actuators."""

    sample: StateSample
    applied: Tuple[float, float, float, float]
    faults: int


@dataclass(frozen=True)
class Reference:
    """The trajectory's reference at step k."""

    segment: int
    x_d: float
    y_d: float
    xdot_d: float
    ydot_d: float
    xddot_d: float
    yddot_d: float
    xdddot_d: float
    ydddot_d: float
    theta_d: float
    v_d: float
    omega_d: float
    vdot_d: float
    omegadot_d: float
    q_rd: Tuple[float, float]
    qdot_rd: Tuple[float, float]
    qddot_rd: Tuple[float, float]

    def as_array(self) -> "np.ndarray[Any, np.dtype[np.float64]]":
        """Every field in declaration order, flattened (segment first): 20 numbers."""
        return np.array(_flatten(self), dtype=np.float64)


@dataclass(frozen=True)
class ControlTerms:
    """The controller's intermediate terms and its output u (docs/model.md §8)."""

    e_x: float
    e_y: float
    e_theta: float
    de_x: float
    de_y: float
    de_theta: float
    v_r: float
    omega_r: float
    vdot_r: float
    omegadot_r: float
    e_q: Tuple[float, float]
    qdot_ref: Tuple[float, float]
    qddot_ref: Tuple[float, float]
    zeta_r: Tuple[float, ...]
    zeta_r_dot: Tuple[float, ...]
    e: Tuple[float, ...]
    cstar_zeta_r: Tuple[float, ...]
    yf_ahat: Tuple[float, ...]
    eta3r_dot: float
    tau_star: Tuple[float, ...]
    u: Tuple[float, ...]


@dataclass(frozen=True)
class ControllerOutput:
    """The controller's output at step k."""

    terms: ControlTerms
    #: η3r(k), the value used in this step.
    eta3r: float
    #: â used in this step.
    ahat: Friction
    #: The measured state the control law used: the sensor's, after the state link's faults.
    measured: State
    #: The :data:`FAULT_FLAGS` of the state link in this step.
    faults: int

    def as_array(self) -> "np.ndarray[Any, np.dtype[np.float64]]":
        """Every number in declaration order, flattened (terms, then η3r, â1, â2, the measured
        state, the fault flags)."""
        return np.array(_flatten(self), dtype=np.float64)


def _flatten(value: Any) -> List[float]:
    out: List[float] = []
    for f in fields(value):
        v = getattr(value, f.name)
        if isinstance(v, tuple):
            out.extend(float(x) for x in v)
        elif hasattr(v, "__dataclass_fields__"):
            out.extend(_flatten(v))
        else:
            out.append(float(v))
    return out


NoiseChannel = _enum("NoiseChannel", _native.NOISE_CHANNELS, """The noise channels (docs/model.md
§9); the values are the names the JSON protocol uses: ``ETA1`` and ``ETA2``, additive noise on the
measured η1, η2 [m/s]; ``ETA3R``, noise n3 on the η3r integration [m/s²].""")


@dataclass(frozen=True)
class NoiseSpec:
    """A noise channel's standard deviation and seed."""

    sigma: float
    seed: int


@dataclass(frozen=True)
class Terrain:
    """Event: the true terrain friction from the step on."""

    friction: Friction


@dataclass(frozen=True)
class Disturbance:
    """Event: ε on the platform rows (η1, η2, η3 equations) from the step on [N, N, N]."""

    force: Tuple[float, float, float]


@dataclass(frozen=True)
class Noise:
    """Event: a noise channel's setting from the step on (σ = 0 switches it off)."""

    channel: NoiseChannel
    spec: NoiseSpec


Link = _enum("Link", _native.LINKS, """A link of the control loop (the values are the names
scenario files and JSON use): ``STATE``, the measured state, plant → controller; ``CONTROL``, the
input u, controller → plant.""")
Side = _enum("Side", _native.SIDES, """A side of the platform: the right wheels take u1, the left
ones u2.""")
Measurement = _enum("Measurement", _native.MEASUREMENTS, """What the sensor measures: each entry
of the state (q, ζ), named as the sample columns (``X`` = "x" … ``DQ2`` = "dq2").""")


@dataclass(frozen=True)
class LinkDelay:
    """Fault: what arrives at step k was sent at k − steps."""

    link: Link
    steps: int


@dataclass(frozen=True)
class LinkLoss:
    """Fault: each message lost with this probability (seeded); the receiver holds the last."""

    link: Link
    probability: float
    seed: int


@dataclass(frozen=True)
class SensorStuck:
    """Fault: the measurement keeps the value it had before the fault."""

    measurement: Measurement


@dataclass(frozen=True)
class SensorBias:
    """Fault: a constant added to the measurement."""

    measurement: Measurement
    bias: float


@dataclass(frozen=True)
class SensorNoise:
    """Fault: extra Gaussian noise of standard deviation σ on the measurement (seeded)."""

    measurement: Measurement
    sigma: float
    seed: int


@dataclass(frozen=True)
class Saturation:
    """Fault: every actuator's torque clamped to ±limit [N m]."""

    limit: float


@dataclass(frozen=True)
class DriveLoss:
    """Fault: one side's wheels get no torque."""

    side: Side


@dataclass(frozen=True)
class JointLimit:
    """Fault: joint 1 or 2's torque clamped to ±limit [N m]."""

    joint: int
    limit: float


Fault = Union[LinkDelay, LinkLoss, SensorStuck, SensorBias, SensorNoise, Saturation, DriveLoss,
              JointLimit]


@dataclass(frozen=True)
class FaultSlot:
    """What a fault acts on, and so what a :class:`ClearFault` ends: ``kind`` is the Rust
    variant's name (``"LinkDelay"``, ``"LinkLoss"``, ``"SensorStuck"``, ``"SensorBias"``,
    ``"SensorNoise"``, ``"Saturation"``, ``"DriveLoss"``, ``"JointLimit"``) and ``target`` its
    :class:`Link`, :class:`Measurement`, :class:`Side`, joint number, or None (saturation)."""

    kind: str
    target: Union[Link, Measurement, Side, int, None] = None


@dataclass(frozen=True)
class FaultEvent:
    """Event: a fault from the step on (it replaces an earlier one of the same slot)."""

    fault: Fault


@dataclass(frozen=True)
class ClearFault:
    """Event: ends the fault of a slot from the step on."""

    slot: FaultSlot


#: The bits of the ``faults`` sample column and of the records' ``faults``: which faults were
#: active at the step, and whether a link lost its message at the step
#: (``skidsim_model::faults::flags``).
FAULT_FLAGS: Dict[str, int] = dict(_native.FAULT_FLAGS)


Event = Union[Terrain, Disturbance, Noise, FaultEvent, ClearFault]


@dataclass(frozen=True)
class ScheduledEvent:
    """An event and the step from which it applies."""

    step: int
    event: Event


Role = _enum("Role", _native.ROLES, """The participants' roles (the values are the names
``--participants`` uses: ``PLANT`` = "plant", ``CONTROLLER``, ``TRAJECTORY``, ``RECORDER``,
``FEDERATE``).""", mixin=None)


@dataclass(frozen=True)
class JoinRequest:
    """A participant asks to join (query on ``ctl/join``)."""

    role: Role
    #: A blocking participant holds the grants at the steps it requests.
    blocking: bool
    #: Chosen at random by the process: tells a replacement from the instance it replaces (also
    #: in its liveliness token's key).
    instance: int


@dataclass(frozen=True)
class RunConfig:
    """What every participant learns of the run at its join."""

    #: The scenario file's text.
    scenario_toml: str
    #: The run's events (the scenario's, or a replayed log).
    events: List[ScheduledEvent]
    steps: int
    #: How far beyond the slowest participant grants may reach, in steps.
    window: int
    #: The federate whose force samples the plant applies as ε at every step, if any.
    force_from: Optional[str]
    #: Every participant sends a snapshot at the steps that are multiples of this (0: no
    #: checkpoints, a lost participant fails the run).
    checkpoint_every: int

    def is_checkpoint(self, k: int) -> bool:
        """Whether step k is a checkpoint: every participant snapshots there before computing
        it (``checkpoint_every > 0``, ``k`` a multiple of it and ``k < steps``; step 0 is one)."""
        return self.checkpoint_every > 0 and k % self.checkpoint_every == 0 and k < self.steps

    def next_checkpoint(self, k: int) -> Optional[int]:
        """The first checkpoint at or after step k, or None."""
        if self.checkpoint_every <= 0:
            return None
        c = -(-k // self.checkpoint_every) * self.checkpoint_every
        return c if self.is_checkpoint(c) else None


@dataclass(frozen=True)
class JoinAccepted:
    """``JoinReply::Accepted``, its ``Admission``: the run, and the keys of this instance."""

    config: RunConfig
    #: This instance's own key: everything it sends is sealed with it.
    key: bytes
    #: The key of the time-master's messages (the grant key's, the readiness reply).
    master_key: bytes


@dataclass(frozen=True)
class JoinRefusedReply:
    """``JoinReply::Refused``."""

    reason: str


JoinReply = Union[JoinAccepted, JoinRefusedReply]


@dataclass(frozen=True)
class SenderKey:
    """An instance in the run and its key."""

    name: str
    instance: int
    key: bytes


@dataclass(frozen=True)
class ReadyAccepted:
    """``ReadyReply::Ready``: ready in this epoch; until the next restore only samples sealed
    with their sender's key in ``senders`` count."""

    senders: List[SenderKey]

    ok = True

    def keys(self) -> Dict[str, bytes]:
        """The key of each sender, by name."""
        return {s.name: s.key for s in self.senders}


@dataclass(frozen=True)
class ReadyNotYet:
    """``ReadyReply::NotYet``: a participant has not joined yet, or the report is of an epoch
    the run has left: report again."""

    reason: str

    ok = False


@dataclass(frozen=True)
class ReadyRefused:
    """``ReadyReply::Refused``."""

    reason: str

    ok = False


#: The answer to a readiness report; ``.ok`` only for :class:`ReadyAccepted`.
ReadyReply = Union[ReadyAccepted, ReadyNotYet, ReadyRefused]


@dataclass(frozen=True)
class Barrier:
    """The master is waiting at the readiness barrier (sent periodically until step 0)."""


@dataclass(frozen=True)
class Grant:
    """Every participant may compute the steps below ``horizon``; ``events`` were injected
    since the previous grant, numbered from ``first_event`` in the run's log."""

    horizon: int
    first_event: int
    events: List[ScheduledEvent]


@dataclass(frozen=True)
class Progress:
    """A participant's progress (on ``ctl/progress/<name>``; also its heartbeat)."""

    #: The next step it will compute (all below are done).
    next_step: int
    #: For a blocking participant: the step it asks to be granted up to (exclusive).
    request: Optional[int]
    finished: bool
    #: Messages it rejected so far.
    rejected: int
    #: At the end, the digest of what it recorded (the recorder).
    digest: Optional[str]
    #: Two different samples of one step reached it, both sealed with their producer's key: the
    #: run fails (sent once, before the participant stops).
    conflict: Optional[str] = None


@dataclass(frozen=True)
class Report:
    """A participant's final report, as the time-master saw it."""

    name: str
    role: Role
    progress: Progress


@dataclass(frozen=True)
class Finished:
    """The run is over; carries every participant's final report."""

    reports: List[Report]

    @property
    def digest(self) -> Optional[str]:
        """The recorder's digest of the run, if a recorder reported one."""
        for r in self.reports:
            if r.progress.digest is not None:
                return r.progress.digest
        return None


@dataclass(frozen=True)
class Abort:
    """The run failed; every participant stops."""

    reason: str


@dataclass(frozen=True)
class Lost:
    """A participant the run lost, and why."""

    name: str
    #: Its instance that was lost.
    instance: int
    #: What happened ("vanished at step 1234", "hung: no heartbeat for 1500 ms").
    why: str


@dataclass(frozen=True)
class Recovering:
    """Participants were lost: no grants until their replacements joined (sent periodically
    while the time-master waits, so supervisors can restart them)."""

    lost: List[Lost]


@dataclass(frozen=True)
class RestorePoint:
    """The time-master's instruction to go back to a checkpoint."""

    #: The epoch the run continues in.
    epoch: int
    #: The checkpoint's step: every participant continues from it.
    step: int
    #: The whole event log: the events from ``step`` on apply again.
    events: List[ScheduledEvent]
    #: Every participant's snapshot at ``step``, as (name, state) pairs.
    snapshots: List[Tuple[str, bytes]]
    #: The instance of each participant that continues the run, as (name, instance) pairs; any
    #: other instance of the same name has been replaced and must stop.
    instances: List[Tuple[str, int]]

    def snapshot_of(self, name: str) -> Optional[bytes]:
        """The snapshot of ``name``, if the checkpoint has one."""
        return next((s for n, s in self.snapshots if n == name), None)

    def instance_of(self, name: str) -> Optional[int]:
        """The instance of ``name`` that continues the run, if any."""
        return next((i for n, i in self.instances if n == name), None)


@dataclass(frozen=True)
class Restore:
    """Go back to a checkpoint (sent periodically until every participant is ready again)."""

    point: RestorePoint


@dataclass(frozen=True)
class Snapshot:
    """A participant's state at a checkpoint step (on ``ctl/checkpoint/<name>``; the header's
    step is the checkpoint's, its epoch the sender's)."""

    state: bytes


MasterMessage = Union[Barrier, Grant, Finished, Abort, Recovering, Restore]


class Hello:
    """A data topic's readiness probe (``Data::Hello``); use the singleton :data:`HELLO`."""

    _instance: Optional["Hello"] = None

    def __new__(cls) -> "Hello":
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "HELLO"


#: The ``Data::Hello`` value.
HELLO = Hello()


@dataclass(frozen=True)
class Batch:
    """``Data::Batch``: the samples of consecutive steps, the first of the header's step."""

    items: List[Any]



class _DataConversion(Codec[Any]):
    """``Data<T>``: :data:`HELLO`, a sample of T, or a :class:`Batch` of samples of consecutive
    steps."""

    def __init__(self, item: Codec[Any], name: str) -> None:
        self.item = item
        self.name = f"Data<{name}>"
        self.batch = _Seq(item, f"{self.name} batch")

    def dump(self, value: Any, json: bool) -> Any:
        if value is HELLO:
            return "Hello"
        if isinstance(value, Batch):
            return {"Batch": self.batch.dump(value.items, json)}
        return {"Sample": self.item.dump(value, json)}

    def load(self, value: Any, check: bool) -> Any:
        if value == "Hello":
            return HELLO
        if isinstance(value, dict) and len(value) == 1:
            if "Sample" in value:
                return self.item.load(value["Sample"], check)
            if "Batch" in value:
                return Batch(self.batch.load(value["Batch"], check))
        raise ValueError(f"{self.name}: {value!r} is neither Hello, a Sample nor a Batch")


def samples_of(header: Header, body: Any) -> List[Tuple[int, Any]]:
    """The (step, sample) pairs of a decoded data message: none for a hello, one for a sample,
    consecutive steps from the header's for a :class:`Batch`."""
    if body is HELLO:
        return []
    if isinstance(body, Batch):
        return [(header.step + i, s) for i, s in enumerate(body.items)]
    return [(header.step, body)]


class _FaultSlotConversion(Codec[FaultSlot]):
    """``FaultSlot``: an enum whose variants carry their target (newtype) or nothing."""

    name = "FaultSlot"

    def __init__(self, variants: Sequence[Tuple[str, Optional[Codec[Any]]]]) -> None:
        #: The variants' names, with the codec of their target (None: a unit variant).
        self.variants = dict(variants)

    def dump(self, value: FaultSlot, json: bool) -> Any:
        if not isinstance(value, FaultSlot):
            raise TypeError(f"expected a FaultSlot, got {type(value).__name__}")
        if value.kind not in self.variants:
            raise ValueError(f"{self.name}: unknown kind {value.kind!r}")
        codec = self.variants[value.kind]
        return value.kind if codec is None else {value.kind: codec.dump(value.target, json)}

    def load(self, value: Any, check: bool) -> FaultSlot:
        if isinstance(value, str):
            kind, inner = value, None
        elif isinstance(value, dict) and len(value) == 1:
            ((kind, inner),) = value.items()
        else:
            raise ValueError(f"{self.name}: {value!r} is not an externally tagged variant")
        if kind not in self.variants:
            raise ValueError(f"{self.name}: unknown variant {kind!r}")
        codec = self.variants[kind]
        if (codec is None) != (inner is None):
            raise ValueError(f"{self.name}: variant {kind} with {inner!r}")
        return FaultSlot(kind, None if codec is None else codec.load(inner, check))


_u32 = _UInt(32, "u32")
_u64 = _UInt(64, "u64")
_f64 = _Float()

HEADER: _Wire[Header] = _Wire("Header", _Struct(Header, [
    ("protocol", _UInt(32, "header protocol")),
    ("run", _Str("header run")),
    ("source", _Str("header source")),
    ("step", _UInt(64, "header step")),
    ("epoch", _UInt(64, "header epoch")),
]))
FRICTION: Codec[Friction] = _Struct(Friction, [("a1", _f64), ("a2", _f64)])
STATE_CODEC: Codec[State] = _Struct(
    State, [("q", _FloatArray(7, "q")), ("zeta", _FloatArray(5, "zeta"))]
)
ENVIRONMENT: Codec[Environment] = _Struct(
    Environment, [("friction", FRICTION), ("disturbance", _FloatArray(3, "disturbance"))]
)
STATE_SAMPLE: Codec[StateSample] = _Struct(
    StateSample, [("truth", STATE_CODEC), ("measured", STATE_CODEC), ("env", ENVIRONMENT)],
)
PLANT_RECORD_CODEC: Codec[PlantRecord] = _Struct(
    PlantRecord,
    [("sample", STATE_SAMPLE), ("applied", _FloatArray(4, "applied")), ("faults", _u32)],
)
_ARRAYS = {"q_rd": 2, "qdot_rd": 2, "qddot_rd": 2, "e_q": 2, "qdot_ref": 2, "qddot_ref": 2,
           "zeta_r": 5, "zeta_r_dot": 5, "e": 5, "cstar_zeta_r": 5, "yf_ahat": 5, "tau_star": 5,
           "u": 5}  # fmt: skip


def _floats(cls: type, first: Sequence[Tuple[str, Codec[Any]]] = ()) -> Codec[Any]:
    """A struct of floats and arrays of floats (after the fields of ``first``)."""
    named = dict(first)
    return _Struct(cls, [
        (f.name, named.get(f.name)
         or (_FloatArray(_ARRAYS[f.name], f.name) if f.name in _ARRAYS else _f64))
        for f in fields(cls)
    ])


REFERENCE_CODEC: Codec[Reference] = _floats(Reference, [("segment", _UInt(32, "segment"))])
CONTROL_TERMS: Codec[ControlTerms] = _floats(ControlTerms)
CONTROLLER_OUTPUT: Codec[ControllerOutput] = _Struct(ControllerOutput, [
    ("terms", CONTROL_TERMS),
    ("eta3r", _f64),
    ("ahat", FRICTION),
    ("measured", STATE_CODEC),
    ("faults", _UInt(32, "faults")),
])
NOISE_CHANNEL: Codec[NoiseChannel] = _UnitEnum(NoiseChannel)
NOISE_SPEC: Codec[NoiseSpec] = _Struct(NoiseSpec, [("sigma", _f64), ("seed", _u64)])
LINK: Codec[Link] = _UnitEnum(Link)
SIDE: Codec[Side] = _UnitEnum(Side)
MEASUREMENT: Codec[Measurement] = _UnitEnum(Measurement)
_JOINT = _UInt(32, "joint")


def _fault(cls: type, codecs: Sequence[Tuple[str, Codec[Any]]]) -> _Variant:
    return _Variant(cls.__name__, cls, "struct", _Struct(cls, codecs))


FAULT: Codec[Fault] = _Union("Fault", [
    _fault(LinkDelay, [("link", LINK), ("steps", _UInt(32, "steps"))]),
    _fault(LinkLoss, [("link", LINK), ("probability", _f64), ("seed", _u64)]),
    _fault(SensorStuck, [("measurement", MEASUREMENT)]),
    _fault(SensorBias, [("measurement", MEASUREMENT), ("bias", _f64)]),
    _fault(SensorNoise, [("measurement", MEASUREMENT), ("sigma", _f64), ("seed", _u64)]),
    _fault(Saturation, [("limit", _f64)]),
    _fault(DriveLoss, [("side", SIDE)]),
    _fault(JointLimit, [("joint", _JOINT), ("limit", _f64)]),
])
FAULT_SLOT: Codec[FaultSlot] = _FaultSlotConversion([
    ("LinkDelay", LINK), ("LinkLoss", LINK), ("SensorStuck", MEASUREMENT),
    ("SensorBias", MEASUREMENT), ("SensorNoise", MEASUREMENT), ("Saturation", None),
    ("DriveLoss", SIDE), ("JointLimit", _JOINT),
])  # fmt: skip
EVENT: Codec[Event] = _Union("Event", [
    _Variant("Terrain", Terrain, "newtype", FRICTION),
    _Variant("Disturbance", Disturbance, "newtype", _FloatArray(3, "force")),
    _Variant("Noise", Noise, "struct",
             _Struct(Noise, [("channel", NOISE_CHANNEL), ("spec", NOISE_SPEC)])),
    _Variant("Fault", FaultEvent, "newtype", FAULT),
    _Variant("ClearFault", ClearFault, "newtype", FAULT_SLOT),
])
SCHEDULED_EVENT: Codec[ScheduledEvent] = _Struct(
    ScheduledEvent, [("step", _u64), ("event", EVENT)]
)
ROLE: Codec[Role] = _UnitEnum(Role)
JOIN_REQUEST: _Wire[JoinRequest] = _Wire("JoinRequest", _Struct(JoinRequest, [
    ("role", ROLE), ("blocking", _Bool("blocking")), ("instance", _UInt(64, "instance")),
]))
RUN_CONFIG: Codec[RunConfig] = _Struct(RunConfig, [
    ("scenario_toml", _Str("scenario_toml")),
    ("events", _Seq(SCHEDULED_EVENT, "events")),
    ("steps", _u64),
    ("window", _u64),
    ("force_from", _Option(_Str("force_from"), "force_from")),
    ("checkpoint_every", _UInt(64, "checkpoint_every")),
])
_ADMISSION: Codec[JoinAccepted] = _Struct(JoinAccepted, [
    ("config", RUN_CONFIG), ("key", _Key()), ("master_key", _Key()),
])
JOIN_REPLY: _Wire[JoinReply] = _Wire("JoinReply", _Union("JoinReply", [
    _Variant("Accepted", JoinAccepted, "struct", _ADMISSION),
    _Variant("Refused", JoinRefusedReply, "newtype", _Str("refusal")),
]))
#: The body of a readiness report (``()``).
READY_REQUEST: _Wire[None] = _Wire("()", _Unit())
SENDER_KEY: Codec[SenderKey] = _Struct(SenderKey, [
    ("name", _Str("sender name")), ("instance", _u64), ("key", _Key()),
])
READY_REPLY: _Wire[ReadyReply] = _Wire("ReadyReply", _Union("ReadyReply", [
    _Variant("Ready", ReadyAccepted, "newtype", _Seq(SENDER_KEY, "senders")),
    _Variant("NotYet", ReadyNotYet, "newtype", _Str("not yet")),
    _Variant("Refused", ReadyRefused, "newtype", _Str("refusal")),
]))
_PROGRESS: Codec[Progress] = _Struct(Progress, [
    ("next_step", _UInt(64, "next_step")),
    ("request", _Option(_UInt(64, "request"), "request")),
    ("finished", _Bool("finished")),
    ("rejected", _UInt(64, "rejected")),
    ("digest", _Option(_Str("digest"), "digest")),
    ("conflict", _Option(_Str("conflict"), "conflict")),
])
PROGRESS: _Wire[Progress] = _Wire("Progress", _PROGRESS)
REPORT: Codec[Report] = _Struct(Report, [("name", _Str("name")), ("role", ROLE),
                                         ("progress", _PROGRESS)])
LOST: Codec[Lost] = _Struct(Lost, [("name", _Str("lost name")), ("instance", _u64),
                                   ("why", _Str("why"))])
RESTORE_POINT: Codec[RestorePoint] = _Struct(RestorePoint, [
    ("epoch", _UInt(64, "restore epoch")),
    ("step", _UInt(64, "restore step")),
    ("events", _Seq(SCHEDULED_EVENT, "events")),
    ("snapshots", _Seq(_Tuple([_Str("snapshot name"), _Bytes("snapshot")], "(name, snapshot)"),
                       "snapshots")),
    ("instances", _Seq(_Tuple([_Str("instance name"), _UInt(64, "instance")],
                              "(name, instance)"), "instances")),
])
#: A participant's snapshot at a checkpoint (``Snapshot``).
SNAPSHOT: _Wire[Snapshot] = _Wire("Snapshot", _Struct(Snapshot,
                                                      [("state", _Bytes("snapshot state"))]))
MASTER_MESSAGE: _Wire[MasterMessage] = _Wire("MasterMessage", _Union("MasterMessage", [
    _Variant("Barrier", Barrier, "unit"),
    _Variant("Grant", Grant, "struct", _Struct(Grant, [
        ("horizon", _u64), ("first_event", _u64), ("events", _Seq(SCHEDULED_EVENT, "events")),
    ])),
    _Variant("Finished", Finished, "newtype", _Seq(REPORT, "reports")),
    _Variant("Abort", Abort, "newtype", _Str("abort reason")),
    _Variant("Recovering", Recovering, "newtype", _Seq(LOST, "lost")),
    _Variant("Restore", Restore, "newtype", RESTORE_POINT),
]))

#: ``Data<StateSample>`` on ``data/state``.
STATE: _Wire[Any] = _Wire("Data<StateSample>", _DataConversion(STATE_SAMPLE, "StateSample"))
#: ``Data<PlantRecord>`` on ``data/record/state``.
PLANT_RECORD: _Wire[Any] = _Wire("Data<PlantRecord>",
                                 _DataConversion(PLANT_RECORD_CODEC, "PlantRecord"))
#: ``Data<Reference>`` on ``data/reference``.
REFERENCE: _Wire[Any] = _Wire("Data<Reference>", _DataConversion(REFERENCE_CODEC, "Reference"))
#: ``Data<ControllerOutput>`` on ``data/control`` and ``data/record/control``.
CONTROL: _Wire[Any] = _Wire("Data<ControllerOutput>",
                            _DataConversion(CONTROLLER_OUTPUT, "ControllerOutput"))
#: ``Data<[f64; 3]>`` on ``data/force``.
FORCE: _Wire[Any] = _Wire("Data<[f64; 3]>", _DataConversion(_FloatArray(3, "force"), "[f64; 3]"))
#: A signed 64-bit integer (zigzag varint); no message uses one today.
I64: _Wire[int] = _Wire("i64", _I64())

Topic = _enum("Topic", _native.TOPICS, """The data topics, under ``skidsim/<run>/data/``:
``STATE`` ("state"), ``REFERENCE``, ``CONTROL``, ``FORCE``, ``STATE_RECORD`` ("record/state": the
plant's records, :class:`PlantRecord`, in batches, for recorders) and ``CONTROL_RECORD``
("record/control": the controller's outputs again, in batches).""")

#: The codec of each data topic.
DATA_CODECS: Dict[Topic, _Wire[Any]] = {
    Topic.STATE: STATE,
    Topic.REFERENCE: REFERENCE,
    Topic.CONTROL: CONTROL,
    Topic.FORCE: FORCE,
    Topic.STATE_RECORD: PLANT_RECORD,
    Topic.CONTROL_RECORD: CONTROL,
}
assert set(DATA_CODECS) == set(Topic), "a topic without a codec"


# ---------------------------------------------------------------------------------------------
# Messages


def _header(header: Header) -> Tuple[int, str, str, int, int]:
    if not isinstance(header, Header):
        raise TypeError(f"expected a Header, got {type(header).__name__}")
    return (header.protocol, header.run, header.source, header.step, header.epoch)


def encode(header: Header, body: Any, codec: _Wire[Any]) -> bytes:
    """The bytes of a message: the header, then the body in ``codec``; ValueError beyond
    :data:`MAX_MESSAGE_BYTES`."""
    return cast(bytes, codec.native.encode(_header(header), codec.conversion.dump(body, False)))


def decode_header(data: bytes, run: Optional[str] = None) -> Tuple[Header, int]:
    """Decodes the header alone; returns it and the offset of the body.

    Raises :class:`WireError` for a message beyond the size limit, a malformed header, another
    protocol version or (when ``run`` is given) another run id.
    """
    header, pos = _native.decode_header(_bytes(data), run)
    return Header(*header), pos


def decode(data: bytes, codec: _Wire[T], run: Optional[str] = None) -> Tuple[Header, T]:
    """Decodes a whole message: the header (checked as :func:`decode_header`), then a body in
    ``codec`` that must use every remaining byte."""
    header, body = codec.native.decode(_bytes(data), run)
    return Header(*header), codec.conversion.load(body, False)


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


def state_sample_from_values(values: Sequence[float]) -> StateSample:
    """The :class:`StateSample` of the 29 numbers of :attr:`StateSample.COLUMNS`."""
    v = tuple(float(x) for x in values)
    if len(v) != 29:
        raise ValueError(f"a state sample has 29 numbers, got {len(v)}")
    return StateSample(
        truth=State(q=v[0:7], zeta=v[7:12]),
        measured=State(q=v[12:19], zeta=v[19:24]),
        env=Environment(friction=Friction(v[24], v[25]), disturbance=(v[26], v[27], v[28])),
    )


def event_from_json(value: Any) -> Event:
    """An event from its serde JSON value (``{"Terrain": {"a1": .., "a2": ..}}`` …)."""
    return EVENT.from_json(value)


def scheduled_events_from_json(value: Any) -> List[ScheduledEvent]:
    """A list of scheduled events from JSON (the ``status`` reply's ``events``, or an event
    log file the time-master wrote with ``--event-log``)."""
    if not isinstance(value, list):
        raise ValueError("an event log is a JSON list")
    return [SCHEDULED_EVENT.from_json(e) for e in value]


def scheduled_events_to_json(events: Sequence[ScheduledEvent]) -> List[Any]:
    """The JSON value of scheduled events, as the time-master writes an event log."""
    return [SCHEDULED_EVENT.to_json(e) for e in events]


def report_from_json(value: Any) -> Report:
    """A participant report from its serde JSON value (the ``status`` reply's participants)."""
    return REPORT.from_json(value)
