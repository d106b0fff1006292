"""Observe a run and inject events into it: :class:`Run`.

A :class:`Run` is a Zenoh peer of the run (it does not take part in the lockstep, so it never
holds the run up): it reads the time-master's ``status``, follows the participants' progress and
the grants, subscribes to the data topics, and submits events through the ``inject`` queryable.

Injections (``inject_terrain``, ``inject_noise``, ``inject_disturbance``, ``inject_fault``,
``clear_fault``) take ``at_time``
(seconds) or ``at_step``, or neither: then the time-master places the event at the first step not
yet granted, records it in the run's event log and says which. A time becomes a step once, by the
time-master, as ``round(t / dt)`` with halves away from zero (:func:`skidsim.timing.step_of`).
Each call returns the step at which the event applies, or raises the
:class:`~skidsim.errors.InjectionRejected` subclass of the rejection kind.

An injection from a client that is not a blocking federate lands wherever the run happens to be
when it arrives: the run stays reproducible from its event log (``skidsim run --events LOG``),
not from the scenario alone. For an exact step, inject from a :class:`skidsim.Federate`.

When the run goes back to a checkpoint (a participant was lost and replaced), the samples from
the checkpoint's step on are published again, in the next epoch (``header.epoch``): an observer
sees those steps twice. :attr:`Run.epoch` and :attr:`Run.lost` follow the recovery.
"""

from __future__ import annotations

import json
import math
import os
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import (
    Any,
    Callable,
    Dict,
    Iterator,
    List,
    Mapping,
    Optional,
    Sequence,
    Tuple,
    Union,
)

import numpy as np
import zenoh

from . import wire
from .errors import (
    InjectionForbidden,
    InvalidValue,
    MalformedInjection,
    RunNotFound,
    Timeout,
    UnknownTarget,
    WireError,
    rejection_for_kind,
)
from .keys import Keys
from .net import Endpoints, open_session, query_until_answered, undeclare_all
from .wire import (
    Abort,
    Finished,
    Grant,
    Header,
    Lost,
    Progress,
    Recovering,
    Report,
    Restore,
    ScheduledEvent,
    Topic,
)

__all__ = [
    "Run",
    "Status",
    "RunResult",
    "SampleStream",
    "MAX_FRICTION",
    "MAX_SIGMA",
    "MAX_FORCE",
    "NOISE_CHANNELS",
]

#: The allowed ranges of event values (``model/src/limits.rs``, through the binding): friction
#: a1, a2 in [0, MAX_FRICTION], σ in [0, MAX_SIGMA], force components in [-MAX_FORCE, MAX_FORCE] N.
MAX_FRICTION: float = wire.LIMITS["MAX_FRICTION"]
MAX_SIGMA: float = wire.LIMITS["MAX_SIGMA"]
MAX_FORCE: float = wire.LIMITS["MAX_FORCE"]
#: The noise channels an injection may name.
NOISE_CHANNELS: Tuple[str, ...] = tuple(c.value for c in wire.NoiseChannel)


@dataclass(frozen=True)
class Status:
    """The time-master's ``status`` reply."""

    run: str
    #: "barrier", "running", "recovering" (waiting for the replacement of a lost participant),
    #: "restoring" (everyone goes back to the last checkpoint), "finished" or "failed".
    phase: str
    failure: Optional[str]
    #: One more after each restore from a checkpoint (0 from the start).
    epoch: int
    #: The participants lost and not yet replaced.
    lost: List[Lost]
    steps: int
    dt: float
    #: Steps below this are granted.
    granted: int
    participants: List[Report]
    #: The run's event log so far (the scenario's events, then the injected ones).
    events: List[ScheduledEvent]
    #: The JSON reply as received.
    raw: Dict[str, Any] = field(repr=False, compare=False)

    @staticmethod
    def from_json(value: Dict[str, Any]) -> "Status":
        """Parses a ``status`` reply."""
        try:
            return Status(
                run=str(value["run"]),
                phase=str(value["phase"]),
                failure=value["failure"],
                epoch=int(value["epoch"]),
                lost=[wire.LOST.from_json(x) for x in value["lost"]],
                steps=int(value["steps"]),
                dt=float(value["dt"]),
                granted=int(value["granted"]),
                participants=[wire.report_from_json(p) for p in value["participants"]],
                events=wire.scheduled_events_from_json(value["events"]),
                raw=value,
            )
        except (KeyError, TypeError, ValueError) as e:
            raise WireError(f"status reply not understood: {e}") from None

    @property
    def progress(self) -> Dict[str, Progress]:
        """Each participant's latest progress, by name."""
        return {r.name: r.progress for r in self.participants}


