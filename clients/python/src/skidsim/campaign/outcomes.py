"""What the cases gave: each case's :class:`Outcome`, the campaign's :class:`CampaignResult`,
and ``outcomes.csv``, written, read back and compared."""

from __future__ import annotations

import csv
import dataclasses
import math
import re
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Union

from .spec import Case, ERRORS, TIMING_COLUMNS


@dataclasses.dataclass
class Outcome:
    """What one case gave (a row of outcomes.csv)."""

    case: Case
    run_id: str
    completed: bool
    error: str
    digest: str
    restarts: Optional[int]
    wall_seconds: float
    summary: Optional[Dict[str, Any]]
    #: The Dask worker that ran it ("" locally); not a column of outcomes.csv.
    worker: str = ""
    #: The prefix it was forked from, ``"<base> @ T s"`` ("": run from step 0).
    forked_from: str = ""
    #: Why it was not forked (e.g. faults before the first checkpoint); not a column.
    fork_note: str = ""

    @property
    def recovered(self) -> Optional[bool]:
        """With a process fault: whether the run completed after at least one restart; ``None``
        without one."""
        if not self.case.process_faults:
            return None
        return self.completed and (self.restarts or 0) >= 1

    @property
    def as_expected(self) -> bool:
        want = self.case.expect
        return want == "any" or (want == "completed") == self.completed

    def describe(self) -> str:
        """One word or phrase for the progress line."""
        if self.completed:
            text = "completed"
            if self.recovered:
                text += f", recovered ({self.restarts} restart{'s' if self.restarts != 1 else ''})"
            elif self.recovered is False:
                text += ", but no restart (the process fault did not bite)"
        else:
            text = f"FAILED: {self.error}"
        if not self.as_expected:
            text += f" [expected {self.case.expect}]"
        return text


@dataclasses.dataclass
class CampaignResult:
    """A finished campaign: the outcomes in case order, the table and the plot (``None`` when
    matplotlib is missing)."""

    outcomes: List[Outcome]
    outcomes_csv: Path
    plot: Optional[Path]

    @property
    def ok(self) -> bool:
        """Every case did what its fault level expects."""
        return all(o.as_expected for o in self.outcomes)

    def fork_report(self) -> List[str]:
        """Lines for the printed summary: which cases were forked from which prefix, and why the
        others ran from step 0."""
        forked: Dict[str, List[str]] = {}
        whole: Dict[str, List[str]] = {}
        for o in self.outcomes:
            if o.forked_from:
                forked.setdefault(o.forked_from, []).append(o.case.name)
            else:
                whole.setdefault(o.fork_note or "not forked", []).append(o.case.name)
        n = sum(map(len, forked.values()))
        lines = [f"forks: {n} of {len(self.outcomes)} cases forked from a shared prefix" if n else
                 "forks: no case was forked, every case ran from step 0"]
        lines += [f"  from {label}: {_names(names)}" for label, names in forked.items()]
        lines += [f"  from step 0 ({why}): {_names(names)}" for why, names in whole.items()]
        return lines


def _names(names: Sequence[str], most: int = 8) -> str:
    more = len(names) - most
    return ", ".join(names[:most]) + (f" and {more} more" if more > 0 else "")


def _segment_columns(n_segments: int) -> List[str]:
    return [f"seg{s}_{stat}_{e}" for s in range(1, n_segments + 1) for e in ERRORS
            for stat in ("max", "rms")]


def _whole_run_rms(summary: Mapping[str, Any], error: str) -> Optional[float]:
    """The RMS of an error over the whole run, from the segments' RMS weighted by their samples."""
    total, n = 0.0, 0
    for seg in summary.get("segments", []):
        if seg.get("rms") and seg.get("samples"):
            total += seg["rms"][error] ** 2 * seg["samples"]
            n += seg["samples"]
    return math.sqrt(total / n) if n else None


