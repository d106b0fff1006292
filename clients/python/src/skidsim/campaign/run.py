""":func:`run_campaign`: every case of a campaign into its folder, locally or on a cluster."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Callable, List, Optional, Union

from ..launch import find_binary
from .spec import Campaign, CampaignError, _check_number
from .scenarios import case_scenario, dumps_toml
from .plan import _ForkPlan, _plan_forks
from .outcomes import CampaignResult, Outcome, write_outcomes
from .execute import _CaseRun, _Task, _case_job, _cpu_count, _outcome, _run_locally
from .cluster import _run_on_cluster
from .plot import plot_campaign

if TYPE_CHECKING:  # pragma: no cover - dask is the optional `cluster` extra
    import distributed


def run_campaign(campaign: Campaign, out_dir: Union[str, Path], *, jobs: Optional[int] = None,
                 skidsim: Optional[Union[str, Path]] = None, plot: bool = True,
                 progress: Optional[Callable[[str], None]] = print,
                 client: Optional["distributed.Client"] = None, forks: bool = True) -> CampaignResult:
    """Runs every case of ``campaign`` into ``out_dir`` (which must be new or empty): writes
    ``campaign.json``, each case's scenario, ``outcomes.csv`` and ``campaign.png``.

    Args:
        jobs: cases at once (default: the campaign's ``jobs``, else the number of CPUs); local
            runs only.
        skidsim: the ``skidsim`` binary (default: :func:`skidsim.launch.find_binary`); with a
            ``client``, its path on the workers (default: ``find_binary`` on each worker).
        plot: draw ``campaign.png`` (needs matplotlib).
        progress: called with one line per finished case (``None``: quiet).
        client: a ``distributed.Client``: the cases run as tasks on its cluster's workers, each
            worker as many at once as it has threads, each in a temporary folder of the worker
            whose files come back into ``out_dir/cases/<case>/``; a case whose worker is lost
            is run again on another (up to the scheduler's ``allowed-failures``, Dask's default
            :data:`ALLOWED_FAILURES`; then it is a failed case). The outcomes are the local run's.
        forks: run the cases that share their run up to a checkpoint as forks of one base (see
            the module's docstring; bases of their own in ``out_dir/bases/``); the outcomes are
            those without forks but for :data:`FORK_COLUMNS` and :data:`TIMING_COLUMNS`.

    Raises:
        CampaignError: the definition does not fit the scenarios (e.g. a kill after the end),
            ``out_dir`` holds files, ``jobs`` with a ``client``, or a worker cannot run cases
            (no skidsim binary: the message names the worker).
        KeyboardInterrupt: after every case's processes were killed (the outcomes so far are
            written).
    """
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise CampaignError(f"--out {out} is not empty: choose a new folder (a campaign's outcomes "
                            "must come from its own runs)")
    if client is None:
        binary = Path(skidsim) if skidsim is not None else find_binary("skidsim")
        if not (binary.is_file() and os.access(binary, os.X_OK)):
            raise CampaignError(f"--skidsim {binary} is not an executable file")
        n_jobs = jobs if jobs is not None else (campaign.jobs or _cpu_count())
        _check_number("jobs", n_jobs, "int", 1, 4096)
    elif jobs is not None:
        raise CampaignError("--jobs applies to a local run: on a Dask cluster each worker runs as "
                            "many cases at once as it has threads (dask worker --nthreads)")
    cases = campaign.cases()
    parsed = {c.name: case_scenario(c, campaign) for c in cases}  # every error before any run
    scenarios = {name: dumps_toml(s) for name, s in parsed.items()}
    plan = _plan_forks(cases, campaign, parsed) if forks else \
        _ForkPlan(whole={c.name: "forks off" for c in cases})
    out.mkdir(parents=True, exist_ok=True)
    (out / "campaign.json").write_text(json.dumps(
        {"campaign": campaign.to_json(), "cases": [c.name for c in cases],
         "forks": {n: p.label for n, p in plan.forks.items()} if forks else None}, indent=2) + "\n")
    token = f"{os.getpid()}-{time.time_ns() % 10**9}"
    kept = plan.kept_times()
    tasks = [_Task(_case_job(c, campaign, token, dumps_toml(case_scenario(c, campaign)), name=folder,
                             keep_checkpoints=kept[folder]), None)
             for folder, c in plan.own_bases.items()]
    for c in cases:
        job = _case_job(c, campaign, token, scenarios[c.name], keep_checkpoints=kept.get(f"cases/{c.name}", ()),
                        fork=plan.forks.get(c.name), not_forked=plan.whole.get(c.name, ""))
        tasks.append(_Task(job, c))
    tasks.sort(key=lambda t: not t.job.keep_checkpoints)  # the bases first, else in case order
    for t in tasks:
        (out / t.job.folder).mkdir(parents=True)
        (out / t.job.folder / "scenario.toml").write_text(t.job.scenario)
    outcomes: List[Outcome] = []

    def finished(task: _Task, run: _CaseRun) -> None:
        where = f" on {run.worker}" if run.worker else ""
        if task.case is None:  # a base of its own: no outcome
            if progress is not None:
                what = "completed" if run.completed else f"FAILED: {run.error}; its forks run from step 0"
                progress(f"[base] {task.job.name}: {what} ({run.wall_seconds:.1f} s{where})")
            return
        o = _outcome(task.case, task.job, run)
        outcomes.append(o)
        if progress is not None:
            how = f", forked from {o.forked_from}" if o.forked_from else \
                (f", from step 0: {run.fork_note}" if run.fork_note else "")
            progress(f"[{len(outcomes)}/{len(cases)}] {o.case.name}: {o.describe()} "
                     f"({o.wall_seconds:.1f} s{where}{how})")

    try:
        if client is None:
            _run_locally(tasks, out, binary, n_jobs, finished)
        else:
            _run_on_cluster(client, tasks, out, f"{campaign.name}-{token}",
                            None if skidsim is None else str(skidsim), finished)
    finally:
        if outcomes:  # the cases that finished, also when stopped early
            write_outcomes(outcomes, out / "outcomes.csv")
    csv_path = out / "outcomes.csv"
    png = plot_campaign(csv_path, out / "campaign.png", f"campaign {campaign.name}") if plot else None
    return CampaignResult(sorted(outcomes, key=lambda o: o.case.index), csv_path, png)