@dataclass(frozen=True)
class RunResult:
    """How a run ended, as a client heard it."""

    #: True if the time-master ended it normally (every participant finished).
    completed: bool
    #: Why it failed, if it did.
    failure: Optional[str]
    #: Every participant's final report (empty for a failed run).
    reports: List[Report]
    #: The recorder's digest of the run (SHA-256 of every sample), if a recorder reported one.
    digest: Optional[str]
    #: The run's event log, as far as this client knows it (see :meth:`Run.wait_finished`).
    events: List[ScheduledEvent]


class SampleStream:
    """The samples of one data topic, in arrival order, as ``(header, sample)`` pairs.

    Iterate it, or call :meth:`get`; hellos are skipped, batches split into their samples (each
    with its own step in the header), undecodable messages counted in :attr:`rejected`. An observer gets what is published while it is subscribed: a sample
    published before its subscription reached the publisher is not delivered (join the run as a
    :class:`skidsim.Federate` with inputs to get every step).
    """

    def __init__(self, run: "Run", topic: Topic, callback: Optional[Callable[[Header, Any], None]],
                 maxsize: int) -> None:
        self.topic = topic
        self.rejected = 0
        self._run_id = run.keys.run
        self._codec = wire.DATA_CODECS[topic]
        self._callback = callback
        self._queue: "queue.Queue[Tuple[Header, Any]]" = queue.Queue(maxsize)
        self._sub = run.session.declare_subscriber(
            run.keys.data(topic), zenoh.handlers.Callback(self._on_sample, indirect=True)
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            # An observer holds no key: it trusts the network it reads.
            header, body = wire.decode(wire.unsealed(sample.payload.to_bytes()), self._codec,
                                       self._run_id)
        except WireError:
            self.rejected += 1
            return
        for k, item in wire.samples_of(header, body):
            h = header if k == header.step else wire.Header(header.protocol, header.run,
                                                            header.source, k, header.epoch)
            if self._callback is not None:
                self._callback(h, item)
            else:
                try:
                    self._queue.put_nowait((h, item))
                except queue.Full:
                    self.rejected += 1

    def get(self, timeout: Optional[float] = 10.0) -> Tuple[Header, Any]:
        """The next sample; raises :class:`~skidsim.errors.Timeout` after ``timeout`` s."""
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            raise Timeout(f"no {self.topic.value} sample within {timeout} s") from None

    def __iter__(self) -> Iterator[Tuple[Header, Any]]:
        while True:
            yield self.get(timeout=None)

    def collect(self, n: int, timeout: float = 30.0) -> Tuple["np.ndarray[Any, Any]", "np.ndarray[Any, Any]", "np.ndarray[Any, Any]"]:
        """The next ``n`` samples as numpy arrays: their steps and epochs (shape (n,); a step
        computed again after a restore comes again, in a later epoch) and values (shape (n, m),
        each sample's ``as_array()``, or the force's 3 numbers)."""
        deadline = time.monotonic() + timeout
        steps: List[int] = []
        epochs: List[int] = []
        rows: List[Any] = []
        while len(steps) < n:
            header, body = self.get(timeout=max(0.0, deadline - time.monotonic()))
            steps.append(header.step)
            epochs.append(header.epoch)
            rows.append(body.as_array() if hasattr(body, "as_array") else np.asarray(body))
        return (np.asarray(steps, dtype=np.uint64), np.asarray(epochs, dtype=np.uint64),
                np.vstack(rows))

    def close(self) -> None:
        """Undeclares the subscription."""
        self._sub.undeclare()


def _finite(name: str, v: Any, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise InvalidValue(f"{name} must be a number, not {type(v).__name__}", client_side=True)
    x = float(v)
    if not (math.isfinite(x) and lo <= x <= hi):
        raise InvalidValue(f"{name} = {x} is out of range: allowed [{lo}, {hi}]", client_side=True)
    return x


def _check_time(name: str, t: Optional[float]) -> Optional[float]:
    if t is None:
        return None
    if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)):
        raise InvalidValue(f"{name} must be a number of seconds", client_side=True)
    x = float(t)
    if not (math.isfinite(x) and x >= 0.0):
        raise InvalidValue(f"{name} = {x} must be a finite time >= 0 s", client_side=True)
    return x


