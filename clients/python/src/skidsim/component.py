"""Runs a Python component as a participant of the lockstep, under its role's name
(docs/components.md)::

    python -m skidsim.component FILE.py:CLASS --role controller --run-id ID --connect ENDPOINT

``skidsim run SCENARIO --controller FILE.py:CLASS`` starts it so in the place of the
controller service, and restarts it like a service when its process dies. The component joins as
``controller`` in the controller's role, so the plant and the recorder take its samples as the
controller's; it reads the state and the reference of every step, hands them to the class and
publishes what the class returned, to the plant at once and to the recorder in batches. Its
snapshot at each checkpoint is the class's :meth:`~skidsim.controller.Controller.snapshot`.

Exit codes: 0 the run completed; 1 the component's code failed (the message, also written to
``--error-file``, names the component, the step and what was wrong) or the run did; 2 bad
usage: the file or the class cannot be loaded, or (``--check``) the class cannot be built for
the scenario or cannot snapshot its state.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import traceback
from pathlib import Path
from typing import Any, Dict, List, NoReturn, Optional, Tuple, Type

from . import _native, wire
from .controller import Controller, control_values
from .errors import ComponentError
from .federate import Federate
from .scenario import Scenario
from .wire import Role, Topic

__all__ = ["ComponentSpec", "ControllerParticipant", "load_class", "main"]

#: ``encode_control_body(items, batch)``: the controller's samples from their values.
_encode = _native.control.encode_control_body

#: The roles a component can take, with the base class it must derive from.
ROLES: Dict[str, Type[Any]] = {"controller": Controller}


class ComponentSpec:
    """``FILE.py:CLASS``, as given."""

    def __init__(self, text: str) -> None:
        file, sep, cls = text.rpartition(":")
        if not sep or not file.endswith(".py") or not cls.isidentifier():
            raise ValueError(f"`{text}` is not FILE.py:CLASS")
        self.text, self.file, self.cls = text, Path(file), cls

    def __str__(self) -> str:
        return self.text


def load_class(spec: ComponentSpec, role: str) -> Type[Any]:
    """Imports the file as a module of its own and returns the class; ValueError if the file,
    the class or its base is not right. The file's folder goes first on ``sys.path``, so that it
    can import modules beside it."""
    if not spec.file.is_file():
        raise ValueError(f"{spec.file}: no such file")
    name = f"skidsim_component_{spec.file.stem}"
    module_spec = importlib.util.spec_from_file_location(name, spec.file)
    if module_spec is None or module_spec.loader is None:
        raise ValueError(f"{spec.file}: not a Python file")
    module = importlib.util.module_from_spec(module_spec)
    # Registered under its name, so that pickled snapshots of its classes load again.
    sys.modules[name] = module
    sys.path.insert(0, str(spec.file.resolve().parent))
    try:
        module_spec.loader.exec_module(module)
    except Exception as e:  # noqa: BLE001 - the user's module: any error is a bad file
        raise ValueError(f"{spec.file} does not import: {type(e).__name__}: {e}") from None
    cls = getattr(module, spec.cls, None)
    base = ROLES[role]
    if cls is None:
        raise ValueError(f"{spec.file} has no `{spec.cls}`")
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise ValueError(f"`{spec}` is not a subclass of skidsim.{base.__name__}")
    return cls


class ControllerParticipant(Federate):
    """A :class:`~skidsim.controller.Controller` behind the lockstep, as the controller service
    is: it joins as ``controller``, takes the state and the reference of every step and
    publishes u(k) on ``control``, and its outputs again in batches on ``record/control``."""

    def __init__(self, spec: ComponentSpec, cls: Type[Controller], run: str, endpoint: List[str],
                 **kwargs: Any) -> None:
        super().__init__("controller", run, endpoint, True, role=Role.CONTROLLER,
                         inputs={Topic.STATE: "plant", Topic.REFERENCE: "trajectory"},
                         outputs=[Topic.CONTROL, Topic.CONTROL_RECORD], **kwargs)
        self.spec = spec
        self.cls = cls
        self.component: Optional[Controller] = None
        self._record: List[Tuple[float, ...]] = []
        self._record_first = 0
        #: The next step the component computes.
        self._computing = 0
        self._events_seen = -1
        self._events_at: Dict[int, List[Any]] = {}

    def _fail(self, k: Optional[int], what: str) -> ComponentError:
        at = "at start" if k is None else f"at step {k}"
        return ComponentError(f"controller component `{self.spec}` {at}: {what}")

    def _call(self, k: Optional[int], what: str, f: Any, *args: Any) -> Any:
        """Calls the component; any exception of its code becomes a ComponentError."""
        try:
            return f(*args)
        except ComponentError as e:
            raise self._fail(k, str(e)) from None
        except Exception as e:  # noqa: BLE001 - the user's code
            where = traceback.extract_tb(e.__traceback__)[-1]
            raise self._fail(k, f"{what} raised {type(e).__name__}: {e} "
                                f"({Path(where.filename).name}:{where.lineno})") from None

    def _flush(self) -> None:
        if self._record:
            self.publish_body(Topic.CONTROL_RECORD, self._record_first,
                              _encode(self._record, True))
            self._record = []

    def snapshot(self) -> bytes:
        # The recorder reaches the checkpoint only with every output below it.
        self._flush()
        assert self.component is not None
        state = self._call(self._computing, "snapshot()", self.component.snapshot)
        if not isinstance(state, bytes):
            raise self._fail(self._computing, f"snapshot() returned {type(state).__name__}, "
                                              "not bytes")
        return state

    def restore(self, state: bytes) -> None:
        self._record = []
        assert self.component is not None
        self._computing = self.restored_step or 0
        self._call(self._computing, "restore()", self.component.restore, state)

    def _events_of(self, k: int) -> List[Any]:
        events = self.events
        if len(events) != self._events_seen:
            self._events_seen = len(events)
            self._events_at = {}
            for e in events:
                self._events_at.setdefault(e.step, []).append(e.event)
        return self._events_at.get(k, [])

    def run(self) -> None:
        """Joins, steps the component to the run's end and leaves."""
        self.join()
        scenario = Scenario.from_toml(self.config.scenario_toml)
        self.component = self._call(None, f"{self.cls.__name__}(scenario)", self.cls, scenario)
        # A replacement of a lost process is restored at the barrier, into the component.
        self.barrier()
        component = self.component
        publish, batch = self.publish_body, wire.BATCH
        for k, samples in self.steps_iter():
            self._computing = k
            state, reference = samples[Topic.STATE], samples[Topic.REFERENCE]
            for event in self._events_of(k):
                self._call(k, "event()", component.event, k, event)
            result = self._call(k, "step()", component.step, k, state.measured, reference)
            try:
                out = control_values(result, state.measured, reference)
            except ComponentError as e:
                raise self._fail(k, f"step() returned a wrong value: {e}") from None
            publish(Topic.CONTROL, k, _encode([out], False))
            if not self._record:
                self._record_first = k
            self._record.append(out)
            if len(self._record) >= batch or k + 1 >= self.horizon:
                self._flush()
            self._computing = k + 1
        self._flush()
        self.finish()


