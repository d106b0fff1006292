"""Federates: Python participants of the lockstep.

A :class:`Federate` joins a run as a member (the time-master must expect it:
``--participants ...,NAME=federate``), passes the readiness barrier, reports its progress every
50 ms from a background thread (that is also its heartbeat: a participant silent for 1.5 s fails
the run), and leaves with :meth:`Federate.finish`.

A **blocking** federate (the default) holds every grant at the step it requests: after the
barrier the run waits at step 0 until :meth:`Federate.advance_to` asks for more. Events it
injects at a step at or beyond its current grant are therefore applied at exactly that step in
every repetition of the run (the run stays bit-deterministic); the time-master records them in
its event log like any other.

A federate may subscribe to data topics (``inputs``) and read every sample of every step in order
(:meth:`Federate.receive`, :meth:`Federate.steps`), and publish on ``outputs``. A
:class:`ForceFederate` publishes a disturbance force ε for every step, computed in Python from
the previous step's state: the plant of a time-master started with ``--force-federate NAME``
waits for it at every step and applies it on the platform rows.
"""

from __future__ import annotations

import math
import re
import threading
import time
from typing import (
    Any,
    Callable,
    Dict,
    Iterator,
    List,
    Mapping,
    Optional,
    Sequence,
    Set,
    Tuple,
    Union,
)

import zenoh

from . import wire
from .client import MAX_FORCE, _Injector
from .errors import (
    FederateError,
    JoinRefused,
    MasterGone,
    RunAborted,
    RunNotFound,
    StepInPast,
    Timeout,
    InvalidValue,
    WireError,
)
from .keys import Keys, check_name
from .net import Endpoints, open_session
from .wire import (
    Abort,
    Barrier,
    Finished,
    Grant,
    HeaderPrefix,
    Progress,
    Report,
    Role,
    RunConfig,
    ScheduledEvent,
    Topic,
)

__all__ = ["Federate", "ForceFederate", "DEFAULT_SOURCES", "HEARTBEAT_SECONDS"]

#: Who publishes each topic in a standard run.
DEFAULT_SOURCES: Dict[Topic, str] = {
    Topic.STATE: "plant",
    Topic.REFERENCE: "trajectory",
    Topic.CONTROL: "controller",
    Topic.STATE_RECORD: "plant",
    Topic.CONTROL_RECORD: "controller",
}
#: How often progress (the heartbeat) is published.
HEARTBEAT_SECONDS = 0.05
#: Extra room beyond two windows for the last samples of a batch.
_BATCH_SLACK = 1024
#: How often hellos are sent at the barrier.
_TICK = 0.02


def _dt_of(scenario_toml: str) -> Optional[float]:
    try:
        import tomllib  # Python >= 3.11

        return float(tomllib.loads(scenario_toml)["dt"])
    except ImportError:
        m = re.search(r"^\s*dt\s*=\s*([-+0-9.eE_]+)", scenario_toml, re.MULTILINE)
        return float(m.group(1).replace("_", "")) if m else None
    except Exception:  # noqa: BLE001 - the services validated it; this is informative only
        return None


def _all_finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, tuple):
        return all(_all_finite(v) for v in value)
    if hasattr(value, "__dataclass_fields__"):
        return all(_all_finite(getattr(value, f)) for f in value.__dataclass_fields__)
    return True


