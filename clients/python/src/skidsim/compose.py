"""Fault experiments on a docker compose run (``compose.yaml``), through the Docker Engine API.

The ``compose`` extra (``pip install 'skidsim[compose]'``) brings the ``docker`` package. A
:class:`ComposeRun` finds a compose project's containers by their labels
(``com.docker.compose.project``, ``com.docker.compose.service``), reads the run's settings from
the time-master's container (run id, published port, the credentials folder), follows the run
as an observer (:class:`skidsim.Run` with the credentials' ``observer`` identity) and kills
(SIGKILL) or hangs (pauses) the plant's, the controller's or the trajectory's container when
that service reaches a chosen simulated time. A killed container is started again as soon as
the time-master has seen it go; a paused one is restarted once the time-master has declared it
hung (no heartbeat for its ``--heartbeat-timeout-ms``). Either way the run goes back to its last
checkpoint and ends with the digest it has without the fault::

    python -m skidsim.compose fault --kill plant@30 --hang controller@60

runs ``docker compose up`` (or ``docker-compose up``) in the folder of ``compose.yaml``, applies
the faults, and exits with the run's status (0: completed, every fault recovered). ``--attach``
works on a project already up instead. From Python::

    from skidsim.compose import ComposeRun, Fault
    with ComposeRun.up("compose.yaml") as run:
        report = run.experiment([Fault("kill", "plant", 30.0), Fault("hang", "controller", 60.0)])
    print(report.completed, report.digest, report.restores)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from .client import Run
from .errors import RunNotFound, SkidsimError

#: The services whose containers a fault may hit: the run replaces them from a checkpoint
#: (the recorder and the time-master it does not, docs/faults.md).
SERVICES = ("plant", "controller", "trajectory")
ACTIONS = ("kill", "hang")
PROJECT = "com.docker.compose.project"
SERVICE = "com.docker.compose.service"
WORKING_DIR = "com.docker.compose.project.working_dir"
#: The time-master's port inside its container (compose.yaml).
MASTER_PORT = "7447/tcp"


class ComposeError(SkidsimError):
    """The compose project is not there, not as expected, or a fault could not be applied."""


@dataclass(frozen=True)
class Fault:
    """A kill or a hang of one service's container once it reaches ``at`` simulated seconds."""

    action: str
    service: str
    at: float

    def __post_init__(self) -> None:
        if self.action not in ACTIONS:
            raise ComposeError(f"fault action {self.action!r}: one of {', '.join(ACTIONS)}")
        if self.service not in SERVICES:
            raise ComposeError(f"fault service {self.service!r}: one of {', '.join(SERVICES)}")
        if not (self.at >= 0.0 and self.at < float("inf")):
            raise ComposeError(f"fault time {self.at!r}: a finite number of seconds >= 0")

    @staticmethod
    def parse(action: str, text: str) -> "Fault":
        """``("kill", "plant@30")`` → ``Fault("kill", "plant", 30.0)``."""
        service, sep, at = text.partition("@")
        if not sep:
            raise ComposeError(f"--{action} {text!r}: SERVICE@SECONDS, e.g. plant@30")
        try:
            seconds = float(at)
        except ValueError:
            raise ComposeError(f"--{action} {text!r}: {at!r} is not a number of seconds") from None
        return Fault(action, service, seconds)


@dataclass
class FaultOutcome:
    """What became of one fault."""

    fault: Fault
    #: The service's next step when its container was killed or paused.
    applied_at_step: Optional[int] = None
    #: Wall seconds from the fault until the time-master listed the service as lost.
    lost_after: Optional[float] = None
    #: What the time-master said ("vanished at step …", "hung: no heartbeat for … ms").
    why: Optional[str] = None
    #: Wall seconds from the fault until the run went back to a checkpoint (a new epoch).
    recovered_after: Optional[float] = None
    #: The epoch the run continued in.
    epoch: Optional[int] = None

    @property
    def recovered(self) -> bool:
        return self.epoch is not None


