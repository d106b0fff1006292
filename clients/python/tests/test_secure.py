"""A secured run (mutual TLS and access control, ``skidsim credentials``) of the real services,
held at step 0 by a blocking federate: an observer reads the status and the samples but its
injection is refused (:class:`~skidsim.errors.InjectionForbidden`), an injector and the federate
inject, a client without credentials reaches nothing. Then the federate lets the run finish: the
event log holds the injector's and the federate's events only, and the recorder's digest is the
in-process replay's of that log."""

from __future__ import annotations

from pathlib import Path

import pytest

from skidsim import Federate, LocalRun, Run, Topic
from skidsim.errors import InjectionForbidden, RunNotFound
from skidsim.launch import run_in_process
from skidsim.wire import Terrain


def test_injector_and_observer_split(tmp_path: Path, bin_dir: Path, scenarios: dict) -> None:
    lr = LocalRun(scenarios["no_change"], tmp_path, federates=["fed"], bin_dir=bin_dir,
                  secure=True)
    clients = []
    try:
        lr.start()
        fed = Federate("fed", lr.run_id, lr.endpoint, join_timeout=20.0,
                       credentials=lr.credentials_for("fed"))
        clients.append(fed)
        observer = Run(lr.run_id, lr.endpoint, query_timeout=5.0,
                       credentials=lr.credentials_for("observer"))
        clients.append(observer)
        injector = Run(lr.run_id, lr.endpoint, query_timeout=5.0,
                       credentials=lr.credentials_for("injector"))
        clients.append(injector)
        fed.start()
        assert observer.wait_started(timeout=20).phase == "running"
        states = observer.subscribe(Topic.STATE_RECORD)

        with pytest.raises(InjectionForbidden) as refused:
            observer.inject_terrain(0.5, 0.5, at_step=200)
        assert refused.value.kind == "forbidden" and not refused.value.client_side
        assert injector.inject_terrain(0.6, 0.4, at_step=100) == 100
        assert fed.inject_terrain(0.7, 0.3, at_step=300) == 300

        stranger = Run(lr.run_id, lr.endpoint, query_timeout=1.0)
        clients.append(stranger)
        with pytest.raises(RunNotFound):
            stranger.status()

        fed.advance_to(fed.steps, timeout=60)
        fed.finish(timeout=60)
        result = observer.wait_finished(timeout=60)
        assert result.completed, result.reason
        assert states.get(timeout=10) is not None, "the observer read no samples"
        terrain = sorted((e.step, e.event) for e in result.events if isinstance(e.event, Terrain))
        assert [s for s, _ in terrain] == [100, 300], terrain
        lr.wait_success(timeout=60)
        replay = run_in_process(scenarios["no_change"], tmp_path / "replay",
                                events=lr.event_log_path, bin_dir=bin_dir)
        assert lr.summary()["digest"] == replay["digest"] == result.digest
        assert all(n == 0 for n in lr.summary()["network"]["rejected"].values())
    finally:
        for c in reversed(clients):
            c.close()
        lr.close()
