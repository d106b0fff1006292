"""Bit-determinism with Python in the loop: exact-step injections give the digest of the
scheduled equivalent (computed in-process by `skidsim run --in-process`), a force federate gives
the same digest over repeated runs (and that of the scenario with the same constant force), a
Python recorder agrees with the Rust one, and a non-blocking injection is reproduced by replaying
the event log."""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import pytest

from skidsim import Federate, ForceFederate, LocalRun, Run
from skidsim.launch import run_in_process
from skidsim.samples import RunDigest, sample_values
from skidsim.timing import time_of
from skidsim.wire import Topic


def in_process_digest(scenario: Path, out: Path, bin_dir: Path,
                      events: Optional[Path] = None) -> str:
    return str(run_in_process(scenario, out, events=events, bin_dir=bin_dir)["digest"])


def test_terrain_change_injected_at_an_exact_step_equals_the_scheduled_one(
        launch: Callable[..., LocalRun], scenarios: dict, bin_dir: Path, tmp_path: Path) -> None:
    lr = launch(scenarios["no_change"], federates=["fed"])
    with Federate("fed", lr.run_id, lr.endpoint) as fed:
        assert fed.horizon == 0
        assert fed.inject_terrain(0.6, 0.4, at_step=2000) == 2000
        fed.advance_to(fed.steps, timeout=60)
    lr.wait_success(timeout=60)
    expected = in_process_digest(scenarios["change_2s"], tmp_path / "ip", bin_dir)
    assert lr.summary()["digest"] == expected
    assert lr.summary()["steps"] == 5000


def test_noise_set_by_a_client_equals_the_disturbed_scenario_and_a_python_recorder_agrees(
        launch: Callable[..., LocalRun], scenarios: dict, bin_dir: Path, tmp_path: Path) -> None:
    lr = launch(scenarios["no_change"], federates=["fed", "pyrec"])
    digest = RunDigest()
    outcome: dict = {}

    def record() -> None:
        # A Python recorder: every sample of every step, in order, as the Rust recorder.
        try:
            with Federate("pyrec", lr.run_id, lr.endpoint, blocking=False,
                          inputs=[Topic.STATE_RECORD, Topic.REFERENCE,
                                  Topic.CONTROL_RECORD]) as rec:
                for k, s in rec.steps_iter(timeout=60):
                    digest.add(k, sample_values(time_of(k, rec.dt or 0.001),
                                                s[Topic.STATE_RECORD], s[Topic.REFERENCE],
                                                s[Topic.CONTROL_RECORD]))
                outcome["reports"] = rec.finish(timeout=60)
        except BaseException as e:  # noqa: BLE001 - re-raised below
            outcome["error"] = e

    thread = threading.Thread(target=record)
    thread.start()
    try:
        with Federate("fed", lr.run_id, lr.endpoint) as fed:
            for channel, seed in [("eta1", 61), ("eta2", 62), ("eta3r", 63)]:
                assert fed.inject_noise(channel, 0.1, seed, at_step=0) == 0
            fed.advance_to(fed.steps)
    finally:
        thread.join(timeout=120)
    if "error" in outcome:
        raise outcome["error"]
    reports = outcome["reports"]
    lr.wait_success(timeout=60)
    expected = in_process_digest(scenarios["disturbed_no_change"], tmp_path / "ip", bin_dir)
    assert lr.summary()["digest"] == expected
    assert digest.samples == 5000 and digest.hexdigest() == expected
    assert {r.name: r.progress.digest for r in reports}["recorder"] == expected


def test_faults_injected_at_exact_steps_equal_the_scenario_that_schedules_them(
        launch: Callable[..., LocalRun], scenarios: dict, bin_dir: Path, tmp_path: Path) -> None:
    lr = launch(scenarios["no_change"], federates=["fed"])
    with Federate("fed", lr.run_id, lr.endpoint) as fed:
        assert fed.inject_fault("link-loss", link="state", probability=0.3, seed=7,
                                at_step=1000, to_step=2000) == 1000
        assert fed.inject_fault("drive-loss", side="left", at_step=3000) == 3000
        fed.advance_to(fed.steps, timeout=60)
    lr.wait_success(timeout=60)
    expected = in_process_digest(scenarios["faults"], tmp_path / "ip", bin_dir)
    assert expected != in_process_digest(scenarios["no_change"], tmp_path / "ip0", bin_dir)
    assert lr.summary()["digest"] == expected
    faults = [(f["kind"], f["target"], f["from_step"], f["to_step"]) for f in lr.summary()["faults"]]
    assert faults == [("link-loss", "state", 1000, 2000), ("drive-loss", "left", 3000, None)]