@dataclass
class Report:
    """How a compose run with faults ended."""

    project: str
    run_id: str
    faults: List[FaultOutcome] = field(default_factory=list)
    #: The time-master ended the run normally.
    completed: bool = False
    failure: Optional[str] = None
    #: The recorder's digest of the run, as the time-master's end announced it.
    digest: Optional[str] = None
    #: Restores from a checkpoint the run made (its epoch at the end).
    restores: int = 0
    #: Exit codes of the time-master's and the recorder's containers.
    exit_codes: Dict[str, Optional[int]] = field(default_factory=dict)
    #: The run's output folder on the host.
    out: Optional[str] = None

    @property
    def ok(self) -> bool:
        """Completed, every fault recovered, the time-master and the recorder exited 0."""
        return (self.completed and all(f.recovered for f in self.faults)
                and all(c == 0 for c in self.exit_codes.values()))

    def to_json(self) -> Dict[str, Any]:
        out = asdict(self)
        for f, o in zip(out["faults"], self.faults):
            f["recovered"] = o.recovered
        out["ok"] = self.ok
        return out


def compose_command() -> List[str]:
    """``docker compose`` (v2) where it answers, else ``docker-compose`` (v1)."""
    docker = shutil.which("docker")
    if docker and subprocess.run([docker, "compose", "version"], stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL).returncode == 0:
        return [docker, "compose"]
    v1 = shutil.which("docker-compose")
    if v1:
        return [v1]
    raise ComposeError("neither `docker compose` nor `docker-compose` is installed")


def _docker_client() -> Any:
    try:
        import docker
    except ImportError:
        raise ComposeError("the Docker Engine API needs the `docker` package: "
                           "pip install 'skidsim[compose]'") from None
    try:
        client = docker.from_env()
        client.ping()
    except Exception as e:  # docker.errors.DockerException, requests' connection errors
        raise ComposeError(f"cannot talk to the Docker Engine: {e}") from None
    return client


