"""Cases per hour of a campaign: locally without and with forks, and on a Dask cluster."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple, Union

from .spec import ALLOWED_FAILURES, Campaign, CampaignError, FORK_COLUMNS
from .outcomes import CampaignResult, same_outcomes
from .execute import _cpu_count
from .cluster import connect_scheduler
from .run import run_campaign


@dataclasses.dataclass
class BenchRow:
    """One line of :func:`bench`: how the cases ran, their number and the campaign's wall time
    (submission of the first case to the last outcome; the cluster's start-up apart)."""

    label: str
    cases: int
    seconds: float

    @property
    def cases_per_hour(self) -> float:
        return self.cases * 3600.0 / self.seconds if self.seconds > 0 else math.inf


def _timed(label: str, campaign: Campaign, out: Path, **kwargs: Any) -> Tuple[BenchRow, CampaignResult]:
    started = time.monotonic()
    result = run_campaign(campaign, out, plot=False, progress=None, **kwargs)
    return BenchRow(label, len(result.outcomes), time.monotonic() - started), result


def bench(campaign: Campaign, out_dir: Union[str, Path], *, scheduler: Optional[str] = None,
          jobs: Optional[int] = None, skidsim: Optional[Union[str, Path]] = None,
          say: Callable[[str], None] = print) -> List[BenchRow]:
    """Cases per hour of ``campaign``: run locally (``jobs`` at once) twice without forks and
    twice with them, alternated as no forks, forks, forks, no forks (into ``out_dir/local-no-forks``,
    ``local``, ``local-2`` and ``local-no-forks-2``) so that neither way gains by its place in the
    series, each way's rate over its two campaigns; then with forks on a Dask cluster into
    ``out_dir/cluster`` (the one at ``scheduler``, else a LocalCluster of two worker processes of
    one thread started here, with :data:`ALLOWED_FAILURES`). The five tables must agree
    (:func:`same_outcomes`; the forked and the unforked apart from :data:`FORK_COLUMNS`), else a
    CampaignError."""
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise CampaignError(f"--out {out} is not empty: choose a new folder")
    at_once = jobs or campaign.jobs or _cpu_count()
    rows: List[BenchRow] = []
    results: List[CampaignResult] = []
    local: Dict[bool, List[Tuple[BenchRow, CampaignResult]]] = {False: [], True: []}
    for folder, forks in (("local-no-forks", False), ("local", True), ("local-2", True),
                          ("local-no-forks-2", False)):
        label = f"local, {'forks' if forks else 'no forks'} ({at_once} at once)"
        row, result = _timed(label, campaign, out / folder, jobs=jobs, skidsim=skidsim, forks=forks)
        local[forks].append((row, result))
        say(f"{row.label}: {row.cases} cases in {row.seconds:.1f} s")
    for forks in (False, True):
        (first, result), (second, again) = local[forks]
        rows.append(BenchRow(first.label, first.cases + second.cases, first.seconds + second.seconds))
        results.append(result)
        diffs = same_outcomes(result.outcomes_csv, again.outcomes_csv)
        if diffs:
            raise CampaignError("the outcomes of the same campaign run twice differ:\n  "
                                + "\n  ".join(diffs[:20]))
    cluster = None
    if scheduler is None:
        try:
            import dask
            import distributed
        except ImportError:
            raise CampaignError("--bench needs dask.distributed: pip install 'skidsim[cluster]'") from None
        with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES}):
            cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                               dashboard_address=None)
        address = cluster.scheduler_address
    else:
        address = scheduler
    try:
        with connect_scheduler(address) as client:
            workers = client.scheduler_info(n_workers=-1)["workers"].values()
            n, threads = len(workers), sum(w["nthreads"] for w in workers)
            label = (f"Dask cluster ({n} worker{'s' if n != 1 else ''}, {threads} thread"
                     f"{'s' if threads != 1 else ''}{', started here' if cluster else ''}), forks")
            row, result = _timed(label, campaign, out / "cluster", client=client,
                                 skidsim=skidsim if cluster else None)
            rows.append(row)
            results.append(result)
            say(f"{row.label}: {row.cases} cases in {row.seconds:.1f} s")
    finally:
        if cluster is not None:
            cluster.close()
    whole, forked, remote = (r.outcomes_csv for r in results)
    for what, diffs in (("with forks differ from those without", same_outcomes(whole, forked, FORK_COLUMNS)),
                        ("of the cluster differ from the local run's", same_outcomes(forked, remote))):
        if diffs:
            raise CampaignError(f"the outcomes {what}:\n  " + "\n  ".join(diffs[:20]))
    n_forked = sum(1 for o in results[1].outcomes if o.forked_from)
    say(f"campaign {campaign.name} ({campaign.mode}), {len(results[0].outcomes)} cases, {n_forked} of them "
        f"forked, {time.strftime('%Y-%m-%d')}: outcomes identical in all five tables")
    for r in rows:
        say(f"  {r.label:<56} {r.cases_per_hour:10.0f} cases/h")
    say(f"  forks: {rows[1].cases_per_hour / rows[0].cases_per_hour:.2f} x the cases per hour without (local)")
    for line in results[1].fork_report():
        say(f"  {line}")
    return rows
