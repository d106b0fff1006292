"""Running a case: its job (what a runner needs, with no path of the submitting machine), the
``skidsim run`` or ``skidsim resume`` that runs it as a process group of its own within its
timeout, and the local runner that runs several at once."""

from __future__ import annotations

import concurrent.futures
import dataclasses
import io
import json
import os
import shutil
import subprocess
import time
import zipfile
from pathlib import Path, PurePosixPath
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

from ..launch import read_status
from ..processes import ProcessGroups
from .spec import Campaign, CampaignError, Case
from .plan import _ForkPoint
from .outcomes import Outcome


def _why_failed(run_dir: Path, log: Path) -> str:
    """Why a case's ``skidsim`` failed: the error its ``status.json`` gives, else (it failed
    before its run had a status: a bad input) the last error line of its log."""
    error = (read_status(run_dir) or {}).get("error")
    return str(error)[:500] if error else _last_line(log)


def _last_line(path: Path) -> str:
    try:
        lines = [l.strip() for l in path.read_text(errors="replace").splitlines() if l.strip()]
    except OSError:
        return ""
    errors = [l for l in lines if l.startswith("error")]
    return (errors or lines or [""])[-1][:500]


@dataclasses.dataclass(frozen=True)
class _CaseJob:
    """A case as its runner gets it, with no path of the submitting machine, so that it runs the
    same in a thread of the campaign and on a Dask worker (it pickles). Its outcome depends on
    these fields only (the case is pure): a case run again after its worker was lost gives the
    same outcome. A base of the forks that is no case of the campaign is a job too."""

    name: str  # the case's, or bases/<group>
    folder: str  # its folder in the campaign's: cases/<case> or bases/<group>
    scenario: str  # the text of its scenario.toml
    args: Tuple[str, ...]  # options of `skidsim run` and `skidsim resume` alike
    run_id: str  # "" in-process
    distributed: bool
    timeout: float
    keep_checkpoints: Tuple[float, ...] = ()  # a base: --keep-checkpoints=T,... of its forks
    fork: Optional[_ForkPoint] = None  # run as `skidsim resume BASE --at T`
    not_forked: str = ""  # without `fork`: why
    skidsim: Optional[str] = None  # on a worker: its binary (None: find_binary there)
    stop_event: str = ""  # on a worker: the Dask Event set when the campaign stops

    @property
    def tag(self) -> str:
        """The end of its run id and Dask key: the case's name, ``<group>__base`` for a base of
        its own (no case's name holds ``__``)."""
        return f"{self.name.split('/', 1)[1]}__base" if self.folder.startswith("bases/") else self.name


@dataclasses.dataclass
class _CaseRun:
    """What running a case gave, before it is joined to its :class:`Case` (an :class:`Outcome`)."""

    completed: bool
    error: str
    digest: str
    restarts: Optional[int]
    wall_seconds: float
    summary: Optional[Dict[str, Any]]
    worker: str = ""
    files: bytes = b""  # from a worker: the case's folder, zipped
    forked_from: str = ""  # the fork's label, if it ran as one
    fork_note: str = ""  # a fork that ran from step 0 after all: why


def _case_job(case: Case, campaign: Campaign, token: str, scenario: str, *, name: str = "",
              keep_checkpoints: Tuple[float, ...] = (), fork: Optional[_ForkPoint] = None,
              not_forked: str = "") -> _CaseJob:
    """The job of ``case``; ``name`` (``bases/<group>``) makes it a base of its own."""
    args: List[str] = ["--formats", ",".join(campaign.formats)]
    if campaign.mode == "distributed":
        # --no-pin: skidsim pins every run's plant and controller to CPU 0, which would
        # serialise the cases of a campaign that runs several at once.
        args.append("--no-pin")
        if campaign.restarts is not None:
            args += ["--restarts", str(campaign.restarts)]
        for pf in case.process_faults:
            args += pf.argument()
    job = _CaseJob(name or case.name, name or f"cases/{case.name}", scenario, tuple(args), "",
                   campaign.mode == "distributed", campaign.timeout, keep_checkpoints, fork, not_forked)
    return dataclasses.replace(job, run_id=f"{campaign.name}-{token}-{job.tag}") if job.distributed else job