class ComposeRun:
    """A compose project of ``compose.yaml`` and the run it holds.

    Args:
        project: the compose project's name; ``None``: the one project whose containers were
            started from ``workdir`` (the folder of ``compose.yaml``).
        workdir: the folder of ``compose.yaml`` (default: the current folder).
        client: a ``docker.DockerClient`` (default: ``docker.from_env()``).
        process: the ``compose up`` process this project runs under, if it was started here
            (:meth:`up`); :meth:`close` ends it.
    """

    def __init__(self, project: Optional[str] = None, *, workdir: "os.PathLike[str] | str" = ".",
                 client: Any = None, process: Optional[subprocess.Popen] = None) -> None:
        self.workdir = Path(workdir).resolve()
        self.client = client if client is not None else _docker_client()
        self.process = process
        self._project = project
        self._observer: Optional[Run] = None
        self._settings: Optional[Dict[str, str]] = None

    @classmethod
    def up(cls, compose_file: "os.PathLike[str] | str" = "compose.yaml", *,
           project: Optional[str] = None, args: Sequence[str] = (), log: Any = None,
           client: Any = None) -> "ComposeRun":
        """Starts ``compose up`` for ``compose_file`` (in its folder, as a user would) and
        returns the project it runs; its output goes to ``log`` (a file; default: this
        process's standard output)."""
        path = Path(compose_file).resolve()
        if not path.is_file():
            raise ComposeError(f"no compose file {path}")
        command = compose_command() + ["-f", str(path)]
        if project:
            command += ["-p", project]
        command += ["up", *args]
        process = subprocess.Popen(command, cwd=path.parent, stdin=subprocess.DEVNULL,
                                   stdout=log, stderr=subprocess.STDOUT if log else None)
        return cls(project, workdir=path.parent, client=client, process=process)

    # -- the project's containers --

    @property
    def project(self) -> str:
        """The project's name (found from the containers' labels when not given)."""
        if self._project is None:
            names = set()
            for c in self.client.containers.list(all=True, ignore_removed=True, filters={"label": WORKING_DIR}):
                if Path(c.labels.get(WORKING_DIR, "")).resolve() == self.workdir:
                    names.add(c.labels[PROJECT])
            if len(names) != 1:
                raise ComposeError(
                    f"no compose project started from {self.workdir}" if not names else
                    f"several compose projects started from {self.workdir}: {', '.join(sorted(names))} (name one)")
            self._project = names.pop()
        return self._project

    def container(self, service: str) -> Any:
        """The container of ``service`` (the newest, should there be several)."""
        found = self.client.containers.list(all=True, ignore_removed=True, filters={"label": [
            f"{PROJECT}={self.project}", f"{SERVICE}={service}"]})
        if not found:
            raise ComposeError(f"project {self.project} has no container of service {service}")
        found.sort(key=lambda c: c.attrs.get("Created", ""))
        return found[-1]

    def containers(self) -> Dict[str, Any]:
        """Every container of the project, by service."""
        out: Dict[str, Any] = {}
        for c in self.client.containers.list(all=True, ignore_removed=True, filters={"label": f"{PROJECT}={self.project}"}):
            out[c.labels.get(SERVICE, c.name)] = c
        return out

    def wait_container(self, service: str, *, running: bool = True, timeout: float = 600.0) -> Any:
        """Waits until the project has a container of ``service`` (running, by default)."""
        deadline = time.monotonic() + timeout
        while True:
            self._check_process()
            try:
                c = self.container(service)
                c.reload()
                if not running or c.status == "running":
                    return c
            except ComposeError:
                pass
            if time.monotonic() > deadline:
                raise ComposeError(f"no running container of {service} within {timeout} s")
            time.sleep(0.2)

    def _check_process(self) -> None:
        if self.process is not None and self.process.poll() is not None:
            raise ComposeError(f"compose up exited {self.process.returncode} before the run began")

    # -- the run --

    def settings(self) -> Dict[str, str]:
        """The run's id, the host endpoint of its time-master and its credentials and output
        folders, from the time-master's container."""
        tm = self.container("time-master")
        tm.reload()
        env = dict(e.split("=", 1) for e in tm.attrs["Config"].get("Env") or [] if "=" in e)
        mounts = {m["Destination"]: m["Source"] for m in tm.attrs.get("Mounts", [])}
        bindings = (tm.attrs["NetworkSettings"].get("Ports") or {}).get(MASTER_PORT) or []
        if not bindings:
            raise ComposeError(f"the time-master's {MASTER_PORT} is not published (is it running?)")
        host = bindings[0].get("HostIp") or "127.0.0.1"
        if host in ("0.0.0.0", "::"):
            host = "127.0.0.1"
        if "/credentials" not in mounts:
            raise ComposeError("the time-master mounts no /credentials: not skidsim's compose.yaml?")
        return {
            "run_id": env.get("SKIDSIM_RUN_ID", "compose"),
            "endpoint": f"tls/{host}:{bindings[0]['HostPort']}",
            "credentials": str(Path(mounts["/credentials"]).parent),
            "out": mounts.get("/out", ""),
        }

    def observer(self, timeout: float = 120.0) -> Run:
        """A read-only client of the run (the credentials' ``observer``), once it answers."""
        if self._observer is None:
            tm = self.wait_container("time-master", timeout=timeout)
            deadline = time.monotonic() + timeout
            while True:
                try:
                    s = self.settings()
                    break
                except ComposeError:
                    if time.monotonic() > deadline:
                        raise
                    tm.reload()
                    time.sleep(0.2)
            self._settings = s
            run = Run(s["run_id"], s["endpoint"], credentials=Path(s["credentials"]) / "observer")
            try:
                run.wait_for_phase(("barrier", "running", "recovering", "restoring", "finished", "failed"),
                                   timeout=max(1.0, deadline - time.monotonic()))
            except BaseException:
                run.close()
                raise
            self._observer = run
        return self._observer

    def hold_and_observe(self, service: str = "plant", timeout: float = 600.0,
                         hold: float = 2.5) -> Run:
        """For a run that is starting: pauses ``service``'s container as soon as it runs, so that
        the run waits at its readiness barrier while the observer connects (a paper run under
        compose takes seconds), then lets it go; returns the observer. The pause lasts at most
        ``hold`` seconds, inside the heartbeat timeout (the service may have joined already)."""
        deadline = time.monotonic() + timeout
        while True:
            self._check_process()
            try:
                c = self.container(service)
                if c.status == "running":
                    break
            except ComposeError:
                pass
            if time.monotonic() > deadline:
                raise ComposeError(f"no running container of {service} within {timeout} s")
            time.sleep(0.02)
        c.pause()
        try:
            return self.observer(timeout=hold)
        except (ComposeError, RunNotFound, SkidsimError):
            pass
        finally:
            c.unpause()
        return self.observer(timeout=min(timeout, 60.0))

    def wait_time(self, service: str, at: float, timeout: float = 600.0) -> int:
        """Waits until ``service`` has computed the steps before ``at`` simulated seconds (its
        next step, as the time-master's status has it from its heartbeats); returns that step."""
        run = self.observer()
        deadline = time.monotonic() + timeout
        while True:
            status = run.status()
            p = status.progress.get(service)
            if p is not None and status.phase == "running" and p.next_step >= int(round(at / status.dt)):
                return p.next_step
            if status.phase in ("finished", "failed"):
                raise ComposeError(f"the run {status.phase} before {service} reached {at} s")
            if time.monotonic() > deadline:
                raise ComposeError(f"{service} did not reach {at} s within {timeout} s")
            time.sleep(0.005)

    def _wait_lost(self, service: str, since: float, timeout: float) -> Optional[str]:
        run = self.observer()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            status = run.status()
            for lost in status.lost:
                if lost.name == service:
                    return lost.why
            if status.phase in ("finished", "failed"):
                raise ComposeError(f"the run {status.phase} ({status.failure}) before {service} was seen lost")
            time.sleep(0.05)
        raise ComposeError(f"the time-master did not list {service} as lost within {timeout} s")

    def _wait_epoch(self, above: int, timeout: float) -> int:
        run = self.observer()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            status = run.status()
            if status.epoch > above and status.phase != "restoring":
                return status.epoch
            if status.phase in ("finished", "failed"):
                if status.epoch > above:
                    return status.epoch
                raise ComposeError(f"the run {status.phase} ({status.failure}) before it recovered")
            time.sleep(0.05)
        raise ComposeError(f"the run did not go back to a checkpoint within {timeout} s")

    def apply(self, fault: Fault, timeout: float = 120.0) -> FaultOutcome:
        """Applies ``fault`` when its service reaches its time, brings the service back and
        waits until the run has gone back to a checkpoint."""
        outcome = FaultOutcome(fault)
        outcome.applied_at_step = self.wait_time(fault.service, fault.at, timeout=max(timeout, 600.0))
        epoch = self.observer().status().epoch
        c = self.container(fault.service)
        t0 = time.monotonic()
        if fault.action == "kill":
            c.kill()  # SIGKILL
        else:
            c.pause()
        outcome.why = self._wait_lost(fault.service, t0, timeout)
        outcome.lost_after = round(time.monotonic() - t0, 3)
        c.reload()
        if c.status == "paused":
            # The hung process goes without being woken (an engine that refuses to kill a
            # paused container gets it unpaused first).
            try:
                c.kill()
            except Exception:  # docker.errors.APIError
                c.unpause()
                c.kill()
        c.reload()
        if c.status != "exited":
            c.wait(timeout=60)
        c.start()
        outcome.epoch = self._wait_epoch(epoch, timeout)
        outcome.recovered_after = round(time.monotonic() - t0, 3)
        return outcome

    def wait_end(self, timeout: float = 600.0) -> Report:
        """Waits for the run's end: the time-master's announcement and its and the recorder's
        containers' exits."""
        run = self.observer()
        assert self._settings is not None
        report = Report(self.project, run.keys.run, out=self._settings["out"] or None)
        result = run.wait_finished(timeout)
        report.completed, report.failure, report.digest = result.completed, result.failure, result.digest
        report.restores = run.epoch
        deadline = time.monotonic() + timeout
        for service in ("time-master", "recorder"):
            c = self.container(service)
            try:
                report.exit_codes[service] = int(
                    c.wait(timeout=max(1.0, deadline - time.monotonic()))["StatusCode"])
            except Exception:  # requests' ReadTimeout
                report.exit_codes[service] = None
        return report

    def experiment(self, faults: Sequence[Fault], timeout: float = 600.0) -> Report:
        """Applies the faults in the order of their times, then waits for the end (a run this
        object started is held at its barrier until it is observed)."""
        if self.process is not None and self._observer is None:
            self.hold_and_observe()
        outcomes = [self.apply(f, timeout=min(timeout, 120.0))
                    for f in sorted(faults, key=lambda f: f.at)]
        report = self.wait_end(timeout)
        report.faults = outcomes
        return report

    def close(self, timeout: float = 120.0) -> Optional[int]:
        """Closes the observer and, for a project started by :meth:`up`, waits for ``compose
        up`` to return (terminating it past ``timeout``); returns its exit code."""
        if self._observer is not None:
            self._observer.close()
            self._observer = None
        if self.process is None:
            return None
        try:
            return self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.terminate()
            return self.process.wait(30)

    def __enter__(self) -> "ComposeRun":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _say(text: str) -> None:
    print(f"skidsim.compose: {text}", file=sys.stderr, flush=True)


