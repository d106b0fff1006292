"""The codec against the golden messages of protocol/tests/golden/messages.json, and its
strictness on malformed bytes."""

from __future__ import annotations

import json
import math
import struct
from typing import Any, Dict, List

import pytest

from skidsim import _native, wire
from skidsim.errors import WireError
from skidsim.keys import Keys
from skidsim.samples import COLUMNS
from skidsim.timing import step_of, time_of

from conftest import GOLDEN, GOLDEN_CONSTANTS

CODECS = {
    "state sample": wire.STATE,
    "hello": wire.STATE,
    "reference sample": wire.REFERENCE,
    "reference batch": wire.REFERENCE,
    "control sample": wire.CONTROL,
    "plant record": wire.PLANT_RECORD,
    "grant with faults": wire.MASTER_MESSAGE,
    "join request": wire.JOIN_REQUEST,
    "join accepted": wire.JOIN_REPLY,
    "join refused": wire.JOIN_REPLY,
    "barrier": wire.MASTER_MESSAGE,
    "grant": wire.MASTER_MESSAGE,
    "finished": wire.MASTER_MESSAGE,
    "abort": wire.MASTER_MESSAGE,
    "force sample": wire.FORCE,
    "progress": wire.PROGRESS,
    "final progress": wire.PROGRESS,
    "snapshot in epoch 3": wire.SNAPSHOT,
    "recovering": wire.MASTER_MESSAGE,
    "restore in epoch 3": wire.MASTER_MESSAGE,
    "grant with every fault target": wire.MASTER_MESSAGE,
    "finished with every role": wire.MASTER_MESSAGE,
    "join request of a plant": wire.JOIN_REQUEST,
    "ready request": wire.READY_REQUEST,
    "ready accepted": wire.READY_REPLY,
    "ready not yet": wire.READY_REPLY,
    "ready refused": wire.READY_REPLY,
}


def golden() -> List[Dict[str, Any]]:
    with open(GOLDEN) as f:
        return list(json.load(f))


