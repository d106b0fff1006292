"""Cases on a Dask cluster (the ``cluster`` extra): each a task that runs the same ``skidsim
run`` in a temporary folder of its worker and returns its outcome with the folder zipped."""

from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Dict, Optional, Sequence

from ..processes import ProcessGroups
from ..launch import find_binary
from .spec import CampaignError
from .execute import _CaseJob, _CaseRun, _Task, _base_files, _execute, _pack, _unpack

if TYPE_CHECKING:  # pragma: no cover - dask is the optional `cluster` extra
    import distributed


def _run_on_worker(job: _CaseJob, base: Optional[_CaseRun] = None) -> _CaseRun:
    """A case as a Dask task: run in a temporary folder of the worker, its files sent back zipped
    with the outcome (the worker shares no filesystem with the submitter). A fork takes its
    base's task's result (``base``: Dask runs it after that task, and brings its result here)."""
    from distributed import Event, get_worker

    where = get_worker().address
    try:
        binary = Path(job.skidsim) if job.skidsim else find_binary("skidsim")
    except FileNotFoundError as e:
        raise CampaignError(f"worker {where}: {e}") from None
    if not (binary.is_file() and os.access(binary, os.X_OK)):
        raise CampaignError(f"worker {where}: {binary} is not an executable file")
    stop = Event(job.stop_event)

    def stopped() -> bool:
        try:
            return bool(stop.is_set())
        except Exception:  # the scheduler out of reach for now: the case's timeout still holds
            return False

    children = ProcessGroups()
    with tempfile.TemporaryDirectory(prefix="skidsim-case-") as tmp:
        case_dir = Path(tmp) / job.folder
        base_run = None
        if job.fork is not None and base is not None and base.completed:
            _unpack(base.files, Path(tmp) / job.fork.folder, f"base {job.fork.base} from {base.worker}",
                    _base_files(job.fork.step))
            base_run = Path(tmp) / job.fork.folder / "run"
        try:
            run = _execute(job, case_dir, binary, children, stopped, base_run)
        finally:
            children.kill_all()
        run.worker = where
        run.files = _pack(case_dir)
    return run


def _run_on_cluster(client: "distributed.Client", tasks: Sequence[_Task], out: Path, prefix: str,
                    skidsim: Optional[str], finished: Callable[[_Task, _CaseRun], None]) -> None:
    """The tasks as Dask tasks (keys ``<campaign>-<token>-<case>``, ``...-<group>__base`` for a
    base of its own), the bases first; a fork's task takes its base's as an argument. Each
    result's files are unpacked into its folder in ``out`` as it arrives. On an error or Ctrl-C
    the tasks left are cancelled and the Event ``<prefix>-stop`` kills the cases running (within
    2 s)."""
    from distributed import Event, KilledWorker, as_completed

    stop = Event(f"{prefix}-stop", client=client)
    pending: Dict[Any, _Task] = {}
    submitted: Dict[str, Any] = {}  # folder → future, for the forks' arguments
    for t in tasks:
        job = dataclasses.replace(t.job, skidsim=skidsim, stop_event=stop.name)
        base = submitted[t.base] if t.base is not None else None
        fut = client.submit(_run_on_worker, job, base, key=f"{prefix}-{t.job.tag}", retries=0,
                            priority=1 if t.job.keep_checkpoints else 0)
        submitted[t.job.folder] = fut
        pending[fut] = t
    submitted.clear()  # the scheduler keeps a base's result until its forks are done
    try:
        for fut in as_completed(list(pending), loop=client.loop):  # not the default client's
            t = pending.pop(fut)
            try:
                run = fut.result()
            except KilledWorker as e:  # its worker died while running it, allowed-failures + 1 times
                whose = "it" if str(getattr(e, "task", fut.key)) == str(fut.key) else f"its base {t.base}"
                run = _CaseRun(False, f"lost every worker that ran {whose} (Dask KilledWorker: {e})"[:500],
                               "", None, 0.0, None)
            fut.release()
            if run.files:
                _unpack(run.files, out / t.job.folder, f"{t.job.name} from {run.worker}")
                run.files = b""
            finished(t, run)
    finally:
        if pending:
            stop.set()
            client.cancel(list(pending))


def connect_scheduler(address: str, timeout: float = 10.0) -> "distributed.Client":
    """A client of the Dask scheduler at ``address`` (``tcp://HOST:PORT``) that has a worker.

    Raises:
        CampaignError: dask.distributed is not installed, the scheduler cannot be reached within
            ``timeout`` seconds, or it has no worker after another ``timeout`` (the message
            names the address).
    """
    try:
        import distributed
    except ImportError:
        raise CampaignError("--scheduler needs dask.distributed: pip install 'skidsim[cluster]'") from None
    try:
        client = distributed.Client(address, timeout=timeout, set_as_default=False)
    except Exception as e:  # OSError or TimeoutError, ValueError for a malformed address
        raise CampaignError(f"cannot reach the Dask scheduler at {address} within {timeout} s: "
                            f"{type(e).__name__}: {e}") from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (TimeoutError, OSError):
        client.close()
        raise CampaignError(f"the Dask scheduler at {address} has no worker after {timeout} s: "
                            f"start some (dask worker {address})") from None
    return client
