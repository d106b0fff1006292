"""Start runs on this machine through ``skidsim run``, the one supervisor of a run's processes
(``skidsim/src/supervisor.rs``, ``skidsim/src/children.rs``): it starts the time-master on a free loopback port, the plant,
controller and trajectory services beside it, waits for the federates named here, restarts a
lost service and records the run. For tests, examples and benchmarks; the run is stopped when
the :class:`LocalRun` closes, whatever happened.

The binaries are found in ``bin_dir``, else ``$SKIDSIM_BIN_DIR``, else the workspace's
``target/release`` (found by walking up from the current directory and from this package),
else on ``PATH``.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

from . import _native
from .errors import SkidsimError, Timeout
from .processes import ProcessGroups
from .wire import ScheduledEvent, scheduled_events_from_json

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python < 3.11 needs the tomli backport
    import tomli as tomllib

__all__ = [
    "SERVICES",
    "find_binary",
    "bin_dir",
    "free_port",
    "LocalRun",
    "run_in_process",
    "read_summary",
    "read_event_log",
    "read_status",
    "scenario_with",
    "scenario_toml",
]

#: The service binaries, in start order.
SERVICES = ("time-master", "plant-service", "controller-service", "trajectory-service")

def _candidates() -> List[Path]:
    dirs: List[Path] = []
    env = os.environ.get("SKIDSIM_BIN_DIR")
    if env:
        dirs.append(Path(env))
    target = os.environ.get("CARGO_TARGET_DIR")
    if target and (Path(target) / "release").is_dir():
        dirs.append(Path(target) / "release")
    for start in (Path.cwd(), Path(__file__).resolve().parent):
        for d in (start, *start.parents):
            if (d / "Cargo.toml").exists() and (d / "target" / "release").is_dir():
                dirs.append(d / "target" / "release")
                break
    return dirs


def find_binary(name: str, directory: Optional[Union[str, Path]] = None) -> Path:
    """The path of a skidsim binary (``time-master``, ``plant-service``, …, ``skidsim``).

    Raises:
        FileNotFoundError: it is in none of the places searched (the message lists them).
    """
    dirs = [Path(directory)] if directory is not None else _candidates()
    for d in dirs:
        p = d / name
        if p.is_file() and os.access(p, os.X_OK):
            return p
    if directory is None:
        found = shutil.which(name)
        if found:
            return Path(found)
    raise FileNotFoundError(
        f"`{name}` not found in {[str(d) for d in dirs]} nor on PATH: build the workspace "
        "(cargo build --release) or set SKIDSIM_BIN_DIR"
    )


def bin_dir() -> Path:
    """The directory of the ``time-master`` binary (see :func:`find_binary`)."""
    return find_binary("time-master").parent


def _ephemeral_range() -> tuple[int, int]:
    try:
        lo, hi = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(lo), int(hi)
    except (OSError, ValueError):
        return 32768, 60999


def free_port() -> int:
    """A free TCP port on loopback, below the system's ephemeral range when it can: the peers of
    a run listen on port 0, and an ephemeral port just freed could be handed to one of them
    before the time-master binds it."""
    lo, _ = _ephemeral_range()
    rng = random.Random()
    for _ in range(200):
        port = rng.randrange(max(1024, lo - 12000), max(1025, lo))
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def read_summary(out_dir: Union[str, Path]) -> Dict[str, Any]:
    """The ``summary.json`` a recorder or ``skidsim run`` wrote (``digest``, ``steps``,
    ``steps_per_second``, …)."""
    with open(Path(out_dir) / "summary.json") as f:
        return dict(json.load(f))


def read_event_log(path: Union[str, Path]) -> List[ScheduledEvent]:
    """An event log the time-master wrote with ``--event-log``."""
    with open(path) as f:
        return scheduled_events_from_json(json.load(f))


def scenario_toml(data: Mapping[str, Any]) -> str:
    """TOML text for a parsed scenario document (as :mod:`tomllib` gives it, changed), written by
    the scenario crate through the binding (``skidsim._native.model.scenario_toml``), the one
    writer of scenario files; checked by reading it back, so that a scenario is exactly what was
    meant.

    Raises:
        ValueError: a value TOML cannot hold (None, a float that is not finite, …).
    """
    try:
        text = _native.model.scenario_toml(json.dumps(data, allow_nan=False))
    except TypeError as e:
        raise ValueError(f"not a TOML document: {e}") from None
    if tomllib.loads(text) != data:
        raise AssertionError("scenario_toml: the text does not read back as the data")  # a bug
    return str(text)


def _merged(base: Dict[str, Any], extra: Mapping[str, Any]) -> Dict[str, Any]:
    """``base`` with ``extra``'s keys: arrays of tables extended, tables merged, others set."""
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, list) and isinstance(out.get(k), list):
            out[k] = [*out[k], *v]
        elif isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merged(dict(out[k]), v)
        else:
            out[k] = v
    return out


