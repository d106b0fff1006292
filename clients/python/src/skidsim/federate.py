"""Federates: Python participants of the lockstep.

A :class:`Federate` joins a run as a member (the time-master must expect it:
``--participants ...,NAME=federate``), passes the readiness barrier, reports its progress every
50 ms from a background thread (that is also its heartbeat: a participant silent for 1.5 s is
taken for lost), and leaves with :meth:`Federate.finish`.

A **blocking** federate (the default) holds every grant at the step it requests: after the
barrier the run waits at step 0 until :meth:`Federate.advance_to` asks for more. Events it
injects at a step at or beyond its current grant are therefore applied at exactly that step in
every repetition of the run (the run stays bit-deterministic); the time-master records them in
its event log like any other.

A federate may subscribe to data topics (``inputs``) and read every sample of every step in order
(:meth:`Federate.receive`, :meth:`Federate.steps_iter`), and publish on ``outputs``. A
:class:`ForceFederate` publishes a disturbance force ε for every step, computed in Python from
the previous step's state: the plant of a time-master started with ``--force-federate NAME``
waits for it at every step and applies it on the platform rows.

Checkpoints and restores (protocol version 2)
---------------------------------------------

When the run has checkpoints (the scenario's ``checkpoint_every``), every participant sends a
snapshot of its state at every checkpoint step K *before it computes K*, and the time-master
holds the grants at K until it has all of them. A federate sends the bytes its
:meth:`Federate.snapshot` hook returns (default ``b""``: a federate whose behaviour depends on
the step alone has nothing to keep). It is "at K" once it consumed every input below K (with
inputs), once its :meth:`Federate.steps_iter` loop asks for K (without inputs), or once the
grant reached K (a federate driven by :meth:`Federate.advance_to` alone, or one that finished).
A federate with its own :meth:`Federate.snapshot` sends it from its own thread, in whichever
call of it waits (``advance_to``, ``wait_grant``, ``receive``, ``steps_iter``, ``finish``): keep
calling into the federate, or the run stops at the checkpoint. With the default hook the
heartbeat thread sends it.

When a participant is lost and replaced, the time-master sends every participant the last
complete checkpoint, in a new epoch. The federate then drops every sample it holds, goes back
to the checkpoint's step K, passes the readiness barrier again, calls :meth:`Federate.restore`
with its snapshot and then :meth:`Federate.on_restore` with K (both on the thread that was in
the federate's call), and counts it in :attr:`Federate.restores`. What a user's loop sees:

* :meth:`Federate.steps_iter` yields K again (and every step after it, with the samples computed
  again): the loop body runs again from K, on the state :meth:`Federate.restore` set back.
* :meth:`Federate.advance_to` goes on by itself: it returns once the grant reached the step it
  asked for, in the new epoch. A federate driven by ``advance_to`` alone (it injects events at
  steps, without inputs) needs nothing else: the run computes again from K, identically, with
  every event it injected (the time-master's log keeps them).
* :meth:`Federate.receive` in a loop of its own raises :class:`~skidsim.errors.RunRestored`
  (once): continue the loop from its ``step``.

An injection is never made twice: the federate remembers what it injected from which step of
its loop, and after a restore an identical request from the same step (its loop running again
from K) is not sent again; the call returns the step of the first injection.

Sealed messages (protocol version 3)
------------------------------------

The join reply gives the federate a key of its own and the time-master's
(:class:`~skidsim.wire.JoinAccepted`): it seals everything it sends (hellos, samples, progress,
snapshots, its readiness report) and opens the time-master's messages with them. The readiness
reply lists the key of every instance in the run; from then on, until the next restore, a sample
counts only if it is sealed with the key of the sender its header names (else it is rejected as
"unauthenticated" or "unknown sender"; before that list, only hellos pass). Two different
sealed samples of one step can only come from their producer: the federate fails with
:class:`~skidsim.errors.RunAborted` (an identical one is a "duplicate").
"""

from __future__ import annotations

import logging
import math
import os
import re
import secrets
import struct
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
    Tuple,
    TypeVar,
    Union,
)

import zenoh

from . import _native, wire
from .client import MAX_FORCE, _Injector
from .errors import (
    FederateError,
    InvalidValue,
    JoinRefused,
    MasterGone,
    Replaced,
    RunAborted,
    RunRestored,
    StepInPast,
    Timeout,
    WireError,
)
from .keys import Keys, check_name
from .net import Endpoints, open_session, query_until_answered, undeclare_all
from .wire import Abort, Finished, Lost, Report, Role, RunConfig, ScheduledEvent, Topic

__all__ = ["Federate", "ForceFederate", "DEFAULT_SOURCES", "HEARTBEAT_SECONDS"]

#: Who publishes each topic in a standard run.
DEFAULT_SOURCES: Dict[Topic, str] = {
    Topic.STATE: "plant",
    Topic.REFERENCE: "trajectory",
    Topic.CONTROL: "controller",
    Topic.STATE_RECORD: "plant",
    Topic.CONTROL_RECORD: "controller",
}

log = logging.getLogger(__name__)

#: How often progress (the heartbeat) is published.
HEARTBEAT_SECONDS = 0.05
#: How often hellos are sent at the barrier.
_TICK = 0.02
#: Messages the queue of an input (or of the grants) holds, far more than a grant window's worth
#: in flight: Zenoh's receiving tasks then never wait for this process's Python threads (a sender
#: whose blocking push waits longer than 5 s closes the link and loses what it queued:
#: docs/python.md).
_INPUT_QUEUE = 1 << 16
#: How long the time-master's liveliness token may stay away before it counts as gone: Zenoh
#: withdraws a token for a moment when it replaces a link (two peers opening links to each other
#: at once) and declares it again on the new one (lockstep/src/liveliness.rs).
TOKEN_GRACE_SECONDS = 1.0

R = TypeVar("R")

#: A verdict of the participant core: (kind, value), see ``skidsim._native.ParticipantCore``.
Verdict = Optional[Tuple[str, Any]]