def _check_step(name: str, s: Optional[int]) -> Optional[int]:
    if s is None:
        return None
    if isinstance(s, bool) or not isinstance(s, (int, np.integer)):
        raise InvalidValue(f"{name} must be an integer step", client_side=True)
    if not 0 <= int(s) < 1 << 64:
        raise InvalidValue(f"{name} = {s} must be a step >= 0", client_side=True)
    return int(s)


def _when(at_time: Optional[float], at_step: Optional[int], prefix: str = "at") -> Dict[str, Any]:
    t = _check_time(f"{prefix}_time", at_time)
    s = _check_step(f"{prefix}_step", at_step)
    if t is not None and s is not None:
        raise MalformedInjection(f"give {prefix}_time or {prefix}_step, not both", client_side=True)
    out: Dict[str, Any] = {}
    if t is not None:
        out["at_time"] = t
    if s is not None:
        out["at_step"] = s
    return out


def terrain_event(a1: float, a2: float) -> Dict[str, Any]:
    """The JSON event of a terrain change, values checked."""
    return {
        "terrain": {
            "a1": _finite("a1", a1, 0.0, MAX_FRICTION),
            "a2": _finite("a2", a2, 0.0, MAX_FRICTION),
        }
    }


def noise_event(channel: Union[str, wire.NoiseChannel], sigma: float, seed: int) -> Dict[str, Any]:
    """The JSON event of a noise setting, values checked."""
    name = channel.value if isinstance(channel, wire.NoiseChannel) else channel
    if name not in NOISE_CHANNELS:
        raise UnknownTarget(
            f"noise channel {channel!r} does not exist: use one of {', '.join(NOISE_CHANNELS)}",
            client_side=True,
        )
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 1 << 64:
        raise InvalidValue(f"seed = {seed!r} must be an integer in [0, 2^64)", client_side=True)
    return {"noise": {"channel": name, "sigma": _finite("sigma", sigma, 0.0, MAX_SIGMA),
                      "seed": int(seed)}}


def disturbance_event(force: Sequence[float]) -> Dict[str, Any]:
    """The JSON event of a disturbance ε, values checked."""
    f = list(force)
    if len(f) != 3:
        raise InvalidValue(f"force needs 3 components (N), got {len(f)}", client_side=True)
    return {
        "disturbance": {
            "force": [_finite(f"force[{i}]", v, -MAX_FORCE, MAX_FORCE) for i, v in enumerate(f)]
        }
    }


def _non_finite(value: Any) -> Optional[float]:
    """The first NaN or infinity in a JSON-like value, if any."""
    if isinstance(value, float):
        return None if math.isfinite(value) else value
    if isinstance(value, Mapping):
        value = list(value.values())
    if isinstance(value, (list, tuple)):
        for v in value:
            bad = _non_finite(v)
            if bad is not None:
                return bad
    return None