def scenario_with(source: Union[str, Path], dest: Union[str, Path], *,
                  duration: Optional[float] = None, drop_terrain_changes: bool = False,
                  drop_noise: bool = False, checkpoint_every: Optional[float] = None,
                  append: str = "") -> Path:
    """Writes a copy of a scenario file with a shorter ``duration``, without the terrain
    changes after the first ``[[terrain]]`` entry and/or without ``[noise.*]`` tables, with
    ``checkpoint_every`` seconds between checkpoints (0: none; else the file's, by default
    10 s), and with the TOML of ``append`` added (its arrays of tables after the file's); returns
    ``dest``. Written by the scenario crate (:func:`scenario_toml`)."""
    data = tomllib.loads(Path(source).read_text())
    if duration is not None:
        data["duration"] = float(duration)
    if checkpoint_every is not None:
        data["checkpoint_every"] = float(checkpoint_every)
    if drop_terrain_changes and isinstance(data.get("terrain"), list):
        data["terrain"] = data["terrain"][:1]
    if drop_noise:
        data.pop("noise", None)
    if append:
        data = _merged(data, tomllib.loads(append))
    Path(dest).write_text(scenario_toml(data))
    return Path(dest)


def run_in_process(scenario: Union[str, Path], out_dir: Union[str, Path], *,
                   events: Optional[Union[str, Path]] = None, timeout: float = 300.0,
                   bin_dir: Optional[Union[str, Path]] = None) -> Dict[str, Any]:
    """Runs ``skidsim run --in-process SCENARIO --out DIR --quiet`` (optionally ``--events
    LOG``) and returns its summary."""
    cmd = [str(find_binary("skidsim", bin_dir)), "run", "--in-process", str(scenario),
           "--out", str(out_dir), "--quiet"]
    if events is not None:
        cmd += ["--events", str(events)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise SkidsimError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return read_summary(out_dir)


#: The file where ``skidsim run`` keeps its state, in its output folder (``skidsim/src/run_status.rs``).
STATUS_FILE = "status.json"


def read_status(out_dir: Union[str, Path]) -> Optional[Dict[str, Any]]:
    """The state ``skidsim run`` keeps in ``OUT/status.json`` (``phase``: ``starting``,
    ``running``, ``finished`` or ``failed``; ``pid``, ``out``, ``run_id``, ``endpoint``,
    ``restarts`` by service, ``error``), or None before it wrote one. The file is replaced
    whole at each change, so it is read whole or not at all."""
    try:
        with open(Path(out_dir) / STATUS_FILE) as f:
            return dict(json.load(f))
    except (OSError, ValueError):
        return None


def _port_of(endpoint: str) -> int:
    """The port of a loopback endpoint (``tcp/127.0.0.1:PORT``)."""
    return int(endpoint.rsplit(":", 1)[1])


def _service_pids(parent: int) -> Dict[str, int]:
    """The child processes of ``parent`` by binary name (from /proc)."""
    pids: Dict[str, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            argv0 = (entry / "cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2:].split()
        if int(fields[1]) == parent and fields[0] != "Z":
            pids[Path(argv0).name] = int(entry.name)
    return pids


def _gone(pid: int) -> bool:
    """Whether a process has exited (reaped, or a zombie its parent has not reaped yet)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat[stat.rindex(")") + 2:].startswith("Z")


class LocalRun:
    """One run on loopback, started by :meth:`start` as ``skidsim run`` and stopped by
    :meth:`close` (also on ``with`` exit, whatever happened).

    Args:
        scenario: the scenario file (TOML).
        work_dir: ``skidsim run --out`` is ``work_dir/out``: the recorder's output, the event
            log (``events.json``) and the logs (``logs/<service>.log``, ``logs/skidsim.log``).
        federates: names of blocking federates the run waits for (``--federate NAME``).
        force_federate: the federate whose force samples the plant applies at every step.
        recorder: ``skidsim run`` records the run (``out/summary.json`` with the digest); else
            it only supervises (``--no-record``) and the run has no recorder participant.
        services: the services ``skidsim run`` starts: always the plant, controller and
            trajectory.
        events: an event log to replay instead of the scenario's events.
        run_id: the run id (default: ``py-<pid>-<time>``).
        window: the time-master's ``--window``.
        heartbeat_timeout_ms: the time-master's ``--heartbeat-timeout-ms``.
        recovery_timeout_ms: how long the time-master waits for the replacement of a lost
            participant (0: a lost participant fails the run).
        restarts: how often each service may be started again after the time-master lost it
            (``skidsim run --restarts``, 3 as there; 0: a lost service fails the run); the run
            then restores its last checkpoint. See :meth:`kill` and :attr:`restarted`.
        join_timeout: seconds the participants have to join and pass the barrier.
        real_time: pace the run at this multiple of real time (default: as fast as it goes).
        cpu: pin every process to this CPU (``--cpu`` and ``--aux-cpu``; default: no pinning).
        lowlatency: Zenoh's low-latency transport for every service.
        env: extra environment variables for ``skidsim run`` and its services (e.g.
            ``ZENOH_RUNTIME``).
        bin_dir: where the binaries are (see :func:`find_binary`).
        secure: secure the run (mutual TLS and access control) with credentials made at
            :meth:`start` by ``skidsim credentials`` in ``work_dir/credentials`` for this run's
            participants; clients then pass :meth:`credentials_for` ``("injector")``,
            ``("observer")`` or a federate's name.
    """

    def __init__(self, scenario: Union[str, Path], work_dir: Union[str, Path], *,
                 federates: Sequence[str] = (), force_federate: Optional[str] = None,
                 recorder: bool = True, services: Sequence[str] = ("plant", "controller", "trajectory"),
                 events: Optional[Union[str, Path]] = None, run_id: Optional[str] = None,
                 window: Optional[int] = None, heartbeat_timeout_ms: Optional[int] = None,
                 recovery_timeout_ms: Optional[int] = None, restarts: int = 3,
                 join_timeout: float = 30.0, real_time: Optional[float] = None,
                 cpu: Optional[int] = None, lowlatency: bool = False,
                 env: Optional[Mapping[str, str]] = None,
                 bin_dir: Optional[Union[str, Path]] = None, secure: bool = False) -> None:
        if sorted(services) != ["controller", "plant", "trajectory"]:
            raise ValueError(f"services = {list(services)!r}: `skidsim run` starts the plant, "
                             "controller and trajectory services, all three")
        if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
            raise ValueError(f"restarts = {restarts!r} must be an integer >= 0")
        self.scenario = Path(scenario).resolve()
        self.work_dir = Path(work_dir)
        self.federates = list(federates)
        self.force_federate = force_federate
        self.recorder = recorder
        self.services = list(services)
        self.events = events
        self.run_id = run_id or f"py-{os.getpid()}-{time.time_ns() % 10**9}"
        self.window = window
        self.heartbeat_timeout_ms = heartbeat_timeout_ms
        self.recovery_timeout_ms = recovery_timeout_ms
        self.restarts = restarts
        self.join_timeout = join_timeout
        self.real_time = real_time
        self.cpu = cpu
        self.lowlatency = lowlatency
        self.env = dict(env or {})
        self.bin_dir = bin_dir
        self.port = 0
        #: ``skidsim run`` once started, as ``("skidsim", process)``: the process is its guard
        #: (:class:`skidsim.processes.ProcessGroups`), whose exit code is ``skidsim run``'s.
        self.children: List[tuple[str, subprocess.Popen[bytes]]] = []
        self._groups = ProcessGroups()
        self.out_dir = self.work_dir / "out"
        self.event_log_path = self.out_dir / "events.json"
        self.log_dir = self.out_dir / "logs"
        self.secure = secure
        self.credentials_dir = self.work_dir / "credentials"

    @property
    def endpoint(self) -> str:
        """The time-master's endpoint, where clients connect."""
        return f"tcp/127.0.0.1:{self.port}"

    @property
    def restarted(self) -> Dict[str, int]:
        """How often each service was started again so far (from ``skidsim run``'s
        ``status.json``)."""
        status = read_status(self.out_dir) or {}
        return {name: int(n) for name, n in (status.get("restarts") or {}).items()}

    def status(self) -> Optional[Dict[str, Any]]:
        """``skidsim run``'s state (:func:`read_status`), None before it wrote it."""
        return read_status(self.out_dir)

    def credentials_for(self, identity: str) -> Optional[Path]:
        """The credentials folder of an identity of a secured run (None when not secured)."""
        return self.credentials_dir / identity if self.secure else None

    def _participants(self) -> str:
        parts = [f"{s}={s}" for s in self.services]
        if self.recorder:
            parts.append("recorder=recorder")
        parts += [f"{n}=federate" for n in self.federates]
        return ",".join(parts)

    def _command(self, skidsim: Path) -> List[str]:
        cmd = [str(skidsim), "run", str(self.scenario), "--out", str(self.out_dir), "--quiet",
               "--run-id", self.run_id, "--restarts", str(self.restarts),
               "--join-timeout", str(self.join_timeout)]
        for name in self.federates:
            cmd += ["--federate", name]
        options = {"--force-federate": self.force_federate, "--events": self.events,
                   "--window": self.window, "--heartbeat-timeout-ms": self.heartbeat_timeout_ms,
                   "--recovery-timeout-ms": self.recovery_timeout_ms, "--real-time": self.real_time}
        for flag, value in options.items():
            if value is not None:
                cmd += [flag, str(value)]
        if not self.recorder:
            cmd.append("--no-record")
        if self.lowlatency:
            cmd.append("--lowlatency")
        cmd += ["--no-pin"] if self.cpu is None else ["--cpu", str(self.cpu), "--aux-cpu", str(self.cpu)]
        if self.secure:
            cmd += ["--credentials", str(self.credentials_dir)]
        return cmd

    def start(self) -> "LocalRun":
        """Starts ``skidsim run`` and waits until its time-master listens (its ``status.json``
        says ``running``); returns self. A :class:`skidsim.Run` or a federate then knows when
        the run answers."""
        skidsim = find_binary("skidsim", self.bin_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        # An earlier run's status in this folder is not this run's.
        (self.out_dir / STATUS_FILE).unlink(missing_ok=True)
        if self.secure and not self.credentials_dir.exists():
            subprocess.run([str(skidsim), "credentials", str(self.credentials_dir),
                            "--participants", self._participants(), "--days", "1"],
                           check=True, stdout=subprocess.DEVNULL)
        env = dict(os.environ)
        # Only the credentials given on the command line count.
        for name in ("SKIDSIM_CREDENTIALS", "SKIDSIM_RUN_CREDENTIALS"):
            env.pop(name, None)
        env["SKIDSIM_BIN_DIR"] = str(skidsim.parent)
        env.setdefault("RUST_LOG", "info,zenoh=warn,zenoh_link_tls::utils=error")
        env.update(self.env)
        try:
            # A process group of its own: :meth:`close` stops the services with it.
            proc = self._groups.start(self._command(skidsim), self.log_dir / "skidsim.log", env)
            assert proc is not None  # only a group that was killed whole refuses new processes
            self.children.append(("skidsim", proc))
            deadline = time.monotonic() + 60.0
            while True:
                status = read_status(self.out_dir) or {}
                if status.get("endpoint"):
                    self.port = _port_of(status["endpoint"])
                    break
                if status.get("phase") == "failed":
                    raise SkidsimError(f"skidsim run failed: {status.get('error')}")
                if proc.poll() is not None:
                    raise SkidsimError(f"skidsim run exited with {proc.returncode}: "
                                       f"{self.log_tail('skidsim')}")
                if time.monotonic() > deadline:
                    raise Timeout(f"the time-master of skidsim run does not listen: "
                                  f"{self.log_tail('skidsim')}")
                time.sleep(0.005)
        except BaseException:
            self.close()
            raise
        return self

    def kill(self, service: str) -> None:
        """Sends SIGKILL to a service (``plant-service``, …) as a crash would, and waits until
        it is gone; with :attr:`restarts` ``skidsim run`` starts it again.

        Raises:
            KeyError: no service of that name runs (within 10 s).
        """
        deadline = time.monotonic() + 10.0
        skidsim = (self.status() or {}).get("pid")
        if skidsim is None:
            raise SkidsimError("the run is not started")
        # Just after :meth:`start` the services may not be spawned yet.
        while (pid := _service_pids(int(skidsim)).get(service)) is None:
            if time.monotonic() > deadline or self._process().poll() is not None:
                raise KeyError(service)
            time.sleep(0.005)
        os.kill(pid, signal.SIGKILL)
        while not _gone(pid) and time.monotonic() < deadline:
            time.sleep(0.005)

    def _process(self) -> subprocess.Popen[bytes]:
        if not self.children:
            raise SkidsimError("the run is not started")
        return self.children[0][1]

    def check_alive(self) -> None:
        """Raises SkidsimError if ``skidsim run`` exited with a failure."""
        code = self._process().poll()
        if code is not None and code != 0:
            raise SkidsimError(f"skidsim run exited with {code}; see {self.log_dir / 'skidsim.log'}: "
                               f"{self.log_tail('skidsim')}")

    def log_tail(self, name: str, n: Optional[int] = 1500) -> str:
        """The end of a log: ``skidsim`` (``skidsim run``'s own) or a service's (whole if
        ``n`` is None)."""
        try:
            text = (self.log_dir / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""
        return text if n is None else text[-n:]

    def wait(self, timeout: float = 120.0) -> Dict[str, int]:
        """Waits for ``skidsim run`` to end; returns its exit code as ``{"skidsim": code}``.

        Raises:
            Timeout: it still runs after ``timeout`` s (:meth:`close` stops it).
        """
        try:
            return {"skidsim": self._process().wait(timeout=timeout)}
        except subprocess.TimeoutExpired:
            raise Timeout(f"skidsim run still running after {timeout} s: "
                          f"{self.log_tail('skidsim')}") from None

    def wait_success(self, timeout: float = 120.0) -> None:
        """:meth:`wait`, then raises SkidsimError if the run failed (with its log's end)."""
        code = self.wait(timeout)["skidsim"]
        if code != 0:
            raise SkidsimError(f"skidsim run failed ({code}): {self.log_tail('skidsim')}")

    def summary(self) -> Dict[str, Any]:
        """The recorder's summary (after the run)."""
        return read_summary(self.out_dir)

    def event_log(self) -> List[ScheduledEvent]:
        """The time-master's event log (after the run)."""
        return read_event_log(self.event_log_path)

    def close(self) -> None:
        """Stops the run: ``skidsim run`` is interrupted (it stops its services), and whatever
        is left of its process group after 10 s is killed."""
        for _, proc in self.children:
            self._groups.stop(proc, grace=10.0)

    def __enter__(self) -> "LocalRun":
        return self.start() if not self.children else self

    def __exit__(self, *exc: Any) -> None:
        self.close()
