"""Runs a Python component as a participant of the lockstep, under its role's name
(docs/components.md)::

    python -m skidsim.component FILE.py:CLASS --role ROLE --run-id ID --connect ENDPOINT
    python -m skidsim.component FILE.fmu --role ROLE ...    # an FMI unit (skidsim.fmu)

``skidsim run SCENARIO --controller FILE.py:CLASS`` (``--plant``, ``--trajectory``) starts it so
in the place of that role's service, and restarts it like a service when its process dies. The
component joins under the role's name (``controller``, ``plant``, ``trajectory``) in its role,
so the other participants and the recorder take its samples as the service's: it reads the
role's inputs of every step, hands them to the class and publishes what the class returned,
checked (:class:`ComponentParticipant` and one runner a role). Its snapshot at each checkpoint
is the class's :meth:`~skidsim.roles.Component.snapshot` (with the runner's own state, for the
plant).

Exit codes: 0 the run completed; 1 the component's code failed (the message, also written to
``--error-file``, names the component, the step and what was wrong), a call into it did not
return within its ``call_timeout`` (:mod:`skidsim.watchdog`), or the run failed; 2 bad
usage: the file or the class cannot be loaded, or (``--check``) the class cannot be built for
the scenario or cannot snapshot its state.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import pickle
import sys
import traceback
from pathlib import Path
from typing import Any, Callable, Dict, List, NoReturn, Optional, Sequence, Tuple, Type

import zenoh

from . import _native, wire
from .controller import Controller, control_values
from .errors import ComponentError, RunRestored
from .fmu import UnitError, adapter
from .federate import Federate
from .plant import Plant, state_values
from .scenario import Scenario
from .trajectory import Trajectory, reference_values
from .watchdog import Watchdog
from .wire import Role, Topic

__all__ = ["ComponentSpec", "ComponentParticipant", "ControllerParticipant", "PlantParticipant",
           "TrajectoryParticipant", "ROLES", "load_class", "main"]

#: ``encode_control_body(items, batch)``: the controller's samples from their values.
_encode = _native.control.encode_control_body


class ComponentSpec:
    """``FILE.py:CLASS``, or ``FILE.fmu`` (an FMI unit, :mod:`skidsim.fmu`; ``cls`` None), as
    given."""

    def __init__(self, text: str) -> None:
        if text.endswith(".fmu"):
            self.text, self.file, self.cls = text, Path(text), None
            return
        file, sep, cls = text.rpartition(":")
        if not sep or not file.endswith(".py") or not cls.isidentifier():
            raise ValueError(f"`{text}` is not FILE.py:CLASS nor FILE.fmu")
        self.text, self.file, self.cls = text, Path(file), cls

    def __str__(self) -> str:
        return self.text


def load_class(spec: ComponentSpec, role: str) -> Type[Any]:
    """Imports the file as a module of its own and returns the class; ValueError if the file,
    the class or its base is not right. The file's folder goes first on ``sys.path``, so that it
    can import modules beside it. For a unit, the role's adapter class of
    :mod:`skidsim.fmu`, its model description checked."""
    if spec.cls is None:
        return adapter(spec.file, role)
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
    base = ROLES[role][0]
    if cls is None:
        raise ValueError(f"{spec.file} has no `{spec.cls}`")
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise ValueError(f"`{spec}` is not a subclass of skidsim.{base.__name__}")
    return cls


class ComponentParticipant(Federate):
    """A component's class behind the lockstep, under the name and in the role of the service
    it replaces. A subclass says what the role takes and publishes (:meth:`_steps`); this
    calls the class, turns any failure of its code into a :class:`ComponentError` that names
    the component and the step, hands it the run's events, takes its snapshots and restores
    them, and publishes the role's record in batches."""

    #: The participant name and role (one of :data:`ROLES`).
    ROLE = ""
    #: Its inputs (topic → source) and outputs.
    INPUTS: Dict[Topic, str] = {}
    OUTPUTS: Tuple[Topic, ...] = ()
    #: The topic of its record, published in batches.
    RECORD: Topic

    def __init__(self, spec: ComponentSpec, cls: Type[Any], run: str, endpoint: List[str],
                 stuck: Optional[Callable[[str], None]] = None, **kwargs: Any) -> None:
        """``stuck(message)``: what to do when a call exceeds the component's
        ``call_timeout`` (:func:`main` reports it and ends the process)."""
        super().__init__(self.ROLE, run, endpoint, True, role=Role(self.ROLE),
                         inputs=self.INPUTS, outputs=self.OUTPUTS, **kwargs)
        self.spec = spec
        self.cls = cls
        self.component: Any = None
        self._stuck = stuck
        self._watchdog: Optional[Watchdog] = None
        self._record: List[Any] = []
        self._record_first = 0
        #: The next step the component computes.
        self._computing = 0
        self._events_seen = -1
        self._events_at: Dict[int, List[Any]] = {}

    def _fail(self, k: Optional[int], what: str) -> ComponentError:
        at = "at start" if k is None else f"at step {k}"
        return ComponentError(f"{self.ROLE} component `{self.spec}` {at}: {what}")

    def _call(self, k: Optional[int], what: str, f: Any, *args: Any) -> Any:
        """Calls the component; any exception of its code becomes a ComponentError. Once the
        component is built, the call is watched (:meth:`_watch`)."""
        watchdog = self._watchdog
        if watchdog is not None:
            watchdog.start(k, what)
        try:
            return f(*args)
        except ComponentError as e:
            raise self._fail(k, str(e)) from None
        except Exception as e:  # noqa: BLE001 - the user's code
            where = traceback.extract_tb(e.__traceback__)[-1]
            raise self._fail(k, f"{what} raised {type(e).__name__}: {e} "
                                f"({Path(where.filename).name}:{where.lineno})") from None
        finally:
            if watchdog is not None:
                watchdog.stop()

    def _watch(self) -> None:
        """Watches the calls into the component if it has a ``call_timeout``: one that exceeds
        it is handed to ``stuck`` as the message of a failure, from the watchdog's thread."""
        limit, stuck = self.component.call_timeout, self._stuck
        if limit is None or stuck is None:
            return

        def expired(k: Optional[int], what: str) -> None:
            doing = self.component.stuck()
            stuck(str(self._fail(k, f"{what} did not return within {limit:g} s{doing}")))
        self._watchdog = Watchdog(limit, expired)

    def _checked(self, k: int, check: Any, result: Any, *args: Any) -> Any:
        """What ``check`` makes of the component's result at step k; a ComponentError that
        says it returned a wrong value otherwise."""
        try:
            return check(result, *args)
        except ComponentError as e:
            raise self._fail(k, f"step() returned a wrong value: {e}") from None

    def _push(self, k: int, item: Any) -> None:
        """Adds the record of step k, published once a batch is full or the grant is reached
        (whatever waits goes out before a wait for the next grant)."""
        if not self._record:
            self._record_first = k
        self._record.append(item)
        if len(self._record) >= wire.BATCH or k + 1 >= self._core.horizon:
            self._flush()

    def _flush(self) -> None:
        if self._record:
            self._publish_record(self._record_first, self._record)
            self._record = []

    def _publish_record(self, first: int, items: List[Any]) -> None:
        self.publish(self.RECORD, first, wire.Batch(items))

    def _direct_callbacks(self) -> bool:
        # The loop waits for its inputs while nothing else of the component runs Python code:
        # taken on Zenoh's thread, an input wakes the loop without a hop through a thread of
        # its own (docs/components.md, Speed).
        return True

    def _own_state(self) -> Any:
        """The runner's own part of the role's state at a checkpoint (picklable), if any."""
        return None

    def _set_own_state(self, state: Any) -> None:
        """Sets :meth:`_own_state` back."""

    def snapshot(self) -> bytes:
        # The recorder reaches the checkpoint only with every output below it.
        self._flush()
        assert self.component is not None
        state = self._call(self._computing, "snapshot()", self.component.snapshot)
        if not isinstance(state, bytes):
            raise self._fail(self._computing, f"snapshot() returned {type(state).__name__}, "
                                              "not bytes")
        own = self._own_state()
        return state if own is None else pickle.dumps((own, state), protocol=4)

    def restore(self, state: bytes) -> None:
        self._record = []
        self._events_seen = -1
        assert self.component is not None
        self._computing = self.restored_step or 0
        if self._own_state() is not None:
            own, state = pickle.loads(state)
            self._set_own_state(own)
        self._call(self._computing, "restore()", self.component.restore, state)

    def _events_of(self, k: int) -> Sequence[Any]:
        # The log, taken again only when it changed (its length, read without building it;
        # a restore, which may replace it whole, resets the count seen).
        if self._core.event_count() != self._events_seen:
            events = self.events
            self._events_seen = len(events)
            self._events_at = {}
            for e in events:
                self._events_at.setdefault(e.step, []).append(e.event)
        return self._events_at.get(k, ())

    def _apply_events(self, k: int) -> None:
        for event in self._events_of(k):
            self._on_event(event)
            self._call(k, "event()", self.component.event, k, event)

    def _on_event(self, event: Any) -> None:
        """What the runner itself takes of an event, before the component gets it."""

    def _start(self, scenario: Scenario) -> None:
        """Before the barrier: whatever the role's runner needs of the scenario."""

    def run(self) -> None:
        """Joins, steps the component to the run's end and leaves."""
        self.join()
        scenario = Scenario.from_toml(self.config.scenario_toml)
        self.component = self._call(None, f"{self.cls.__name__}(scenario)", self.cls, scenario)
        self._watch()
        self._start(scenario)
        # A replacement of a lost process is restored at the barrier, into the component.
        self.barrier()
        self._steps()
        self._flush()
        self.finish()

    def _steps(self) -> None:
        """Computes every step of the run, from a restore's step again after one."""
        raise NotImplementedError


