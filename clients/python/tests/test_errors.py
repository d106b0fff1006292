"""The client's errors are the documented exceptions: the hierarchy, and the failures of a
federate's life against real services (aborted run, master gone, misuse, timeouts)."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Callable

import pytest

import skidsim
from skidsim import Federate, ForceFederate, LocalRun, Run, errors
from skidsim.launch import free_port


def test_the_documented_hierarchy() -> None:
    E = errors
    for cls in [E.WireError, E.RunNotFound, E.InjectionRejected, E.FederateError]:
        assert issubclass(cls, E.SkidsimError)
    for cls in [E.MalformedInjection, E.UnknownTarget, E.InvalidValue, E.StepInPast, E.AfterEnd,
                E.NotRunning]:
        assert issubclass(cls, E.InjectionRejected)
    for cls in [E.JoinRefused, E.RunAborted, E.MasterGone, E.Replaced, E.RunRestored, E.Timeout]:
        assert issubclass(cls, E.FederateError)
    restored = E.RunRestored(1000, 2)
    assert (restored.step, restored.epoch) == (1000, 2) and "step 1000" in str(restored)
    assert issubclass(E.WireError, ValueError) and issubclass(E.InvalidValue, ValueError)
    assert issubclass(E.UnknownTarget, ValueError) and issubclass(E.Timeout, TimeoutError)
    kinds = {"malformed": E.MalformedInjection, "unknown_target": E.UnknownTarget,
             "invalid": E.InvalidValue, "past": E.StepInPast, "after_end": E.AfterEnd,
             "not_running": E.NotRunning}
    for kind, cls in kinds.items():
        e = E.rejection_for_kind(kind, "why")
        assert type(e) is cls and e.kind == kind and str(e) == "why" and not e.client_side
    other = E.rejection_for_kind("something_new", "why")
    assert type(other) is E.InjectionRejected and other.kind == "something_new"
    # Everything is exported at the top level too.
    for name in ["RunNotFound", "InvalidValue", "StepInPast", "JoinRefused", "RunAborted",
                 "RunRestored", "Replaced"]:
        assert getattr(skidsim, name) is getattr(E, name)


def test_no_time_master_at_the_endpoint_is_run_not_found() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nobody listens there
    t0 = time.monotonic()
    with Run("nobody", endpoint, query_timeout=1.0) as run:
        with pytest.raises(errors.RunNotFound, match="nobody"):
            run.status()
        with pytest.raises(errors.RunNotFound):
            run.inject_noise("eta1", 0.1, 1, at_step=0)
    with pytest.raises(errors.RunNotFound):
        Federate("fed", "nobody", endpoint, join_timeout=1.0).start()
    assert time.monotonic() - t0 < 10


def test_misuse_raises_clear_errors() -> None:
    with pytest.raises(ValueError):
        Run("bad/run", "tcp/127.0.0.1:1")
    with pytest.raises(ValueError):
        Federate("bad name", "run", "tcp/127.0.0.1:1")
    with pytest.raises(ValueError):
        Federate("fed", "run", "tcp/127.0.0.1:1", inputs=["force"])  # whose force?
    fed = Federate("fed", "run", "tcp/127.0.0.1:1")
    with pytest.raises(errors.FederateError):
        fed.advance_to(10)
    with pytest.raises(errors.FederateError):
        _ = fed.config
    with pytest.raises(ValueError):
        ForceFederate("f", "run", "tcp/127.0.0.1:1", lambda k, s: (0, 0, 0), state="bogus")


def test_a_dead_service_aborts_the_run_for_the_federate(
        launch: Callable[..., LocalRun], scenarios: dict) -> None:
    # No recovery: a lost participant fails the run at once (else the time-master waits for a
    # replacement and restores the last checkpoint, see test_recovery.py).
    lr = launch(scenarios["no_change"], federates=["fed"], recorder=False, recovery_timeout_ms=0)
    with Run(lr.run_id, lr.endpoint) as run:
        fed = Federate("fed", lr.run_id, lr.endpoint)
        try:
            fed.start()
            lr.kill("plant-service")
            with pytest.raises(errors.RunAborted, match="plant"):
                fed.advance_to(fed.steps, timeout=20)
            result = run.wait_finished(timeout=20)
            assert not result.completed and "plant" in (result.failure or "")
        finally:
            fed.close()


def test_a_force_federate_without_force_federate_flag_is_refused(
        launch: Callable[..., LocalRun], scenarios: dict) -> None:
    lr = launch(scenarios["no_change"], federates=["pyforce"], recorder=False)
    fed = ForceFederate("pyforce", lr.run_id, lr.endpoint, lambda k, s: (0.0, 0.0, 0.0))
    with pytest.raises(errors.FederateError, match="--force-federate pyforce"):
        fed.run(timeout=30)


def test_an_exception_in_the_force_function_is_raised_and_fails_the_run(
        launch: Callable[..., LocalRun], scenarios: dict) -> None:
    lr = launch(scenarios["no_change"], federates=["pyforce"], force_federate="pyforce",
                recorder=False, recovery_timeout_ms=0)

    def force(k: int, state: object) -> tuple:
        if k == 100:
            raise RuntimeError("boom at 100")
        return (0.0, 0.0, 0.0)

    with Run(lr.run_id, lr.endpoint) as run:
        run.status(timeout=10)
        with pytest.raises(RuntimeError, match="boom at 100"):
            ForceFederate("pyforce", lr.run_id, lr.endpoint, force).run(timeout=60)
        result = run.wait_finished(timeout=20)
    assert not result.completed and "pyforce" in (result.failure or "")
    with pytest.raises(errors.InvalidValue):
        # Checked before publishing: a NaN force would be rejected by the plant (and stall it).
        f = ForceFederate("x", "r", "tcp/127.0.0.1:1", lambda k, s: (float("nan"), 0, 0))
        f._force_pub = object()  # type: ignore[assignment]
        f._publish_force(0, None)


def test_a_blocking_federate_that_never_asks_times_out_waiting(
        launch: Callable[..., LocalRun], scenarios: dict) -> None:
    lr = launch(scenarios["no_change"], federates=["fed", "other"], recorder=False)
    fed = Federate("fed", lr.run_id, lr.endpoint)
    other = Federate("other", lr.run_id, lr.endpoint, join_timeout=5.0)
    try:
        fed.join()
        with pytest.raises(errors.Timeout):
            fed.barrier(timeout=1.0)  # `other` has not joined: no ready report counts yet
        starting = threading.Thread(target=other.start)
        starting.start()
        fed.barrier(timeout=10)  # reported again once `other` joined: the run has started
        starting.join(timeout=20)
        assert not starting.is_alive()
        with pytest.raises(errors.Timeout):
            fed.advance_to(100, timeout=0.5)  # held by `other`, which asks for nothing
        assert fed.horizon == 0
        assert other.advance_to(50, timeout=20) == 50  # the lower of the two requests
    finally:
        fed.close()
        other.close()
