"""Start a run's services on this machine, as ``skidsim run`` does (``skidsim/src/network.rs``):
the time-master listening on a free loopback port, the plant, controller and trajectory
services and, optionally, the recorder (``skidsim record``) connecting to it. For tests,
examples and benchmarks; every child is killed when the :class:`LocalRun` closes, whatever
happened.

The service binaries are found in ``bin_dir``, else ``$SKIDSIM_BIN_DIR``, else the workspace's
``target/release`` (found by walking up from the current directory and from this package),
else on ``PATH``.
"""

from __future__ import annotations

import json
import os
import random
import re
import threading
import shutil
import socket
import subprocess
import time
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

from .errors import SkidsimError, Timeout
from .wire import ScheduledEvent, scheduled_events_from_json

__all__ = [
    "SERVICES",
    "find_binary",
    "bin_dir",
    "free_port",
    "LocalRun",
    "run_in_process",
    "read_summary",
    "read_event_log",
    "scenario_with",
]

#: The service binaries, in start order.
SERVICES = ("time-master", "plant-service", "controller-service", "trajectory-service")

_ROLE_OF_SERVICE = {
    "plant-service": "plant",
    "controller-service": "controller",
    "trajectory-service": "trajectory",
}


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


def _listening(port: int) -> bool:
    """Whether something listens on 127.0.0.1:port (from /proc/net/tcp, without connecting)."""
    try:
        lines = Path("/proc/net/tcp").read_text().splitlines()[1:]
    except OSError:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            return s.connect_ex(("127.0.0.1", port)) == 0
    want = f"0100007F:{port:04X}"
    return any(len(f) > 3 and f[1] == want and f[3] == "0A" for f in (l.split() for l in lines))


def read_summary(out_dir: Union[str, Path]) -> Dict[str, Any]:
    """The ``summary.json`` a recorder or ``skidsim run`` wrote (``digest``, ``steps``,
    ``steps_per_second``, …)."""
    with open(Path(out_dir) / "summary.json") as f:
        return dict(json.load(f))


def read_event_log(path: Union[str, Path]) -> List[ScheduledEvent]:
    """An event log the time-master wrote with ``--event-log``."""
    with open(path) as f:
        return scheduled_events_from_json(json.load(f))


def scenario_with(source: Union[str, Path], dest: Union[str, Path], *,
                  duration: Optional[float] = None, drop_terrain_changes: bool = False,
                  drop_noise: bool = False, checkpoint_every: Optional[float] = None,
                  append: str = "") -> Path:
    """Writes a copy of a scenario file with a shorter ``duration``, without the terrain
    changes after the first ``[[terrain]]`` entry and/or without ``[noise.*]`` tables, with
    ``checkpoint_every`` seconds between checkpoints (0: none; else the file's, by default
    10 s), and with ``append`` added at the end; returns ``dest``. (A line-based edit of the
    scenario files this project ships.)"""
    lines = Path(source).read_text().splitlines()
    out: List[str] = []
    terrain_seen = 0
    skipping = False
    top_level = True
    for line in lines:
        s = line.strip()
        if s.startswith("["):
            if top_level and checkpoint_every is not None:
                out.append(f"checkpoint_every = {float(checkpoint_every)!r}")
            top_level = False
            skipping = False
            if s.startswith("[[terrain]]"):
                terrain_seen += 1
                skipping = drop_terrain_changes and terrain_seen > 1
            elif s.startswith("[noise"):
                skipping = drop_noise
        if skipping:
            continue
        if duration is not None and s.startswith("duration") and "=" in s:
            line = f"duration = {float(duration)!r}"
        if top_level and checkpoint_every is not None and re.match(r"checkpoint_every\s*=", s):
            continue  # replaced above the first table
        out.append(line)
    if top_level and checkpoint_every is not None:
        out.append(f"checkpoint_every = {float(checkpoint_every)!r}")
    text = "\n".join(out).rstrip() + "\n"
    if append:
        text += "\n" + append.strip() + "\n"
    Path(dest).write_text(text)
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


