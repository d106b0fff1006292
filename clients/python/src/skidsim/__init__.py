"""skidsim: Python clients of skidsim's distributed co-simulation (Eclipse Zenoh 1.x).

* :class:`Run` observes a run (status, progress, samples, the end and its digest) and injects
  terrain changes, sensor noise and force disturbances through the time-master.
* :class:`Federate` joins the lockstep as a (blocking) member: it advances the run step by step,
  injects events at exact steps, reads every sample, publishes its own, sends its snapshots at
  the run's checkpoints and goes back to one when the run recovers from a lost participant;
  :class:`ForceFederate` publishes a disturbance force at every step.
* :class:`Controller`, :class:`Plant` and :class:`Trajectory` are a control law, a plant
  model and a reference of your own in the place of that service (``skidsim run SCENARIO
  --controller/--plant/--trajectory FILE.py:CLASS``; :mod:`skidsim.component` runs them,
  docs/components.md); each gets the run's :class:`Scenario`. :mod:`skidsim.fmu` hosts an FMI
  2.0 co-simulation unit in the controller's or the plant's place (``--controller unit.fmu``).
* :mod:`skidsim.wire` is the bincode wire format; :mod:`skidsim.errors` the exceptions;
  :mod:`skidsim.launch` starts a run's services on this machine; :mod:`skidsim.timing` the
  seconds-to-step rule; :mod:`skidsim.campaign` runs fault-experiment campaigns (faults × seeds ×
  terrains, many ``skidsim run`` at once, a table of outcomes).
* :func:`load` reads a run's output folder as a pandas (or polars) data frame.
"""

from . import errors, wire
from .client import Run, RunResult, SampleStream, Status
from .controller import Controller
from .errors import (
    AfterEnd,
    ComponentError,
    FederateError,
    InjectionForbidden,
    InjectionRejected,
    InvalidValue,
    JoinRefused,
    MalformedInjection,
    MasterGone,
    NotRunning,
    Replaced,
    RunAborted,
    RunNotFound,
    RunRestored,
    SkidsimError,
    StepInPast,
    Timeout,
    UnknownTarget,
    WireError,
)
from .federate import Federate, ForceFederate
from .frames import load, load_summary
from .launch import LocalRun
from .plant import Plant
from .scenario import Scenario
from .timing import step_of, time_of
from .trajectory import Trajectory
from .wire import NoiseChannel, Topic

__version__ = "0.1.0"


def __getattr__(name: str) -> object:
    """``skidsim.campaign`` on first use, not at import: ``python -m skidsim.campaign`` must find
    it not yet imported (else runpy warns), and the campaign runner is not needed by clients."""
    if name == "campaign":
        import importlib

        return importlib.import_module(".campaign", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "Run",
    "RunResult",
    "SampleStream",
    "Status",
    "Federate",
    "ForceFederate",
    "Controller",
    "Plant",
    "Trajectory",
    "ComponentError",
    "Scenario",
    "LocalRun",
    "load",
    "load_summary",
    "NoiseChannel",
    "Topic",
    "step_of",
    "time_of",
    "campaign",
    "errors",
    "wire",
    "SkidsimError",
    "WireError",
    "RunNotFound",
    "InjectionForbidden",
    "InjectionRejected",
    "MalformedInjection",
    "UnknownTarget",
    "InvalidValue",
    "StepInPast",
    "AfterEnd",
    "NotRunning",
    "FederateError",
    "JoinRefused",
    "RunAborted",
    "MasterGone",
    "Replaced",
    "RunRestored",
    "Timeout",
]