class Federate(_Injector):
    """A Python member of a run's lockstep.

    Args:
        name: the participant name the time-master expects (``NAME=federate``).
        run: the run id.
        endpoint: the time-master's endpoint(s), e.g. ``"tcp/127.0.0.1:7447"``.
        blocking: hold the grants at the requested step (see the module's documentation).
        inputs: data topics to read, as a mapping topic → expected source, or a list of topics
            with their usual sources (:data:`DEFAULT_SOURCES`). The barrier waits until a hello
            of each arrived, so every sample from step 0 on is delivered.
        outputs: data topics this federate publishes (it sends their hellos at the barrier).
        join_timeout: seconds to wait for the time-master's answer and for the barrier.
        stall_timeout: seconds without any news before a wait gives up.
        query_timeout: seconds to wait for a reply to an injection.
        listen, lowlatency: the Zenoh session's settings (:func:`skidsim.net.zenoh_config`).
        session: an open Zenoh session to use (not closed here).

    Use ``with Federate(...) as fed:`` (joins and passes the barrier; leaves with
    :meth:`finish` on a normal exit, or just closes on an exception, which fails the run) or call
    :meth:`start` and :meth:`finish` / :meth:`close` yourself.
    """

    def __init__(self, name: str, run: str, endpoint: Endpoints, blocking: bool = True, *,
                 inputs: Union[Mapping[Union[Topic, str], str], Sequence[Union[Topic, str]]] = (),
                 outputs: Sequence[Union[Topic, str]] = (), join_timeout: float = 30.0,
                 stall_timeout: float = 30.0, query_timeout: float = 5.0,
                 listen: Endpoints = ("tcp/127.0.0.1:0",), lowlatency: bool = False,
                 session: Optional[zenoh.Session] = None) -> None:
        self.name = check_name(name, "federate name")
        self.keys = Keys(run)
        self.blocking = bool(blocking)
        if isinstance(inputs, Mapping):
            self.inputs: Dict[Topic, str] = {Topic(t): s for t, s in inputs.items()}
        else:
            self.inputs = {}
            for t in inputs:
                topic = Topic(t)
                if topic not in DEFAULT_SOURCES:
                    raise ValueError(f"give the source of {topic.value} (inputs={{topic: source}})")
                self.inputs[topic] = DEFAULT_SOURCES[topic]
        self.outputs: List[Topic] = [Topic(t) for t in outputs]
        self.join_timeout = join_timeout
        self.stall_timeout = stall_timeout
        self.query_timeout = query_timeout
        self._endpoint = endpoint
        self._listen = listen
        self._lowlatency = lowlatency
        self._given_session = session
        self.session: zenoh.Session = session  # type: ignore[assignment]
        self._prefix = HeaderPrefix(run, self.name)

        self._cond = threading.Condition()
        self._config: Optional[RunConfig] = None
        self._horizon = 0
        self._grants = 0
        self._barrier_heard = False
        self._events: List[ScheduledEvent] = []
        self._next_event_index = 0
        self._end: Optional[Union[Finished, Abort]] = None
        self._error: Optional[FederateError] = None
        self._master_gone = False
        self._heard: Set[Topic] = set()
        self._buffers: Dict[Topic, Dict[int, Any]] = {t: {} for t in self.inputs}
        self._consumed: Dict[Topic, int] = {t: 0 for t in self.inputs}
        self._last_news = time.monotonic()
        self._rejections: Dict[str, int] = {}

        # What the heartbeat reports (plain attributes: each read is atomic under the GIL).
        self._next_step = 0
        self._request: Optional[int] = None
        self._finished = False
        self._rejected = 0

        self._publishers: Dict[Topic, zenoh.Publisher] = {}
        self._progress_pub: Optional[zenoh.Publisher] = None
        self._subs: List[Any] = []
        self._token: Optional[zenoh.LivelinessToken] = None
        self._stop = threading.Event()
        self._heartbeat: Optional[threading.Thread] = None
        self._joined = False
        self._started = False
        self._closed = False

    # ------------------------------------------------------------------------------------
    # Properties

    @property
    def config(self) -> RunConfig:
        """The run's configuration, sent by the time-master at the join."""
        if self._config is None:
            raise FederateError("not joined yet: call join() or start()")
        return self._config

    @property
    def steps(self) -> int:
        """The number of steps of the run."""
        return self.config.steps

    @property
    def dt(self) -> Optional[float]:
        """The control period of the run's scenario [s]."""
        return _dt_of(self.config.scenario_toml)

    @property
    def horizon(self) -> int:
        """The latest grant: steps below it may be computed by the run's participants."""
        with self._cond:
            return self._horizon

    @property
    def events(self) -> List[ScheduledEvent]:
        """Every event of the run's log known so far (the scenario's, then those the grants
        delivered), in log order."""
        with self._cond:
            return list(self._events)

    @property
    def rejected(self) -> Dict[str, int]:
        """Messages rejected so far, by reason."""
        with self._cond:
            return dict(self._rejections)

    # ------------------------------------------------------------------------------------
    # Zenoh callbacks (they run on Zenoh's threads: short, and never raise)

    def _reject(self, reason: str) -> None:
        self._rejections[reason] = self._rejections.get(reason, 0) + 1
        self._rejected += 1

    def _on_grant(self, sample: zenoh.Sample) -> None:
        try:
            header, msg = wire.decode(sample.payload.to_bytes(), wire.MASTER_MESSAGE, self.keys.run)
        except WireError:
            with self._cond:
                self._reject("undecodable")
            return
        with self._cond:
            self._last_news = time.monotonic()
            if header.source != wire.MASTER_NAME:
                self._reject("unexpected source")
                return
            if isinstance(msg, Barrier):
                self._barrier_heard = True
            elif isinstance(msg, Grant):
                if msg.first_event != self._next_event_index:
                    self._error = self._error or RunAborted(
                        f"event log out of order: expected event {self._next_event_index}, "
                        f"the grant starts at {msg.first_event}"
                    )
                else:
                    self._next_event_index += len(msg.events)
                    self._events.extend(msg.events)
                self._horizon = max(self._horizon, msg.horizon)
                self._grants += 1
                if not self.inputs:
                    # Nothing to compute per step: every granted step is done.
                    self._next_step = max(self._next_step, self._horizon)
            elif isinstance(msg, (Finished, Abort)):
                if self._end is None:
                    self._end = msg
            self._cond.notify_all()

    def _on_master_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            with self._cond:
                self._master_gone = True
                self._cond.notify_all()

    def _data_callback(self, topic: Topic) -> Callable[[zenoh.Sample], None]:
        codec = wire.DATA_CODECS[topic]
        source = self.inputs[topic]

        def on_data(sample: zenoh.Sample) -> None:
            try:
                header, body = wire.decode(sample.payload.to_bytes(), codec, self.keys.run)
            except WireError:
                with self._cond:
                    self._reject("undecodable")
                return
            with self._cond:
                self._last_news = time.monotonic()
                if header.source != source:
                    self._reject("unexpected source")
                    return
                if body is wire.HELLO:
                    self._heard.add(topic)
                    self._cond.notify_all()
                    return
                consumed = self._consumed[topic]
                window = self._config.window if self._config else 1
                steps = self._config.steps if self._config else 0
                buf = self._buffers[topic]
                for k, item in wire.samples_of(header, body):
                    if k < consumed:
                        self._reject("from the past")
                    elif k >= steps:
                        self._reject("out of range")
                    elif k >= consumed + 2 * max(window, 1) + _BATCH_SLACK:
                        self._reject("too far ahead")
                    elif k in buf:
                        self._reject("duplicate")
                    elif not _all_finite(item):
                        self._reject("invalid values")
                    else:
                        buf[k] = item
                self._cond.notify_all()

        return on_data

    # ------------------------------------------------------------------------------------
    # Joining and the barrier

    def _query_until_answered(self, key: str, payload: bytes, codec: wire.Codec[Any],
                              timeout: float) -> Any:
        deadline = time.monotonic() + timeout
        while True:
            for reply in self.session.get(key, payload=payload, timeout=0.5):
                if reply.ok is None:
                    err = reply.err
                    raise JoinRefused(err.payload.to_string() if err is not None else "error reply")
                try:
                    return wire.decode(reply.ok.payload.to_bytes(), codec, self.keys.run)[1]
                except WireError as e:
                    raise FederateError(f"reply on {key}: {e}") from None
            if time.monotonic() >= deadline:
                raise RunNotFound(
                    f"no time-master of run `{self.keys.run}` answered on {key} within "
                    f"{timeout} s (is it running, with the same run id and endpoint?)"
                )
            time.sleep(_TICK)

    def _declare_inputs(self) -> None:
        for topic in self.inputs:
            self._subs.append(self.session.declare_subscriber(
                self.keys.data(topic),
                zenoh.handlers.Callback(self._data_callback(topic), indirect=True),
            ))

    def join(self) -> RunConfig:
        """Opens the session, subscribes, declares the liveliness token and joins; returns the
        run's configuration.

        Raises:
            RunNotFound: no time-master answered within ``join_timeout``.
            JoinRefused: the time-master refused (unknown name, role, run already started).
        """
        if self._joined:
            return self.config
        if self.session is None:
            self.session = open_session(self._endpoint, self._listen, lowlatency=self._lowlatency)
        try:
            self._subs.append(self.session.liveliness().declare_subscriber(
                self.keys.master_alive,
                zenoh.handlers.Callback(self._on_master_alive, indirect=True),
            ))
            self._declare_inputs()
            self._subs.append(self.session.declare_subscriber(
                self.keys.grant, zenoh.handlers.Callback(self._on_grant, indirect=True)
            ))
            self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))
            request = wire.encode(
                wire.Header(wire.PROTOCOL_VERSION, self.keys.run, self.name, 0),
                wire.JoinRequest(Role.FEDERATE, self.blocking),
                wire.JOIN_REQUEST,
            )
            reply = self._query_until_answered(self.keys.join, request, wire.JOIN_REPLY,
                                               self.join_timeout)
            if isinstance(reply, wire.JoinRefusedReply):
                raise JoinRefused(reply.reason)
            config: RunConfig = reply.config
            with self._cond:
                self._config = config
                self._events = list(config.events)
                self._next_event_index = len(config.events)
            for topic in self.outputs:
                self._publishers[topic] = self.session.declare_publisher(
                    self.keys.data(topic),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    express=True,
                )
            # Heartbeats never block (a lost one is repeated 50 ms later): a blocked publisher
            # could hold up this process while a peer waits for it.
            self._progress_pub = self.session.declare_publisher(
                self.keys.progress(self.name),
                congestion_control=zenoh.CongestionControl.DROP,
                express=True,
            )
            self._joined = True
            self._heartbeat = threading.Thread(target=self._heartbeat_loop,
                                               name=f"skidsim-heartbeat-{self.name}", daemon=True)
            self._heartbeat.start()
            self._after_join()
        except BaseException:
            self.close()
            raise
        return config

    def _after_join(self) -> None:
        """A hook for subclasses, called once the configuration is known."""

    def _progress(self) -> Progress:
        return Progress(next_step=self._next_step, request=self._request,
                        finished=self._finished, rejected=self._rejected, digest=None)

    def _publish_progress(self) -> None:
        if self._progress_pub is None:
            return
        p = self._progress()
        self._progress_pub.put(self._prefix.message(p.next_step, wire.PROGRESS.encode_body(p)))

    def _heartbeat_loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._publish_progress()
            except Exception:  # noqa: BLE001 - the session is closing
                break
            self._stop.wait(HEARTBEAT_SECONDS)

    def _raise_if_over(self) -> None:
        """Raises if the run ended, failed, or the master is gone (call with the lock held)."""
        if self._error is not None:
            raise self._error
        if isinstance(self._end, Abort):
            raise RunAborted(f"the run was aborted: {self._end.reason}")
        if isinstance(self._end, Finished):
            raise FederateError("the run has already ended")
        if self._master_gone:
            raise MasterGone("the time-master is gone")

    def barrier(self, timeout: Optional[float] = None) -> None:
        """Passes the readiness barrier: publishes hellos on every output until the first grant,
        and reports ready once the master's barrier message and a hello of every input arrived.

        Raises:
            Timeout: the barrier was not passed within ``timeout`` (default ``join_timeout``).
            JoinRefused: the ready report was refused.
            RunAborted, MasterGone: the run failed meanwhile.
        """
        if self._started:
            return
        self.join()
        timeout = self.join_timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        hello = {t: self._prefix.message(0, wire.DATA_CODECS[t].encode_body(wire.HELLO))
                 for t in self.outputs}
        reported = False
        while True:
            for t, pub in self._publishers.items():
                pub.put(hello[t])
            with self._cond:
                end = time.monotonic() + _TICK
                while self._grants == 0 and time.monotonic() < end:
                    self._raise_if_over()
                    self._cond.wait(max(0.0, end - time.monotonic()))
                self._raise_if_over()
                if self._grants > 0:
                    break
                ready = self._barrier_heard and all(t in self._heard for t in self.inputs)
            if ready and not reported:
                msg = wire.encode(wire.Header(wire.PROTOCOL_VERSION, self.keys.run, self.name, 0),
                                  None, wire.READY_REQUEST)
                ack = self._query_until_answered(self.keys.ready, msg, wire.READY_REPLY,
                                                 max(0.5, deadline - time.monotonic()))
                if not ack.ok:
                    raise JoinRefused(f"ready refused: {ack.error}")
                reported = True
            if time.monotonic() > deadline:
                with self._cond:
                    missing = [t.value for t in self.inputs if t not in self._heard]
                    heard_master = self._barrier_heard
                raise Timeout(
                    f"`{self.name}` did not pass the readiness barrier within {timeout} s "
                    f"(inputs not heard: {missing}, master heard: {heard_master})"
                )
        self._started = True
        self._on_started()

    def _on_started(self) -> None:
        """A hook for subclasses, called once right after the barrier."""

    def start(self) -> "Federate":
        """:meth:`join` then :meth:`barrier`; returns self."""
        self.join()
        self.barrier()
        return self

    # ------------------------------------------------------------------------------------
    # In the run

    def _wait(self, predicate: Callable[[], bool], timeout: Optional[float], what: str) -> None:
        """Waits (lock held) until ``predicate``; Timeout after ``timeout`` s overall, or after
        ``stall_timeout`` s without any message."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not predicate():
            self._raise_if_over()
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                raise Timeout(f"`{self.name}`: no {what} within {timeout} s")
            if now - self._last_news > self.stall_timeout:
                raise Timeout(f"`{self.name}`: no message for {self.stall_timeout} s waiting for {what}")
            self._cond.wait(0.1 if deadline is None else min(0.1, max(0.0, deadline - now)))

    def advance_to(self, step: int, timeout: Optional[float] = None) -> int:
        """Asks to be granted up to ``step`` (exclusive: steps below it may be computed) and
        waits until a grant with a horizon >= ``step`` arrives; returns the horizon.

        The run's last step is ``steps - 1``; ``advance_to(steps)`` lets the run go to its end.
        """
        if not self._started:
            raise FederateError("call start() (join and barrier) first")
        if isinstance(step, bool) or not isinstance(step, int) or step < 0:
            raise ValueError(f"step {step!r} must be an integer >= 0")
        step = min(step, self.steps)
        with self._cond:
            if self._request is None or step > self._request:
                self._request = step
        self._publish_progress()
        with self._cond:
            self._wait(lambda: self._horizon >= step, timeout, f"grant up to step {step}")
            return self._horizon

    def wait_grant(self, step: int, timeout: Optional[float] = None) -> int:
        """Waits until step ``step`` is granted (horizon > step), without requesting anything;
        returns the horizon."""
        with self._cond:
            self._wait(lambda: self._horizon > step, timeout, f"a grant for step {step}")
            return self._horizon

    def _check_at(self, at_step: Optional[int]) -> None:
        if at_step is not None:
            h = self.horizon
            if at_step < h:
                raise StepInPast(
                    f"step {at_step} is already granted (horizon {h}): inject at {h} or later",
                    client_side=True,
                )

    def _ensure_route(self, timeout: float) -> None:
        if not self._joined:
            raise FederateError("call join() or start() before injecting")

    def receive(self, topic: Union[Topic, str], step: int, timeout: Optional[float] = None) -> Any:
        """Blocks until the sample of ``topic`` for ``step`` has arrived, and takes it (samples
        of earlier steps not taken are dropped). Raises Timeout, RunAborted or MasterGone."""
        t = Topic(topic)
        if t not in self.inputs:
            raise ValueError(f"{t.value} is not an input of `{self.name}`")
        with self._cond:
            buf = self._buffers[t]
            self._wait(lambda: step in buf, timeout, f"{t.value} of step {step}")
            value = buf.pop(step)
            for k in [k for k in buf if k < step]:
                del buf[k]
            self._consumed[t] = step + 1
            self._next_step = min(self._consumed.values())
            return value

    def steps_iter(self, start: int = 0, stop: Optional[int] = None,
                   timeout: Optional[float] = None) -> Iterator[Tuple[int, Dict[Topic, Any]]]:
        """Every step from ``start`` to ``stop`` (default: the run's end) with the sample of
        each input: ``(k, {topic: sample})``. A blocking federate asks for each step first."""
        stop = self.steps if stop is None else stop
        for k in range(start, stop):
            if self.blocking and (self._request is None or self._request <= k):
                self.advance_to(min(self.steps, k + max(1, self.config.window // 2)), timeout)
            yield k, {t: self.receive(t, k, timeout) for t in self.inputs}

    def publish(self, topic: Union[Topic, str], step: int, sample: Any) -> None:
        """Publishes the sample of ``step`` on one of this federate's outputs."""
        t = Topic(topic)
        pub = self._publishers.get(t)
        if pub is None:
            raise ValueError(f"{t.value} is not an output of `{self.name}`")
        pub.put(self._prefix.message(step, wire.DATA_CODECS[t].encode_body(sample)))

    def finish(self, timeout: float = 600.0) -> List[Report]:
        """Leaves the lockstep: reports ``finished`` and waits for the end of the run (the other
        participants go on to the last step); returns every participant's final report.

        Raises:
            RunAborted: the run failed instead.
            Timeout: it did not end within ``timeout`` s.
        """
        if not self._joined:
            raise FederateError("not joined")
        try:
            with self._cond:
                self._finished = True
            self._publish_progress()
            with self._cond:
                deadline = time.monotonic() + timeout
                while self._end is None:
                    if self._error is not None:
                        raise self._error
                    if self._master_gone:
                        raise MasterGone("the time-master is gone before the end of the run")
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise Timeout(f"`{self.name}`: the run did not end within {timeout} s")
                    self._cond.wait(min(left, 0.1))
                end = self._end
            if isinstance(end, Abort):
                raise RunAborted(f"the run was aborted: {end.reason}")
            return list(end.reports)
        finally:
            self.close()

    @property
    def final_digest(self) -> Optional[str]:
        """The recorder's digest from the end of the run, once it ended."""
        with self._cond:
            return self._end.digest if isinstance(self._end, Finished) else None

    def close(self) -> None:
        """Stops the heartbeat, withdraws the liveliness token and closes the session (if
        this federate opened it). Closing before :meth:`finish` fails the run."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._heartbeat is not None and self._heartbeat is not threading.current_thread():
            self._heartbeat.join(timeout=1.0)
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._subs = []
        for p in list(self._publishers.values()) + ([self._progress_pub] if self._progress_pub else []):
            try:
                p.undeclare()
            except Exception:  # noqa: BLE001
                pass
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:  # noqa: BLE001
                pass
        if self._given_session is None and self.session is not None and not self.session.is_closed():
            self.session.close()

    def __enter__(self) -> "Federate":
        return self.start()

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is None and self._joined and not self._closed and not self._finished:
            self.finish()
        else:
            self.close()


StateArg = Any
ForceFunction = Callable[[int, StateArg], Sequence[float]]


class ForceFederate(Federate):
    """A federate that publishes the disturbance force ε(k) = (ε1, ε2, ε3) [N] of every step,
    computed by ``force(k, state)`` from the state sample of step k − 1 (``state`` is None for
    step 0, published right after the barrier).

    The time-master must name it with ``--force-federate NAME`` (and in ``--participants`` as
    ``NAME=federate``); the plant then waits for its force at every step, so it never needs to
    hold the grants (it joins non-blocking). The force is published from Zenoh's thread as soon
    as the state arrives: the fastest path of the Python binding.

    Args:
        force: the function of (step, previous state) giving the 3 components (finite, within
            ±1e5 N). An exception in it stops the federate (and so fails the run); :meth:`run`
            raises it.
        state: how ``force`` gets the state: ``"sample"`` (a :class:`~skidsim.wire.StateSample`),
            ``"array"`` (numpy, the 29 numbers of :attr:`StateSample.COLUMNS`), ``"values"``
            (a tuple of those 29 floats: the fastest).
        direct: run ``force`` on Zenoh's network thread (``indirect=False`` callbacks) instead
            of the binding's callback thread: one thread hop less per step, but the network
            thread then waits for Python's GIL (measure with ``bench/federate_bench.py``).
        Other arguments as :class:`Federate` (without ``blocking``, ``inputs`` or ``outputs``).
    """

    def __init__(self, name: str, run: str, endpoint: Endpoints, force: ForceFunction, *,
                 state: str = "sample", direct: bool = False, **kwargs: Any) -> None:
        if state not in ("sample", "array", "values"):
            raise ValueError("state must be 'sample', 'array' or 'values'")
        super().__init__(name, run, endpoint, False, inputs={Topic.STATE: "plant"},
                         outputs=[Topic.FORCE], **kwargs)
        self._force_fn = force
        self._state_mode = state
        self._direct = bool(direct)
        self._done = threading.Event()
        self._fn_error: Optional[BaseException] = None
        self._expect_state = 0
        self._forces = 0
        self._force_pub: Optional[zenoh.Publisher] = None
        self._steps_total = 0

    @property
    def forces_published(self) -> int:
        """How many force samples were published so far."""
        return self._forces

    def _declare_inputs(self) -> None:
        self._subs.append(self.session.declare_subscriber(
            self.keys.data(Topic.STATE),
            zenoh.handlers.Callback(self._on_state, indirect=not self._direct),
        ))

    def _after_join(self) -> None:
        if self.config.force_from != self.name:
            raise FederateError(
                f"the time-master does not take forces from `{self.name}` (its force federate is "
                f"{self.config.force_from!r}): start it with --force-federate {self.name}"
            )
        self._force_pub = self._publishers[Topic.FORCE]
        self._steps_total = self.config.steps

    def _arg(self, values: Tuple[float, ...]) -> StateArg:
        if self._state_mode == "values":
            return values
        if self._state_mode == "array":
            import numpy as np

            return np.array(values)
        return wire.state_sample_from_values(values)

    def _publish_force(self, k: int, arg: StateArg) -> None:
        f = self._force_fn(k, arg)
        fx, fy, fz = (float(v) for v in f)
        for i, v in enumerate((fx, fy, fz)):
            if not (math.isfinite(v) and -MAX_FORCE <= v <= MAX_FORCE):
                raise InvalidValue(f"force[{i}] = {v} of step {k} is out of range: "
                                   f"allowed [-{MAX_FORCE}, {MAX_FORCE}] N", client_side=True)
        assert self._force_pub is not None
        self._force_pub.put(self._prefix.message(k, wire.encode_force_body((fx, fy, fz))))
        self._forces += 1
        self._next_step = k + 1

    def _on_state(self, sample: zenoh.Sample) -> None:
        if self._done.is_set():
            return
        try:
            step, values = wire.decode_state_fast(sample.payload.to_bytes(), self.keys.run, "plant")
        except WireError:
            with self._cond:
                self._reject("undecodable")
            return
        if values is None:
            with self._cond:
                self._heard.add(Topic.STATE)
                self._last_news = time.monotonic()
                self._cond.notify_all()
            return
        self._last_news = time.monotonic()
        if step != self._expect_state or not self._started_forcing:
            with self._cond:
                self._reject("out of order")
            return
        self._expect_state = step + 1
        k = step + 1
        if k >= self._steps_total:
            self._next_step = self._steps_total
            self._done.set()
            return
        try:
            self._publish_force(k, self._arg(values))
        except BaseException as e:  # noqa: BLE001 - handed to run()
            self._fn_error = e
            self._done.set()

    _started_forcing = False

    def _on_started(self) -> None:
        self._started_forcing = True
        try:
            self._publish_force(0, None)
        except BaseException as e:  # noqa: BLE001
            self._fn_error = e
            self._done.set()

    def run(self, timeout: Optional[float] = None) -> List[Report]:
        """Joins (if not yet), passes the barrier, publishes a force at every step until the
        last state arrived, and leaves; returns every participant's final report.

        Raises:
            Whatever ``force`` raised (after closing, which fails the run), InvalidValue for a
            force out of range, Timeout (no state for ``stall_timeout`` s, or the whole run
            longer than ``timeout``), RunAborted, MasterGone.
        """
        try:
            self.start()
            deadline = None if timeout is None else time.monotonic() + timeout
            while not self._done.wait(0.1):
                with self._cond:
                    self._raise_if_over()
                if time.monotonic() - self._last_news > self.stall_timeout:
                    raise Timeout(f"`{self.name}`: no state for {self.stall_timeout} s "
                                  f"(expected step {self._expect_state})")
                if deadline is not None and time.monotonic() > deadline:
                    raise Timeout(f"`{self.name}`: the run did not end within {timeout} s")
            if self._fn_error is not None:
                raise self._fn_error
        except BaseException:
            self.close()
            raise
        return self.finish(timeout=600.0 if timeout is None else max(1.0, timeout))