def _dt_of(scenario_toml: str) -> Optional[float]:
    try:
        import tomllib  # Python >= 3.11

        return float(tomllib.loads(scenario_toml)["dt"])
    except ImportError:
        m = re.search(r"^\s*dt\s*=\s*([-+0-9.eE_]+)", scenario_toml, re.MULTILINE)
        return float(m.group(1).replace("_", "")) if m else None
    except Exception:  # noqa: BLE001 - the services validated it; this is informative only
        return None


def _drain(sub: Any, on_data: Callable[[zenoh.Sample], None]) -> None:
    """Hands every sample of ``sub`` to ``on_data`` until it is undeclared: one at a time while
    waiting, then all those queued meanwhile in one go, without giving the GIL up between them
    (a callback per sample waits for the GIL each time, up to Python's switch interval while
    another thread runs Python code)."""
    while True:
        try:
            sample = sub.recv()
        except Exception:  # noqa: BLE001 - undeclared: the federate closes
            return
        _hand(on_data, sample)
        while (sample := sub.try_recv()) is not None:
            _hand(on_data, sample)


def _hand(on_data: Callable[[zenoh.Sample], None], sample: zenoh.Sample) -> None:
    try:
        on_data(sample)
    except Exception:  # noqa: BLE001 - a bug here must not stop the input stream silently
        log.exception("a received sample could not be handled")


