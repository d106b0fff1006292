"""The wire format of skidsim's lockstep, in pure Python.

Every message is a :class:`Header` (protocol version, run id, source, step, epoch) followed by its
body,
both in bincode 2's *standard* encoding, exactly as ``lockstep/src/wire.rs`` writes them:

* integers are little-endian varints: a value below 251 is one byte; below 2^16 it is ``0xfb``
  and a u16; below 2^32 ``0xfc`` and a u32; else ``0xfd`` and a u64. Signed integers are
  zigzag-encoded first. This decoder only accepts the shortest form (the only one bincode
  writes), so ``encode(decode(b)) == b`` for every accepted ``b``;
* ``f64`` is its 8 IEEE-754 bytes, little-endian; ``bool`` one byte, 0 or 1;
* a ``String`` or ``Vec`` is its varint length then its items (UTF-8 bytes for a string);
  fixed-size arrays and nalgebra vectors are their items only;
* ``Option`` is a byte 0 (None) or 1 followed by the value; ``()`` is nothing;
* ``Vec<u8>`` (a snapshot's state) is its varint length then its raw bytes (a ``u8`` is always
  one byte), here a Python :class:`bytes`; a tuple is its items in order;
* an enum is the varint index of its variant followed by the variant's fields;
* a struct is its fields in declaration order.

Decoding is strict: truncated input, trailing bytes, an unknown variant, a bool other than 0/1,
invalid UTF-8, a non-canonical varint or a length that cannot fit in the remaining bytes raise
:class:`~skidsim.errors.WireError` naming what was being read and where; no read goes out of
bounds and no length can make the decoder allocate more than the message's size. Messages are
limited to :data:`MAX_MESSAGE_BYTES`.

Each message type has a codec (:data:`STATE`, :data:`REFERENCE`, :data:`CONTROL`,
:data:`FORCE`, :data:`PLANT_RECORD`, :data:`JOIN_REQUEST`, :data:`JOIN_REPLY`,
:data:`READY_REQUEST`, :data:`READY_REPLY`, :data:`MASTER_MESSAGE`, :data:`PROGRESS`,
:data:`SNAPSHOT`), used with :func:`encode` and
:func:`decode`. Codecs also convert to and from the serde JSON value Rust's ``serde_json``
gives for the same type (``codec.to_json`` / ``codec.from_json``), which is how the time-master's
``status`` reply and event logs describe events.

Protocol version 2 added the header's ``epoch`` (0 from the start of a run, one more after each
restore from a checkpoint), the join request's ``instance``, the run configuration's
``checkpoint_every``, the :class:`Snapshot` body (on ``ctl/checkpoint/<name>``) and the master
messages :class:`Recovering` and :class:`Restore`.

Data topics carry ``Data<T>``: ``Hello`` (a probe of the readiness barrier) or ``Sample(T)``;
here a decoded ``Hello`` is :data:`HELLO`.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass, fields
from typing import (
    Any,
    Callable,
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

from .errors import WireError

__all__ = [
    "PROTOCOL_VERSION",
    "MAX_MESSAGE_BYTES",
    "MASTER_NAME",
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
    "EVENT",
    "SCHEDULED_EVENT",
    "DATA_CODECS",
    "encode",
    "decode",
    "decode_header",
    "encode_varint",
    "HeaderPrefix",
    "I64",
    "encode_force_body",
    "decode_state_fast",
    "state_sample_from_values",
    "event_from_json",
    "scheduled_events_from_json",
    "scheduled_events_to_json",
    "report_from_json",
]

#: The protocol version this client speaks (``lockstep::wire::PROTOCOL_VERSION``).
PROTOCOL_VERSION = 2
#: The largest message a decoder accepts (``lockstep::wire::MAX_MESSAGE_BYTES``).
MAX_MESSAGE_BYTES = 1 << 20
#: The time-master's participant name.
MASTER_NAME = "time-master"

T = TypeVar("T")

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_F64 = struct.Struct("<d")


# ---------------------------------------------------------------------------------------------
# Reading and writing primitives


class _Reader:
    """A cursor over a message; every read is bounds-checked."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes, pos: int = 0) -> None:
        self.data = data
        self.pos = pos

    def remaining(self) -> int:
        return len(self.data) - self.pos

    def take(self, n: int, what: str) -> int:
        """Reserves n bytes and returns their offset."""
        if n < 0 or n > len(self.data) - self.pos:
            raise WireError(
                f"truncated: {what} needs {n} bytes at offset {self.pos}, "
                f"{len(self.data) - self.pos} left"
            )
        start = self.pos
        self.pos += n
        return start

    def u8(self, what: str) -> int:
        return self.data[self.take(1, what)]

    def varint(self, what: str, bits: int) -> int:
        first = self.u8(what)
        if first < 251:
            return first
        if first == 251:
            v = _U16.unpack_from(self.data, self.take(2, what))[0]
            if v < 251:
                raise WireError(f"{what}: non-canonical varint {v} at offset {self.pos - 3}")
        elif first == 252 and bits >= 32:
            v = _U32.unpack_from(self.data, self.take(4, what))[0]
            if v < 1 << 16:
                raise WireError(f"{what}: non-canonical varint {v} at offset {self.pos - 5}")
        elif first == 253 and bits >= 64:
            v = _U64.unpack_from(self.data, self.take(8, what))[0]
            if v < 1 << 32:
                raise WireError(f"{what}: non-canonical varint {v} at offset {self.pos - 9}")
        else:
            raise WireError(
                f"{what}: varint tag 0x{first:02x} at offset {self.pos - 1} is not valid for a "
                f"{bits}-bit integer"
            )
        return cast(int, v)

    def f64(self, what: str) -> float:
        return cast(float, _F64.unpack_from(self.data, self.take(8, what))[0])

    def length(self, what: str, min_item_bytes: int) -> int:
        n = self.varint(f"{what} length", 64)
        if n * max(min_item_bytes, 1) > self.remaining():
            raise WireError(
                f"{what}: length {n} at offset {self.pos} cannot fit in the "
                f"{self.remaining()} bytes left"
            )
        return n