def _row(o: Outcome, n_segments: int) -> Dict[str, Any]:
    c = o.case
    s = o.summary or {}
    row: Dict[str, Any] = {
        "index": c.index,
        "case": c.name,
        "scenario": c.scenario.name,
        "fault": c.fault.name if c.fault else "",
        "seed": "" if c.seed is None else c.seed,
        "terrain": c.terrain.name if c.terrain else "",
        "process_faults": " ".join(f"{p.action}:{p.service}@{p.at!r}" for p in c.process_faults),
        "mode": "distributed" if o.run_id else "in-process",
        "run_id": o.run_id,
        "expect": c.expect,
        "as_expected": o.as_expected,
        "completed": o.completed,
        "recovered": "" if o.recovered is None else o.recovered,
        "restarts": "" if o.restarts is None else o.restarts,
        "digest": o.digest,
        "error": o.error,
        "forked_from": o.forked_from,
        "wall_seconds": f"{o.wall_seconds:.3f}",
        "steps": s.get("steps", ""),
        "steps_per_second": s.get("steps_per_second", ""),
    }
    for e in ERRORS:
        v = _whole_run_rms(s, e) if s else None
        row[f"rms_{e}"] = "" if v is None else v
    segments = s.get("segments", [])
    for col in _segment_columns(n_segments):
        seg_no, stat, err = col[3:].split("_", 2)
        seg = segments[int(seg_no) - 1] if int(seg_no) <= len(segments) else {}
        values = seg.get("max_abs" if stat == "max" else "rms") or {}
        row[col] = values.get(err, "")
    return row


def write_outcomes(outcomes: Sequence[Outcome], path: Path) -> Path:
    """Writes outcomes.csv: the case's parameters, completed, recovered, restarts, digest, error,
    forked_from (the prefix it was forked from: ``"<base> @ T s"``, or empty), wall_seconds (the
    case's process, start to exit), steps_per_second, the whole run's RMS of e_x, e_y, e_theta,
    and per segment their max |.| and RMS (empty where a run did not reach the segment)."""
    n_segments = max((len((o.summary or {}).get("segments", [])) for o in outcomes), default=0)
    rows = [_row(o, n_segments) for o in sorted(outcomes, key=lambda o: o.case.index)]
    fields = list(_row(outcomes[0], n_segments)) if outcomes else ["index", "case"]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    return path


def read_outcomes(path: Union[str, Path]) -> List[Dict[str, str]]:
    """The rows of an outcomes.csv, as strings."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def case_end(row: Mapping[str, str]) -> str:
    """A row of outcomes.csv's end: ``"completed"``, ``"recovered"`` (completed after a restart
    of a killed or hung service), ``"diverged"`` (the plant state stopped being finite) or
    ``"failed"`` (any other failure: a timeout, a crash)."""
    if row["completed"] == "True":
        return "recovered" if row["recovered"] == "True" else "completed"
    return "diverged" if "diverged" in row["error"] else "failed"


def _comparable(row: Mapping[str, str], ignore: Sequence[str] = ()) -> Dict[str, str]:
    """A row of outcomes.csv without what differs between two runs of the same case: the
    :data:`TIMING_COLUMNS` (and ``ignore``), and the campaign token in a distributed case's run
    id."""
    r = {k: v for k, v in row.items() if k not in TIMING_COLUMNS and k not in ignore}
    if r.get("run_id"):
        r["run_id"] = re.sub(rf"-\d+-\d+-{re.escape(r['case'])}$", f"-*-{r['case']}", r["run_id"])
    return r


def same_outcomes(a: Union[str, Path], b: Union[str, Path], ignore: Sequence[str] = ()) -> List[str]:
    """The differences between two outcomes.csv of the same campaign, one line each (empty: the
    same cases with the same outcomes, wall time apart); ``ignore``: columns left out too, e.g.
    :data:`FORK_COLUMNS` between a campaign run with and without forks."""
    rows_a = {r["case"]: _comparable(r, ignore) for r in read_outcomes(a)}
    rows_b = {r["case"]: _comparable(r, ignore) for r in read_outcomes(b)}
    diffs = [f"{c}: only in {a if c in rows_a else b}" for c in sorted(set(rows_a) ^ set(rows_b))]
    for c in sorted(set(rows_a) & set(rows_b)):
        for k in sorted(set(rows_a[c]) | set(rows_b[c])):
            if rows_a[c].get(k) != rows_b[c].get(k):
                diffs.append(f"{c}: {k} = {rows_a[c].get(k)!r} vs {rows_b[c].get(k)!r}")
    return diffs
