"""The sample files of a run read by the ecosystem's own readers: samples.parquet by pyarrow,
pandas (``skidsim.load``) and polars, equal to samples.csv to the last bit and to the run's
digest; run.mcap by the ``mcap`` package (docs/formats.md)."""

from __future__ import annotations

import csv as csv_module
import json
import subprocess
from pathlib import Path
from typing import Dict

import numpy as np
import pytest

import skidsim
from skidsim.samples import COLUMNS, RunDigest


def _run(bin_dir: Path, scenario: Path, out: Path, *extra: str) -> Dict[str, object]:
    subprocess.run([str(bin_dir / "skidsim"), "run", str(scenario), "--in-process", "--out",
                    str(out), "--quiet", *extra], check=True, timeout=120,
                   stdout=subprocess.DEVNULL)
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def recorded(bin_dir: Path, scenarios: Dict[str, Path],
             tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The faulted 5 s run (a state link loss, a drive loss), in every format."""
    out = tmp_path_factory.mktemp("formats") / "run"
    _run(bin_dir, scenarios["faults"], out, "--formats", "csv,parquet,mcap")
    return out


def _bits(column: "np.ndarray") -> "np.ndarray":
    return np.ascontiguousarray(column, dtype=np.float64).view(np.uint64)


def _csv_columns(path: Path) -> Dict[str, "np.ndarray"]:
    """samples.csv parsed by Python's own float() (correctly rounded), a column each."""
    with open(path, newline="") as f:
        rows = list(csv_module.reader(f))
    header, data = rows[0], rows[1:]
    return {name: np.array([float(r[i]) for r in data]) for i, name in enumerate(header)}


def test_parquet_is_the_csv_to_the_last_bit(recorded: Path) -> None:
    import pyarrow.parquet as pq

    table = pq.read_table(recorded / "samples.parquet")
    assert table.column_names == [*COLUMNS, "step"]
    assert str(table.schema.field("t").type) == "double"
    assert str(table.schema.field("faults").type) == "uint32"
    assert str(table.schema.field("step").type) == "int64"
    csv = _csv_columns(recorded / "samples.csv")
    assert table.num_rows == len(csv["t"]) == 5000
    for name in COLUMNS:
        assert np.array_equal(_bits(table.column(name).to_numpy()), _bits(csv[name])), name
    assert np.array_equal(table.column("step").to_numpy(), csv["step"])
    # the run had faults, so the flags column is not all zeros
    assert table.column("faults").to_numpy().any()


def test_load_gives_the_samples_and_the_summary(recorded: Path) -> None:
    df = skidsim.load(recorded)
    summary = json.loads((recorded / "summary.json").read_text())
    assert df.attrs["digest"] == summary["digest"]
    assert df.attrs["steps"] == len(df) == 5000
    assert df.attrs["segments"] == summary["segments"]
    # the digest of the frame's rows is the run's: the values are those the run computed
    digest = RunDigest()
    values = df[list(COLUMNS)].astype("float64").to_numpy()
    for step, row in zip(df["step"].to_numpy(), values):
        digest.add(int(step), tuple(row))
    assert digest.hexdigest() == summary["digest"]


def test_load_reads_the_csv_of_a_run_without_parquet(bin_dir: Path, scenarios: Dict[str, Path],
                                                     tmp_path: Path, recorded: Path) -> None:
    summary = _run(bin_dir, scenarios["faults"], tmp_path / "csv", "--formats", "csv")
    assert not (tmp_path / "csv" / "samples.parquet").exists()
    assert summary["files"] == ["samples.csv"]
    from_csv, from_parquet = skidsim.load(tmp_path / "csv"), skidsim.load(recorded)
    assert list(from_csv.dtypes) == list(from_parquet.dtypes)
    for name in from_parquet.columns:
        a, b = from_csv[name].to_numpy(), from_parquet[name].to_numpy()
        assert np.array_equal(a.view(np.uint64) if a.dtype == np.float64 else a,
                              b.view(np.uint64) if b.dtype == np.float64 else b), name


def test_polars_reads_the_same_frame(recorded: Path) -> None:
    import polars as pl
    df = skidsim.load(recorded, library="polars")
    assert isinstance(df, pl.DataFrame)
    pandas = skidsim.load(recorded)
    assert df.columns == list(pandas.columns)
    for name in COLUMNS:
        assert np.array_equal(_bits(df[name].to_numpy()), _bits(pandas[name].to_numpy())), name


#: The channels of run.mcap and their schemas (skidsim/src/foxglove_view.rs).
MCAP_CHANNELS = {
    "/tf": "foxglove.FrameTransforms",
    "/platform/pose": "foxglove.PoseInFrame",
    "/platform/pose_desired": "foxglove.PoseInFrame",
    "/platform/path": "foxglove.PosesInFrame",
    "/platform/path_desired": "foxglove.PosesInFrame",
    "/arm/joints": "armjoints.ArmJoints",
    "/errors": "trackingerrors.TrackingErrors",
    "/inputs": "inputs.Inputs",
    "/terrain": "terrain.Terrain",
    "/faults": "faults.Faults",
    "/events": "foxglove.Log",
}


def _mcap_messages(path: Path) -> Dict[str, list]:
    """Every decoded message of run.mcap by topic, as (log time, message) in file order."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    by_topic: Dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append((message.log_time, decoded))
    return by_topic


def test_mcap_has_foxglove_channels_at_simulated_times(recorded: Path) -> None:
    from mcap.reader import make_reader

    with open(recorded / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    channels = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    assert {t: s.name for t, s in channels.items()} == MCAP_CHANNELS
    assert all(s.encoding == "protobuf" for s in channels.values())
    counts = {summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()}
    csv = _csv_columns(recorded / "samples.csv")
    steps = len(csv["t"])
    for topic in ("/tf", "/platform/pose", "/platform/pose_desired", "/arm/joints", "/errors",
                  "/inputs", "/terrain", "/faults"):
        assert counts[topic] == steps, topic

    messages = _mcap_messages(recorded / "run.mcap")
    poses = messages["/platform/pose"]
    # log times are the simulated times, in step order
    times = [t for t, _ in poses]
    assert times == sorted(times) and times[0] == 0
    assert times[-1] == round(csv["t"][-1] * 1e9)
    for (_, pose), i in ((poses[0], 0), (poses[-1], steps - 1)):
        p = pose.pose.position
        assert (p.x, p.y) == (csv["x"][i], csv["y"][i])
    # the arm and the errors of the last step, exactly
    _, errors = messages["/errors"][-1]
    assert errors.e_x == csv["e_x"][-1] and errors.e_q2 == csv["e_q2"][-1]
    # the faults of the scenario as log entries at their times: the state link loss over
    # [1, 2) s and the left drive loss from 3 s
    events = [(t / 1e9, log.message) for t, log in messages["/events"]]
    assert (1.0, "fault injected: link-loss (state)") in events
    assert (2.0, "fault cleared, restored: link-loss (state)") in events
    assert (3.0, "fault injected: drive-loss (left)") in events
    # the whole path in the last path message
    _, path = messages["/platform/path"][-1]
    assert path.poses[-1].position.x == csv["x"][(steps - 1) // 100 * 100]


def test_live_view_serves_poses_in_step_order(bin_dir: Path, scenarios: Dict[str, Path],
                                             tmp_path: Path) -> None:
    """A client speaking Foxglove's WebSocket protocol (``foxglove.sdk.v1``) subscribes to
    the platform's pose while a distributed run paced at real time goes on, and gets the poses
    of consecutive steps in order, each that of samples.csv at its step."""
    import asyncio
    import base64
    import queue
    import re
    import struct
    import threading

    import websockets
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    out = tmp_path / "live"
    proc = subprocess.Popen(
        [str(bin_dir / "skidsim"), "run", str(scenarios["paper"]), "--out", str(out), "--quiet",
         "--no-pin", "--real-time", "2", "--live", "127.0.0.1:0", "--formats", "csv"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: "queue.Queue[str]" = queue.Queue()
    threading.Thread(target=lambda: [lines.put(l) for l in proc.stdout], daemon=True).start()
    try:
        address = None
        while address is None:
            line = lines.get(timeout=60)  # the run prints where it serves before it starts
            found = re.search(r"live view on (ws://\S+)", line)
            address = found and found.group(1)

        async def subscribe() -> list:
            got = []
            async with websockets.connect(address, subprotocols=["foxglove.sdk.v1"],
                                          open_timeout=30, max_size=None) as ws:
                pose_class, channel = None, None
                while pose_class is None:
                    message = json.loads(await asyncio.wait_for(ws.recv(), 30))
                    for c in message.get("channels", []) if message.get("op") == "advertise" else []:
                        if c["topic"] == "/platform/pose":
                            assert (c["encoding"], c["schemaName"]) == ("protobuf", "foxglove.PoseInFrame")
                            files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(c["schema"]))
                            pool = descriptor_pool.DescriptorPool()
                            for f in files.file:
                                pool.Add(f)
                            pose_class = message_factory.GetMessageClass(
                                pool.FindMessageTypeByName("foxglove.PoseInFrame"))
                            channel = c["id"]
                await ws.send(json.dumps({"op": "subscribe",
                                          "subscriptions": [{"id": 1, "channelId": channel}]}))
                try:
                    while True:
                        data = await asyncio.wait_for(ws.recv(), 30)
                        if isinstance(data, bytes) and data[0] == 1:
                            sub, log_time = struct.unpack_from("<IQ", data, 1)
                            assert sub == 1
                            got.append((log_time, pose_class.FromString(data[13:])))
                except websockets.ConnectionClosed:
                    return got  # the run ended and its view closed

        received = asyncio.run(asyncio.wait_for(subscribe(), 120))
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    csv = _csv_columns(out / "samples.csv")
    # a step is 1 ms: the log times are those of consecutive steps
    steps = [round(t / 1e6) for t, _ in received]
    assert len(steps) > 1000, f"only {len(steps)} poses received"
    assert steps == list(range(steps[0], steps[0] + len(steps)))
    for k, (_, pose) in zip(steps, received):
        assert (pose.pose.position.x, pose.pose.position.y) == (csv["x"][k], csv["y"][k])