def encode_varint(out: bytearray, value: int) -> None:
    """Appends the bincode varint of a non-negative integer below 2^64."""
    if value < 251:
        out.append(value)
    elif value < 1 << 16:
        out.append(251)
        out += _U16.pack(value)
    elif value < 1 << 32:
        out.append(252)
        out += _U32.pack(value)
    else:
        out.append(253)
        out += _U64.pack(value)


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


# ---------------------------------------------------------------------------------------------
# Codecs


class Codec(Generic[T]):
    """Encodes and decodes one type, and converts it to and from its serde JSON value."""

    #: The smallest number of bytes an encoded value takes (bounds the lengths of sequences).
    min_bytes: int = 1
    name: str = "value"

    def write(self, out: bytearray, value: T) -> None:
        raise NotImplementedError

    def read(self, r: _Reader) -> T:
        raise NotImplementedError

    def to_json(self, value: T) -> Any:
        raise NotImplementedError

    def from_json(self, value: Any) -> T:
        raise NotImplementedError

    def encode_body(self, value: T) -> bytes:
        """The bytes of a value alone (no header)."""
        out = bytearray()
        self.write(out, value)
        return bytes(out)

    def decode_body(self, data: bytes) -> T:
        """Decodes a value that must use every byte."""
        r = _Reader(bytes(data))
        v = self.read(r)
        if r.remaining():
            raise WireError(f"{r.remaining()} trailing bytes after the {self.name}")
        return v


class _UInt(Codec[int]):
    def __init__(self, bits: int, name: str) -> None:
        self.bits = bits
        self.name = name

    def write(self, out: bytearray, value: int) -> None:
        encode_varint(out, _check_int(value, self.bits, self.name))

    def read(self, r: _Reader) -> int:
        return r.varint(self.name, self.bits)

    def to_json(self, value: int) -> Any:
        return int(value)

    def from_json(self, value: Any) -> int:
        return _check_int(value, self.bits, self.name)