def _payload(request: Union[bytes, str, Mapping[str, Any]]) -> bytes:
    """The bytes of an inject request (a mapping as JSON, keys sorted: equal requests give
    equal bytes). A NaN or an infinity (``1e999`` in JSON text) is an invalid value, refused as
    the time-master refuses one out of range (JSON cannot carry it: its parser would call the
    request malformed)."""
    if isinstance(request, Mapping):
        parsed: Any = request
    else:
        text = request.encode() if isinstance(request, str) else bytes(request)
        try:
            parsed = json.loads(text)
        except ValueError:  # not JSON: the time-master says so
            return text
    bad = _non_finite(parsed)
    if bad is not None:
        raise InvalidValue(f"the request has the number {bad}: values must be finite",
                           client_side=True)
    if isinstance(request, Mapping):
        return json.dumps(request, allow_nan=False, sort_keys=True).encode()
    return text


#: The fault kinds and their target parameter (None: saturation acts on every actuator), as a
#: scenario's ``[[faults]]`` table names them (``model/src/faults.rs``).
FAULT_TARGETS: Dict[str, Optional[str]] = {
    "link-delay": "link", "link-loss": "link", "sensor-stuck": "measurement",
    "sensor-bias": "measurement", "sensor-noise": "measurement", "saturation": None,
    "drive-loss": "side", "joint-limit": "joint",
}  # fmt: skip


def _fault_kind(kind: str) -> Optional[str]:
    """The target parameter of a fault kind; an unknown kind raises UnknownTarget."""
    if kind not in FAULT_TARGETS:
        raise UnknownTarget(
            f"fault kind {kind!r} does not exist: use one of {', '.join(FAULT_TARGETS)}",
            client_side=True,
        )
    return FAULT_TARGETS[kind]