def _fault_command(args: argparse.Namespace) -> int:
    faults = [Fault.parse("kill", t) for t in args.kill] + [Fault.parse("hang", t) for t in args.hang]
    if not faults:
        raise ComposeError("no fault: give --kill SERVICE@SECONDS and/or --hang SERVICE@SECONDS")
    log = open(args.log, "w") if args.log else None
    try:
        if args.attach:
            run = ComposeRun(args.project, workdir=Path(args.file).resolve().parent)
        else:
            run = ComposeRun.up(args.file, project=args.project, log=log)
        up_rc: Optional[int] = None
        try:
            report: Optional[Report] = None
            outcomes = []
            try:
                if not args.attach:
                    run.hold_and_observe(timeout=args.timeout)
                for f in sorted(faults, key=lambda f: f.at):
                    o = run.apply(f, timeout=args.recovery_timeout)
                    outcomes.append(o)
                    _say(f"{f.action} {f.service} at step {o.applied_at_step}: lost after {o.lost_after} s "
                         f"({o.why}), back in epoch {o.epoch} after {o.recovered_after} s")
                report = run.wait_end(args.timeout)
                report.faults = outcomes
            finally:
                up_rc = run.close(args.timeout)
        except (ComposeError, RunNotFound) as e:
            _say(f"error: {e}")
            return 1
    finally:
        if log:
            log.close()
    if up_rc is not None:
        report.exit_codes["compose up"] = up_rc
    _say(f"run {report.run_id} of project {report.project}: "
         + ("completed" if report.completed else f"failed: {report.failure}")
         + f", {report.restores} restore(s), digest {report.digest}; output in {report.out}")
    if args.json:
        Path(args.json).write_text(json.dumps(report.to_json(), indent=2) + "\n")
    return 0 if report.ok else 1


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m skidsim.compose",
        description="Fault experiments on skidsim's docker compose run, through the Docker Engine API.")
    sub = parser.add_subparsers(dest="command", required=True)
    f = sub.add_parser("fault", help="run compose.yaml's experiment with kills and hangs, each recovered",
                       description="Runs `docker compose up` (or works on a running project with "
                       "--attach), kills or hangs the named services' containers when each reaches "
                       "its time, brings them back, and exits 0 if the run completed with every "
                       "fault recovered.")
    f.add_argument("--kill", action="append", default=[], metavar="SERVICE@SECONDS",
                   help=f"SIGKILL the service's container at that simulated time, then start it again ({', '.join(SERVICES)})")
    f.add_argument("--hang", action="append", default=[], metavar="SERVICE@SECONDS",
                   help="pause the service's container at that simulated time; once the time-master "
                   "declares it hung, restart it")
    f.add_argument("--file", "-f", default="compose.yaml", help="the compose file (default: ./compose.yaml)")
    f.add_argument("--project", "-p", help="the compose project (default: compose's own, from the folder)")
    f.add_argument("--attach", action="store_true", help="the project is up already: do not run `compose up`")
    f.add_argument("--log", metavar="FILE", help="compose up's output into FILE instead of the terminal")
    f.add_argument("--json", metavar="FILE", help="write the report as JSON")
    f.add_argument("--timeout", type=float, default=600.0, help="seconds the run may take (default 600)")
    f.add_argument("--recovery-timeout", type=float, default=120.0,
                   help="seconds a fault may take to be seen and recovered from (default 120)")
    args = parser.parse_args(argv)
    try:
        return _fault_command(args)
    except ComposeError as e:
        _say(f"error: {e}")
        return 2


if __name__ == "__main__":
    sys.exit(main())