class _I64(Codec[int]):
    name = "i64"

    def write(self, out: bytearray, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise TypeError(f"{self.name} must be an integer")
        v = int(value)
        if not -(1 << 63) <= v < 1 << 63:
            raise ValueError(f"{self.name} = {v} is out of range for an i64")
        encode_varint(out, (v << 1) ^ (v >> 63) if v < 0 else v << 1)

    def read(self, r: _Reader) -> int:
        z = r.varint(self.name, 64)
        return (z >> 1) ^ -(z & 1)

    def to_json(self, value: int) -> Any:
        return int(value)

    def from_json(self, value: Any) -> int:
        return int(value)


class _F64Codec(Codec[float]):
    min_bytes = 8

    def __init__(self, name: str = "f64") -> None:
        self.name = name

    def write(self, out: bytearray, value: float) -> None:
        out += _F64.pack(_check_float(value, self.name))

    def read(self, r: _Reader) -> float:
        return r.f64(self.name)

    def to_json(self, value: float) -> Any:
        return float(value)

    def from_json(self, value: Any) -> float:
        return _check_float(value, self.name)


class _BoolCodec(Codec[bool]):
    def __init__(self, name: str = "bool") -> None:
        self.name = name

    def write(self, out: bytearray, value: bool) -> None:
        if not isinstance(value, (bool, np.bool_)):
            raise TypeError(f"{self.name} must be a bool")
        out.append(1 if value else 0)

    def read(self, r: _Reader) -> bool:
        b = r.u8(self.name)
        if b > 1:
            raise WireError(f"{self.name}: byte {b} at offset {r.pos - 1} is not a bool (0 or 1)")
        return b == 1

    def to_json(self, value: bool) -> Any:
        return bool(value)

    def from_json(self, value: Any) -> bool:
        if not isinstance(value, bool):
            raise TypeError(f"{self.name} must be a bool")
        return value


class _StrCodec(Codec[str]):
    def __init__(self, name: str = "string") -> None:
        self.name = name

    def write(self, out: bytearray, value: str) -> None:
        if not isinstance(value, str):
            raise TypeError(f"{self.name} must be a str, not {type(value).__name__}")
        b = value.encode("utf-8")
        encode_varint(out, len(b))
        out += b

    def read(self, r: _Reader) -> str:
        n = r.length(self.name, 1)
        start = r.take(n, self.name)
        try:
            return r.data[start : start + n].decode("utf-8")
        except UnicodeDecodeError as e:
            raise WireError(f"{self.name} at offset {start} is not valid UTF-8: {e}") from None

    def to_json(self, value: str) -> Any:
        return value

    def from_json(self, value: Any) -> str:
        if not isinstance(value, str):
            raise TypeError(f"{self.name} must be a string")
        return value


class _BytesCodec(Codec[bytes]):
    """``Vec<u8>``: a varint length, then the raw bytes; JSON: a list of integers 0..=255."""

    def __init__(self, name: str = "bytes") -> None:
        self.name = name

    def write(self, out: bytearray, value: bytes) -> None:
        if not isinstance(value, (bytes, bytearray, memoryview)):
            raise TypeError(f"{self.name} must be bytes, not {type(value).__name__}")
        b = bytes(value)
        encode_varint(out, len(b))
        out += b

    def read(self, r: _Reader) -> bytes:
        n = r.length(self.name, 1)
        start = r.take(n, self.name)
        return r.data[start : start + n]

    def to_json(self, value: bytes) -> Any:
        return list(bytes(value))

    def from_json(self, value: Any) -> bytes:
        if not isinstance(value, list) or not all(
            isinstance(b, int) and not isinstance(b, bool) and 0 <= b < 256 for b in value
        ):
            raise TypeError(f"{self.name} must be a list of integers 0..=255")
        return bytes(value)


class _TupleCodec(Codec[Tuple[Any, ...]]):
    """A Rust tuple: its items in order; JSON: a list."""

    def __init__(self, items: Sequence[Codec[Any]], name: str) -> None:
        self.items = list(items)
        self.name = name
        self.min_bytes = sum(c.min_bytes for c in self.items)

    def write(self, out: bytearray, value: Tuple[Any, ...]) -> None:
        vals = tuple(value)
        if len(vals) != len(self.items):
            raise ValueError(f"{self.name} has {len(self.items)} items, got {len(vals)}")
        for c, v in zip(self.items, vals):
            c.write(out, v)

    def read(self, r: _Reader) -> Tuple[Any, ...]:
        return tuple(c.read(r) for c in self.items)

    def to_json(self, value: Tuple[Any, ...]) -> Any:
        return [c.to_json(v) for c, v in zip(self.items, value)]

    def from_json(self, value: Any) -> Tuple[Any, ...]:
        if not isinstance(value, list) or len(value) != len(self.items):
            raise TypeError(f"{self.name} must be a list of {len(self.items)} items")
        return tuple(c.from_json(v) for c, v in zip(self.items, value))


class _UnitCodec(Codec[None]):
    min_bytes = 0
    name = "()"

    def write(self, out: bytearray, value: None) -> None:
        if value is not None:
            raise TypeError("() is encoded from None")

    def read(self, r: _Reader) -> None:
        return None

    def to_json(self, value: None) -> Any:
        return None

    def from_json(self, value: Any) -> None:
        if value is not None:
            raise TypeError("() is null in JSON")
        return None


class _FloatArray(Codec[Tuple[float, ...]]):
    """``[f64; N]`` or an nalgebra vector: N floats, no length."""

    def __init__(self, n: int, name: str) -> None:
        self.n = n
        self.name = name
        self.min_bytes = 8 * n
        self._s = struct.Struct(f"<{n}d")

    def write(self, out: bytearray, value: Sequence[float]) -> None:
        vals = [_check_float(v, self.name) for v in value]
        if len(vals) != self.n:
            raise ValueError(f"{self.name} needs {self.n} numbers, got {len(vals)}")
        out += self._s.pack(*vals)

    def read(self, r: _Reader) -> Tuple[float, ...]:
        return cast(Tuple[float, ...], self._s.unpack_from(r.data, r.take(8 * self.n, self.name)))

    def to_json(self, value: Tuple[float, ...]) -> Any:
        return [float(v) for v in value]

    def from_json(self, value: Any) -> Tuple[float, ...]:
        vals = tuple(_check_float(v, self.name) for v in value)
        if len(vals) != self.n:
            raise ValueError(f"{self.name} needs {self.n} numbers, got {len(vals)}")
        return vals


class _Seq(Codec[List[T]]):
    def __init__(self, item: Codec[T], name: str) -> None:
        self.item = item
        self.name = name

    def write(self, out: bytearray, value: Sequence[T]) -> None:
        items = list(value)
        encode_varint(out, len(items))
        for v in items:
            self.item.write(out, v)

    def read(self, r: _Reader) -> List[T]:
        n = r.length(self.name, self.item.min_bytes)
        return [self.item.read(r) for _ in range(n)]

    def to_json(self, value: List[T]) -> Any:
        return [self.item.to_json(v) for v in value]

    def from_json(self, value: Any) -> List[T]:
        if not isinstance(value, list):
            raise TypeError(f"{self.name} must be a list")
        return [self.item.from_json(v) for v in value]


class _OptionCodec(Codec[Optional[T]]):
    def __init__(self, item: Codec[T], name: str) -> None:
        self.item = item
        self.name = name

    def write(self, out: bytearray, value: Optional[T]) -> None:
        if value is None:
            out.append(0)
        else:
            out.append(1)
            self.item.write(out, value)

    def read(self, r: _Reader) -> Optional[T]:
        tag = r.u8(self.name)
        if tag == 0:
            return None
        if tag == 1:
            return self.item.read(r)
        raise WireError(f"{self.name}: option tag {tag} at offset {r.pos - 1} is not 0 or 1")

    def to_json(self, value: Optional[T]) -> Any:
        return None if value is None else self.item.to_json(value)

    def from_json(self, value: Any) -> Optional[T]:
        return None if value is None else self.item.from_json(value)


class _Struct(Codec[T]):
    """A dataclass whose fields are encoded in order."""

    def __init__(self, cls: Type[T], codecs: Sequence[Tuple[str, Codec[Any]]]) -> None:
        self.cls = cls
        self.fields = list(codecs)
        self.name = cls.__name__
        self.min_bytes = sum(c.min_bytes for _, c in self.fields)
        declared = [f.name for f in fields(cast(Any, cls))]
        assert declared == [n for n, _ in self.fields], (cls, declared)

    def write(self, out: bytearray, value: T) -> None:
        if not isinstance(value, self.cls):
            raise TypeError(f"expected a {self.name}, got {type(value).__name__}")
        for n, c in self.fields:
            c.write(out, getattr(value, n))

    def read(self, r: _Reader) -> T:
        return self.cls(*[c.read(r) for _, c in self.fields])

    def to_json(self, value: T) -> Any:
        return {n: c.to_json(getattr(value, n)) for n, c in self.fields}

    def from_json(self, value: Any) -> T:
        if not isinstance(value, dict):
            raise TypeError(f"{self.name} must be a JSON object")
        unknown = set(value) - {n for n, _ in self.fields}
        if unknown:
            raise ValueError(f"{self.name}: unknown fields {sorted(unknown)}")
        try:
            return self.cls(*[c.from_json(value[n]) for n, c in self.fields])
        except KeyError as e:
            raise ValueError(f"{self.name}: missing field {e}") from None


E = TypeVar("E", bound=enum.Enum)


class _UnitEnum(Codec[E]):
    """A Rust enum of unit variants as a Python :class:`enum.Enum` (its variants in order)."""

    def __init__(self, cls: Type[E], json_names: Sequence[str]) -> None:
        self.cls = cls
        self.members = list(cls)
        self.json_names = list(json_names)
        self.name = cls.__name__

    def write(self, out: bytearray, value: E) -> None:
        encode_varint(out, self.members.index(self.cls(value)))

    def read(self, r: _Reader) -> E:
        i = r.varint(f"{self.name} variant", 32)
        if i >= len(self.members):
            raise WireError(f"{self.name}: unknown variant {i} at offset {r.pos - 1}")
        return self.members[i]

    def to_json(self, value: E) -> Any:
        return self.json_names[self.members.index(self.cls(value))]

    def from_json(self, value: Any) -> E:
        try:
            return self.members[self.json_names.index(value)]
        except ValueError:
            raise ValueError(f"{self.name}: unknown variant {value!r}") from None


class _Variant:
    """One variant of a tagged union: unit (no fields), newtype (one field, serialised as its
    inner value) or struct (named fields)."""

    def __init__(
        self,
        json_name: str,
        cls: type,
        kind: str,
        codec: Optional[Codec[Any]] = None,
    ) -> None:
        assert kind in ("unit", "newtype", "struct")
        self.json_name = json_name
        self.cls = cls
        self.kind = kind
        self.codec = codec
        if kind == "newtype":
            (self.field,) = [f.name for f in fields(cast(Any, cls))]


class _Union(Codec[Any]):
    def __init__(self, name: str, variants: Sequence[_Variant]) -> None:
        self.name = name
        self.variants = list(variants)

    def _index(self, value: Any) -> int:
        for i, v in enumerate(self.variants):
            if type(value) is v.cls:
                return i
        raise TypeError(
            f"{self.name}: {type(value).__name__} is not one of "
            f"{[v.cls.__name__ for v in self.variants]}"
        )

    def write(self, out: bytearray, value: Any) -> None:
        i = self._index(value)
        v = self.variants[i]
        encode_varint(out, i)
        if v.kind == "newtype":
            assert v.codec is not None
            v.codec.write(out, getattr(value, v.field))
        elif v.kind == "struct":
            assert v.codec is not None
            v.codec.write(out, value)

    def read(self, r: _Reader) -> Any:
        i = r.varint(f"{self.name} variant", 32)
        if i >= len(self.variants):
            raise WireError(f"{self.name}: unknown variant {i} at offset {r.pos - 1}")
        v = self.variants[i]
        if v.kind == "unit":
            return v.cls()
        assert v.codec is not None
        inner = v.codec.read(r)
        return v.cls(inner) if v.kind == "newtype" else inner

    def to_json(self, value: Any) -> Any:
        v = self.variants[self._index(value)]
        if v.kind == "unit":
            return v.json_name
        assert v.codec is not None
        inner = getattr(value, v.field) if v.kind == "newtype" else value
        return {v.json_name: v.codec.to_json(inner)}

    def from_json(self, value: Any) -> Any:
        if isinstance(value, str):
            name, inner = value, None
            unit = True
        elif isinstance(value, dict) and len(value) == 1:
            ((name, inner),) = value.items()
            unit = False
        else:
            raise ValueError(f"{self.name}: {value!r} is not an externally tagged variant")
        for v in self.variants:
            if v.json_name == name:
                if v.kind == "unit":
                    return v.cls()
                if unit:
                    raise ValueError(f"{self.name}: variant {name} needs a value")
                assert v.codec is not None
                inner_value = v.codec.from_json(inner)
                return v.cls(inner_value) if v.kind == "newtype" else inner_value
        raise ValueError(f"{self.name}: unknown variant {name!r}")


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


class NoiseChannel(str, enum.Enum):
    """The noise channels (docs/model.md §9); the values are the names the JSON protocol uses."""

    #: Additive noise on the measured η1 [m/s].
    ETA1 = "eta1"
    #: Additive noise on the measured η2 [m/s].
    ETA2 = "eta2"
    #: Noise n3 on the η3r integration [m/s²].
    ETA3R = "eta3r"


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


class Link(str, enum.Enum):
    """A link of the control loop (the values are the names scenario files and JSON use)."""

    #: The measured state, plant → controller.
    STATE = "state"
    #: The input u, controller → plant.
    CONTROL = "control"


class Side(str, enum.Enum):
    """A side of the platform: the right wheels take u1, the left ones u2."""

    RIGHT = "right"
    LEFT = "left"


class Measurement(str, enum.Enum):
    """What the sensor measures: each entry of the state (q, ζ), named as the sample columns."""

    X = "x"
    Y = "y"
    THETA = "theta"
    PHI1 = "phi1"
    PHI2 = "phi2"
    Q1 = "q1"
    Q2 = "q2"
    ETA1 = "eta1"
    ETA2 = "eta2"
    ETA3 = "eta3"
    DQ1 = "dq1"
    DQ2 = "dq2"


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
FAULT_FLAGS: Dict[str, int] = {
    "state_delay": 1 << 0, "state_loss": 1 << 1, "control_delay": 1 << 2,
    "control_loss": 1 << 3, "sensor_stuck": 1 << 4, "sensor_bias": 1 << 5,
    "sensor_noise": 1 << 6, "saturation": 1 << 7, "drive_loss_right": 1 << 8,
    "drive_loss_left": 1 << 9, "joint1_limit": 1 << 10, "joint2_limit": 1 << 11,
    "state_lost": 1 << 12, "control_lost": 1 << 13,
}  # fmt: skip


Event = Union[Terrain, Disturbance, Noise, FaultEvent, ClearFault]


@dataclass(frozen=True)
class ScheduledEvent:
    """An event and the step from which it applies."""

    step: int
    event: Event


class Role(enum.Enum):
    """The participants' roles (the values are the names ``--participants`` uses)."""

    PLANT = "plant"
    CONTROLLER = "controller"
    TRAJECTORY = "trajectory"
    RECORDER = "recorder"
    FEDERATE = "federate"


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
    """``JoinReply::Accepted``."""

    config: RunConfig


@dataclass(frozen=True)
class JoinRefusedReply:
    """``JoinReply::Refused``."""

    reason: str


JoinReply = Union[JoinAccepted, JoinRefusedReply]


@dataclass(frozen=True)
class ReadyReply:
    """The answer to a readiness report: ``Result<(), String>``; ``error`` is None for Ok."""

    error: Optional[str] = None

    @property
    def ok(self) -> bool:
        return self.error is None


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


class _DataCodec(Codec[Any]):
    """``Data<T>``: :data:`HELLO` (variant 0), a sample of T (variant 1), or a :class:`Batch`
    of samples of consecutive steps (variant 2)."""

    def __init__(self, item: Codec[T], name: str) -> None:
        self.item = item
        self.name = f"Data<{name}>"

    def write(self, out: bytearray, value: Any) -> None:
        if value is HELLO:
            out.append(0)
        elif isinstance(value, Batch):
            out.append(2)
            self._batch.write(out, value.items)
        else:
            out.append(1)
            self.item.write(out, value)

    def read(self, r: _Reader) -> Any:
        i = r.varint(f"{self.name} variant", 32)
        if i == 0:
            return HELLO
        if i == 1:
            return self.item.read(r)
        if i == 2:
            return Batch(self._batch.read(r))
        raise WireError(f"{self.name}: unknown variant {i} at offset {r.pos - 1}")

    @property
    def _batch(self) -> "_Seq[Any]":
        return _Seq(self.item, f"{self.name} batch")

    def to_json(self, value: Any) -> Any:
        if value is HELLO:
            return "Hello"
        if isinstance(value, Batch):
            return {"Batch": self._batch.to_json(value.items)}
        return {"Sample": self.item.to_json(value)}

    def from_json(self, value: Any) -> Any:
        if value == "Hello":
            return HELLO
        if isinstance(value, dict) and set(value) == {"Sample"}:
            return self.item.from_json(value["Sample"])
        if isinstance(value, dict) and set(value) == {"Batch"}:
            return Batch(self._batch.from_json(value["Batch"]))
        raise ValueError(f"{self.name}: {value!r} is neither Hello, a Sample nor a Batch")


def samples_of(header: Header, body: Any) -> List[Tuple[int, Any]]:
    """The (step, sample) pairs of a decoded data message: none for a hello, one for a sample,
    consecutive steps from the header's for a :class:`Batch`."""
    if body is HELLO:
        return []
    if isinstance(body, Batch):
        return [(header.step + i, s) for i, s in enumerate(body.items)]
    return [(header.step, body)]


class _ReadyCodec(Codec[ReadyReply]):
    name = "Result<(), String>"
    _s = _StrCodec("ready error")

    def write(self, out: bytearray, value: ReadyReply) -> None:
        if value.error is None:
            out.append(0)
        else:
            out.append(1)
            self._s.write(out, value.error)

    def read(self, r: _Reader) -> ReadyReply:
        i = r.varint(f"{self.name} variant", 32)
        if i == 0:
            return ReadyReply(None)
        if i == 1:
            return ReadyReply(self._s.read(r))
        raise WireError(f"{self.name}: unknown variant {i} at offset {r.pos - 1}")

    def to_json(self, value: ReadyReply) -> Any:
        return {"Ok": None} if value.error is None else {"Err": value.error}

    def from_json(self, value: Any) -> ReadyReply:
        if value == {"Ok": None}:
            return ReadyReply(None)
        if isinstance(value, dict) and set(value) == {"Err"}:
            return ReadyReply(self._s.from_json(value["Err"]))
        raise ValueError(f"{self.name}: {value!r}")


_u32 = _UInt(32, "u32")
_u64 = _UInt(64, "u64")
_f64 = _F64Codec()
_str = _StrCodec()
_bool = _BoolCodec()

HEADER: Codec[Header] = _Struct(
    Header,
    [
        ("protocol", _UInt(32, "header protocol")),
        ("run", _StrCodec("header run")),
        ("source", _StrCodec("header source")),
        ("step", _UInt(64, "header step")),
        ("epoch", _UInt(64, "header epoch")),
    ],
)
FRICTION: Codec[Friction] = _Struct(Friction, [("a1", _f64), ("a2", _f64)])
STATE_CODEC: Codec[State] = _Struct(
    State, [("q", _FloatArray(7, "q")), ("zeta", _FloatArray(5, "zeta"))]
)
ENVIRONMENT: Codec[Environment] = _Struct(
    Environment, [("friction", FRICTION), ("disturbance", _FloatArray(3, "disturbance"))]
)
STATE_SAMPLE: Codec[StateSample] = _Struct(
    StateSample,
    [("truth", STATE_CODEC), ("measured", STATE_CODEC), ("env", ENVIRONMENT)],
)
PLANT_RECORD_CODEC: Codec[PlantRecord] = _Struct(
    PlantRecord,
    [("sample", STATE_SAMPLE), ("applied", _FloatArray(4, "applied")), ("faults", _u32)],
)
REFERENCE_CODEC: Codec[Reference] = _Struct(
    Reference,
    [("segment", _UInt(32, "segment"))]
    + [
        (f.name, _f64)
        for f in fields(Reference)
        if f.name not in ("segment", "q_rd", "qdot_rd", "qddot_rd")
    ]
    + [(n, _FloatArray(2, n)) for n in ("q_rd", "qdot_rd", "qddot_rd")],
)
_TERM_ARRAYS = {
    "e_q": 2, "qdot_ref": 2, "qddot_ref": 2, "zeta_r": 5, "zeta_r_dot": 5, "e": 5,
    "cstar_zeta_r": 5, "yf_ahat": 5, "tau_star": 5, "u": 5,
}  # fmt: skip
CONTROL_TERMS: Codec[ControlTerms] = _Struct(
    ControlTerms,
    [
        (f.name, _FloatArray(_TERM_ARRAYS[f.name], f.name) if f.name in _TERM_ARRAYS else _f64)
        for f in fields(ControlTerms)
    ],
)
CONTROLLER_OUTPUT: Codec[ControllerOutput] = _Struct(
    ControllerOutput,
    [
        ("terms", CONTROL_TERMS),
        ("eta3r", _f64),
        ("ahat", FRICTION),
        ("measured", STATE_CODEC),
        ("faults", _UInt(32, "faults")),
    ],
)
NOISE_CHANNEL: Codec[NoiseChannel] = _UnitEnum(NoiseChannel, ["eta1", "eta2", "eta3r"])
NOISE_SPEC: Codec[NoiseSpec] = _Struct(NoiseSpec, [("sigma", _f64), ("seed", _u64)])
LINK: Codec[Link] = _UnitEnum(Link, ["state", "control"])
SIDE: Codec[Side] = _UnitEnum(Side, ["right", "left"])
MEASUREMENT: Codec[Measurement] = _UnitEnum(Measurement, [m.value for m in Measurement])
_JOINT = _UInt(32, "joint")
FAULT: Codec[Fault] = _Union(
    "Fault",
    [
        _Variant("LinkDelay", LinkDelay, "struct",
                 _Struct(LinkDelay, [("link", LINK), ("steps", _UInt(32, "steps"))])),
        _Variant("LinkLoss", LinkLoss, "struct",
                 _Struct(LinkLoss, [("link", LINK), ("probability", _f64), ("seed", _u64)])),
        _Variant("SensorStuck", SensorStuck, "struct",
                 _Struct(SensorStuck, [("measurement", MEASUREMENT)])),
        _Variant("SensorBias", SensorBias, "struct",
                 _Struct(SensorBias, [("measurement", MEASUREMENT), ("bias", _f64)])),
        _Variant("SensorNoise", SensorNoise, "struct",
                 _Struct(SensorNoise,
                         [("measurement", MEASUREMENT), ("sigma", _f64), ("seed", _u64)])),
        _Variant("Saturation", Saturation, "struct", _Struct(Saturation, [("limit", _f64)])),
        _Variant("DriveLoss", DriveLoss, "struct", _Struct(DriveLoss, [("side", SIDE)])),
        _Variant("JointLimit", JointLimit, "struct",
                 _Struct(JointLimit, [("joint", _JOINT), ("limit", _f64)])),
    ],
)  # fmt: skip


class _FaultSlotCodec(Codec[FaultSlot]):
    """``FaultSlot``: an enum whose variants carry their target (newtype) or nothing."""

    name = "FaultSlot"
    #: The variants in order, with the codec of their target (None: a unit variant).
    _variants: List[Tuple[str, Optional[Codec[Any]]]] = [
        ("LinkDelay", LINK), ("LinkLoss", LINK), ("SensorStuck", MEASUREMENT),
        ("SensorBias", MEASUREMENT), ("SensorNoise", MEASUREMENT), ("Saturation", None),
        ("DriveLoss", SIDE), ("JointLimit", _JOINT),
    ]  # fmt: skip

    def _index(self, value: FaultSlot) -> int:
        if not isinstance(value, FaultSlot):
            raise TypeError(f"expected a FaultSlot, got {type(value).__name__}")
        for i, (kind, _) in enumerate(self._variants):
            if kind == value.kind:
                return i
        raise ValueError(f"{self.name}: unknown kind {value.kind!r}")

    def write(self, out: bytearray, value: FaultSlot) -> None:
        i = self._index(value)
        encode_varint(out, i)
        codec = self._variants[i][1]
        if codec is not None:
            codec.write(out, value.target)

    def read(self, r: _Reader) -> FaultSlot:
        i = r.varint(f"{self.name} variant", 32)
        if i >= len(self._variants):
            raise WireError(f"{self.name}: unknown variant {i} at offset {r.pos - 1}")
        kind, codec = self._variants[i]
        return FaultSlot(kind, None if codec is None else codec.read(r))

    def to_json(self, value: FaultSlot) -> Any:
        kind, codec = self._variants[self._index(value)]
        return kind if codec is None else {kind: codec.to_json(value.target)}

    def from_json(self, value: Any) -> FaultSlot:
        if isinstance(value, str):
            kind, inner = value, None
        elif isinstance(value, dict) and len(value) == 1:
            ((kind, inner),) = value.items()
        else:
            raise ValueError(f"{self.name}: {value!r} is not an externally tagged variant")
        for name, codec in self._variants:
            if name == kind:
                if (codec is None) != (inner is None):
                    raise ValueError(f"{self.name}: variant {kind} with {inner!r}")
                return FaultSlot(kind, None if codec is None else codec.from_json(inner))
        raise ValueError(f"{self.name}: unknown variant {kind!r}")


FAULT_SLOT: Codec[FaultSlot] = _FaultSlotCodec()
EVENT: Codec[Event] = _Union(
    "Event",
    [
        _Variant("Terrain", Terrain, "newtype", FRICTION),
        _Variant("Disturbance", Disturbance, "newtype", _FloatArray(3, "force")),
        _Variant(
            "Noise",
            Noise,
            "struct",
            _Struct(Noise, [("channel", NOISE_CHANNEL), ("spec", NOISE_SPEC)]),
        ),
        _Variant("Fault", FaultEvent, "newtype", FAULT),
        _Variant("ClearFault", ClearFault, "newtype", FAULT_SLOT),
    ],
)
SCHEDULED_EVENT: Codec[ScheduledEvent] = _Struct(
    ScheduledEvent, [("step", _u64), ("event", EVENT)]
)
ROLE: Codec[Role] = _UnitEnum(Role, ["Plant", "Controller", "Trajectory", "Recorder", "Federate"])
JOIN_REQUEST: Codec[JoinRequest] = _Struct(
    JoinRequest,
    [("role", ROLE), ("blocking", _BoolCodec("blocking")), ("instance", _UInt(64, "instance"))],
)
RUN_CONFIG: Codec[RunConfig] = _Struct(
    RunConfig,
    [
        ("scenario_toml", _StrCodec("scenario_toml")),
        ("events", _Seq(SCHEDULED_EVENT, "events")),
        ("steps", _u64),
        ("window", _u64),
        ("force_from", _OptionCodec(_StrCodec("force_from"), "force_from")),
        ("checkpoint_every", _UInt(64, "checkpoint_every")),
    ],
)
JOIN_REPLY: Codec[JoinReply] = _Union(
    "JoinReply",
    [
        _Variant("Accepted", JoinAccepted, "newtype", RUN_CONFIG),
        _Variant("Refused", JoinRefusedReply, "newtype", _StrCodec("refusal")),
    ],
)
#: The body of a readiness report (``()``).
READY_REQUEST: Codec[None] = _UnitCodec()
READY_REPLY: Codec[ReadyReply] = _ReadyCodec()
PROGRESS: Codec[Progress] = _Struct(
    Progress,
    [
        ("next_step", _UInt(64, "next_step")),
        ("request", _OptionCodec(_UInt(64, "request"), "request")),
        ("finished", _BoolCodec("finished")),
        ("rejected", _UInt(64, "rejected")),
        ("digest", _OptionCodec(_StrCodec("digest"), "digest")),
    ],
)
REPORT: Codec[Report] = _Struct(
    Report, [("name", _StrCodec("name")), ("role", ROLE), ("progress", PROGRESS)]
)
LOST: Codec[Lost] = _Struct(
    Lost, [("name", _StrCodec("lost name")), ("instance", _u64), ("why", _StrCodec("why"))]
)
RESTORE_POINT: Codec[RestorePoint] = _Struct(
    RestorePoint,
    [
        ("epoch", _UInt(64, "restore epoch")),
        ("step", _UInt(64, "restore step")),
        ("events", _Seq(SCHEDULED_EVENT, "events")),
        ("snapshots", _Seq(_TupleCodec([_StrCodec("snapshot name"), _BytesCodec("snapshot")],
                                       "(name, snapshot)"), "snapshots")),
        ("instances", _Seq(_TupleCodec([_StrCodec("instance name"), _UInt(64, "instance")],
                                       "(name, instance)"), "instances")),
    ],
)
#: A participant's snapshot at a checkpoint (``Snapshot``).
SNAPSHOT: Codec[Snapshot] = _Struct(Snapshot, [("state", _BytesCodec("snapshot state"))])
MASTER_MESSAGE: Codec[MasterMessage] = _Union(
    "MasterMessage",
    [
        _Variant("Barrier", Barrier, "unit"),
        _Variant(
            "Grant",
            Grant,
            "struct",
            _Struct(
                Grant,
                [
                    ("horizon", _u64),
                    ("first_event", _u64),
                    ("events", _Seq(SCHEDULED_EVENT, "events")),
                ],
            ),
        ),
        _Variant("Finished", Finished, "newtype", _Seq(REPORT, "reports")),
        _Variant("Abort", Abort, "newtype", _StrCodec("abort reason")),
        _Variant("Recovering", Recovering, "newtype", _Seq(LOST, "lost")),
        _Variant("Restore", Restore, "newtype", RESTORE_POINT),
    ],
)

#: ``Data<StateSample>`` on ``data/state``.
STATE: Codec[Any] = _DataCodec(STATE_SAMPLE, "StateSample")
#: ``Data<PlantRecord>`` on ``data/record/state``.
PLANT_RECORD: Codec[Any] = _DataCodec(PLANT_RECORD_CODEC, "PlantRecord")
#: ``Data<Reference>`` on ``data/reference``.
REFERENCE: Codec[Any] = _DataCodec(REFERENCE_CODEC, "Reference")
#: ``Data<ControllerOutput>`` on ``data/control``.
CONTROL: Codec[Any] = _DataCodec(CONTROLLER_OUTPUT, "ControllerOutput")
#: ``Data<[f64; 3]>`` on ``data/force``.
FORCE: Codec[Any] = _DataCodec(_FloatArray(3, "force"), "[f64; 3]")


class Topic(str, enum.Enum):
    """The data topics, under ``skidsim/<run>/data/``."""

    STATE = "state"
    REFERENCE = "reference"
    CONTROL = "control"
    FORCE = "force"
    #: The plant's records (:class:`PlantRecord`), in batches, for recorders.
    STATE_RECORD = "record/state"
    #: The controller's outputs again, in batches, for recorders (services that have it).
    CONTROL_RECORD = "record/control"


#: The codec of each data topic.
DATA_CODECS: Dict[Topic, Codec[Any]] = {
    Topic.STATE: STATE,
    Topic.REFERENCE: REFERENCE,
    Topic.CONTROL: CONTROL,
    Topic.FORCE: FORCE,
    Topic.STATE_RECORD: PLANT_RECORD,
    Topic.CONTROL_RECORD: CONTROL,
}


# ---------------------------------------------------------------------------------------------
# Messages


def encode(header: Header, body: Any, codec: Codec[Any]) -> bytes:
    """The bytes of a message: the header, then the body in ``codec``."""
    out = bytearray()
    HEADER.write(out, header)
    codec.write(out, body)
    if len(out) > MAX_MESSAGE_BYTES:
        raise ValueError(f"message of {len(out)} bytes exceeds {MAX_MESSAGE_BYTES}")
    return bytes(out)


def decode_header(data: bytes, run: Optional[str] = None) -> Tuple[Header, int]:
    """Decodes the header alone; returns it and the offset of the body.

    Raises :class:`WireError` for a message beyond the size limit, a malformed header, another
    protocol version or (when ``run`` is given) another run id.
    """
    data = bytes(data)
    if len(data) > MAX_MESSAGE_BYTES:
        raise WireError(f"message of {len(data)} bytes exceeds the limit of {MAX_MESSAGE_BYTES}")
    r = _Reader(data)
    header = HEADER.read(r)
    if header.protocol != PROTOCOL_VERSION:
        raise WireError(
            f"protocol version {header.protocol} from `{header.source}`, "
            f"this client speaks {PROTOCOL_VERSION}"
        )
    if run is not None and header.run != run:
        raise WireError(f"message for run `{header.run}` from `{header.source}` on run `{run}`")
    return header, r.pos


def decode(data: bytes, codec: Codec[T], run: Optional[str] = None) -> Tuple[Header, T]:
    """Decodes a whole message: the header (checked as :func:`decode_header`), then a body in
    ``codec`` that must use every remaining byte."""
    data = bytes(data)
    header, pos = decode_header(data, run)
    r = _Reader(data, pos)
    try:
        body = codec.read(r)
    except WireError as e:
        raise WireError(f"body from `{header.source}`: {e}") from None
    if r.remaining():
        raise WireError(f"{r.remaining()} trailing bytes after the message from `{header.source}`")
    return header, body


class HeaderPrefix:
    """The constant part of a participant's headers, encoded once: the fast path of a
    participant that publishes a message at every step.

    ``prefix.message(step, body_bytes)`` equals ``encode(Header(PROTOCOL_VERSION, run, source,
    step, epoch), body, codec)`` when ``body_bytes`` is the body's encoding. A prefix is
    immutable: a participant that changes epoch makes a new one (:meth:`in_epoch`).
    """

    __slots__ = ("run", "source", "epoch", "_prefix", "_epoch")

    def __init__(self, run: str, source: str, epoch: int = 0) -> None:
        self.run = run
        self.source = source
        self.epoch = _check_int(epoch, 64, "epoch")
        out = bytearray()
        _u32.write(out, PROTOCOL_VERSION)
        _str.write(out, run)
        _str.write(out, source)
        self._prefix = bytes(out)
        out = bytearray()
        encode_varint(out, self.epoch)
        self._epoch = bytes(out)

    def in_epoch(self, epoch: int) -> "HeaderPrefix":
        """The prefix of the same run and source in another epoch."""
        return HeaderPrefix(self.run, self.source, epoch)

    def header(self, step: int) -> bytes:
        """The encoded header of ``step``."""
        out = bytearray(self._prefix)
        encode_varint(out, step)
        out += self._epoch
        return bytes(out)

    def message(self, step: int, body: bytes) -> bytes:
        """A whole message: the header of ``step`` and the encoded body."""
        out = bytearray(self._prefix)
        encode_varint(out, step)
        out += self._epoch
        out += body
        return bytes(out)


_FORCE_BODY = struct.Struct("<B3d")


def encode_force_body(force: Sequence[float]) -> bytes:
    """The body of a force sample, ``Data::Sample([fx, fy, fz])``."""
    fx, fy, fz = force
    return _FORCE_BODY.pack(1, float(fx), float(fy), float(fz))


_STATE_VALUES = struct.Struct("<29d")
_STATE_PREFIXES: Dict[Tuple[str, str], bytes] = {}


def decode_state_fast(data: bytes, run: str,
                      source: str) -> Tuple[int, int, Optional[Tuple[float, ...]]]:
    """Decodes a ``data/state`` message from ``source`` into (step, epoch, the 29 numbers of
    :attr:`StateSample.COLUMNS`), or (step, epoch, None) for a hello; as strict as
    :func:`decode`. The caller compares the epoch with its own."""
    prefix = _STATE_PREFIXES.get((run, source))
    if prefix is None:
        prefix = _STATE_PREFIXES[(run, source)] = HeaderPrefix(run, source)._prefix
    p = len(prefix)
    first = data[p] if len(data) > p else 255
    if data[:p] == prefix and first < 252 and len(data) >= p + 3:
        # The common case, without the generic decoder: this run's and source's constant header
        # bytes, then a step of one byte or 0xfb and a u16 (below 65 536), then an epoch of one
        # byte (below 251).
        if first < 251:
            step, pos = first, p + 1
        else:
            step, pos = data[p + 1] | data[p + 2] << 8, p + 3
            if step < 251:
                raise WireError(f"header step: non-canonical varint {step} at offset {p}")
        epoch = data[pos] if pos < len(data) else 255
        if epoch >= 251:
            header, pos = decode_header(data, run)
            step, epoch = header.step, header.epoch
        else:
            pos += 1
    else:
        header, pos = decode_header(data, run)
        if header.source != source:
            raise WireError(f"state from `{header.source}`, expected `{source}`")
        step, epoch = header.step, header.epoch
    n = len(data) - pos
    if n == 1 and data[pos] == 0:
        return step, epoch, None
    if n != 1 + 8 * 29 or data[pos] != 1:
        if n >= 1 and data[pos] > 1:
            raise WireError(f"Data<StateSample>: variant {data[pos]} at offset {pos} is not a "
                            "single sample")
        raise WireError(f"state sample of {n} body bytes from `{source}`, expected 233")
    return step, epoch, cast(Tuple[float, ...], _STATE_VALUES.unpack_from(data, pos + 1))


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


#: A signed 64-bit integer (zigzag varint); no message uses one today.
I64: Codec[int] = _I64()