def _command(job: _CaseJob, skidsim: Path, case_dir: Path, base: Optional[Path]) -> List[str]:
    """``skidsim run`` of the job, or with ``base`` (the base's run folder) ``skidsim resume`` of
    its fork."""
    scenario, run_dir = str(case_dir / "scenario.toml"), str(case_dir / "run")
    if base is not None and job.fork is not None:
        cmd = [str(skidsim), "resume", str(base), "--at", repr(job.fork.at), "--scenario", scenario,
               "--out", run_dir]
    else:
        cmd = [str(skidsim), "run", scenario, "--out", run_dir]
        if not job.distributed:
            cmd.append("--in-process")  # a fork runs in its base's mode
        if job.keep_checkpoints:
            # only the checkpoints its forks start from: each kept one costs the base a write
            cmd.append("--keep-checkpoints=" + ",".join(map(repr, job.keep_checkpoints)))
    if job.distributed:
        cmd += ["--run-id", job.run_id]
    return [*cmd, "--quiet", *job.args]


def _wait(proc: subprocess.Popen[bytes], timeout: float, stopped: Optional[Callable[[], bool]]) -> str:
    """Waits for a case's process to exit: "" when it did, else why it must be killed (its
    timeout; ``stopped()``, asked every 2 s, said the campaign stopped)."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return f"timed out after {timeout} s (killed)"
        if ProcessGroups.wait(proc, left if stopped is None else min(left, 2.0)):
            return ""
        if stopped is not None and stopped():
            return "stopped with the campaign (killed)"


def _execute(job: _CaseJob, case_dir: Path, skidsim: Path, children: ProcessGroups,
             stopped: Optional[Callable[[], bool]] = None, base: Optional[Path] = None) -> _CaseRun:
    """Runs one case in ``case_dir`` (``scenario.toml``, ``skidsim.log``, ``run/``): the one way a
    case runs, in a thread of a local campaign as on a Dask worker. A job with a fork point runs
    as a fork of ``base`` (the run folder of its base, which completed); without one (its base
    failed), or if skidsim refuses the fork, it runs from step 0 and ``fork_note`` says why."""
    case_dir.mkdir(parents=True, exist_ok=True)
    (case_dir / "scenario.toml").write_text(job.scenario)
    note = ""
    if job.fork is not None and base is None:
        note = f"its base {job.fork.base} did not complete"
    elif job.fork is not None:
        run, proc = _launch(job, case_dir, _command(job, skidsim, case_dir, base), children, stopped)
        if run.summary is not None or proc is None:  # it ran (or was killed, or stopped)
            run.forked_from = job.fork.label
            return run
        # refused before it ran (e.g. not the same run before T): a bug of the plan, but the
        # case still gets its outcome, from step 0
        note = f"skidsim refused its fork from {job.fork.label}: {run.error}"
        (case_dir / "skidsim.log").replace(case_dir / "fork-refused.log")
        shutil.rmtree(case_dir / "run", ignore_errors=True)
    run, _ = _launch(job, case_dir, _command(job, skidsim, case_dir, None), children, stopped)
    run.fork_note = note
    return run


def _launch(job: _CaseJob, case_dir: Path, cmd: List[str], children: ProcessGroups,
            stopped: Optional[Callable[[], bool]]) -> Tuple[_CaseRun, Optional[subprocess.Popen[bytes]]]:
    """Runs ``cmd`` as the case's process group, logged to ``skidsim.log``, within its timeout:
    what it gave (from ``run/summary.json``) and its process, None if it was not started or was
    killed."""
    run_dir = case_dir / "run"
    log = case_dir / "skidsim.log"
    started = time.monotonic()
    proc = children.start(cmd, log)
    if proc is None:
        return _CaseRun(False, "not started: the campaign was stopped", "", None, 0.0, None), None
    killed = ""
    try:
        killed = _wait(proc, job.timeout, stopped)
        if killed:
            children.kill(proc)
            proc.wait(timeout=10)
    finally:
        if proc.poll() is None:  # an exception in this thread: never leave the case running
            children.kill(proc)
        children.done(proc)
    wall = time.monotonic() - started
    summary = None
    if not killed and (run_dir / "summary.json").is_file():
        with open(run_dir / "summary.json") as f:
            summary = json.load(f)
    if killed:
        error = killed
    elif summary is None:
        error = f"exit code {proc.returncode}, no summary.json: {_why_failed(run_dir, log)}"
    elif proc.returncode != 0 and summary.get("error") is None:
        error = f"exit code {proc.returncode}: {_why_failed(run_dir, log)}"
    else:
        error = summary.get("error") or ""
    completed = bool(summary and summary.get("completed")) and proc.returncode == 0 and not killed
    network = (summary or {}).get("network") or {}
    restarts = network.get("restarts") if job.distributed else None
    run = _CaseRun(completed, error, (summary or {}).get("digest") or "", restarts, wall, summary)
    return run, (None if killed else proc)


def _outcome(case: Case, job: _CaseJob, run: _CaseRun) -> Outcome:
    return Outcome(case, job.run_id, run.completed, run.error, run.digest, run.restarts,
                   run.wall_seconds, run.summary, run.worker, run.forked_from,
                   run.fork_note or ("" if run.forked_from else job.not_forked))


def _pack(folder: Path) -> bytes:
    """The files under ``folder`` as a zip archive (paths relative to it)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                z.write(p, p.relative_to(folder).as_posix())
    return buf.getvalue()


