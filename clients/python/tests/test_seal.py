"""The seal of messages (protocol/src/seal.rs) through the native module: the golden frame of
protocol/tests/golden/constants.json, refusals of altered or foreign frames, the sealed fast
paths of the federates, and a federate in a run of the real services that takes only samples
sealed by their sender."""

from __future__ import annotations

import json
import secrets
import threading
import time
from typing import Any, Callable, Dict

import pytest

from skidsim import Federate, LocalRun, Topic, wire
from skidsim.errors import RunAborted, WireError
from skidsim.keys import Keys
from skidsim.net import open_session

from conftest import GOLDEN, GOLDEN_CONSTANTS


def golden_sealed() -> Dict[str, Any]:
    with open(GOLDEN_CONSTANTS) as f:
        return dict(json.load(f)["sealed"])


KEY = wire.SealKey(bytes(range(32)))
OTHER = wire.SealKey(b"\xa5" * 32)


def test_the_native_seal_gives_the_golden_frame() -> None:
    g = golden_sealed()
    key = wire.SealKey(bytes.fromhex(g["key"]))
    message, frame = bytes.fromhex(g["message"]), bytes.fromhex(g["frame"])
    assert len(frame) == len(message) + wire.TAG_BYTES
    assert key.seal(message) == frame
    assert key.open(frame) == message
    assert wire.unsealed(frame) == message


def test_an_altered_or_foreign_frame_does_not_open() -> None:
    frame = KEY.seal(b"step 42")
    with pytest.raises(WireError, match="not sealed by its sender's key"):
        OTHER.open(frame)
    for i in range(len(frame)):
        flipped = bytearray(frame)
        flipped[i] ^= 1
        with pytest.raises(WireError, match="not sealed by its sender's key"):
            KEY.open(bytes(flipped))
    with pytest.raises(WireError, match="shorter than a message's tag"):
        KEY.open(frame[: wire.TAG_BYTES - 1])
    with pytest.raises(WireError, match="shorter than a message's tag"):
        wire.unsealed(b"")
    for bad in (b"", b"\x00" * 31, b"\x00" * 33):
        with pytest.raises(ValueError, match="a key has 32 bytes"):
            wire.SealKey(bad)
    assert repr(KEY) == "SealKey(..)"  # a key is a secret: never in a log


def test_a_sealed_header_prefix_equals_encode_then_seal() -> None:
    sample = wire.state_sample_from_values([float(i) for i in range(29)])
    body = wire.STATE.encode_body(sample)
    for step, epoch in [(0, 0), (251, 3), (2**64 - 1, 2**32)]:
        prefix = wire.HeaderPrefix("r", "plant", epoch, KEY)
        message = wire.encode(wire.Header(wire.PROTOCOL_VERSION, "r", "plant", step, epoch),
                              sample, wire.STATE)
        assert prefix.message(step, body) == KEY.seal(message)
        assert prefix.in_epoch(epoch + 1).message(step, body) == KEY.seal(
            wire.HeaderPrefix("r", "plant", epoch + 1).message(step, body))
        assert prefix.header(step) == wire.HeaderPrefix("r", "plant", epoch).header(step)
    assert wire.HeaderPrefix("r", "plant", 0, KEY).sealed
    assert not wire.HeaderPrefix("r", "plant").sealed


def test_the_sealed_state_fast_path_opens_then_decodes() -> None:
    values = tuple(float(i) for i in range(29))
    body = wire.STATE.encode_body(wire.state_sample_from_values(values))
    frame = wire.HeaderPrefix("r", "plant", 2, KEY).message(9, body)
    assert wire.decode_state_fast(frame, "r", "plant", KEY) == (9, 2, values)
    assert wire.decode_state_fast(wire.unsealed(frame), "r", "plant") == (9, 2, values)
    with pytest.raises(WireError, match="not sealed by its sender's key"):
        wire.decode_state_fast(frame, "r", "plant", OTHER)
    with pytest.raises(WireError, match="trailing"):
        wire.decode_state_fast(frame, "r", "plant")
    hello = wire.HeaderPrefix("r", "plant", 0, KEY).message(0, wire.STATE.encode_body(wire.HELLO))
    assert wire.decode_state_fast(hello, "r", "plant", KEY) == (0, 0, None)


def test_a_federate_takes_only_samples_and_grants_sealed_by_their_sender(
        launch: Callable[..., LocalRun], scenarios: dict) -> None:
    lr = launch(scenarios["no_change"], federates=["src", "pyrec"])
    src = Federate("src", lr.run_id, lr.endpoint, blocking=False, outputs=[Topic.REFERENCE])
    rec = Federate("pyrec", lr.run_id, lr.endpoint, inputs={Topic.REFERENCE: "src"})
    forger = open_session(lr.endpoint)
    try:
        starting = threading.Thread(target=src.start)
        starting.start()
        rec.start()  # blocking: the run stays at step 0
        starting.join(timeout=30)
        with open(GOLDEN) as f:
            m = next(m for m in json.load(f) if m["name"] == "reference sample")
        ref = wire.decode(bytes.fromhex(m["hex"]), wire.REFERENCE)[1]
        body = wire.REFERENCE.encode_body(ref)
        key = wire.SealKey(secrets.token_bytes(wire.KEY_BYTES))
        keys = Keys(lr.run_id)
        grant = wire.encode(wire.Header(wire.PROTOCOL_VERSION, lr.run_id, wire.MASTER_NAME, 0, 0),
                            wire.Grant(5000, 0, []), wire.MASTER_MESSAGE)
        deadline = time.monotonic() + 20
        while rec.rejected.get("unauthenticated", 0) < 2 or "unknown sender" not in rec.rejected:
            assert time.monotonic() < deadline, rec.rejected
            for source in ("src", "mallory"):
                forger.put(keys.data(Topic.REFERENCE),
                           wire.HeaderPrefix(lr.run_id, source, 0, key).message(1, body))
            forger.put(keys.grant, key.seal(grant))
            time.sleep(0.05)
        assert rec.horizon == 0, "a forged grant was taken"
        # The genuine sample of step 1 takes its place (no forged one did), again: a duplicate;
        # then another one: only its producer can have sealed it.
        src.publish(Topic.REFERENCE, 1, ref)
        src.publish(Topic.REFERENCE, 1, ref)
        src.publish(Topic.REFERENCE, 1, ref.replace(x_d=ref.x_d + 1.0))
        with pytest.raises(RunAborted, match="two different samples of step 1 on reference in "
                                             "epoch 0, both sealed with the key of `src`"):
            rec.receive(Topic.REFERENCE, 2, timeout=20)
        assert rec.rejected["duplicate"] == 1
    finally:
        forger.close()
        rec.close()
        src.close()