class LocalRun:
    """The services of one run on loopback, started by :meth:`start` and killed by
    :meth:`close` (also on ``with`` exit, whatever happened).

    Args:
        scenario: the scenario file (TOML).
        work_dir: where the logs (``logs/<service>.log``), the recorder's output (``out/``) and
            the event log (``events.json``) go.
        federates: names of federates the time-master expects (``NAME=federate``).
        force_federate: the federate whose force samples the plant applies at every step.
        recorder: also start ``skidsim record`` (writes ``out/summary.json`` with the digest).
        services: which of plant, controller and trajectory to start (default all three).
        events: an event log to replay instead of the scenario's events.
        run_id: the run id (default: ``py-<pid>-<time>``).
        window: the time-master's ``--window``.
        heartbeat_timeout_ms: the time-master's ``--heartbeat-timeout-ms``.
        recovery_timeout_ms: the time-master's ``--recovery-timeout-ms`` (how long it waits for
            the replacement of a lost participant; 0: a lost participant fails the run).
        restarts: how often each service (plant, controller, trajectory, recorder) is started
            again after it died with a failure while the time-master runs, as ``skidsim run``
            does (0: never); the time-master then restores the run's last checkpoint. See
            :meth:`kill` and :attr:`restarted`.
        cpu: pin every child to this CPU (with ``taskset -c``, else ``os.sched_setaffinity``).
        lowlatency: Zenoh's low-latency transport for every child.
        env: extra environment variables for the children (e.g. ``ZENOH_RUNTIME``).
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
                 recovery_timeout_ms: Optional[int] = None, restarts: int = 0,
                 join_timeout: float = 30.0, cpu: Optional[int] = None, lowlatency: bool = False,
                 env: Optional[Mapping[str, str]] = None,
                 bin_dir: Optional[Union[str, Path]] = None, secure: bool = False) -> None:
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
        if isinstance(restarts, bool) or not isinstance(restarts, int) or restarts < 0:
            raise ValueError(f"restarts = {restarts!r} must be an integer >= 0")
        self.restarts = restarts
        self.join_timeout = join_timeout
        self.cpu = cpu
        self.lowlatency = lowlatency
        self.env = dict(env or {})
        self.bin_dir = bin_dir
        self.port = 0
        #: The running (or last) process of each child, by start order.
        self.children: List[tuple[str, subprocess.Popen[bytes]]] = []
        #: The processes that died and were started again (by :attr:`restarts`).
        self.replaced: List[tuple[str, subprocess.Popen[bytes]]] = []
        #: How often each child was started again.
        self.restarted: Dict[str, int] = {}
        self._commands: Dict[str, List[str]] = {}
        self._lock = threading.Condition()  # notified when a watcher has decided
        self._settled: Dict[str, bool] = {}  # a watcher's child exited and is not restarted
        self._closing = False
        self._watchers: List[threading.Thread] = []
        self.out_dir = self.work_dir / "out"
        self.event_log_path = self.work_dir / "events.json"
        self.log_dir = self.work_dir / "logs"
        self.secure = secure
        self.credentials_dir = self.work_dir / "credentials"

    @property
    def endpoint(self) -> str:
        """The time-master's endpoint, where clients connect."""
        return f"tcp/127.0.0.1:{self.port}"

    def credentials_for(self, identity: str) -> Optional[Path]:
        """The credentials folder of an identity of a secured run (None when not secured)."""
        return self.credentials_dir / identity if self.secure else None

    def _credentials_args(self, identity: str) -> List[str]:
        folder = self.credentials_for(identity)
        return [] if folder is None else ["--credentials", str(folder)]

    def _participants(self) -> str:
        parts = [f"{s}={s}" for s in self.services]
        if self.recorder:
            parts.append("recorder=recorder")
        parts += [f"{n}=federate" for n in self.federates]
        return ",".join(parts)

    def _spawn(self, name: str, cmd: List[str], log_name: Optional[str] = None) -> subprocess.Popen[bytes]:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / f"{log_name or name}.log", "wb")
        env = dict(os.environ)
        # Only the credentials given on the command line count.
        env.pop("SKIDSIM_CREDENTIALS", None)
        env.setdefault("RUST_LOG", "info,zenoh=warn,zenoh_link_tls::utils=error")
        env.update(self.env)
        if self.cpu is not None and shutil.which("taskset"):
            cmd = ["taskset", "-c", str(self.cpu), *cmd]
        try:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=log, env=env)
        finally:
            log.close()
        if self.cpu is not None and not shutil.which("taskset"):
            try:
                os.sched_setaffinity(proc.pid, {self.cpu})
            except OSError:
                pass
        return proc

    def _start_child(self, name: str, cmd: List[str]) -> None:
        """Starts a child; with :attr:`restarts`, a watcher starts it again when it fails."""
        proc = self._spawn(name, cmd)
        self.children.append((name, proc))
        if self.restarts > 0 and name != "time-master":
            self._commands[name] = cmd
            watcher = threading.Thread(target=self._watch, args=(name, proc),
                                       name=f"skidsim-watch-{name}", daemon=True)
            self._watchers.append(watcher)
            watcher.start()

    def _watch(self, name: str, proc: subprocess.Popen[bytes]) -> None:
        """Waits for a supervised child to exit; starts it again after a failure while the
        time-master runs, at most :attr:`restarts` times."""
        while True:
            code = proc.wait()
            with self._lock:
                master = dict(self.children).get("time-master")
                n = self.restarted.get(name, 0)
                if self._closing or code == 0 or n >= self.restarts or master is None \
                        or master.poll() is not None:
                    self._settled[name] = True
                    self._lock.notify_all()
                    return
                self.restarted[name] = n + 1
                new = self._spawn(name, self._commands[name], f"{name}.{n + 1}")
                i = next(i for i, (c, p) in enumerate(self.children) if p is proc)
                self.children[i] = (name, new)
                self.replaced.append((name, proc))
                self._lock.notify_all()
            proc = new

    def kill(self, service: str) -> None:
        """Sends SIGKILL to a child (``plant-service``, ``recorder``, …) as a crash would; with
        :attr:`restarts` it is started again.

        Raises:
            KeyError: no child of that name.
        """
        with self._lock:
            proc = dict(self.children)[service]
            proc.kill()

    def start(self) -> "LocalRun":
        """Starts the time-master, waits until it listens (another port if its own was taken),
        then the other children; returns self. A :class:`skidsim.Run` or a federate then knows
        when the run answers."""
        self.work_dir.mkdir(parents=True, exist_ok=True)
        if self.secure and not self.credentials_dir.exists():
            subprocess.run([str(find_binary("skidsim", self.bin_dir)), "credentials",
                            str(self.credentials_dir), "--participants", self._participants(),
                            "--days", "1"], check=True, stdout=subprocess.DEVNULL)
        common = ["--run-id", self.run_id, "--join-timeout", str(self.join_timeout)]
        if self.lowlatency:
            common.append("--lowlatency")
        try:
            for attempt in range(5):
                self.port = free_port()
                master = [str(find_binary("time-master", self.bin_dir)), *common,
                          "--listen", self.endpoint, "--scenario", str(self.scenario),
                          "--participants", self._participants(),
                          "--event-log", str(self.event_log_path),
                          *self._credentials_args("time-master")]
                if self.force_federate:
                    master += ["--force-federate", self.force_federate]
                if self.events is not None:
                    master += ["--events", str(self.events)]
                if self.window is not None:
                    master += ["--window", str(self.window)]
                if self.heartbeat_timeout_ms is not None:
                    master += ["--heartbeat-timeout-ms", str(self.heartbeat_timeout_ms)]
                if self.recovery_timeout_ms is not None:
                    master += ["--recovery-timeout-ms", str(self.recovery_timeout_ms)]
                self._start_child("time-master", master)
                # The others connect only once it listens (so no other peer can take its port).
                proc = self.children[-1][1]
                deadline = time.monotonic() + 20.0
                while not _listening(self.port) and proc.poll() is None:
                    if time.monotonic() > deadline:
                        raise Timeout(f"the time-master does not listen on {self.endpoint}: "
                                      f"{self.log_tail('time-master')}")
                    time.sleep(0.005)
                if proc.poll() is None:
                    break
                self.children.pop()
                if "in use" not in self.log_tail("time-master") or attempt == 4:
                    raise SkidsimError(f"the time-master exited with {proc.returncode}: "
                                       f"{self.log_tail('time-master')}")
            connect = ["--connect", self.endpoint]
            for service in SERVICES[1:]:
                if _ROLE_OF_SERVICE[service] in self.services:
                    self._start_child(service, [str(find_binary(service, self.bin_dir)), *common,
                                                *connect,
                                                *self._credentials_args(_ROLE_OF_SERVICE[service])])
            if self.recorder:
                self._start_child("recorder", [str(find_binary("skidsim", self.bin_dir)), "record",
                                         *common, *connect, "--out", str(self.out_dir),
                                         "--quiet", *self._credentials_args("recorder")])
        except BaseException:
            self.close()
            raise
        return self

    def check_alive(self) -> None:
        """Raises SkidsimError naming the first child that exited with a failure."""
        for name, proc in self.children:
            code = proc.poll()
            if code is not None and code != 0:
                raise SkidsimError(f"{name} exited with {code}; see {self.log_dir / (name + '.log')}: "
                                   f"{self.log_tail(name)}")

    def log_tail(self, name: str, n: int = 1500) -> str:
        """The end of a child's log."""
        try:
            return (self.log_dir / f"{name}.log").read_text(errors="replace")[-n:]
        except OSError:
            return ""

    def wait(self, timeout: float = 120.0) -> Dict[str, int]:
        """Waits for every child to exit; returns their exit codes by name.

        Raises:
            Timeout: some child is still running after ``timeout`` s (it is left running;
                :meth:`close` kills it).
        """
        deadline = time.monotonic() + timeout
        codes: Dict[str, int] = {}
        for name, _ in list(self.children):
            # The latest process of the name (a watcher may replace it meanwhile).
            while True:
                with self._lock:
                    proc = dict(self.children)[name]
                try:
                    code = proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    raise Timeout(f"{name} still running after {timeout} s: "
                                  f"{self.log_tail(name)}") from None
                with self._lock:
                    # A supervised child: its watcher decides whether it is started again.
                    while name in self._commands and not self._settled.get(name) \
                            and dict(self.children)[name] is proc:
                        left = deadline - time.monotonic()
                        if left <= 0:
                            raise Timeout(f"{name} exited with {code}, and was neither started "
                                          f"again nor given up within {timeout} s")
                        self._lock.wait(left)
                    if dict(self.children)[name] is proc:
                        codes[name] = code
                        break
        return codes

    def wait_success(self, timeout: float = 120.0) -> None:
        """:meth:`wait`, then raises SkidsimError if a child failed (with its log's end)."""
        codes = self.wait(timeout)
        bad = {n: c for n, c in codes.items() if c != 0}
        if bad:
            name = next(iter(bad))
            raise SkidsimError(f"children failed: {bad}; {name}: {self.log_tail(name)}")

    def summary(self) -> Dict[str, Any]:
        """The recorder's summary (after the run)."""
        return read_summary(self.out_dir)

    def event_log(self) -> List[ScheduledEvent]:
        """The time-master's event log (after the run)."""
        return read_event_log(self.event_log_path)

    def close(self) -> None:
        """Kills every child still running (none is started again) and reaps them all."""
        with self._lock:
            self._closing = True
        for _, proc in self.children + self.replaced:
            if proc.poll() is None:
                try:
                    proc.kill()
                except OSError:
                    pass
        for _, proc in self.children + self.replaced:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        for w in self._watchers:
            w.join(timeout=10)

    def __enter__(self) -> "LocalRun":
        return self.start() if not self.children else self

    def __exit__(self, *exc: Any) -> None:
        self.close()