def _check(cls: Type[Controller], spec: ComponentSpec, scenario_file: Path) -> None:
    """What can be known before the run: the class builds for the scenario, and its state
    survives a snapshot and a restore (else recovery could not be done)."""
    try:
        scenario = Scenario.from_toml(scenario_file.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{scenario_file}: {e}") from None
    try:
        component = cls(scenario)
        component.restore(component.snapshot())
    except Exception as e:  # noqa: BLE001 - the user's code
        raise ValueError(
            f"`{spec}` cannot be built and snapshot for {scenario_file} ({type(e).__name__}: "
            f"{e}); a component must snapshot its state for recovery: make it picklable, or "
            "define snapshot() and restore()") from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m skidsim.component",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("component", help="FILE.py:CLASS")
    p.add_argument("--role", choices=sorted(ROLES), default="controller")
    p.add_argument("--run-id")
    p.add_argument("--connect", action="append", default=[], help="the time-master's endpoint")
    p.add_argument("--join-timeout", type=float, default=30.0)
    p.add_argument("--credentials", help="this participant's credentials folder (secured runs)")
    p.add_argument("--lowlatency", action="store_true")
    p.add_argument("--error-file", type=Path,
                   help="where to write the message of a failure of the component's code")
    p.add_argument("--check", type=Path, metavar="SCENARIO",
                   help="only check that the class loads, builds for SCENARIO and snapshots")
    return p


def _exit(code: int, message: str, error_file: Optional[Path]) -> NoReturn:
    print(f"error: {message}", file=sys.stderr)
    if error_file is not None:
        error_file.write_text(message + "\n")
    sys.exit(code)


def main(argv: Optional[List[str]] = None) -> None:
    args = _parser().parse_args(argv)
    try:
        spec = ComponentSpec(args.component)
        cls = load_class(spec, args.role)
        if args.check is not None:
            _check(cls, spec, args.check)
            return
        if not args.run_id or not args.connect:
            raise ValueError("--run-id and --connect are needed to join a run")
    except ValueError as e:
        _exit(2, str(e), args.error_file)
    participant = ControllerParticipant(spec, cls, args.run_id, args.connect,
                                        join_timeout=args.join_timeout,
                                        credentials=args.credentials, lowlatency=args.lowlatency)
    try:
        participant.run()
    except ComponentError as e:
        participant.close()
        _exit(1, str(e), args.error_file)


if __name__ == "__main__":
    main()