def test_noise_injected_before_a_scheduled_later_event_equals_the_disturbed_scenario(
        launch: Callable[..., LocalRun], scenarios: dict, bin_dir: Path, tmp_path: Path) -> None:
    lr = launch(scenarios["paper"], federates=["fed"])
    with Federate("fed", lr.run_id, lr.endpoint) as fed:
        assert [e.step for e in fed.events] == [40000]  # the scenario's terrain change
        for channel, seed in [("eta1", 61), ("eta2", 62), ("eta3r", 63)]:
            assert fed.inject_noise(channel, 0.1, seed, at_step=0) == 0
        fed.advance_to(fed.steps)
    lr.wait_success(timeout=60)
    assert lr.summary()["digest"] == in_process_digest(scenarios["disturbed"], tmp_path / "ip",
                                                       bin_dir)


def test_a_force_federate_is_deterministic_over_repeated_runs(
        launch: Callable[..., LocalRun], scenarios: dict) -> None:
    def force(k: int, state: object) -> tuple:
        # A force that depends on the state: a damping of the platform's velocities.
        if state is None:
            return (0.0, 0.0, 0.0)
        eta1, eta2, eta3 = state.truth.zeta[:3]  # type: ignore[attr-defined]
        return (-40.0 * eta1, -40.0 * eta2, 25.0 * math.sin(0.002 * k) - 30.0 * eta3)

    digests = []
    for _ in range(2):
        lr = launch(scenarios["paper"], federates=["pyforce"], force_federate="pyforce")
        fed = ForceFederate("pyforce", lr.run_id, lr.endpoint, force)
        fed.run(timeout=120)
        assert fed.forces_published == 5000
        lr.wait_success(timeout=60)
        digests.append(lr.summary()["digest"])
    assert digests[0] == digests[1]


def test_a_constant_force_federate_equals_the_scheduled_disturbance(
        launch: Callable[..., LocalRun], scenarios: dict, bin_dir: Path, tmp_path: Path) -> None:
    lr = launch(scenarios["paper"], federates=["pyforce"], force_federate="pyforce")
    ForceFederate("pyforce", lr.run_id, lr.endpoint, lambda k, s: (20.0, -10.0, 50.0),
                  state="values").run(timeout=120)
    lr.wait_success(timeout=60)
    assert lr.summary()["digest"] == in_process_digest(scenarios["force_const"], tmp_path / "ip",
                                                       bin_dir)


def test_a_non_blocking_injection_is_reproduced_by_replaying_the_event_log(
        launch: Callable[..., LocalRun], scenarios: dict, bin_dir: Path, tmp_path: Path) -> None:
    # A federate holds the run at step 0 until the client is connected (the services are faster
    # than a client's connection), then lets it run while the client injects without a step:
    # the time-master places the event wherever the grants are when it arrives.
    lr = launch(scenarios["no_change"], federates=["holder"])
    with Run(lr.run_id, lr.endpoint) as run:
        states = run.subscribe("state")
        controls = run.subscribe(Topic.CONTROL)
        holder = Federate("holder", lr.run_id, lr.endpoint)
        try:
            holder.start()
            run.wait_started(timeout=30)
            moving = threading.Thread(target=holder.advance_to, args=(2500,), kwargs={"timeout": 60})
            moving.start()
            step = run.inject_terrain(0.6, 0.4)  # wherever the run is
            moving.join(timeout=60)
            assert 0 <= step <= 2500
            steps, epochs, values = states.collect(200, timeout=30)
            assert values.shape == (200, 29) and np.all(np.diff(steps.astype(np.int64)) == 1)
            assert epochs.shape == (200,) and not epochs.any()  # no restore: all in epoch 0
            header, control = controls.get(timeout=30)
            assert header.source == "controller" and len(control.terms.u) == 5
            assert control.as_array().shape == (68,)  # 52 terms, eta3r, ahat1, ahat2, measured, faults
            holder.advance_to(holder.steps, timeout=60)
            holder.finish(timeout=60)
        finally:
            holder.close()
        result = run.wait_finished(timeout=60)
        assert {"plant", "controller", "trajectory", "recorder"} <= set(run.progress())
    assert result.completed and result.digest is not None
    assert [e.step for e in result.events] == [step]
    lr.wait_success(timeout=60)
    assert lr.summary()["digest"] == result.digest
    assert [e.step for e in lr.event_log()] == [step]
    replay = in_process_digest(scenarios["no_change"], tmp_path / "ip", bin_dir,
                               events=lr.event_log_path)
    assert replay == result.digest
