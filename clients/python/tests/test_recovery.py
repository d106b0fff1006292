"""Checkpoints and recovery with Python federates (protocol version 2): in a run with a
checkpoint every 0.5 s the federates send their snapshots (the run would stop at the first
checkpoint without them) and the run's digest is the in-process one; when the plant is killed
and started again, the run goes back to its last checkpoint and still ends with the digest of
the unfaulted run, with a Python loop that runs again from the checkpoint without injecting
twice."""

from __future__ import annotations

import struct
import subprocess
import threading
from pathlib import Path
from typing import Any, Callable, Dict, List

import pytest

from skidsim import Federate, ForceFederate, LocalRun, Run
from skidsim.launch import find_binary, run_in_process, scenario_with
from skidsim.samples import RunDigest, sample_values
from skidsim.timing import time_of
from skidsim.wire import Terrain, Topic

from conftest import SCENARIOS

#: 2000 steps, checkpoints at 0, 500, 1000 and 1500.
DURATION = 2.0
EVERY = 0.5
CHECKPOINTS = [0, 500, 1000, 1500]
#: The time-master's heartbeat timeout: longer than its 1.5 s default, so that a service starved
#: of CPU on a loaded test machine is not taken for hung (a kill is noticed at once anyway, by
#: its liveliness token).
HEARTBEAT_MS = 5000


def _help(binary: str, *args: str) -> str:
    try:
        return subprocess.run([str(find_binary(binary)), *args, "--help"], capture_output=True,
                              text=True, timeout=30).stdout
    except (FileNotFoundError, subprocess.TimeoutExpired):
        return ""


#: The Rust side's recovery: `skidsim run --kill` (faults and restarts) and the time-master's
#: wait for a replacement.
RECOVERY = "--kill" in _help("skidsim", "run") and "--recovery-timeout-ms" in _help("time-master")


@pytest.fixture(scope="module")
def checkpointed(tmp_path_factory: pytest.TempPathFactory) -> Dict[str, Path]:
    d = tmp_path_factory.mktemp("checkpointed")
    paper = SCENARIOS / "paper.toml"
    common: Dict[str, Any] = dict(duration=DURATION, checkpoint_every=EVERY,
                                  drop_terrain_changes=True)
    return {
        "plain": scenario_with(paper, d / "plain.toml", **common),
        "change": scenario_with(paper, d / "change.toml", **common,
                                append="[[terrain]]\nfrom = 1.2\na = [0.6, 0.4]"),
        "force": scenario_with(paper, d / "force.toml", **common,
                               append="[[disturbance]]\nfrom = 0.0\nforce = [20.0, -10.0, 50.0]"),
    }


def digest_in_process(scenario: Path, out: Path, bin_dir: Path) -> str:
    return str(run_in_process(scenario, out, bin_dir=bin_dir)["digest"])