class ControllerParticipant(ComponentParticipant):
    """A :class:`~skidsim.controller.Controller` as the controller service is: it takes the
    state and the reference of every step and publishes u(k) on ``control``, and its outputs
    again in batches on ``record/control``."""

    ROLE = "controller"
    INPUTS = {Topic.STATE: "plant", Topic.REFERENCE: "trajectory"}
    OUTPUTS = (Topic.CONTROL, Topic.CONTROL_RECORD)
    RECORD = Topic.CONTROL_RECORD

    def _publish_record(self, first: int, items: List[Any]) -> None:
        self.publish_body(Topic.CONTROL_RECORD, first, _encode(items, True))

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # Steps on arrival: while the loop waits for the inputs of step `_arrival_next`
        # (`_arrival_on`), the thread an input arrives on computes the steps whose inputs are all
        # there, so that u(k) goes out without waking the loop's thread (docs/components.md,
        # Speed). The loop takes over again for everything else: a grant to ask for, a
        # checkpoint, a restore, the run's end, an error of the component.
        self._arrival_on = False
        self._arrival_next = 0
        self._arrival_busy = False
        self._arrival_error: Optional[BaseException] = None

    def _compute(self, k: int, samples: Dict[Topic, Any]) -> None:
        measured, reference = samples[Topic.STATE].measured, samples[Topic.REFERENCE]
        self._computing = k
        self._apply_events(k)
        result = self._call(k, "step()", self.component.step, k, measured, reference)
        out = self._checked(k, control_values, result, measured, reference)
        self._send(self._publishers[Topic.CONTROL], k, _encode([out], False))
        self._push(k, out)
        self._computing = k + 1

    def _steps(self) -> None:
        for k, samples in self.steps_iter():
            self._compute(k, samples)

    def _data_callback(self, topic: Topic) -> Callable[[zenoh.Sample], None]:
        on_data = super()._data_callback(topic)

        def on_input(sample: zenoh.Sample) -> None:
            on_data(sample)
            self._steps_on_arrival()

        return on_input

    def _input_wakes_loop(self) -> bool:
        return not self._arrival_on

    def _steps_on_arrival(self) -> None:
        """On the thread an input arrived on: the steps whose inputs are all there, while the
        loop waits; the loop is woken for whatever else stands before a step."""
        while True:
            with self._cond:
                k = self._arrival_next
                if not self._arrival_on or self._arrival_busy:
                    return
                try:
                    arrived = self._arrived_step(k) if k < self.steps else None
                except Exception:  # noqa: BLE001 - the run's end or error: the loop raises it
                    arrived = None
                if not isinstance(arrived, dict):
                    if not arrived:  # not just inputs missing: the loop's part
                        self._arrival_on = False
                        self._cond.notify_all()
                    return
                self._arrival_busy = True
            error: Optional[BaseException] = None
            try:
                self._compute(k, arrived)
            except BaseException as e:  # noqa: BLE001 - handed to the loop, which raises it
                error = e
            with self._cond:
                self._arrival_busy = False
                self._arrival_next = k + 1
                if error is not None:
                    self._arrival_error = error
                    self._arrival_on = False
                if not self._arrival_on or self._checkpoint_due():
                    self._cond.notify_all()

    def _await_inputs(self, k: int, missing: List[str], timeout: Optional[float]) -> int:
        core, epoch = self._core, self._loop_epoch
        with self._cond:
            if all(core.has(n, k) for n in missing):
                return k  # they came meanwhile
            self._arrival_next, self._arrival_on, self._arrival_error = k, True, None
        try:
            self._wait(lambda: not self._arrival_on or epoch != core.epoch, timeout,
                       self._inputs_of_step(k, missing))
        finally:
            self._hold_arrivals()
        if self._arrival_error is not None:
            raise self._arrival_error
        return self._arrival_next

    def _hold_arrivals(self) -> None:
        with self._cond:
            self._arrival_on = False
            while self._arrival_busy:
                self._cond.wait(0.1)