class Federate(_Injector):
    """A Python member of a run's lockstep: an eclipse-zenoh shell around the participant core
    the Rust services run (``skidsim._native.ParticipantCore``), which checks, buffers and
    seals every message and keeps the grants, epochs and restores.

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
        listen, lowlatency, config_file: the Zenoh session's settings
            (:func:`skidsim.net.zenoh_config`).
        credentials: for a secured run, the folder of this federate's identity
            (``DIR/<name>`` of ``skidsim credentials DIR``); a federate may inject.
        session: an open Zenoh session to use (not closed here).
        role: the role it joins in (the time-master expects ``NAME=ROLE``): ``Role.FEDERATE``,
            or a service's for a component that takes its place (:mod:`skidsim.component`).

    Use ``with Federate(...) as fed:`` (joins and passes the barrier; leaves with
    :meth:`finish` on a normal exit, or just closes on an exception, which fails the run) or call
    :meth:`start` and :meth:`finish` / :meth:`close` yourself.

    Override :meth:`snapshot`, :meth:`restore` and :meth:`on_restore` in a subclass for a
    federate with state of its own (see the module's documentation on checkpoints).
    """

    def __init__(self, name: str, run: str, endpoint: Endpoints, blocking: bool = True, *,
                 inputs: Union[Mapping[Union[Topic, str], str], Sequence[Union[Topic, str]]] = (),
                 outputs: Sequence[Union[Topic, str]] = (), join_timeout: float = 30.0,
                 stall_timeout: float = 30.0, query_timeout: float = 5.0,
                 listen: Endpoints = ("tcp/127.0.0.1:0",), lowlatency: bool = False,
                 session: Optional[zenoh.Session] = None,
                 credentials: Optional[Union[str, "os.PathLike[str]"]] = None,
                 config_file: Optional[str] = None, role: Role = Role.FEDERATE) -> None:
        self.name = check_name(name, "federate name")
        #: The role it joins in: a Python component takes a service's (skidsim.component).
        self.role = Role(role)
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
        #: The inputs with their key names, for the per-step test of what arrived.
        self._input_names: List[Tuple[Topic, str]] = [(t, t.value) for t in self.inputs]
        self.outputs: List[Topic] = [Topic(t) for t in outputs]
        self.join_timeout = join_timeout
        self.stall_timeout = stall_timeout
        self.query_timeout = query_timeout
        self._endpoint = endpoint
        self._listen = listen
        self._lowlatency = lowlatency
        self._credentials = credentials
        self._config_file = config_file
        self._given_session = session
        self.session: zenoh.Session = session  # type: ignore[assignment]
        #: This process's instance of the name (random), in the join and the liveliness token.
        self.instance = secrets.randbits(64)
        # A federate that keeps no state snapshots from its heartbeat thread.
        self._stateless = type(self).snapshot is Federate.snapshot

        # The protocol's state (from the join on); every call into it is made holding _cond,
        # so that a wait on _cond sees each of its changes.
        self._core: Any = None
        self._cond = threading.Condition()
        self._config: Optional[RunConfig] = None
        self._end: Optional[Union[Finished, Abort]] = None
        self._error: Optional[FederateError] = None
        #: When the time-master's token vanished, while it is away.
        self._master_away_since: Optional[float] = None
        self._last_news = time.monotonic()
        self._finished = False
        # The grant this federate asked for (asked again after a restore).
        self._request: Optional[int] = None

        # Checkpoints and restores.
        self._next_checkpoint: Optional[int] = None
        self._at_step: Optional[int] = None  # the step a steps_iter loop without inputs is at
        self._loop_epoch = 0  # the epoch the receiving loop's position belongs to
        self._restore_pending: Optional[Tuple[int, bytes]] = None  # (step, snapshot)
        self._restores = 0
        self._restored_step: Optional[int] = None
        # Injections by (loop position, request): their steps; and how many of each were
        # requested again in this epoch.
        self._injected_steps: Dict[Tuple[int, bytes], List[int]] = {}
        self._requests_in_epoch: Dict[Tuple[int, bytes], int] = {}

        self._publishers: Dict[Topic, zenoh.Publisher] = {}
        self._progress_pub: Optional[zenoh.Publisher] = None
        self._checkpoint_pub: Optional[zenoh.Publisher] = None
        self._subs: List[Any] = []
        self._token: Optional[zenoh.LivelinessToken] = None
        self._stop = threading.Event()
        self._heartbeat: Optional[threading.Thread] = None
        self._joined = False
        self._started = False
        self._closed = False

    # ------------------------------------------------------------------------------------
    # Hooks

    def snapshot(self) -> bytes:
        """The federate's state at a checkpoint, as bytes (at most about 1 MiB); override it in a
        federate with state of its own. Called on the federate's own thread, at the checkpoint
        step K before the federate computes K (after its loop body of step K − 1 ran). The
        default, ``b""``, is for a federate whose behaviour depends on the step alone."""
        return b""

    def restore(self, state: bytes) -> None:
        """Sets the federate's state back to a :meth:`snapshot` (the run went back to its
        checkpoint); override it with :meth:`snapshot`. The default accepts only ``b""``."""
        if state:
            raise FederateError(
                f"`{self.name}` got a snapshot of {len(state)} bytes to restore and has no "
                "restore() to take it: override snapshot() and restore() together"
            )

    def on_restore(self, step: int) -> None:
        """Called after :meth:`restore` once the run goes on from the checkpoint of ``step`` in
        a new epoch (:attr:`epoch`); the default does nothing."""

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
        """The latest grant: steps below it may be computed by the run's participants (after a
        restore, from the checkpoint's step again)."""
        with self._cond:
            return self._core.horizon if self._core is not None else 0

    @property
    def epoch(self) -> int:
        """The epoch this federate is in: 0 from the start, one more after each restore."""
        with self._cond:
            return self._core.epoch if self._core is not None else 0

    @property
    def restores(self) -> int:
        """How many times this federate went back to a checkpoint."""
        with self._cond:
            return self._restores

    @property
    def restored_step(self) -> Optional[int]:
        """The step of the checkpoint of the latest restore (None before any)."""
        with self._cond:
            return self._restored_step

    @property
    def lost(self) -> List[Lost]:
        """The participants the time-master last said it waits to replace."""
        with self._cond:
            lost = self._core.lost() if self._core is not None else []
        return list(lost)

    @property
    def events(self) -> List[ScheduledEvent]:
        """Every event of the run's log known so far (the scenario's, then those the grants
        delivered; after a restore, the restore's whole log), in log order."""
        with self._cond:
            events = self._core.event_log() if self._core is not None else []
        return list(events)

    @property
    def rejected(self) -> Dict[str, int]:
        """Messages rejected so far, by reason ("other epoch": sent before a restore;
        "unauthenticated": not sealed by the sender its header names)."""
        with self._cond:
            return dict(self._core.rejections()) if self._core is not None else {}

    # ------------------------------------------------------------------------------------
    # Zenoh callbacks (they run on Zenoh's threads: short, and never raise)

    def _on_grant(self, sample: zenoh.Sample) -> None:
        frame = sample.payload.to_bytes()
        with self._cond:
            if self._core is None:
                return  # no key before the join reply; the barrier message is repeated
            verdict = self._core.on_master(frame)
            if verdict is not None:
                self._last_news = time.monotonic()
                self._apply(verdict)
            self._cond.notify_all()

    def _apply(self, verdict: Tuple[str, Any]) -> None:
        """What the core made of a message (lock held)."""
        kind, value = verdict
        if kind == "grant" and not self.inputs:
            # Nothing to compute per step: every granted step is done.
            self._core.set_next_step(value)
        elif kind == "restoring":
            self._begin_restore()
        elif kind == "finished":
            if self._end is None:
                self._end = Finished(value)
        elif kind == "aborted":
            if self._end is None:
                self._end = Abort(value)
        elif kind == "replaced":
            self._error = self._error or Replaced(
                f"the run continues with another instance of `{self.name}` (this one is "
                f"{self.instance}): this federate was taken for lost and replaced"
            )
        elif kind == "conflict":
            self._error = self._error or RunAborted(value)
            self._publish_progress()  # the core put the conflict in it: the run fails
        elif kind == "refused":
            self._error = self._error or JoinRefused(value)

    def _begin_restore(self) -> None:
        """The core went back to a checkpoint in a new epoch (lock held); the federate's own
        thread then passes the barrier again and calls the hooks."""
        restored = self._core.take_restored()
        assert restored is not None, "a restore hands over its snapshot"
        k, state = restored
        if self._at_step is not None:
            self._at_step = k
        if self._request is not None:
            # The core starts the epoch with no request: a blocking federate still holds the
            # grants at the step it asked for (its advance_to goes on waiting for it).
            self._core.request(self._request)
        # The checkpoint of K is in the time-master's store: the next one is due.
        self._next_checkpoint = self.config.next_checkpoint(k + 1)
        self._restore_pending = (k, bytes(state))
        self._restore_started()
        if self._finished:
            # Finished early, it stays so in the new epoch (it still sends its snapshots).
            self._core.finish(self.steps)

    def _restore_started(self) -> None:
        """A hook for subclasses, called (lock held, on Zenoh's thread) when a restore begins."""

    def _on_master_alive(self, sample: zenoh.Sample) -> None:
        with self._cond:
            if sample.kind == zenoh.SampleKind.DELETE:
                if self._master_away_since is None:
                    log.warning("the time-master's liveliness token vanished: it counts as gone "
                                "unless it is back within %s s", TOKEN_GRACE_SECONDS)
                    self._master_away_since = time.monotonic()
            elif self._master_away_since is not None:
                log.info("the time-master's liveliness token is back after %.3f s",
                         time.monotonic() - self._master_away_since)
                self._master_away_since = None
            self._cond.notify_all()

    def _data_callback(self, topic: Topic) -> Callable[[zenoh.Sample], None]:
        name = topic.value

        def on_data(sample: zenoh.Sample) -> None:
            frame = sample.payload.to_bytes()
            with self._cond:
                if self._core is None:
                    return  # before the join: a hello, repeated
                verdict = self._core.on_data(name, frame)
                self._last_news = time.monotonic()
                if verdict is not None:
                    self._apply(verdict)
                self._on_input(topic)
                if verdict is not None or self._input_wakes_loop():
                    self._cond.notify_all()

        return on_data

    def _input_wakes_loop(self) -> bool:
        """Whether an input frame wakes the loop's thread (lock held): always, but where the
        steps are computed where the inputs arrive (:mod:`skidsim.component`)."""
        return True

    def _on_input(self, topic: Topic) -> None:
        """A hook for subclasses, called (lock held) after each frame of an input."""

    # ------------------------------------------------------------------------------------
    # Joining and the barrier

    def _direct_callbacks(self) -> bool:
        """Whether its inputs are handled on Zenoh's network thread (a callback) rather than
        drained from a queue by a thread of the federate."""
        return False

    def _declare_inputs(self) -> None:
        for topic in self.inputs:
            on_data = self._data_callback(topic)
            key = self.keys.data(topic)
            if self._direct_callbacks():
                handler = zenoh.handlers.Callback(on_data, indirect=False)
                self._subs.append(self.session.declare_subscriber(key, handler))
                continue
            self._subscribe_drained(key, on_data, topic.value)

    def _subscribe_drained(self, key: str, on_sample: Callable[[zenoh.Sample], None],
                           what: str) -> None:
        """Subscribes to ``key`` through a deep queue drained by a thread of its own."""
        sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(_INPUT_QUEUE))
        self._subs.append(sub)
        threading.Thread(target=_drain, args=(sub, on_sample), daemon=True,
                         name=f"skidsim-{self.name}-{what}").start()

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
            self.session = open_session(
                self._endpoint, self._listen, lowlatency=self._lowlatency,
                credentials=self._credentials, config_file=self._config_file,
            )
        try:
            self._subs.append(self.session.liveliness().declare_subscriber(
                self.keys.master_alive,
                zenoh.handlers.Callback(self._on_master_alive, indirect=True),
            ))
            self._declare_inputs()
            # Grants come as often as the horizon moves: drained as the inputs are.
            self._subscribe_drained(self.keys.grant, self._on_grant, "grant")
            self._token = self.session.liveliness().declare_token(
                self.keys.alive(self.name, self.instance))
            request = _native.ParticipantCore.join_request(
                self.keys.run, self.name, self.role.value, self.blocking, self.instance)
            reply = query_until_answered(self.session, self.keys.join, run=self.keys.run,
                                         timeout=self.join_timeout, payload=request)
            inputs = [(t.value, s) for t, s in self.inputs.items()]
            try:
                core, refusal = _native.ParticipantCore.accept(
                    self.keys.run, self.name, self.instance, inputs, reply)
            except WireError as e:
                raise FederateError(f"reply on {self.keys.join}: {e}") from None
            if core is None:
                raise JoinRefused(refusal)
            config = core.config()
            with self._cond:
                self._config = config
                self._next_checkpoint = config.next_checkpoint(0)
                self._core = core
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
            # A snapshot must arrive: the run waits for it at its checkpoint.
            self._checkpoint_pub = self.session.declare_publisher(
                self.keys.checkpoint(self.name),
                congestion_control=zenoh.CongestionControl.BLOCK,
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

    def _publish_progress(self) -> None:
        pub, core = self._progress_pub, self._core
        if pub is None or core is None:
            return
        pub.put(core.progress_frame())

    def _heartbeat_loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._publish_progress()
                if self._stateless:
                    with self._cond:
                        due = self._take_due_checkpoint() if self._started else None
                    if due is not None:
                        self._put_snapshot(*due, b"")
            except Exception:  # noqa: BLE001 - the session is closing
                break
            self._stop.wait(HEARTBEAT_SECONDS)

    def _raise_if_over(self, end_expected: bool = False) -> None:
        """Raises if the run ended (unless ``end_expected``), failed, or the master is gone
        (call with the lock held)."""
        if self._error is not None:
            raise self._error
        if isinstance(self._end, Abort):
            raise RunAborted(f"the run was aborted: {self._end.reason}")
        if isinstance(self._end, Finished) and not end_expected:
            raise FederateError("the run has already ended")
        away = self._master_away_since
        if away is not None and time.monotonic() - away >= TOKEN_GRACE_SECONDS:
            raise MasterGone("the time-master is gone")

    def barrier(self, timeout: Optional[float] = None) -> None:
        """Passes the readiness barrier: publishes hellos on every output until the first grant,
        and reports ready once the master's barrier message and a hello of every input arrived.
        If the run goes back to a checkpoint meanwhile (a resumed time-master), the federate
        restores it (:meth:`restore`) before this returns.

        Raises:
            Timeout: the barrier was not passed within ``timeout`` (default ``join_timeout``).
            JoinRefused: the ready report was refused.
            RunAborted, MasterGone: the run failed meanwhile.
        """
        if self._started:
            return
        self.join()
        self._pass_barrier(self.join_timeout if timeout is None else timeout)
        self._started = True
        with self._cond:
            restoring = self._restore_pending is not None
        if restoring:
            self._complete_restore()
        else:
            self._on_started()

    def _pass_barrier(self, timeout: float) -> None:
        """The readiness barrier in the federate's epoch, again in a newer one if a restore
        arrives meanwhile; returns at the first grant of the epoch."""
        core = self._core
        deadline = time.monotonic() + timeout
        while True:
            with self._cond:
                epoch, hello = core.epoch, core.hello()
            for pub in self._publishers.values():
                pub.put(hello)
            with self._cond:
                end = time.monotonic() + _TICK
                while not core.barrier_passed() and core.epoch == epoch \
                        and time.monotonic() < end:
                    self._raise_if_over()
                    self._cond.wait(max(0.0, end - time.monotonic()))
                self._raise_if_over()
                if core.epoch != epoch:
                    # A restore: everything heard so far was of the old epoch.
                    deadline = time.monotonic() + timeout
                    continue
                if core.barrier_passed():
                    return
                report = core.ready_report() if core.ready_to_report() else None
            if report is not None:
                # Not accepted (someone has yet to join, or the master has left this epoch and
                # its restore is on the way): reported again at the next tick.
                reply = query_until_answered(self.session, self.keys.ready, run=self.keys.run,
                                             timeout=max(0.5, deadline - time.monotonic()),
                                             payload=report)
                with self._cond:
                    try:
                        _, stop = core.on_ready_reply(reply)
                    except WireError as e:
                        raise FederateError(f"reply on {self.keys.ready}: {e}") from None
                    if stop is not None:
                        self._apply(stop)
                    self._cond.notify_all()
                    self._raise_if_over()
            if time.monotonic() > deadline:
                with self._cond:
                    missing, heard_master = core.inputs_not_heard(), core.heard_master()
                raise Timeout(
                    f"`{self.name}` did not pass the readiness barrier of epoch {epoch} within "
                    f"{timeout} s (inputs not heard: {missing}, master heard: {heard_master})"
                )

    def _on_started(self) -> None:
        """A hook for subclasses, called once right after the first barrier (unless the run
        was restored there)."""

    def _complete_restore(self) -> None:
        """The federate's side of a restore the callback began: passes the barrier in the new
        epoch (again if yet another restore comes), then calls the hooks."""
        while True:
            with self._cond:
                pending, epoch = self._restore_pending, self._core.epoch
            if pending is None:
                return
            self._publish_progress()  # the master resets progress at a restore
            self._pass_barrier(self.join_timeout)
            with self._cond:
                if self._core.epoch != epoch or self._restore_pending is not pending:
                    continue  # a newer restore came meanwhile
                self._restore_pending = None
                self._restores += 1
                self._restored_step = pending[0]
                self._requests_in_epoch.clear()
            step, state = pending
            self._restore_state(state)
            self._after_restore(step)
            self.on_restore(step)

    def _restore_state(self, state: bytes) -> None:
        """Hands the snapshot to :meth:`restore` (a subclass may keep a part of it)."""
        self.restore(state)

    def _after_restore(self, step: int) -> None:
        """A hook for subclasses, called on the federate's thread after :meth:`restore`."""
        if self._finished and self.outputs:
            raise FederateError(
                f"the run went back to step {step} after `{self.name}` finished: its "
                f"outputs ({', '.join(t.value for t in self.outputs)}) would have to be "
                "published again from there; finish only at the end of the run"
            )

    def start(self) -> "Federate":
        """:meth:`join` then :meth:`barrier`; returns self."""
        self.join()
        self.barrier()
        return self

    # ------------------------------------------------------------------------------------
    # Checkpoints

    def _position(self) -> int:
        """The next step of the federate's loop (lock held): with inputs, the first not
        consumed; in a steps_iter loop without inputs, its step; else the grant."""
        if self.inputs:
            return min(self._core.next_of(t.value) for t in self.inputs)
        return self._at_step if self._at_step is not None else self._core.horizon

    def _snapshot_position(self) -> int:
        """The step the federate's state is at, for its snapshots (lock held)."""
        return self.config.steps if self._finished else self._position()

    def _checkpoint_due(self) -> bool:
        """Whether the next checkpoint is to be snapshot now (lock held)."""
        c = self._next_checkpoint
        return not (c is None or self._restore_pending is not None or self._core.horizon < c
                    or self._snapshot_position() < c)

    def _take_due_checkpoint(self) -> Optional[Tuple[int, int]]:
        """The checkpoint to snapshot now and the epoch it is of, if one is due, marked as sent
        (lock held)."""
        if not self._checkpoint_due():
            return None
        c = self._next_checkpoint
        assert c is not None
        self._next_checkpoint = self.config.next_checkpoint(c + 1)
        return c, self._core.epoch

    def _put_snapshot(self, step: int, epoch: int, state: bytes) -> None:
        if not isinstance(state, (bytes, bytearray)):
            raise TypeError(f"`{self.name}`: snapshot() must return bytes, not "
                            f"{type(state).__name__}")
        with self._cond:
            if self._core.epoch != epoch:
                return  # a restore came meanwhile: that checkpoint is the time-master's
            message = self._core.snapshot_frame(step, bytes(state))
        size = len(message) - wire.TAG_BYTES
        if size > wire.MAX_MESSAGE_BYTES:
            raise FederateError(f"`{self.name}`: the snapshot of step {step} takes "
                                f"{size} bytes, more than {wire.MAX_MESSAGE_BYTES}")
        assert self._checkpoint_pub is not None
        self._checkpoint_pub.put(message)

    # ------------------------------------------------------------------------------------
    # In the run

    def _wait(self, ready: Callable[[], bool], timeout: Optional[float], what: str, *,
              then: Callable[[], R] = lambda: None,  # type: ignore[assignment,return-value]
              end_expected: bool = False, stall: bool = True) -> R:
        """Waits until ``ready()`` and returns ``then()`` (both called with the lock held).
        Meanwhile sends the snapshots that fall due and completes a restore (on this thread).
        Timeout after ``timeout`` s overall, or (``stall``) after ``stall_timeout`` s without any
        message."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            due = None
            with self._cond:
                self._raise_if_over(end_expected)
                restoring = self._restore_pending is not None
                if not restoring:
                    if ready():
                        return then()
                    due = self._take_due_checkpoint()
                    if due is None:
                        now = time.monotonic()
                        if deadline is not None and now >= deadline:
                            raise Timeout(f"`{self.name}`: no {what} within {timeout} s")
                        if stall and now - self._last_news > self.stall_timeout:
                            raise Timeout(f"`{self.name}`: no message for {self.stall_timeout} s "
                                          f"waiting for {what}")
                        self._cond.wait(0.1 if deadline is None
                                        else min(0.1, max(0.0, deadline - now)))
                        continue
            self._hold_arrivals()
            if restoring:
                self._complete_restore()
            elif due is not None:
                self._put_snapshot(*due, self._snapshot_state())

    def _snapshot_state(self) -> bytes:
        return self.snapshot()

    def _hold_arrivals(self) -> None:
        """Before the loop's thread restores or snapshots the federate's state: a hook for a
        federate that also computes steps where its inputs arrive (:mod:`skidsim.component`),
        which stops that and waits for the step in progress."""

    def advance_to(self, step: int, timeout: Optional[float] = None) -> int:
        """Asks to be granted up to ``step`` (exclusive: steps below it may be computed) and
        waits until a grant with a horizon >= ``step`` arrives; returns the horizon. A restore
        meanwhile is completed on the way (the wait goes on in the new epoch).

        The run's last step is ``steps - 1``; ``advance_to(steps)`` lets the run go to its end.
        """
        if not self._started:
            raise FederateError("call start() (join and barrier) first")
        if isinstance(step, bool) or not isinstance(step, int) or step < 0:
            raise ValueError(f"step {step!r} must be an integer >= 0")
        step = min(step, self.steps)
        self._ask(step)
        return self._wait(lambda: self._core.horizon >= step, timeout,
                          f"grant up to step {step}", then=lambda: self._core.horizon)

    def _ask(self, step: int) -> None:
        with self._cond:
            if self._request is None or step > self._request:
                self._request = step
                self._core.request(step)
        self._publish_progress()

    def wait_grant(self, step: int, timeout: Optional[float] = None) -> int:
        """Waits until step ``step`` is granted (horizon > step), without requesting anything;
        returns the horizon."""
        return self._wait(lambda: self._core.horizon > step, timeout, f"a grant for step {step}",
                          then=lambda: self._core.horizon)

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

    def _replayed(self, payload: bytes) -> Optional[int]:
        with self._cond:
            key = (self._position(), payload)
            done = self._injected_steps.get(key, [])
            n = self._requests_in_epoch.get(key, 0)
            if n < len(done):
                # The loop runs again after a restore: the time-master's log has this one.
                self._requests_in_epoch[key] = n + 1
                return done[n]
            return None

    def _injected(self, payload: bytes, step: int) -> None:
        with self._cond:
            key = (self._position(), payload)
            self._injected_steps.setdefault(key, []).append(step)
            self._requests_in_epoch[key] = self._requests_in_epoch.get(key, 0) + 1

    def _restored_error(self) -> RunRestored:
        """The loop's position is of an older epoch: it goes on from the restore's step (lock
        held)."""
        self._loop_epoch = self._core.epoch
        assert self._restored_step is not None
        return RunRestored(self._restored_step, self._loop_epoch)

    def receive(self, topic: Union[Topic, str], step: int, timeout: Optional[float] = None) -> Any:
        """Blocks until the sample of ``topic`` for ``step`` has arrived, and takes it (samples
        of earlier steps not taken are dropped).

        Raises:
            RunRestored: the run went back to a checkpoint since the loop last received (the
                federate restored its snapshot): continue the loop from the exception's
                ``step``.
            Timeout, RunAborted, MasterGone.
        """
        t = Topic(topic)
        if t not in self.inputs:
            raise ValueError(f"{t.value} is not an input of `{self.name}`")
        core = self._core

        def take() -> Any:
            if self._loop_epoch != core.epoch:
                raise self._restored_error()
            value = core.take(t.value, step)
            core.set_next_step(min(core.next_of(i.value) for i in self.inputs))
            return value

        return self._wait(lambda: self._loop_epoch != core.epoch or core.has(t.value, step),
                          timeout, f"{t.value} of step {step}", then=take)

    def _enter_step(self, k: int, timeout: Optional[float], grant: bool = False) -> None:
        """The loop of :meth:`steps_iter` is about to compute step k: ask for grants ahead (a
        blocking federate, without waiting for them), and without inputs (or with ``grant``: a
        loop that publishes before it receives) wait for k's grant."""
        with self._cond:
            if not self.inputs:
                self._at_step = k
            ask = self.blocking and (self._request is None or self._request <= k)
        if ask:
            self._ask(min(self.steps, k + max(1, self.config.window // 2)))

        def check() -> None:
            if self._loop_epoch != self._core.epoch:
                raise self._restored_error()

        self._wait(lambda: self._loop_epoch != self._core.epoch
                   or (bool(self.inputs) and not grant) or self._core.horizon > k,
                   timeout, f"a grant for step {k}", then=check)

    def _arrived_step(self, k: int) -> Union[Dict[Topic, Any], List[str], None]:
        """Step k's samples, taken under one hold of the lock, when every input of k has arrived
        and nothing else is due: no restore, no grant to ask for. The loop's usual case, which
        :meth:`_enter_step` and :meth:`receive` would reach through a wait each. When nothing
        but inputs is missing, the names of those inputs (for :meth:`_await_inputs`); None for
        the long way, which handles everything else."""
        if not self.inputs:
            return None
        core = self._core
        with self._cond:
            self._raise_if_over()
            if (self._restore_pending is not None or self._loop_epoch != core.epoch
                    or (self.blocking and (self._request is None or self._request <= k))):
                return None
            missing = [name for _, name in self._input_names if not core.has(name, k)]
            if missing:
                return missing
            samples = {t: core.take(name, k) for t, name in self._input_names}
            core.set_next_step(k + 1)
            return samples

    def _await_inputs(self, k: int, missing: List[str], timeout: Optional[float]) -> int:
        """Waits, in one wait, until the ``missing`` inputs of step k have arrived or the run
        goes back to a checkpoint, and returns the step the loop goes on from: k, whose inputs
        it then takes through :meth:`_arrived_step`."""
        core, epoch = self._core, self._loop_epoch
        self._wait(lambda: epoch != core.epoch or all(core.has(n, k) for n in missing), timeout,
                   self._inputs_of_step(k, missing))
        return k

    @staticmethod
    def _inputs_of_step(k: int, names: List[str]) -> str:
        """What a wait for these inputs of step k waits for, in its timeout's message."""
        return " and ".join(f"{n} of step {k}" for n in names)

    def steps_iter(self, start: int = 0, stop: Optional[int] = None,
                   timeout: Optional[float] = None) -> Iterator[Tuple[int, Dict[Topic, Any]]]:
        """Every step from ``start`` to ``stop`` (default: the run's end) with the sample of
        each input: ``(k, {topic: sample})``. A blocking federate asks for grants ahead.

        When the run goes back to the checkpoint of step K, the federate has restored its
        snapshot there (:meth:`restore`) before the iterator yields K again, and then every
        step after it: the loop body runs again from K. A K below ``start`` raises
        :class:`~skidsim.errors.RunRestored` instead (the caller's loop must go back)."""
        stop = self.steps if stop is None else stop
        k = start
        while k < stop:
            arrived = self._arrived_step(k)
            if isinstance(arrived, dict):
                yield k, arrived
                k += 1
                continue
            if arrived:
                k = self._await_inputs(k, arrived, timeout)
                continue
            try:
                self._enter_step(k, timeout)
                samples = {t: self.receive(t, k, timeout) for t in self.inputs}
            except RunRestored as restored:
                if restored.step < start:
                    raise
                k = restored.step
                continue
            yield k, samples
            k += 1

    def publish(self, topic: Union[Topic, str], step: int, sample: Any) -> None:
        """Publishes the sample of ``step`` on one of this federate's outputs (in its epoch)."""
        t = Topic(topic)
        self.publish_body(t, step, wire.DATA_CODECS[t].encode_body(sample))

    def publish_body(self, topic: Union[Topic, str], step: int, body: bytes) -> None:
        """:meth:`publish` of a body already encoded (``wire.DATA_CODECS[topic]``'s bytes), for
        a caller that encodes faster itself (:mod:`skidsim.component`)."""
        t = Topic(topic)
        pub = self._publishers.get(t)
        if pub is None:
            raise ValueError(f"{t.value} is not an output of `{self.name}`")
        self._send(pub, step, body)

    def _send(self, pub: zenoh.Publisher, step: int, body: bytes) -> None:
        """Puts the body of ``step``, sealed in this federate's epoch, on an output's publisher
        (:meth:`publish_body` once it checked the topic; a component on its hot path)."""
        with self._cond:
            message = self._core.message(step, body)
        pub.put(message)

    def _report_finished(self) -> None:
        with self._cond:
            self._finished = True
            self._core.finish(self._core.next_step)
        self._publish_progress()

    def _end_reports(self) -> List[Report]:
        """The reports of the end of the run (after a wait for it)."""
        with self._cond:
            end = self._end
        if isinstance(end, Abort):
            raise RunAborted(f"the run was aborted: {end.reason}")
        assert isinstance(end, Finished)
        return list(end.reports)

    def finish(self, timeout: float = 600.0) -> List[Report]:
        """Leaves the lockstep: reports ``finished`` and waits for the end of the run (the other
        participants go on to the last step; the federate's snapshots of their checkpoints,
        and a restore meanwhile, are taken care of); returns every participant's final report.

        Raises:
            RunAborted: the run failed instead.
            Timeout: it did not end within ``timeout`` s.
            FederateError: the run went back to a checkpoint and this federate has outputs
                (they would have to be published again).
        """
        if not self._joined:
            raise FederateError("not joined")
        try:
            self._report_finished()
            self._wait(lambda: self._end is not None, timeout, "end of the run",
                       end_expected=True, stall=False)
            return self._end_reports()
        finally:
            self.close()

    @property
    def final_digest(self) -> Optional[str]:
        """The recorder's digest from the end of the run, once it ended."""
        with self._cond:
            return self._end.digest if isinstance(self._end, Finished) else None

    def close(self) -> None:
        """Stops the heartbeat, withdraws the liveliness token and closes the session (if
        this federate opened it). Closing before :meth:`finish` fails the run (or, in a run
        with checkpoints, makes the time-master wait for a replacement)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._heartbeat is not None and self._heartbeat is not threading.current_thread():
            self._heartbeat.join(timeout=1.0)
        publishers = list(self._publishers.values())
        publishers += [p for p in (self._progress_pub, self._checkpoint_pub) if p is not None]
        undeclare_all(self._subs + publishers + ([self._token] if self._token else []))
        self._subs = []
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

_STATE_BYTES = struct.Struct("<29d")


class ForceFederate(Federate):
    """A federate that publishes the disturbance force ε(k) = (ε1, ε2, ε3) [N] of every step,
    computed by ``force(k, state)`` from the state sample of step k − 1 (``state`` is None for
    step 0, published right after the barrier).

    The time-master must name it with ``--force-federate NAME`` (and in ``--participants`` as
    ``NAME=federate``); the plant then waits for its force at every step, so it never needs to
    hold the grants (it joins non-blocking). The force is published from the state's callback
    as soon as the state arrives: the fastest path of the Python binding.

    At a checkpoint step K its snapshot holds the state of step K − 1 (and what the
    :meth:`snapshot` hook returns, default nothing); after a restore to K it publishes the
    forces again from K, the first from that state: ``force`` must depend on its arguments alone
    (or keep its state with :meth:`snapshot` / :meth:`restore`, which are then called on Zenoh's
    thread and the federate's thread respectively).

    Args:
        force: the function of (step, previous state) giving the 3 components (finite, within
            ±1e5 N). An exception in it stops the federate (and so fails the run); :meth:`run`
            raises it.
        state: how ``force`` gets the state: ``"sample"`` (a :class:`~skidsim.wire.StateSample`),
            ``"array"`` (numpy, the 29 numbers of :attr:`StateSample.COLUMNS`), ``"values"``
            (a tuple of those 29 floats: the fastest).
        direct: run ``force`` on Zenoh's network thread (``indirect=False`` callbacks) instead
            of the federate's thread that drains the state's queue: one thread hop less per step, but the network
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
        self._fn_error: Optional[BaseException] = None
        self._forcing = False
        self._forces_done = False
        # The step of the next state its forces are computed from.
        self._expect_state = 0
        self._forces = 0
        self._force_pub: Optional[zenoh.Publisher] = None
        self._steps_total = 0
        self._resume_values: Optional[Tuple[float, ...]] = None
        # The states taken from the core, to compute forces from once the lock is released.
        self._due_states: List[Tuple[int, Tuple[float, ...]]] = []

    @property
    def forces_published(self) -> int:
        """How many force samples were published so far (those published again after a
        restore included)."""
        return self._forces

    def _direct_callbacks(self) -> bool:
        return self._direct

    def _data_callback(self, topic: Topic) -> Callable[[zenoh.Sample], None]:
        on_data = super()._data_callback(topic)

        def on_state(sample: zenoh.Sample) -> None:
            on_data(sample)
            with self._cond:
                due, self._due_states = self._due_states, []
            for k, values in due:
                self._force_step(k + 1, values)

        return on_state

    def _on_input(self, topic: Topic) -> None:
        """Takes the states that arrived in order (lock held): their forces are computed once
        the lock is released."""
        if not self._forcing or self._fn_error is not None or self._forces_done:
            return
        while True:
            values = self._core.take_state_values(self._expect_state)
            if values is None:
                return
            self._due_states.append((self._expect_state, values))
            self._expect_state += 1

    def _after_join(self) -> None:
        if self.config.force_from != self.name:
            raise FederateError(
                f"the time-master does not take forces from `{self.name}` (its force federate is "
                f"{self.config.force_from!r}): start it with --force-federate {self.name}"
            )
        self._force_pub = self._publishers[Topic.FORCE]
        self._steps_total = self.config.steps

    def _arg(self, values: Optional[Tuple[float, ...]]) -> StateArg:
        if values is None:
            return None
        if self._state_mode == "values":
            return values
        if self._state_mode == "array":
            import numpy as np

            return np.array(values)
        return wire.state_sample_from_values(values)

    def _snapshot_position(self) -> int:
        # Its snapshots are sent where its forces are computed (_force_step).
        return -1

    def _force_snapshot(self, values: Optional[Tuple[float, ...]]) -> bytes:
        """The snapshot at a checkpoint K: 0, or 1 and the 29 numbers of the state of K − 1,
        then the :meth:`snapshot` hook's bytes."""
        head = b"\x00" if values is None else b"\x01" + _STATE_BYTES.pack(*values)
        return head + self.snapshot()

    def _restore_state(self, state: bytes) -> None:
        n = 1 + _STATE_BYTES.size
        if state[:1] == b"\x00":
            self._resume_values, rest = None, state[1:]
        elif state[:1] == b"\x01" and len(state) >= n:
            self._resume_values, rest = _STATE_BYTES.unpack_from(state, 1), state[n:]
        else:
            raise FederateError(f"`{self.name}`: a snapshot of {len(state)} bytes is not a force "
                                "federate's (0, or 1 and the 29 numbers of a state)")
        self.restore(rest)

    def _publish_force(self, k: int, arg: StateArg) -> None:
        f = self._force_fn(k, arg)
        fx, fy, fz = (float(v) for v in f)
        for i, v in enumerate((fx, fy, fz)):
            if not (math.isfinite(v) and -MAX_FORCE <= v <= MAX_FORCE):
                raise InvalidValue(f"force[{i}] = {v} of step {k} is out of range: "
                                   f"allowed [-{MAX_FORCE}, {MAX_FORCE}] N", client_side=True)
        body = wire.encode_force_body((fx, fy, fz))
        with self._cond:
            message = self._core.message(k, body)
            self._core.set_next_step(k + 1)
        assert self._force_pub is not None
        self._force_pub.put(message)
        self._forces += 1

    def _force_step(self, k: int, values: Optional[Tuple[float, ...]]) -> None:
        """Computes and publishes the force of step k from the state of k − 1 (its snapshot
        first at a checkpoint); on the state's callback, or the federate's thread for the first
        one."""
        try:
            if k >= self._steps_total:
                with self._cond:
                    self._core.set_next_step(self._steps_total)
                    self._forces_done = True
                    self._cond.notify_all()
                return
            if k == self._next_checkpoint:
                with self._cond:
                    due = self._next_checkpoint == k and self._restore_pending is None
                    if due:
                        self._next_checkpoint = self.config.next_checkpoint(k + 1)
                    epoch = self._core.epoch
                if due:
                    self._put_snapshot(k, epoch, self._force_snapshot(values))
            self._publish_force(k, self._arg(values))
        except BaseException as e:  # noqa: BLE001 - handed to run()
            with self._cond:
                self._fn_error = e
                self._forcing = False
                self._cond.notify_all()

    def _start_forcing(self, k: int, values: Optional[Tuple[float, ...]]) -> None:
        """Publishes the force of step k from the state of k − 1, and from then on one for
        every state that arrives."""
        with self._cond:
            if self._restore_pending is not None:
                return  # a restore came: forcing starts again from its step
            self._expect_state = k
            self._forces_done = False
            self._forcing = True
            self._due_states = []
            self._on_input(Topic.STATE)  # states that arrived before
            due, self._due_states = self._due_states, []
        self._force_step(k, values)
        for step, state in due:
            self._force_step(step + 1, state)

    def _on_started(self) -> None:
        self._start_forcing(0, None)

    def _restore_started(self) -> None:
        # Nothing more of the old epoch: the forces from the checkpoint on are computed again.
        self._forcing = False
        self._finished = False
        self._due_states = []

    def _after_restore(self, step: int) -> None:
        self._start_forcing(step, self._resume_values)

    def run(self, timeout: Optional[float] = None) -> List[Report]:
        """Joins (if not yet), passes the barrier, publishes a force at every step until the
        last state arrived, and leaves; returns every participant's final report. A restore
        meanwhile (also after the last state) makes it publish the forces again from the
        checkpoint's step.

        Raises:
            Whatever ``force`` raised (after closing, which fails the run), InvalidValue for a
            force out of range, Timeout (no message for ``stall_timeout`` s, or the whole run
            longer than ``timeout``), RunAborted, MasterGone.
        """
        deadline = None if timeout is None else time.monotonic() + timeout

        def left() -> Optional[float]:
            return None if deadline is None else max(0.0, deadline - time.monotonic())

        try:
            self.start()
            while True:
                self._wait(lambda: self._fn_error is not None or self._forces_done, left(),
                           f"state of step {self._expect_state}")
                if self._fn_error is not None:
                    raise self._fn_error
                self._report_finished()
                # The end, unless a restore sends it back to forcing (_restore_started).
                self._wait(lambda: self._end is not None or not self._finished,
                           600.0 if deadline is None else left(), "end of the run",
                           end_expected=True, stall=False)
                if self._end is not None:
                    return self._end_reports()
        finally:
            self.close()