def same_json(a: Any, b: Any) -> bool:
    """Equal, floats compared by their bits (so -0.0 != 0.0)."""
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, (int, float)) and isinstance(b, (int, float)) and \
            struct.pack("<d", float(a)) == struct.pack("<d", float(b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same_json(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(map(same_json, a, b))
    return bool(a == b) and type(a) is type(b)


def test_every_golden_message_has_a_codec() -> None:
    names = {m["name"] for m in golden()}
    assert names <= set(CODECS), names - set(CODECS)
    assert len(golden()) >= 20
    # The codec is that of the Rust type the golden file names.
    for m in golden():
        assert CODECS[m["name"]].name == m["type"], m["name"]


@pytest.mark.parametrize("message", golden(), ids=lambda m: m["name"])
def test_the_native_codec_decodes_each_golden_message_to_its_rust_value(
        message: Dict[str, Any]) -> None:
    codec = _native.Codec(message["type"])
    data = bytes.fromhex(message["hex"])
    header, body = codec.decode(data, "golden-run")
    assert isinstance(header, _native.Header)
    assert codec.encode(header, body) == data
    # The value decodes anew from its own encoding, equal to itself.
    assert codec.decode(codec.encode(header, body))[1] == body


def test_constants_and_enum_orders_are_the_golden_ones() -> None:
    with open(GOLDEN_CONSTANTS) as f:
        c = json.load(f)
    assert (wire.PROTOCOL_VERSION, wire.MAX_MESSAGE_BYTES, wire.MASTER_NAME, wire.BATCH,
            wire.KEY_BYTES, wire.TAG_BYTES) == (
        c["PROTOCOL_VERSION"], c["MAX_MESSAGE_BYTES"], c["MASTER_NAME"], c["BATCH"],
        c["KEY_BYTES"], c["TAG_BYTES"])
    assert [t.value for t in wire.Topic] == [name for _, name in c["topics"]]
    assert [[v, j] for v, _, j in _native.TOPICS] == c["topic_variants"]
    for key, native, cls in [("roles", _native.ROLES, wire.Role), ("links", _native.LINKS, wire.Link),
                             ("sides", _native.SIDES, wire.Side),
                             ("measurements", _native.MEASUREMENTS, wire.Measurement),
                             ("noise_channels", _native.NOISE_CHANNELS, wire.NoiseChannel)]:
        assert [[v, j] for v, _, j in native] == c[key], key
        assert [m.value for m in cls] == [name for _, name, _ in native], key
    keys = Keys("golden-run")
    assert c["keys"] == {
        "data/record/state": keys.data(wire.Topic.STATE_RECORD), "join": keys.join,
        "ready": keys.ready, "grant": keys.grant, "progress/pyfed": keys.progress("pyfed"),
        "inject": keys.inject, "status": keys.status, "checkpoint/pyfed": keys.checkpoint("pyfed"),
        "alive/pyfed/300": keys.alive("pyfed", 300), "alive_all": keys.alive_all,
    }


def test_non_finite_numbers_cross_the_codec_unchanged() -> None:
    nan = struct.unpack("<d", struct.pack("<Q", 0x7FF8_0000_0000_0001))[0]
    sample = wire.state_sample_from_values([nan, math.inf, -math.inf, -0.0] + [0.0] * 25)
    h = wire.Header(wire.PROTOCOL_VERSION, "r", "plant", 3, 0)
    data = wire.encode(h, sample, wire.STATE)
    values = wire.decode_state_fast(data, "r", "plant")[2]
    assert values is not None
    for got in (values, wire.decode(data, wire.STATE)[1].as_array()):
        assert struct.pack("<4d", *got[:4]) == struct.pack("<4d", nan, math.inf, -math.inf, -0.0)


@pytest.mark.parametrize("message", golden(), ids=lambda m: m["name"])
def test_decodes_golden_message_to_its_value(message: Dict[str, Any]) -> None:
    codec = CODECS[message["name"]]
    header, body = wire.decode(bytes.fromhex(message["hex"]), codec, run="golden-run")
    assert same_json(wire.HEADER.to_json(header), message["header"])
    assert same_json(codec.to_json(body), message["body"])


@pytest.mark.parametrize("message", golden(), ids=lambda m: m["name"])
def test_encodes_golden_value_to_its_bytes(message: Dict[str, Any]) -> None:
    codec = CODECS[message["name"]]
    header = wire.HEADER.from_json(message["header"])
    body = codec.from_json(message["body"])
    assert wire.encode(header, body, codec).hex() == message["hex"]


@pytest.mark.parametrize("message", golden(), ids=lambda m: m["name"])
def test_every_truncation_and_extension_is_refused(message: Dict[str, Any]) -> None:
    data = bytes.fromhex(message["hex"])
    codec = CODECS[message["name"]]
    for n in range(len(data)):
        with pytest.raises(WireError):
            wire.decode(data[:n], codec)
    with pytest.raises(WireError, match="trailing"):
        wire.decode(data + b"\x00", codec)


def test_typed_values_of_the_state_sample() -> None:
    m = next(m for m in golden() if m["name"] == "state sample")
    header, s = wire.decode(bytes.fromhex(m["hex"]), wire.STATE)
    assert header == wire.Header(wire.PROTOCOL_VERSION, "golden-run", "plant", 7, 0)
    assert isinstance(s, wire.StateSample)
    assert s.truth.zeta[3] == 1e-300
    assert s.env.friction == wire.Friction(0.9, 0.1)
    arr = s.as_array()
    assert arr.shape == (29,) and arr[0] == -10.0 and arr[-1] == 200000.0
    assert wire.StateSample.COLUMNS == COLUMNS[1:25] + ("a1", "a2", "eps_eta1", "eps_eta2",
                                                        "eps_eta3")
    assert s.measured.q[2] == -0.75 and s.measured.zeta[0] == 0.51
    # The fast path of the force federate agrees with the codec.
    step, epoch, values = wire.decode_state_fast(bytes.fromhex(m["hex"]), "golden-run", "plant")
    assert (step, epoch) == (7, 0) and wire.state_sample_from_values(values) == s


def test_typed_values_of_the_grant_and_join() -> None:
    m = next(m for m in golden() if m["name"] == "grant")
    _, g = wire.decode(bytes.fromhex(m["hex"]), wire.MASTER_MESSAGE)
    assert isinstance(g, wire.Grant) and g.horizon == 4096 and g.first_event == 3
    assert g.events[0] == wire.ScheduledEvent(40000, wire.Terrain(wire.Friction(0.6, 0.4)))
    assert g.events[1].event == wire.Noise(wire.NoiseChannel.ETA3R, wire.NoiseSpec(0.1, 63))
    assert g.events[2].event == wire.Disturbance((1.0, 2.0, 3.0))
    m = next(m for m in golden() if m["name"] == "join accepted")
    _, r = wire.decode(bytes.fromhex(m["hex"]), wire.JOIN_REPLY)
    assert isinstance(r, wire.JoinAccepted) and r.config.force_from == "pyfed"
    assert r.config.checkpoint_every == 10000
    assert r.key == bytes(range(32)) and r.master_key == b"\xa5" * 32
    m = next(m for m in golden() if m["name"] == "join request")
    _, j = wire.decode(bytes.fromhex(m["hex"]), wire.JOIN_REQUEST)
    assert j == wire.JoinRequest(wire.Role.FEDERATE, True, 0x0123_4567_89AB_CDEF)


def test_typed_values_of_the_checkpoint_messages() -> None:
    m = next(m for m in golden() if m["name"] == "snapshot in epoch 3")
    h, snap = wire.decode(bytes.fromhex(m["hex"]), wire.SNAPSHOT)
    assert (h.step, h.epoch) == (20000, 3) and snap == wire.Snapshot(bytes([0, 1, 254, 255]))
    m = next(m for m in golden() if m["name"] == "recovering")
    _, rec = wire.decode(bytes.fromhex(m["hex"]), wire.MASTER_MESSAGE)
    assert rec == wire.Recovering([wire.Lost("plant", 2**64 - 1, "vanished at step 20417")])
    m = next(m for m in golden() if m["name"] == "restore in epoch 3")
    h, msg = wire.decode(bytes.fromhex(m["hex"]), wire.MASTER_MESSAGE)
    assert isinstance(msg, wire.Restore) and h.epoch == 3
    point = msg.point
    assert (point.epoch, point.step, len(point.events)) == (3, 20000, 3)
    assert point.snapshot_of("pyfed") == bytes([7, 0, 200]) and point.snapshot_of("plant") is None
    assert point.instance_of("pyfed") == 300 and point.instance_of("plant") is None


def _round_trip(codec: wire.Codec[Any], body: Any, epoch: int = 0) -> None:
    header = wire.Header(wire.PROTOCOL_VERSION, "r", "s", 12, epoch)
    data = wire.encode(header, body, codec)
    assert wire.decode(data, codec, run="r") == (header, body)
    assert codec.from_json(json.loads(json.dumps(codec.to_json(body)))) == body
    for n in range(len(data)):
        with pytest.raises(WireError):
            wire.decode(data[:n], codec)


@pytest.mark.parametrize("epoch", [0, 1, 250, 251, 2**16, 2**64 - 1])
def test_the_new_messages_round_trip(epoch: int) -> None:
    events = [wire.ScheduledEvent(5, wire.Disturbance((1.0, -2.0, 0.5)))]
    _round_trip(wire.SNAPSHOT, wire.Snapshot(b""), epoch)
    _round_trip(wire.SNAPSHOT, wire.Snapshot(bytes(range(256)) * 3), epoch)
    _round_trip(wire.MASTER_MESSAGE, wire.Recovering([]), epoch)
    _round_trip(wire.MASTER_MESSAGE, wire.Recovering(
        [wire.Lost("plant", 0, "hung: no heartbeat for 1500 ms"), wire.Lost("fed", 2**63, "é")]),
        epoch)
    point = wire.RestorePoint(epoch, 1000, events, [("plant", b"\x00\xff" * 300), ("fed", b"")],
                              [("plant", 2**64 - 1), ("fed", 7)])
    _round_trip(wire.MASTER_MESSAGE, wire.Restore(point), epoch)
    _round_trip(wire.MASTER_MESSAGE, wire.Restore(wire.RestorePoint(epoch, 0, [], [], [])), epoch)
    _round_trip(wire.JOIN_REQUEST, wire.JoinRequest(wire.Role.FEDERATE, False, 2**64 - 1), epoch)
    config = wire.RunConfig("dt = 0.001", events, 2000, 64, None, 500)
    _round_trip(wire.JOIN_REPLY, wire.JoinAccepted(config, b"\x00" * 32, b"\xff" * 32), epoch)


def test_a_copy_with_fields_replaced() -> None:
    f = wire.Friction(0.9, 0.1)
    assert f.replace(a2=0.4) == wire.Friction(0.9, 0.4) and f == wire.Friction(0.9, 0.1)
    with pytest.raises(TypeError, match="no field `a3`"):
        f.replace(a3=1.0)
    with pytest.raises(TypeError, match="Friction.a1"):
        f.replace(a1="wet")


def test_checkpoint_steps_of_the_run_config() -> None:
    config = wire.RunConfig("", [], 2000, 64, None, 500)
    assert [k for k in range(2001) if config.is_checkpoint(k)] == [0, 500, 1000, 1500]
    assert [config.next_checkpoint(k) for k in (0, 1, 500, 1501, 2000)] == [0, 500, 500, None, None]
    off = wire.RunConfig("", [], 2000, 64, None, 0)
    assert not any(off.is_checkpoint(k) for k in range(2000)) and off.next_checkpoint(0) is None


def test_bytes_fields_are_strict() -> None:
    with pytest.raises(TypeError):
        wire.SNAPSHOT.encode_body(wire.Snapshot("text"))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="256"):
        wire.SNAPSHOT.from_json({"state": [0, 256]})
    with pytest.raises(WireError, match="cannot fit"):
        wire.SNAPSHOT.decode_body(b"\x05\x00\x01")


def test_typed_values_of_the_fault_events_and_the_plant_record() -> None:
    m = next(m for m in golden() if m["name"] == "grant with faults")
    _, g = wire.decode(bytes.fromhex(m["hex"]), wire.MASTER_MESSAGE)
    assert isinstance(g, wire.Grant)
    assert [e.event for e in g.events] == [
        wire.FaultEvent(wire.LinkDelay(wire.Link.CONTROL, 20)),
        wire.FaultEvent(wire.LinkLoss(wire.Link.STATE, 0.05, 7)),
        wire.FaultEvent(wire.SensorStuck(wire.Measurement.THETA)),
        wire.FaultEvent(wire.SensorBias(wire.Measurement.ETA1, -0.25)),
        wire.FaultEvent(wire.SensorNoise(wire.Measurement.DQ2, 0.5, 300)),
        wire.FaultEvent(wire.Saturation(40.0)),
        wire.FaultEvent(wire.DriveLoss(wire.Side.LEFT)),
        wire.FaultEvent(wire.JointLimit(2, 150.0)),
        wire.ClearFault(wire.FaultSlot("LinkLoss", wire.Link.STATE)),
        wire.ClearFault(wire.FaultSlot("Saturation")),
        wire.ClearFault(wire.FaultSlot("JointLimit", 1)),
    ]
    assert [e.step for e in g.events] == [50_000 + 100 * i for i in range(11)]
    # The event log's JSON form, as the time-master writes it.
    log = wire.scheduled_events_to_json(g.events)
    assert log[1]["event"] == {"Fault": {"LinkLoss": {"link": "state", "probability": 0.05,
                                                      "seed": 7}}}
    assert log[9]["event"] == {"ClearFault": "Saturation"}
    assert log[10]["event"] == {"ClearFault": {"JointLimit": 1}}
    assert wire.scheduled_events_from_json(log) == g.events
    with pytest.raises(ValueError, match="unknown variant"):
        wire.event_from_json({"ClearFault": {"Meteor": 1}})
    m = next(m for m in golden() if m["name"] == "plant record")
    _, batch = wire.decode(bytes.fromhex(m["hex"]), wire.PLANT_RECORD)
    records = batch.items
    assert records[0].applied == (12.5, 0.0, -40.0, 150.0) and records[0].faults == 0
    flags = wire.FAULT_FLAGS
    assert records[1].faults == flags["control_lost"] | flags["drive_loss_left"]


def test_force_fast_path_equals_the_codec() -> None:
    m = next(m for m in golden() if m["name"] == "force sample")
    prefix = wire.HeaderPrefix("golden-run", "plant")
    assert prefix.message(12, wire.encode_force_body([0.5, -1.0, 25.0])).hex() == m["hex"]


def test_ready_reply_and_unit_request() -> None:
    m = next(m for m in golden() if m["name"] == "ready accepted")
    _, ready = wire.decode(bytes.fromhex(m["hex"]), wire.READY_REPLY)
    assert isinstance(ready, wire.ReadyAccepted) and ready.ok
    assert ready.senders == [wire.SenderKey("plant", 251, bytes(range(32)))]
    assert ready.keys() == {"plant": bytes(range(32))}
    h = wire.Header(wire.PROTOCOL_VERSION, "r", "time-master", 0, 0)
    empty = wire.encode(h, wire.ReadyAccepted([]), wire.READY_REPLY)
    assert empty.endswith(b"\x00\x00") and wire.decode(empty, wire.READY_REPLY)[1].ok
    later = wire.encode(h, wire.ReadyNotYet("no"), wire.READY_REPLY)
    assert later.endswith(b"\x01\x02no")
    assert wire.decode(later, wire.READY_REPLY)[1] == wire.ReadyNotYet("no")
    refused = wire.encode(h, wire.ReadyRefused("no"), wire.READY_REPLY)
    assert refused.endswith(b"\x02\x02no") and not wire.decode(refused, wire.READY_REPLY)[1].ok
    with pytest.raises(TypeError, match="32 bytes"):
        wire.READY_REPLY.encode_body(wire.ReadyAccepted([wire.SenderKey("plant", 1, b"short")]))
    with pytest.raises(WireError, match="unknown variant 3"):
        wire.decode(wire.HEADER.encode_body(h) + b"\x03", wire.READY_REPLY)
    unit = wire.encode(h, None, wire.READY_REQUEST)
    assert unit == wire.HEADER.encode_body(h)


HEADER = wire.HEADER.encode_body(wire.Header(wire.PROTOCOL_VERSION, "r", "s", 0, 0))


@pytest.mark.parametrize(
    "body, codec, match",
    [
        (b"\x03", wire.STATE, "unknown variant 3"),
        (b"\x02\x05", wire.REFERENCE, "cannot fit"),
        (b"\x06", wire.MASTER_MESSAGE, "unknown variant 6"),
        (b"\x05\x01\x00\x00\x00\x01", wire.MASTER_MESSAGE, "cannot fit"),
        (b"\x04\x02", wire.JOIN_REQUEST, "not a bool"),
        (b"\x05\x01", wire.JOIN_REQUEST, "unknown variant 5"),
        (b"\x00\x02\x00\x00\x00", wire.PROGRESS, "option tag 2"),
        (b"\xfb\x05\x00\x00\x00\x00\x00\x00", wire.PROGRESS, "non-canonical"),
        (b"\xfe" + b"\x00" * 16, wire.PROGRESS, "not valid"),
        (b"\x03\xfd" + struct.pack("<Q", 1 << 40), wire.MASTER_MESSAGE, "cannot fit"),
        (b"\x03\x02\xff\xfe", wire.MASTER_MESSAGE, "UTF-8"),
        (b"\x01\x02\xff\xfe", wire.JOIN_REPLY, "UTF-8"),
        (b"\xfd" + b"\x00" * 8, wire.MASTER_MESSAGE, "not valid for a 32-bit"),
        (b"\xfc\x00\x00\x00\x01", wire.MASTER_MESSAGE, "unknown variant 16777216"),
    ],
)
def test_malformed_bodies_are_refused_with_a_clear_error(body: bytes, codec: wire.Codec[Any],
                                                         match: str) -> None:
    with pytest.raises(WireError, match=match):
        wire.decode(HEADER + body, codec)


def test_header_checks() -> None:
    for other in (wire.PROTOCOL_VERSION - 1, wire.PROTOCOL_VERSION + 1):
        msg = wire.encode(wire.Header(other, "r", "s", 0, 0), wire.HELLO, wire.STATE)
        with pytest.raises(WireError, match=f"protocol version {other}"):
            wire.decode(msg, wire.STATE)
    msg = wire.encode(wire.Header(wire.PROTOCOL_VERSION, "other", "s", 0, 0), wire.HELLO, wire.STATE)
    with pytest.raises(WireError, match="run `other`"):
        wire.decode(msg, wire.STATE, run="r")
    with pytest.raises(WireError, match="exceeds"):
        wire.decode(b"\x01" * (wire.MAX_MESSAGE_BYTES + 1), wire.STATE)
    with pytest.raises(WireError):
        wire.decode(b"", wire.STATE)
    assert issubclass(WireError, ValueError)


def test_varints_at_their_boundaries_round_trip() -> None:
    for v in [0, 250, 251, 65535, 65536, 2**32 - 1, 2**32, 2**64 - 1]:
        p = wire.Progress(v, v, False, v, None, None)
        enc = wire.PROGRESS.encode_body(p)
        assert wire.PROGRESS.decode_body(enc) == p
    assert wire.PROGRESS.encode_body(
        wire.Progress(251, None, False, 0, None, None))[:3] == b"\xfb\xfb\x00"
    with pytest.raises(OverflowError, match="Progress.next_step"):
        wire.Progress(2**64, None, False, 0, None, None)
    for v in [0, 1, -1, 2**63 - 1, -(2**63)]:
        assert wire.I64.decode_body(wire.I64.encode_body(v)) == v
    assert wire.I64.encode_body(-1) == b"\x01" and wire.I64.encode_body(1) == b"\x02"


def test_events_json_round_trip() -> None:
    log = [
        {"step": 0, "event": {"Noise": {"channel": "eta1", "spec": {"sigma": 0.1, "seed": 61}}}},
        {"step": 40000, "event": {"Terrain": {"a1": 0.6, "a2": 0.4}}},
        {"step": 5, "event": {"Disturbance": [0.0, -1.0, 2.5]}},
    ]
    events = wire.scheduled_events_from_json(log)
    assert events[1].event == wire.Terrain(wire.Friction(0.6, 0.4))
    assert wire.scheduled_events_to_json(events) == log


def test_step_of_rounds_half_away_from_zero() -> None:
    assert step_of(40.0, 0.001) == 40000
    assert step_of(0.0005, 0.001) == 1  # 0.5 steps: away from zero
    assert step_of(0.0015, 0.001) == 2  # 0.0015 / 0.001 == 1.5 in doubles
    x = 0.49999999999999994  # the largest double below 0.5: floor(x + 0.5) would give 1
    assert step_of(x, 1.0) == 0
    assert step_of(2.5, 1.0) == 3 and step_of(3.5, 1.0) == 4
    assert time_of(40000, 0.001) == 40.0
    for bad in [math.nan, math.inf, -1.0]:
        with pytest.raises(ValueError):
            step_of(bad, 0.001)


def test_batches_of_consecutive_steps() -> None:
    m = next(m for m in golden() if m["name"] == "force sample")
    h, f = wire.decode(bytes.fromhex(m["hex"]), wire.FORCE)
    batch = wire.Batch([f, (1.0, 2.0, 3.0)])
    data = wire.encode(h, batch, wire.FORCE)
    assert data[len(wire.HEADER.encode_body(h)):][:2] == b"\x02\x02"  # variant 2, 2 items
    h2, b2 = wire.decode(data, wire.FORCE)
    assert b2 == batch and wire.samples_of(h2, b2) == [(12, f), (13, (1.0, 2.0, 3.0))]
    assert wire.FORCE.to_json(b2) == {"Batch": [[0.5, -1.0, 25.0], [1.0, 2.0, 3.0]]}
    assert wire.FORCE.from_json({"Batch": [[0.5, -1.0, 25.0], [1.0, 2.0, 3.0]]}) == batch
    assert wire.samples_of(h2, wire.HELLO) == []


def test_the_state_fast_path_agrees_with_the_codec_at_every_step_width() -> None:
    sample = wire.StateSample(wire.State(tuple(float(i) for i in range(7)), (0.5,) * 5),
                              wire.State(tuple(float(-i) for i in range(7)), (0.25,) * 5),
                              wire.Environment(wire.Friction(0.9, 0.1), (1.0, 2.0, 3.0)))
    for step, epoch in [(0, 0), (250, 1), (251, 250), (65535, 251), (65536, 3), (2**32, 0),
                        (2**64 - 1, 2**64 - 1), (7, 70000)]:
        msg = wire.encode(wire.Header(wire.PROTOCOL_VERSION, "r", "plant", step, epoch), sample, wire.STATE)
        k, e, values = wire.decode_state_fast(msg, "r", "plant")
        assert (k, e) == (step, epoch) and wire.state_sample_from_values(values) == sample
        assert msg == wire.HeaderPrefix("r", "plant", epoch).message(
            step, wire.STATE.encode_body(sample))
        hello = wire.encode(wire.Header(wire.PROTOCOL_VERSION, "r", "plant", step, epoch), wire.HELLO, wire.STATE)
        assert wire.decode_state_fast(hello, "r", "plant") == (step, epoch, None)
        for n in range(len(msg)):
            with pytest.raises(WireError):
                wire.decode_state_fast(msg[:n], "r", "plant")
        for n in range(len(hello)):
            with pytest.raises(WireError):
                wire.decode_state_fast(hello[:n], "r", "plant")
    prefix = wire.HeaderPrefix("r", "plant").header(0)[:-1]
    with pytest.raises(WireError, match="non-canonical"):
        wire.decode_state_fast(prefix + b"\xfb\x05\x00\x00\x00", "r", "plant")
    with pytest.raises(WireError, match="expected `plant`"):
        wire.decode_state_fast(wire.encode(wire.Header(wire.PROTOCOL_VERSION, "r", "mallory", 3, 0), sample,
                                           wire.STATE), "r", "plant")
    with pytest.raises(WireError, match="run `r`"):
        wire.decode_state_fast(wire.encode(wire.Header(wire.PROTOCOL_VERSION, "r", "plant", 3, 0), sample, wire.STATE),
                               "other", "plant")


def test_keys_of_protocol_2() -> None:
    keys = Keys("r1")
    assert keys.alive("plant", 0xAB) == "skidsim/r1/alive/plant/00000000000000ab"
    assert Keys.parse_alive(keys.alive("plant", 2**64 - 1)) == ("plant", 2**64 - 1)
    assert keys.master_alive == "skidsim/r1/alive/time-master/*"
    assert keys.alive_all == "skidsim/r1/alive/*/*"
    assert keys.checkpoint("fed") == "skidsim/r1/ctl/checkpoint/fed"
    for bad in ["skidsim/r1/alive/plant/zz", "plant", "skidsim/r1/alive/plant/"]:
        with pytest.raises(ValueError):
            Keys.parse_alive(bad)
    with pytest.raises(ValueError):
        keys.alive("plant", -1)