class _Injector:
    """The injections, shared by :class:`Run` and :class:`skidsim.Federate`."""

    session: zenoh.Session
    keys: Keys
    query_timeout: float

    def _ensure_route(self, timeout: float) -> None:
        raise NotImplementedError

    def _check_at(self, at_step: Optional[int]) -> None:
        """A hook: a federate refuses steps below its grant before asking."""

    def _replayed(self, payload: bytes) -> Optional[int]:
        """A hook: the step of an injection this client already made that ``payload`` repeats
        (a federate's loop running again after a restore), or None to send it."""
        return None

    def _injected(self, payload: bytes, step: int) -> None:
        """A hook: the injection ``payload`` was accepted at ``step``."""

    def inject_raw(self, request: Union[bytes, str, Mapping[str, Any]], *,
                   timeout: Optional[float] = None) -> int:
        """Sends an inject request as it is (no client-side checks but for NaN and infinities,
        which JSON cannot carry) and returns the step the event applies at, or raises the
        exception of the time-master's rejection kind.

        Args:
            request: the JSON request, as bytes, text or a mapping (see
                ``protocol/src/inject.rs``).
            timeout: seconds to wait for a reply (default :attr:`query_timeout`).

        Raises:
            RunNotFound: no time-master answered.
            InvalidValue: a NaN or an infinity in the request (``1e999``; client-side).
            InjectionRejected: a subclass per rejection kind.
        """
        payload = _payload(request)
        replayed = self._replayed(payload)
        if replayed is not None:
            return replayed
        return self._send_injection(payload, timeout)

    def _send_injection(self, payload: bytes, timeout: Optional[float]) -> int:
        timeout = self.query_timeout if timeout is None else timeout
        self._ensure_route(timeout)
        # One query only: a retry could inject the event twice.
        replies = list(self.session.get(self.keys.inject, payload=payload, timeout=timeout))
        for reply in replies:
            if reply.ok is None:
                err = reply.err
                text = err.payload.to_string() if err is not None else "error reply"
                raise MalformedInjection(f"the time-master answered with an error: {text}")
            try:
                answer = json.loads(reply.ok.payload.to_bytes())
            except ValueError as e:
                raise WireError(f"inject reply is not JSON: {e}") from None
            if not isinstance(answer, dict):
                raise WireError(f"inject reply is not a JSON object: {answer!r}")
            if answer.get("accepted") is True:
                step = int(answer["step"])
                self._injected(payload, step)
                return step
            raise rejection_for_kind(str(answer.get("kind")), str(answer.get("error")))
        if self._answers_status(timeout):
            raise InjectionForbidden(
                f"the time-master answers {self.keys.status} but not the injection on "
                f"{self.keys.inject}: the run's access control refused it (these credentials "
                "have no right to inject; use an injector's or a federate's)"
            )
        raise RunNotFound(
            f"no time-master answered the injection on {self.keys.inject} within {timeout} s "
            "(has the run ended?)"
        )

    def _answers_status(self, timeout: float) -> bool:
        """Whether the time-master answers a status query: it tells an injection the access
        control dropped (Zenoh says nothing to the sender) from a run that is gone."""
        return any(r.ok is not None for r in self.session.get(self.keys.status, timeout=timeout))

    def inject(self, event: Mapping[str, Any], *, at_time: Optional[float] = None,
               at_step: Optional[int] = None) -> int:
        """Injects an event given as its JSON form (``{"terrain": {"a1": .., "a2": ..}}``,
        ``{"noise": {...}}``, ``{"disturbance": {"force": [..]}}``, ``{"fault": {"kind": ..,
        ...}}`` or ``{"clear_fault": {"kind": .., <target>: ..}}``); returns its step."""
        request: Dict[str, Any] = {"event": dict(event)}
        request.update(_when(at_time, at_step))
        payload = _payload(request)
        replayed = self._replayed(payload)
        if replayed is not None:
            return replayed
        self._check_at(request.get("at_step"))
        return self._send_injection(payload, None)

    def inject_terrain(self, a1: float, a2: float, *, at_time: Optional[float] = None,
                       at_step: Optional[int] = None) -> int:
        """The true terrain friction (a1 lateral, a2 longitudinal, each in [0, 5]) from a time
        or step on; returns the step it applies at.

        Raises:
            InvalidValue: NaN, infinite or out-of-range values (checked before sending) or times.
            MalformedInjection: both ``at_time`` and ``at_step``.
            StepInPast, AfterEnd, NotRunning: the time-master's refusals.
            RunNotFound: no time-master answered.
        """
        return self.inject(terrain_event(a1, a2), at_time=at_time, at_step=at_step)

    def inject_noise(self, channel: Union[str, wire.NoiseChannel], sigma: float, seed: int, *,
                     at_time: Optional[float] = None, at_step: Optional[int] = None,
                     to_time: Optional[float] = None, to_step: Optional[int] = None) -> int:
        """A noise channel's σ (in [0, 10]) and seed from a time or step on (σ = 0 switches it
        off); with ``to_time`` / ``to_step``, a second event switches it off there (σ = 0, same
        seed), as a scenario's ``to`` does. Returns the step the noise starts at.

        ``channel`` is ``"eta1"``, ``"eta2"`` (measured wheel velocities) or ``"eta3r"`` (the
        η3r integration); another raises :class:`~skidsim.errors.UnknownTarget`.
        """
        event = noise_event(channel, sigma, seed)
        end = _when(to_time, to_step, "to")
        start = self.inject(event, at_time=at_time, at_step=at_step)
        if end:
            self._end_event(
                {"noise": dict(event["noise"], sigma=0.0)}, start, end
            )
        return start

    def inject_disturbance(self, force: Sequence[float], *, at_time: Optional[float] = None,
                           at_step: Optional[int] = None, to_time: Optional[float] = None,
                           to_step: Optional[int] = None) -> int:
        """A force disturbance ε = (ε1, ε2, ε3) [N] on the platform rows of the reduced
        equations (docs/model.md §6), each component in [-1e5, 1e5], from a time or step on; with
        ``to_time`` / ``to_step`` it returns to zero there. Returns the step it starts at."""
        event = disturbance_event(force)
        end = _when(to_time, to_step, "to")
        start = self.inject(event, at_time=at_time, at_step=at_step)
        if end:
            self._end_event({"disturbance": {"force": [0.0, 0.0, 0.0]}}, start, end)
        return start

    def inject_fault(self, kind: str, *, at_time: Optional[float] = None,
                     at_step: Optional[int] = None, to_time: Optional[float] = None,
                     to_step: Optional[int] = None, **params: Any) -> int:
        """A simulated fault from a time or step on, its parameters as a scenario's
        ``[[faults]]`` table writes them; with ``to_time`` / ``to_step`` a second event clears it
        there. Returns the step the fault starts at. For example::

            run.inject_fault("link-loss", link="state", probability=0.05, seed=7,
                             at_time=50.0, to_time=60.0)
            run.inject_fault("joint-limit", joint=2, limit=100.0, at_step=90_000)

        Kinds and parameters: ``link-delay`` (link, steps), ``link-loss`` (link, probability,
        seed), ``sensor-stuck`` (measurement), ``sensor-bias`` (measurement, bias),
        ``sensor-noise`` (measurement, sigma, seed), ``saturation`` (limit), ``drive-loss``
        (side), ``joint-limit`` (joint, limit); ``link`` is ``"state"`` or ``"control"``,
        ``measurement`` a state entry (``"x"`` … ``"dq2"``), ``side`` ``"left"`` or ``"right"``.

        Raises:
            UnknownTarget: an unknown kind (checked before sending).
            InvalidValue: a missing, extra or out-of-range parameter (the time-master's check).
            MalformedInjection, StepInPast, AfterEnd, NotRunning, RunNotFound: as the others.
        """
        target = _fault_kind(kind)
        end = _when(to_time, to_step, "to")
        start = self.inject({"fault": dict(params, kind=kind)}, at_time=at_time,
                            at_step=at_step)
        if end:
            clear = {"kind": kind} if target is None else {"kind": kind, target: params.get(target)}
            self._end_event({"clear_fault": clear}, start, end)
        return start

    def clear_fault(self, kind: str, *, at_time: Optional[float] = None,
                    at_step: Optional[int] = None, **target: Any) -> int:
        """Ends the fault of a kind and target (``link=``, ``measurement=``, ``side=`` or
        ``joint=``; none for ``saturation``) from a time or step on; returns its step."""
        _fault_kind(kind)
        return self.inject({"clear_fault": dict(target, kind=kind)}, at_time=at_time,
                           at_step=at_step)

    def _end_event(self, event: Dict[str, Any], start: int, end: Dict[str, Any]) -> None:
        request: Dict[str, Any] = {"event": event}
        request.update(end)
        step = self.inject_raw(request)
        if step <= start:
            raise InvalidValue(
                f"the end (step {step}) is not after the start (step {start}); "
                "both events were injected",
                client_side=True,
            )