class TrajectoryParticipant(ComponentParticipant):
    """A :class:`~skidsim.trajectory.Trajectory` as the trajectory service is: no input, the
    reference of every granted step published in batches on ``reference`` (which the
    controller and the recorder read)."""

    ROLE = "trajectory"
    OUTPUTS = (Topic.REFERENCE,)
    RECORD = Topic.REFERENCE

    def _start(self, scenario: Scenario) -> None:
        self._segments = len(scenario.segments)

    def _steps(self) -> None:
        component, segments = self.component, self._segments
        for k, _ in self.steps_iter():
            self._computing = k
            self._apply_events(k)
            result = self._call(k, "step()", component.step, k)
            self._push(k, self._checked(k, reference_values, result, segments))
            self._computing = k + 1


class PlantParticipant(ComponentParticipant):
    """A :class:`~skidsim.plant.Plant` as the plant service is: at step k it publishes the state
    sample (the true state, the measured one, the environment) on ``state``, waits for u(k),
    has the class integrate to k+1, and publishes its record of k (the sample, the input
    applied) in batches on ``record/state``. The true state and the environment are the
    runner's, kept in its snapshots with the class's."""

    ROLE = "plant"
    INPUTS = {Topic.CONTROL: "controller"}
    OUTPUTS = (Topic.STATE, Topic.STATE_RECORD)
    RECORD = Topic.STATE_RECORD

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.truth: Optional[wire.State] = None
        self.env: Optional[wire.Environment] = None

    def _start(self, scenario: Scenario) -> None:
        if self.config.force_from is not None:
            raise self._fail(None, f"the run has a force federate (`{self.config.force_from}`),"
                                   " whose force only the plant service takes")
        self.truth = wire.State(q=scenario.initial_q, zeta=scenario.initial_zeta)
        self.env = wire.Environment(friction=wire.Friction(*scenario.initial_friction),
                                    disturbance=(0.0, 0.0, 0.0))

    def _own_state(self) -> Any:
        truth, env = self.truth, self.env
        assert truth is not None and env is not None
        return (truth.q, truth.zeta, (env.friction.a1, env.friction.a2), env.disturbance)

    def _set_own_state(self, state: Any) -> None:
        q, zeta, friction, disturbance = state
        self.truth = wire.State(q=q, zeta=zeta)
        self.env = wire.Environment(friction=wire.Friction(*friction), disturbance=disturbance)

    def _on_event(self, event: Any) -> None:
        assert self.env is not None
        if isinstance(event, wire.Terrain):
            self.env = wire.Environment(friction=event.friction,
                                        disturbance=self.env.disturbance)
        elif isinstance(event, wire.Disturbance):
            self.env = wire.Environment(friction=self.env.friction,
                                        disturbance=tuple(event.force))

    def _steps(self) -> None:
        component = self.component
        k = 0
        while k < self.steps:
            self._computing = k
            try:
                # The state of k goes out once k is granted (and the checkpoint of k is taken).
                self._enter_step(k, None, grant=True)
                self._apply_events(k)
                truth, env = self.truth, self.env
                measured = self._checked(k, state_values,
                                         self._call(k, "measure()", component.measure, k, truth))
                sample = wire.StateSample(truth=truth, measured=measured, env=env)
                self.publish(Topic.STATE, k, sample)
                u = self.receive(Topic.CONTROL, k).terms.u
            except RunRestored as restored:
                k = restored.step
                continue
            applied = (u[0], u[1], u[3], u[4])
            result = self._call(k, "step()", component.step, k, applied, truth, env)
            self.truth = self._checked(k, state_values, result)
            self._push(k, wire.PlantRecord(sample=sample, applied=applied, faults=0))
            k += 1


