"""Injections against a real run: accepted ones, and each kind of rejection as its documented
exception. The run is held at its grants by a blocking federate, so the steps are known."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterator, Tuple

import pytest

import skidsim
from skidsim import Federate, LocalRun, Run, step_of
from skidsim.errors import (
    AfterEnd,
    InjectionRejected,
    InvalidValue,
    JoinRefused,
    MalformedInjection,
    NotRunning,
    RunNotFound,
    StepInPast,
    UnknownTarget,
)
from skidsim.wire import Disturbance, Noise, NoiseChannel, Terrain


@pytest.fixture(scope="module")
def held(tmp_path_factory: pytest.TempPathFactory, bin_dir: Path,
         scenarios: dict) -> Iterator[Tuple[LocalRun, Run, Federate]]:
    """A run (no recorder) held by the blocking federate `fed`, and a client of it."""
    lr = LocalRun(scenarios["no_change"], tmp_path_factory.mktemp("held"), federates=["fed"],
                  recorder=False, bin_dir=bin_dir)
    fed = None
    run = None
    try:
        lr.start()
        run = Run(lr.run_id, lr.endpoint, query_timeout=10.0)
        fed = Federate("fed", lr.run_id, lr.endpoint, join_timeout=20.0)
        fed.start()
        assert run.wait_started(timeout=20).phase == "running"
        yield lr, run, fed
    finally:
        if fed is not None:
            fed.close()
        if run is not None:
            run.close()
        lr.close()


def test_status_of_a_held_run(held: Tuple[LocalRun, Run, Federate]) -> None:
    lr, run, fed = held
    status = run.status()
    assert status.run == lr.run_id and status.phase == "running"
    assert status.steps == 5000 and status.dt == 0.001 and status.granted == 0
    assert {r.name for r in status.participants} == {"plant", "controller", "trajectory", "fed"}
    assert fed.steps == 5000 and fed.dt == 0.001 and fed.horizon == 0


def test_accepted_injections_return_their_steps(held: Tuple[LocalRun, Run, Federate]) -> None:
    _, run, fed = held
    assert run.inject_terrain(0.6, 0.4, at_step=100) == 100
    assert run.inject_terrain(0.7, 0.3, at_time=0.25) == 250
    t = 0.0125  # 12.5 steps: halves away from zero
    assert run.inject_disturbance([0.0, 0.0, 10.0], at_time=t) == step_of(t, 0.001) == 13
    assert run.inject_noise("eta1", 0.01, 7, at_step=300, to_step=400) == 300
    assert run.inject_noise(NoiseChannel.ETA3R, 0.0, 1, at_time=0.5) == 500
    # Without a time, the master places it at the first step not granted (the run is held at 0).
    assert run.inject_disturbance([0.0, 0.0, 0.0]) == 0
    # From the federate, at an exact step at or beyond its grant.
    assert fed.inject_terrain(0.9, 0.1, at_step=1000) == 1000
    events = run.event_log()
    assert (100, Terrain(skidsim.wire.Friction(0.6, 0.4))) in [(e.step, e.event) for e in events]
    assert any(e.step == 400 and isinstance(e.event, Noise) and e.event.spec.sigma == 0.0
               for e in events)
    assert any(e.step == 13 and isinstance(e.event, Disturbance) for e in events)


def test_invalid_values_are_refused_client_side(held: Tuple[LocalRun, Run, Federate]) -> None:
    _, run, _ = held
    for a1, a2 in [(math.nan, 0.4), (math.inf, 0.4), (-0.1, 0.4), (0.5, 5.5)]:
        with pytest.raises(InvalidValue) as e:
            run.inject_terrain(a1, a2, at_step=10)
        assert e.value.client_side and e.value.kind == "invalid"
        assert isinstance(e.value, ValueError)
    with pytest.raises(InvalidValue):
        run.inject_noise("eta2", -1.0, 1)
    with pytest.raises(InvalidValue):
        run.inject_noise("eta2", 0.1, -1)
    with pytest.raises(InvalidValue):
        run.inject_disturbance([0.0, 2e5, 0.0])
    with pytest.raises(InvalidValue):
        run.inject_disturbance([0.0, 0.0])
    with pytest.raises(InvalidValue):
        run.inject_terrain(0.6, 0.4, at_time=-1.0)
    with pytest.raises(InvalidValue):
        run.inject_terrain(0.6, 0.4, at_time=math.nan)
    with pytest.raises(UnknownTarget) as u:
        run.inject_noise("eta9", 0.1, 1)
    assert u.value.client_side and isinstance(u.value, ValueError)
    with pytest.raises(MalformedInjection) as m:
        run.inject_terrain(0.6, 0.4, at_time=1.0, at_step=1000)
    assert m.value.client_side


def test_each_kind_of_rejection_by_the_time_master(held: Tuple[LocalRun, Run, Federate]) -> None:
    _, run, _ = held
    cases = [
        (b"{not json", MalformedInjection, "malformed"),
        ({"event": {"terrain": {"a1": 0.6}}}, MalformedInjection, "malformed"),
        ({"event": {"terrain": {"a1": 0.6, "a2": 0.4}}, "at_time": 1.0, "at_step": 3},
         MalformedInjection, "malformed"),
        ({"event": {"gravity": {"g": 9.81}}}, UnknownTarget, "unknown_target"),
        ({"event": {"noise": {"channel": "eta9", "sigma": 0.1, "seed": 1}}}, UnknownTarget,
         "unknown_target"),
        ({"event": {"terrain": {"a1": 6.0, "a2": 0.4}}}, InvalidValue, "invalid"),
        ({"event": {"noise": {"channel": "eta1", "sigma": 11.0, "seed": 1}}}, InvalidValue,
         "invalid"),
        ({"event": {"terrain": {"a1": 0.6, "a2": 0.4}}, "at_time": -2.0}, InvalidValue, "invalid"),
        ({"event": {"noise": {"channel": "eta1", "sigma": 0.1, "seed": -5}}}, InvalidValue,
         "invalid"),
        ({"event": {"terrain": {"a1": 0.6, "a2": 0.4}}, "at_step": 2**64}, InvalidValue,
         "invalid"),
        ({"event": {"terrain": {"a1": 0.6, "a2": 0.4}}, "at_step": 5000}, AfterEnd, "after_end"),
        ({"event": {"terrain": {"a1": 0.6, "a2": 0.4}}, "at_time": 5.0}, AfterEnd, "after_end"),
    ]
    for request, cls, kind in cases:
        with pytest.raises(cls) as e:
            run.inject_raw(request)
        assert e.value.kind == kind and not e.value.client_side, request
        assert isinstance(e.value, InjectionRejected)
    with pytest.raises(AfterEnd):
        run.inject_terrain(0.6, 0.4, at_step=10**6)


def test_a_step_already_granted_is_refused(held: Tuple[LocalRun, Run, Federate]) -> None:
    _, run, fed = held
    assert fed.advance_to(2000, timeout=30) >= 2000
    with pytest.raises(StepInPast) as e:
        run.inject_terrain(0.6, 0.4, at_step=10)
    assert e.value.kind == "past" and not e.value.client_side
    with pytest.raises(StepInPast) as e:
        fed.inject_terrain(0.6, 0.4, at_step=1999)
    assert e.value.client_side
    # Without a time: the first step not granted.
    assert run.inject_disturbance([0.0, 0.0, 0.0]) == fed.horizon


def test_joining_a_started_run_or_as_a_stranger_is_refused(
        held: Tuple[LocalRun, Run, Federate]) -> None:
    lr, _, _ = held
    for name in ["fed", "mallory"]:
        late = Federate(name, lr.run_id, lr.endpoint, join_timeout=10.0)
        with pytest.raises(JoinRefused):
            late.start()
        late.close()


def test_a_run_nobody_serves_is_not_found(held: Tuple[LocalRun, Run, Federate]) -> None:
    lr, _, _ = held
    with Run("no-such-run", lr.endpoint, query_timeout=1.0) as ghost:
        with pytest.raises(RunNotFound):
            ghost.status()
        with pytest.raises(RunNotFound):
            ghost.inject_terrain(0.6, 0.4, at_step=10)
    with pytest.raises(RunNotFound):
        Federate("fed", "no-such-run", lr.endpoint, join_timeout=1.0).start()
    assert issubclass(RunNotFound, LookupError)


def test_leaving_ends_the_run_and_later_injections_are_refused(
        held: Tuple[LocalRun, Run, Federate]) -> None:
    lr, run, fed = held
    reports = fed.finish(timeout=60)
    assert {r.name for r in reports} == {"plant", "controller", "trajectory", "fed"}
    assert all(r.progress.finished for r in reports)
    result = run.wait_finished(timeout=30)
    assert result.completed and result.failure is None
    steps = [e.step for e in result.events]
    assert 100 in steps and 1000 in steps
    lr.wait_success(timeout=30)
    # The time-master wrote the same log.
    assert [(e.step, e.event) for e in lr.event_log()] == [(e.step, e.event) for e in result.events]
    # After the end nobody serves the run (a master that still answered would say not_running).
    with pytest.raises((NotRunning, RunNotFound)):
        run.inject_raw({"event": {"terrain": {"a1": 0.6, "a2": 0.4}}}, timeout=1.0)


def test_a_non_finite_number_is_an_invalid_value(held: Tuple[LocalRun, Run, Federate]) -> None:
    _, run, _ = held
    for request in [b'{"event": {"terrain": {"a1": 1e999, "a2": 0.4}}}',
                    '{"event": {"disturbance": {"force": [0, -1e999, 0]}}}',
                    '{"event": {"noise": {"channel": "eta1", "sigma": NaN, "seed": 1}}}',
                    {"event": {"terrain": {"a1": math.inf, "a2": 0.4}}}]:
        with pytest.raises(InvalidValue) as e:
            run.inject_raw(request)
        assert e.value.client_side and e.value.kind == "invalid", request
