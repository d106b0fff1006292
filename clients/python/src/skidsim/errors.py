"""The exceptions of the skidsim client, in one hierarchy.

Everything the package raises on purpose derives from :class:`SkidsimError`::

    SkidsimError
    ├── WireError (also ValueError)           malformed bytes on the wire
    ├── RunNotFound (also LookupError)        no time-master answered
    ├── InjectionRejected                     the time-master (or the client) refused an event
    │   ├── MalformedInjection                kind "malformed": the request is not understood
    │   ├── UnknownTarget (also ValueError)   kind "unknown_target": no such event or channel
    │   ├── InvalidValue (also ValueError)    kind "invalid": NaN, infinite or out of range
    │   ├── StepInPast                        kind "past": that step is already granted
    │   ├── AfterEnd                          kind "after_end": beyond the run's last step
    │   ├── NotRunning                        kind "not_running": the run finished or failed
    │   └── InjectionForbidden                kind "forbidden": a secured run's access control
    │                                         dropped it (no right to inject)
    ├── ComponentError                        a Python component's code failed: what, at which step
    └── FederateError                         a federate's life in the lockstep
        ├── JoinRefused                       the time-master refused the join or the ready
        ├── RunAborted                        the time-master aborted the run
        ├── MasterGone                        the time-master's liveliness token vanished
        ├── Replaced                          a restore named another instance of this federate
        ├── RunRestored                       the run went back to a checkpoint: loop from .step
        └── Timeout (also TimeoutError)       a wait ran out of time

Client-side checks (NaN, infinities, ranges, unknown noise channels) raise the same classes as
the time-master's replies, with ``client_side = True``, before anything is sent.
"""

from __future__ import annotations

from typing import Optional

__all__ = [
    "SkidsimError",
    "ComponentError",
    "WireError",
    "RunNotFound",
    "InjectionRejected",
    "MalformedInjection",
    "UnknownTarget",
    "InvalidValue",
    "StepInPast",
    "AfterEnd",
    "NotRunning",
    "InjectionForbidden",
    "FederateError",
    "JoinRefused",
    "RunAborted",
    "MasterGone",
    "Replaced",
    "RunRestored",
    "Timeout",
    "rejection_for_kind",
]


class SkidsimError(Exception):
    """Base class of every error the skidsim client raises on purpose."""


class WireError(SkidsimError, ValueError):
    """Bytes that are not a valid message: truncated, trailing bytes, a bad tag, a non-canonical
    integer, invalid UTF-8, a length beyond the limit, another protocol version or run."""


class RunNotFound(SkidsimError, LookupError):
    """No time-master answered on the run's keys within the timeout (wrong run id or endpoint,
    the run has not started yet, or it has already ended)."""


class InjectionRejected(SkidsimError):
    """An injection the time-master refused (or the client refused before sending it).

    Attributes:
        kind: the time-master's rejection kind (``malformed``, ``unknown_target``, ``invalid``,
            ``past``, ``after_end``, ``not_running``).
        message: the human-readable reason.
        client_side: True when the client refused the request without sending it.
    """

    kind: str = ""

    def __init__(self, message: str, *, kind: Optional[str] = None, client_side: bool = False):
        super().__init__(message)
        if kind is not None:
            self.kind = kind
        self.message = message
        self.client_side = client_side


class MalformedInjection(InjectionRejected):
    """The request is not understood (bad JSON, missing field, both at_time and at_step)."""

    kind = "malformed"


class UnknownTarget(InjectionRejected, ValueError):
    """The event type or the noise channel does not exist."""

    kind = "unknown_target"


class InvalidValue(InjectionRejected, ValueError):
    """A value is NaN, infinite or out of its allowed range (friction [0, 5], σ [0, 10],
    force components [-1e5, 1e5] N, times >= 0 s)."""

    kind = "invalid"


class StepInPast(InjectionRejected):
    """The step is already granted: participants may have computed it."""

    kind = "past"


class AfterEnd(InjectionRejected):
    """The step is at or beyond the end of the run."""

    kind = "after_end"


class NotRunning(InjectionRejected):
    """The run has finished or failed: nothing can be injected."""

    kind = "not_running"


class InjectionForbidden(InjectionRejected):
    """A secured run's access control dropped the injection: these credentials have no right
    to inject (e.g. an observer's). Zenoh drops a refused query without a word to its sender, so
    the client concludes it when the time-master answers its status but not the injection."""

    kind = "forbidden"


_KINDS = {
    cls.kind: cls
    for cls in (MalformedInjection, UnknownTarget, InvalidValue, StepInPast, AfterEnd, NotRunning)
}


def rejection_for_kind(kind: str, message: str) -> InjectionRejected:
    """The exception for a rejection kind of the time-master's inject reply (an unknown kind
    gives a plain :class:`InjectionRejected` carrying it)."""
    cls = _KINDS.get(kind)
    if cls is None:
        return InjectionRejected(message, kind=kind)
    return cls(message)


class ComponentError(SkidsimError):
    """A Python component (docs/components.md) raised, returned a wrong value, or cannot keep
    its state: the message names the component, the step and what was wrong. It ends the run
    (exit 1); nothing is retried, as the same code would fail the same way again."""


class FederateError(SkidsimError):
    """A federate could not take part in the lockstep."""


class JoinRefused(FederateError):
    """The time-master refused the join (unknown name, wrong role, run already started,
    protocol version) or the readiness report."""


class RunAborted(FederateError):
    """The time-master aborted the run (a participant vanished, hung or diverged)."""


class MasterGone(FederateError):
    """The time-master's liveliness token disappeared before the end of the run."""


class Replaced(FederateError):
    """The time-master restored the run with another instance of this federate's name (this one
    was taken for lost and replaced): it must stop."""


class RunRestored(FederateError):
    """The run went back to the checkpoint of step :attr:`step` (in epoch :attr:`epoch`), after
    the federate restored its snapshot there (its ``restore`` hook) and passed the readiness
    barrier again. Raised by :meth:`skidsim.Federate.receive` to a loop of its own: continue it
    from ``step`` (every input is delivered again from there; :meth:`~skidsim.Federate.steps_iter`
    does this by itself)."""

    def __init__(self, step: int, epoch: int) -> None:
        super().__init__(f"the run went back to the checkpoint of step {step} (epoch {epoch}): "
                         f"continue the step loop from step {step}")
        self.step = step
        self.epoch = epoch


class Timeout(FederateError, TimeoutError):
    """A wait ran out of time (no grant, no sample, no end of run)."""