#: The roles a component can take: the base class it must derive from, and its runner.
ROLES: Dict[str, Tuple[Type[Any], Type[ComponentParticipant]]] = {
    "controller": (Controller, ControllerParticipant),
    "plant": (Plant, PlantParticipant),
    "trajectory": (Trajectory, TrajectoryParticipant),
}


def _check(cls: Type[Any], spec: ComponentSpec, scenario_file: Path) -> None:
    """What can be known before the run: the class builds for the scenario, and its state
    survives a snapshot and a restore (else recovery could not be done)."""
    try:
        scenario = Scenario.from_toml(scenario_file.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{scenario_file}: {e}") from None
    try:
        component = cls(scenario)
        component.restore(component.snapshot())
    except (UnitError, ComponentError) as e:
        # A unit's mapping or state, named by the host.
        raise ValueError(str(e)) from None
    except Exception as e:  # noqa: BLE001 - the user's code
        raise ValueError(
            f"`{spec}` cannot be built and snapshot for {scenario_file} ({type(e).__name__}: "
            f"{e}); a component must snapshot its state for recovery: make it picklable, or "
            "define snapshot() and restore()") from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m skidsim.component",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("component", help="FILE.py:CLASS, or FILE.fmu")
    p.add_argument("--role", choices=sorted(ROLES), default="controller")
    p.add_argument("--run-id")
    p.add_argument("--connect", action="append", default=[], help="the time-master's endpoint")
    p.add_argument("--listen", action="append", default=None,
                   help="this participant's own endpoint [tcp/127.0.0.1:0]; under compose "
                        "tls/0.0.0.0:0, so that the others connect to it directly")
    p.add_argument("--join-timeout", type=float, default=30.0)
    p.add_argument("--credentials", help="this participant's credentials folder (secured runs)")
    p.add_argument("--lowlatency", action="store_true")
    p.add_argument("--error-file", type=Path,
                   help="where to write the message of a failure of the component's code")
    p.add_argument("--check", type=Path, metavar="SCENARIO",
                   help="only check that the class loads, builds for SCENARIO and snapshots")
    return p


def _report(message: str, error_file: Optional[Path]) -> None:
    print(f"error: {message}", file=sys.stderr, flush=True)
    if error_file is not None:
        error_file.write_text(message + "\n")


def _exit(code: int, message: str, error_file: Optional[Path]) -> NoReturn:
    _report(message, error_file)
    sys.exit(code)


def _stuck(message: str, error_file: Optional[Path]) -> NoReturn:
    """A call into the component did not return: reported as a failure of its code, then the
    process ends at once (from the watchdog's thread: the call cannot be interrupted)."""
    _report(message, error_file)
    os._exit(1)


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
    listen = {"listen": args.listen} if args.listen else {}
    participant = ROLES[args.role][1](spec, cls, args.run_id, args.connect,
                                      stuck=lambda message: _stuck(message, args.error_file),
                                      join_timeout=args.join_timeout,
                                      credentials=args.credentials, lowlatency=args.lowlatency,
                                      **listen)
    try:
        participant.run()
    except ComponentError as e:
        participant.close()
        _exit(1, str(e), args.error_file)


if __name__ == "__main__":
    main()