class PyRecorder(Federate):
    """A Python recorder with state: the running digest of every sample. Its snapshot is the
    step it is at; the digest at that step is kept in memory (restored by the same process)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, blocking=False,
                         inputs=[Topic.STATE_RECORD, Topic.REFERENCE, Topic.CONTROL_RECORD],
                         **kwargs)
        self.digest = RunDigest()
        self.snapshots: List[int] = []
        self.restored: List[int] = []
        self._kept: Dict[int, RunDigest] = {}

    def snapshot(self) -> bytes:
        k = self.digest.samples
        self.snapshots.append(k)
        self._kept[k] = self.digest.copy()
        return struct.pack("<Q", k)

    def restore(self, state: bytes) -> None:
        (k,) = struct.unpack("<Q", state)
        self.digest = self._kept[k].copy()

    def on_restore(self, step: int) -> None:
        self.restored.append(step)

    def record(self, timeout: float = 60.0) -> List[Any]:
        """Joins, records every step, leaves; returns the final reports."""
        try:
            self.start()
            for k, s in self.steps_iter(timeout=timeout):
                assert k == self.digest.samples, "the steps in order, each once but after a restore"
                self.digest.add(k, sample_values(time_of(k, self.dt or 0.001),
                                                 s[Topic.STATE_RECORD], s[Topic.REFERENCE],
                                                 s[Topic.CONTROL_RECORD]))
            return self.finish(timeout=90)
        finally:
            self.close()


def in_thread(target: Callable[[], Any]) -> Callable[[], Any]:
    """Runs ``target`` in a thread; the returned function joins it (with a timeout) and returns
    its result or raises its exception."""
    outcome: Dict[str, Any] = {}

    def body() -> None:
        try:
            outcome["result"] = target()
        except BaseException as e:  # noqa: BLE001 - re-raised by join
            outcome["error"] = e

    thread = threading.Thread(target=body)
    thread.start()

    def join() -> Any:
        thread.join(timeout=180)
        assert not thread.is_alive(), "the thread did not end within 180 s"
        if "error" in outcome:
            raise outcome["error"]
        return outcome["result"]

    return join


def test_federates_send_their_snapshots_and_the_run_equals_the_in_process_one(
        launch: Callable[..., LocalRun], checkpointed: Dict[str, Path], bin_dir: Path,
        tmp_path: Path) -> None:
    lr = launch(checkpointed["plain"], federates=["fed", "pyrec"], recovery_timeout_ms=0, heartbeat_timeout_ms=HEARTBEAT_MS)
    rec = PyRecorder("pyrec", lr.run_id, lr.endpoint)
    recorded = in_thread(rec.record)
    try:
        with Federate("fed", lr.run_id, lr.endpoint) as fed:
            assert fed.config.checkpoint_every == 500
            assert fed.inject_terrain(0.6, 0.4, at_step=1200) == 1200
            # Stop at the checkpoint of 1000: the run is held there until every snapshot is in.
            assert fed.advance_to(1000, timeout=60) == 1000
            fed.advance_to(fed.steps, timeout=60)
    finally:
        reports = recorded()
    lr.wait_success(timeout=60)
    expected = digest_in_process(checkpointed["change"], tmp_path / "ip", bin_dir)
    assert lr.summary()["digest"] == expected
    assert rec.digest.samples == 2000 and rec.digest.hexdigest() == expected
    assert rec.snapshots == CHECKPOINTS, "one snapshot per checkpoint, taken at its step"
    assert rec.restored == [] and rec.restores == 0 and rec.epoch == 0
    assert {r.name: r.progress.digest for r in reports}["recorder"] == expected


def test_a_force_federate_sends_its_snapshots(launch: Callable[..., LocalRun],
                                              checkpointed: Dict[str, Path], bin_dir: Path,
                                              tmp_path: Path) -> None:
    lr = launch(checkpointed["plain"], federates=["pyforce"], force_federate="pyforce",
                recovery_timeout_ms=0, heartbeat_timeout_ms=HEARTBEAT_MS)
    fed = ForceFederate("pyforce", lr.run_id, lr.endpoint, lambda k, s: (20.0, -10.0, 50.0),
                        state="values")
    fed.run(timeout=120)
    assert fed.forces_published == 2000 and fed.restores == 0
    lr.wait_success(timeout=60)
    assert lr.summary()["digest"] == digest_in_process(checkpointed["force"], tmp_path / "ip",
                                                       bin_dir)


@pytest.mark.skipif(not RECOVERY, reason="the Rust side has no recovery yet: `skidsim run` has "
                    "no --kill, or the time-master no --recovery-timeout-ms")
def test_the_plant_killed_and_restarted_gives_the_unfaulted_digest(
        launch: Callable[..., LocalRun], checkpointed: Dict[str, Path], bin_dir: Path,
        tmp_path: Path) -> None:
    # A window of 64: the blocking loop asks for 32 steps ahead, so step 1200 is not granted yet
    # when it injects there from step 1100.
    lr = launch(checkpointed["plain"], federates=["fed", "pyrec"], restarts=1, window=64,
                recovery_timeout_ms=20000)
    rec = PyRecorder("pyrec", lr.run_id, lr.endpoint)
    fed = Federate("fed", lr.run_id, lr.endpoint)
    visits: Dict[int, int] = {}
    sent: List[int] = []
    with Run(lr.run_id, lr.endpoint) as run:
        recorded = in_thread(rec.record)
        try:
            fed.start()
            # A loop that injects from a step of its own and kills the plant once, after the
            # checkpoint of 1000 is complete (the loop is past it): the run goes back to 1000,
            # the loop runs again from there, and its injection is not made twice.
            for k, _ in fed.steps_iter(timeout=60):
                visits[k] = visits.get(k, 0) + 1
                if k == 1100:
                    sent.append(fed.inject_terrain(0.6, 0.4, at_step=1200))
                if k == 1300 and not lr.restarted:
                    lr.kill("plant-service")
            reports = fed.finish(timeout=90)
        finally:
            fed.close()
            rec_reports = recorded()
        result = run.wait_finished(timeout=60)
    lr.wait_success(timeout=60)
    assert lr.restarted == {"plant-service": 1}
    expected = digest_in_process(checkpointed["change"], tmp_path / "ip", bin_dir)
    assert result.completed and lr.summary()["digest"] == expected
    # The federates went back to the checkpoint of 1000 once, in epoch 1.
    assert (fed.restores, fed.restored_step, fed.epoch) == (1, 1000, 1)
    assert (rec.restores, rec.restored, rec.epoch) == (1, [1000], 1)
    assert visits[999] == 1 and visits[1000] == 2 and visits[1100] == 2 and visits[1999] == 1
    assert sent == [1200, 1200]
    log = lr.event_log()
    assert [e.step for e in log] == [1200] and isinstance(log[0].event, Terrain)
    # The Python recorder's loop went back too: one sample per step, the digest of the run.
    assert rec.digest.samples == 2000 and rec.digest.hexdigest() == expected
    assert rec.snapshots[:3] == CHECKPOINTS[:3] and rec.snapshots[-1] == 1500
    assert run.epoch == 1
    for r in (reports, rec_reports):
        assert {x.name: x.progress.digest for x in r}["recorder"] == expected