def _unpack(data: bytes, folder: Path, what: str, only: Optional[Callable[[str], bool]] = None) -> None:
    """Unpacks a :func:`_pack` archive into ``folder`` (the files for which ``only`` is true, if
    given), refusing paths that would leave it."""
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        names = z.namelist()
        for name in names:
            p = PurePosixPath(name)
            if p.is_absolute() or ".." in p.parts:
                raise CampaignError(f"{what}: the case's files hold {name!r}, outside its folder")
        z.extractall(folder, [n for n in names if only is None or only(n)])


def _base_files(step: int) -> Callable[[str], bool]:
    """The files of a base's folder that ``skidsim resume BASE/run --at`` its ``step`` reads (the
    checkpoint, and the recorder's state at its step, which the fork resumes)."""
    wanted = {f"run/{n}" for n in ("summary.json", "samples.parquet", "samples.csv",
                                    "scenario.toml", f"checkpoints/step-{step}.bin",
                                    f"checkpoints/step-{step}.recorder")}
    return wanted.__contains__


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


@dataclasses.dataclass(frozen=True)
class _Task:
    """A job and the case whose outcome it gives (``None``: a base of its own, no case)."""

    job: _CaseJob
    case: Optional[Case]

    @property
    def base(self) -> Optional[str]:
        """The folder of the task that it forks from, which runs first."""
        return self.job.fork.folder if self.job.fork is not None else None


def _run_locally(tasks: Sequence[_Task], out: Path, binary: Path, n_jobs: int,
                 finished: Callable[[_Task, _CaseRun], None]) -> None:
    """The tasks in ``n_jobs`` threads of this process, each a process group of its own, in the
    order given once their base (if any) is done; a fork reads its base's folder in ``out``."""
    children = ProcessGroups()
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=n_jobs, thread_name_prefix="campaign")
    done: Dict[str, _CaseRun] = {}
    waiting = list(tasks)
    running: Dict["concurrent.futures.Future[_CaseRun]", _Task] = {}
    try:
        while waiting or running:
            ready = [t for t in waiting if t.base is None or t.base in done]
            for t in ready[:n_jobs - len(running)]:
                waiting.remove(t)
                base = out / t.base / "run" if t.base is not None and done[t.base].completed else None
                running[pool.submit(_execute, t.job, out / t.job.folder, binary, children, None, base)] = t
            if not running:
                raise AssertionError(f"forks without their base: {[t.job.name for t in waiting]}")  # a bug here
            for fut in concurrent.futures.wait(running, return_when=concurrent.futures.FIRST_COMPLETED)[0]:
                t = running.pop(fut)
                done[t.job.folder] = fut.result()
                finished(t, done[t.job.folder])
    finally:
        children.kill_all()  # nothing left running after Ctrl-C or an error (a no-op when done)
        pool.shutdown(wait=True, cancel_futures=True)