class Run(_Injector):
    """A client of one run: observe it and inject events.

    Args:
        run_id: the run's id (``--run-id`` of its services).
        endpoint: the time-master's Zenoh endpoint(s), e.g. ``"tcp/127.0.0.1:7447"``.
        listen: where this peer listens (default: a free loopback port).
        lowlatency: Zenoh's low-latency transport (every peer of the run must agree).
        query_timeout: seconds to wait for the time-master to answer a query.
        session: an open Zenoh session to use instead of opening one (it is not closed here).
        credentials: for a secured run, this client's credentials folder (``DIR/injector`` to
            inject, ``DIR/observer`` to only read; see :mod:`skidsim.net`).
        config_file: a Zenoh JSON5 file to start the session's configuration from.
        mode: ``"client"`` to reach the run through the router ``endpoint`` names (a host behind
            a router, docs/hosts.md), ``"peer"`` otherwise.

    Use it as a context manager, or call :meth:`close`.
    """

    def __init__(self, run_id: str, endpoint: Endpoints, *,
                 listen: Endpoints = ("tcp/127.0.0.1:0",), lowlatency: bool = False,
                 query_timeout: float = 5.0, session: Optional[zenoh.Session] = None,
                 credentials: Optional[Union[str, "os.PathLike[str]"]] = None,
                 config_file: Optional[str] = None, mode: str = "peer") -> None:
        self.keys = Keys(run_id)
        self.query_timeout = query_timeout
        self._owns_session = session is None
        self.session = session if session is not None else open_session(
            endpoint, listen, lowlatency=lowlatency, credentials=credentials,
            config_file=config_file, mode=mode,
        )
        self._cond = threading.Condition()
        self._progress: Dict[str, Progress] = {}
        self._progress_epoch: Dict[str, int] = {}
        self._granted = 0
        self._grants = 0
        self._epoch = 0
        self._lost: List[Lost] = []
        self._end: Optional[Union[Finished, Abort]] = None
        self._log: List[ScheduledEvent] = []
        self._log_from_grants: Dict[int, ScheduledEvent] = {}
        self._routed = False
        self._subs = [
            self.session.declare_subscriber(
                self.keys.grant, zenoh.handlers.Callback(self._on_grant, indirect=True)
            ),
            self.session.declare_subscriber(
                self.keys.progress_all, zenoh.handlers.Callback(self._on_progress, indirect=True)
            ),
        ]

    # -- callbacks (Zenoh's threads) --

    def _on_grant(self, sample: zenoh.Sample) -> None:
        try:
            header, msg = wire.decode(wire.unsealed(sample.payload.to_bytes()),
                                      wire.MASTER_MESSAGE, self.keys.run)
        except WireError:
            return
        if header.source != wire.MASTER_NAME:
            return
        with self._cond:
            if isinstance(msg, Restore) and msg.point.epoch > self._epoch:
                # The run goes back to a checkpoint: grants start again from its step.
                self._epoch = msg.point.epoch
                self._granted = msg.point.step
                self._lost = []
                if len(msg.point.events) >= len(self._log):
                    self._log = list(msg.point.events)
            elif isinstance(msg, Recovering):
                self._lost = list(msg.lost)
            elif isinstance(msg, Grant) and header.epoch >= self._epoch:
                if header.epoch > self._epoch:
                    self._epoch, self._granted = header.epoch, msg.horizon
                self._granted = max(self._granted, msg.horizon)
                self._grants += 1
                for i, e in enumerate(msg.events):
                    self._log_from_grants[msg.first_event + i] = e
            elif isinstance(msg, (Finished, Abort)) and self._end is None:
                self._end = msg
            self._cond.notify_all()

    def _on_progress(self, sample: zenoh.Sample) -> None:
        name = Keys.last_chunk(str(sample.key_expr))
        try:
            header, p = wire.decode(wire.unsealed(sample.payload.to_bytes()), wire.PROGRESS,
                                    self.keys.run)
        except WireError:
            return
        if header.source != name:
            return
        with self._cond:
            if header.epoch < self._progress_epoch.get(name, 0):
                return  # sent before a restore this participant already made
            self._progress_epoch[name] = header.epoch
            self._progress[name] = p
            self._cond.notify_all()

    # -- queries --

    def status(self, timeout: Optional[float] = None) -> Status:
        """The run's status from the time-master, retrying until it answers.

        Raises:
            RunNotFound: no time-master answered within ``timeout`` s (default
                :attr:`query_timeout`).
            WireError: the reply is not a status.
        """
        timeout = self.query_timeout if timeout is None else timeout
        data = query_until_answered(self.session, self.keys.status, run=self.keys.run,
                                    timeout=timeout)
        try:
            value = json.loads(data)
        except ValueError as e:
            raise WireError(f"reply on {self.keys.status} is not JSON: {e}") from None
        if not isinstance(value, dict):
            raise WireError(f"reply on {self.keys.status} is not a JSON object: {value!r}")
        status = Status.from_json(value)
        with self._cond:
            self._routed = True
            if len(status.events) >= len(self._log):
                self._log = list(status.events)
            if status.epoch > self._epoch:
                self._epoch, self._granted = status.epoch, status.granted
            elif status.epoch == self._epoch:
                self._granted = max(self._granted, status.granted)
        return status

    def _ensure_route(self, timeout: float) -> None:
        if not self._routed:
            self.status(timeout)

    def wait_for_phase(self, phases: Sequence[str], timeout: float = 30.0,
                       poll: float = 0.02) -> Status:
        """Polls the status until its phase is one of ``phases``; returns that status.

        Raises:
            RunNotFound: the time-master never answered.
            Timeout: it answered, but not with one of those phases in time.
        """
        deadline = time.monotonic() + timeout
        status = self.status(timeout)
        while status.phase not in phases:
            if time.monotonic() >= deadline:
                raise Timeout(f"run `{self.keys.run}` still in phase {status.phase!r} after "
                              f"{timeout} s (waiting for {list(phases)})")
            time.sleep(poll)
            status = self.status(max(0.1, deadline - time.monotonic()))
        return status

    def wait_started(self, timeout: float = 30.0) -> Status:
        """Waits until every participant passed the readiness barrier (phase ``running``, or
        already ``finished``/``failed``); returns the status."""
        return self.wait_for_phase(("running", "finished", "failed"), timeout)

    def progress(self) -> Dict[str, Progress]:
        """Each participant's latest progress heard on ``ctl/progress/*`` (a heartbeat arrives
        about every 50 ms), by name."""
        with self._cond:
            return dict(self._progress)

    @property
    def granted(self) -> int:
        """The latest grant horizon heard (steps below it may be computed; after a restore, it
        starts again from the checkpoint's step)."""
        with self._cond:
            return self._granted

    @property
    def epoch(self) -> int:
        """The run's epoch as heard: one more after each restore from a checkpoint."""
        with self._cond:
            return self._epoch

    @property
    def lost(self) -> List[Lost]:
        """The participants the time-master last said it waits to replace (empty once the
        restore began)."""
        with self._cond:
            return list(self._lost)

    def event_log(self, timeout: Optional[float] = None) -> List[ScheduledEvent]:
        """The run's event log, from the time-master's status."""
        return self.status(timeout).events

    def subscribe(self, topic: Union[Topic, str], callback: Optional[Callable[[Header, Any], None]] = None,
                  *, maxsize: int = 1 << 20) -> SampleStream:
        """Subscribes to a data topic (``state``, ``reference``, ``control``, ``force``).

        Samples arrive as the wire types (:class:`~skidsim.wire.StateSample`,
        :class:`~skidsim.wire.Reference`, :class:`~skidsim.wire.ControllerOutput`, a 3-tuple for
        a force); each has ``as_array()`` for numpy. With ``callback``, each ``(header, sample)``
        is handed to it on Zenoh's thread (keep it short); otherwise they queue in the stream.
        """
        return SampleStream(self, Topic(topic), callback, maxsize)

    def _known_log(self) -> List[ScheduledEvent]:
        log = list(self._log)
        i = len(log)
        while i in self._log_from_grants:
            log.append(self._log_from_grants[i])
            i += 1
        return log

    def wait_finished(self, timeout: float = 600.0) -> RunResult:
        """Waits for the end of the run, heard on ``ctl/grant`` (``Finished`` or ``Abort``).

        The event log is the last status's log extended by the events of the grants heard
        since (they are numbered, so nothing is counted twice); call :meth:`status` (or
        :meth:`wait_started`) once while the run is on so the log's start is known.

        Raises:
            Timeout: the run did not end within ``timeout`` s.
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._end is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise Timeout(f"run `{self.keys.run}` did not end within {timeout} s")
                self._cond.wait(min(left, 0.5))
            end = self._end
            log = self._known_log()
        if isinstance(end, Finished):
            return RunResult(True, None, list(end.reports), end.digest, log)
        return RunResult(False, end.reason, [], None, log)

    def close(self) -> None:
        """Undeclares the subscriptions and closes the session if this client opened it."""
        undeclare_all(self._subs)
        self._subs = []
        if self._owns_session and not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> "Run":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
