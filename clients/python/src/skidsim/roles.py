"""What the classes of every component role share (docs/components.md): the scenario they are
built for, their snapshot for recovery, the events of the run's log, and the checks of the
numbers they return (:class:`ComponentError` names what is wrong)."""

from __future__ import annotations

import math
import numbers
import pickle
from typing import Any, Optional, Sequence, Tuple

from .errors import ComponentError
from .scenario import Scenario

__all__ = ["Component", "number", "numbers_of"]


class Component:
    """The base of :class:`~skidsim.Controller`, :class:`~skidsim.Plant` and
    :class:`~skidsim.Trajectory`.

    A component must be deterministic: its outputs a function of the scenario, its inputs and
    its own state, so that a run repeats its digest and a restore from a checkpoint computes the
    same steps again (the recorder refuses a second, different output of a step it has)."""

    #: Seconds one call of the runner into the component (``step()``, ``measure()``,
    #: ``event()``, ``snapshot()``, ``restore()``) may take before the runner ends the run
    #: (exit 1, naming the component, the step and the call), or None: no limit. A call that
    #: never returns would otherwise hold the run (:mod:`skidsim.watchdog`); the FMU adapters
    #: set one (:data:`skidsim.fmu.CALL_TIMEOUT`).
    call_timeout: Optional[float] = None

    def __init__(self, scenario: Scenario) -> None:
        #: The run's validated scenario.
        self.scenario = scenario

    def snapshot(self) -> bytes:
        """The component's state at a checkpoint, taken before the step of the checkpoint is
        computed. The default pickles the instance's ``__dict__``; override it (with
        :meth:`restore`) for state that does not pickle, or to keep less."""
        return pickle.dumps(self.__dict__, protocol=4)

    def restore(self, state: bytes) -> None:
        """Sets the state back to a :meth:`snapshot` (after a restart, in a new process)."""
        self.__dict__.clear()
        self.__dict__.update(pickle.loads(state))

    def stuck(self) -> str:
        """What the component is doing while a call exceeds :attr:`call_timeout`, appended to
        the message ("" by default: the call's name says it)."""
        return ""

    def event(self, k: int, event: Any) -> None:
        """An event of the run's log that applies from step k on (``wire.ScheduledEvent.event``),
        called before the step of k; each role says which it takes."""


def number(value: Any, what: str) -> float:
    """``value`` as a finite float; :class:`ComponentError` naming ``what`` otherwise."""
    if type(value) is float and math.isfinite(value):
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ComponentError(f"{what} is {value!r}, not a number")
    v = float(value)
    if not math.isfinite(v):
        raise ComponentError(f"{what} is {v}")
    return v


def numbers_of(values: Any, names: Sequence[str], what: str) -> Tuple[float, ...]:
    """``values`` as finite floats, one for each of ``names``."""
    n = len(names)
    if isinstance(values, (str, bytes)) or not hasattr(values, "__len__"):
        raise ComponentError(f"{what} is {values!r}, not a sequence of {n} numbers")
    if len(values) != n:
        raise ComponentError(f"{what} has {len(values)} values, not {n}")
    return tuple(number(v, name) for v, name in zip(values, names))
