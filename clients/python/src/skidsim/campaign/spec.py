"""Fault-experiment campaigns: a grid (or a random sample) of faults × seeds × terrains over one
or more base scenarios, each case run by ``skidsim run`` under its own run id in its own folder,
several at once, with a table of outcomes (``outcomes.csv``) and a summary plot
(``campaign.png``).

A campaign is a :class:`Campaign` built in Python or loaded from a TOML file
(:func:`load_campaign`, every key checked)::

    name = "paper"
    mode = "in-process"        # or "distributed" (needed for kill/hang process faults)
    timeout = 120.0            # s of wall time per case, then the case is killed
    jobs = 2                   # optional: cases at once (default: the number of CPUs)
    formats = ["parquet"]      # optional: the sample files of each case (skidsim run --formats)

    [[scenarios]]
    name = "paper"
    path = "../../../scenarios/paper.toml"   # relative to the campaign file

    [[faults]]
    name = "loss-5"
    [[faults.tables]]          # [[faults]] tables added to the scenario's own
    kind = "link-loss"
    link = "state"
    probability = 0.05
    seed = 7
    from = 0.0

``python -m skidsim.campaign CAMPAIGN.toml --out DIR`` runs it (``--help`` lists the options).
Each case ``DIR/cases/<case>/`` holds ``scenario.toml`` (the base scenario with the case's axes
applied, written out in full), ``skidsim.log`` and ``run/`` (``samples.parquet`` — the
``formats`` of the campaign, ``--formats`` of ``skidsim run`` —, ``summary.json``, plots).

Why a subprocess per case rather than the library: ``skidsim run`` is the product a user runs, so
a campaign measures exactly that, and a crashed or hung case cannot take the campaign with it
(its whole process group is killed at its timeout, on Ctrl-C and on any error).

On a Dask cluster (``--scheduler tcp://HOST:PORT``, or ``run_campaign(..., client=...)``; the
``cluster`` extra) each case is a task that runs the same ``skidsim run`` in a temporary folder
of its worker and returns its outcome with the folder zipped; a case whose worker is lost is run
again elsewhere (a case is pure), and ``--bench`` prints cases per hour locally and on a cluster.

Forks (on by default; ``--no-forks``, ``run_campaign(..., forks=False)``): the cases of one base
scenario, seed and terrain are the same run until their faults begin, so that prefix is run once.
The group's undisturbed case (a fault level without tables or process faults) runs with
``--keep-checkpoints`` and serves as the base; without one, a base of the group's own is run in
``DIR/bases/<group>/`` when its forks save more steps than it costs. Every other case of the
group runs as ``skidsim resume BASE --at T --scenario CASE``, T the latest checkpoint (a multiple
of ``checkpoint_every``, > 0) at or before its first fault (a table's ``from``, a kill or hang at
its time). A fork gives the digest, and every column of outcomes.csv, of the case run from step
0; the column ``forked_from`` names its prefix (``"<base> @ T s"``, empty for a case run from step
0) and the printed summary says which cases were forked from which base, and why the others were
not (e.g. faults before the first checkpoint). On a cluster the base is a task whose result (its
folder, zipped) the fork tasks take as an argument, so they run after it, wherever it ran.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import csv
import dataclasses
import hashlib
import io
import itertools
import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import warnings
import zipfile
from pathlib import Path, PurePosixPath
from typing import (TYPE_CHECKING, Any, Callable, Dict, Iterable, List, Mapping, Optional, Sequence,
                    Set, Tuple, Union)

from .errors import SkidsimError
from .launch import find_binary
from .wire import LIMITS, Link, Measurement

if TYPE_CHECKING:  # pragma: no cover - dask is the optional `cluster` extra
    import distributed

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python < 3.11 needs the tomli backport
    try:
        import tomli as tomllib
    except ImportError as e:
        raise ImportError("skidsim.campaign needs Python >= 3.11 (tomllib) or the tomli package") from e

__all__ = [
    "CampaignError",
    "ScenarioAxis",
    "FaultLevel",
    "ProcessFault",
    "TerrainLevel",
    "Sample",
    "Campaign",
    "Case",
    "Outcome",
    "CampaignResult",
    "load_campaign",
    "campaign_from_dict",
    "case_scenario",
    "derive_seed",
    "dumps_toml",
    "run_campaign",
    "connect_scheduler",
    "bench",
    "BenchRow",
    "same_outcomes",
    "FORK_COLUMNS",
    "ALLOWED_FAILURES",
    "TIMING_COLUMNS",
    "read_outcomes",
    "plot_campaign",
    "case_end",
    "main",
]

MODES = ("in-process", "distributed")
#: The sample files ``skidsim run --formats`` writes (skidsim/src/formats.rs).
FORMATS = ("csv", "parquet", "mcap")
#: What a fault level expects of its cases: the exit code is 0 only if every case met it.
EXPECTS = ("completed", "failed", "any")
#: The services ``skidsim run --kill/--hang`` accepts (skidsim/src/process_faults.rs).
SERVICES = ("time-master", "plant-service", "controller-service", "trajectory-service")
LINKS = tuple(link.value for link in Link)
MEASUREMENTS = tuple(m.value for m in Measurement)
#: The errors of each segment written to outcomes.csv.
ERRORS = ("e_x", "e_y", "e_theta")
#: Friction coefficients a1, a2 are accepted in the model's range (skidsim_model::limits).
FRICTION_RANGE = (0.0, LIMITS["MAX_FRICTION"])
#: The columns of outcomes.csv that measure the machine rather than the case: they differ from
#: run to run (and between a local run and a cluster's), every other column is the case's own.
TIMING_COLUMNS = ("wall_seconds", "steps_per_second")
#: The columns of outcomes.csv that say how a case was run rather than what it gave: a campaign
#: run with and without forks differs in them (and in :data:`TIMING_COLUMNS`) only.
FORK_COLUMNS = ("forked_from",)
#: A scenario's ``checkpoint_every`` [s] when it sets none (model/src/scenario.rs).
DEFAULT_CHECKPOINT_EVERY = 10.0
#: Worker losses a case survives on a cluster that this module starts (``bench``), and Dask's
#: default elsewhere: a case whose worker dies while running it is run again on another worker
#: (it is pure: the same outcome); one loss more and it is a failed case (KilledWorker), since a
#: case that keeps taking its workers down is the cause rather than the victim.
ALLOWED_FAILURES = 3

_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9.-]*$")


class CampaignError(SkidsimError, ValueError):
    """A campaign definition is wrong: the message names the key and what is allowed."""


# --------------------------------------------------------------------------------------------
# Fault tables: the schema of a scenario's [[faults]] table (model/src/faults.rs), checked here so
# that a typo fails the campaign at load time instead of every case at run time.


@dataclasses.dataclass(frozen=True)
class _Range:
    kind: str  # "int" | "float"
    lo: float
    hi: float


_FAULT_PARAMS: Dict[str, Dict[str, Union[Tuple[Any, ...], _Range]]] = {
    "link-delay": {"link": LINKS, "steps": _Range("int", 0, 10_000)},
    "link-loss": {"link": LINKS, "probability": _Range("float", 0.0, 1.0), "seed": _Range("int", 0, 2**63 - 1)},
    "sensor-stuck": {"measurement": MEASUREMENTS},
    "sensor-bias": {"measurement": MEASUREMENTS, "bias": _Range("float", -1e3, 1e3)},
    "sensor-noise": {"measurement": MEASUREMENTS, "sigma": _Range("float", 0.0, 10.0),
                     "seed": _Range("int", 0, 2**63 - 1)},
    "saturation": {"limit": _Range("float", 0.0, 1e5)},
    "drive-loss": {"side": ("left", "right")},
    "joint-limit": {"joint": (1, 2), "limit": _Range("float", 0.0, 1e5)},
}


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_number(key: str, v: Any, kind: str, lo: float, hi: float) -> None:
    if kind == "int" and (isinstance(v, bool) or not isinstance(v, int)):
        raise CampaignError(f"`{key}` = {v!r} must be an integer in [{lo}, {hi}]")
    if not _is_number(v):
        raise CampaignError(f"`{key}` = {v!r} must be a finite number in [{lo}, {hi}]")
    if not lo <= v <= hi:
        raise CampaignError(f"`{key}` = {v!r} is out of range: allowed [{lo}, {hi}]")


def check_fault_table(table: Mapping[str, Any], key: str) -> Dict[str, Any]:
    """Checks one ``[[faults]]`` table (kind, its parameters, ``from``, optional ``to``) and
    returns a copy; ``key`` names it in the errors (e.g. ``faults[1].tables[0]``)."""
    if not isinstance(table, Mapping):
        raise CampaignError(f"`{key}` must be a table (kind = ..., from = ...), not {table!r}")
    kind = table.get("kind")
    if kind not in _FAULT_PARAMS:
        raise CampaignError(f"`{key}.kind` = {kind!r}: allowed {', '.join(_FAULT_PARAMS)}")
    params = _FAULT_PARAMS[kind]
    allowed = ("kind", *params, "from", "to")
    for k in table:
        if k not in allowed:
            raise CampaignError(f"`{key}.{k}`: unknown key for kind {kind!r}; allowed: {', '.join(allowed)}")
    for k, rule in params.items():
        if k not in table:
            raise CampaignError(f"`{key}.{k}` is missing (kind {kind!r} needs {', '.join(params)})")
        v = table[k]
        if isinstance(rule, _Range):
            _check_number(f"{key}.{k}", v, rule.kind, rule.lo, rule.hi)
        elif not any(v == c and type(v) is type(c) for c in rule):
            raise CampaignError(f"`{key}.{k}` = {v!r}: allowed {', '.join(map(repr, rule))}")
    if "from" not in table:
        raise CampaignError(f"`{key}.from` is missing: the fault's start in seconds (e.g. 0.0)")
    _check_number(f"{key}.from", table["from"], "float", 0.0, 1e9)
    if "to" in table:
        _check_number(f"{key}.to", table["to"], "float", 0.0, 1e9)
        if table["to"] <= table["from"]:
            raise CampaignError(f"`{key}.to` = {table['to']!r} must be after `from` = {table['from']!r}")
    return dict(table)


# --------------------------------------------------------------------------------------------
# The axes


def _check_name(key: str, name: Any) -> str:
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise CampaignError(f"`{key}` = {name!r} must be a name of letters, digits, '.' and '-' "
                            "(it becomes part of the case's folder and run id)")
    return name


@dataclasses.dataclass(frozen=True)
class ScenarioAxis:
    """A base scenario: its name in the case names and its file."""

    name: str
    path: Path

    def __post_init__(self) -> None:
        _check_name("scenarios.name", self.name)
        if not Path(self.path).is_file():
            raise CampaignError(f"`scenarios.path` of {self.name!r}: {self.path} is not a file")


@dataclasses.dataclass(frozen=True)
class ProcessFault:
    """``skidsim run --kill/--hang SERVICE@SECONDS``: a crash (SIGKILL) or a hang (SIGSTOP) of one
    service of a distributed run, which the run is expected to recover from."""

    action: str  # "kill" | "hang"
    service: str
    at: float

    def __post_init__(self) -> None:
        if self.action not in ("kill", "hang"):
            raise CampaignError(f"process fault action {self.action!r}: allowed 'kill', 'hang'")
        if self.service not in SERVICES:
            raise CampaignError(f"`{self.action}` service {self.service!r}: allowed {', '.join(SERVICES)}")
        _check_number(f"{self.action} time", self.at, "float", 0.0, 1e9)

    @classmethod
    def parse(cls, action: str, text: Any, key: str) -> "ProcessFault":
        """``"plant-service@1.0"`` → ProcessFault("kill", "plant-service", 1.0)."""
        if not isinstance(text, str) or text.count("@") != 1:
            raise CampaignError(f"`{key}` = {text!r} must be SERVICE@SECONDS, e.g. 'plant-service@30'")
        service, at = text.split("@")
        try:
            seconds = float(at)
        except ValueError:
            raise CampaignError(f"`{key}` = {text!r}: {at!r} is not a time in seconds") from None
        try:
            return cls(action, service, seconds)
        except CampaignError as e:
            raise CampaignError(f"`{key}`: {e}") from None

    def argument(self) -> List[str]:
        return [f"--{self.action}", f"{self.service}@{self.at!r}"]


@dataclasses.dataclass(frozen=True)
class FaultLevel:
    """One value of the faults axis: ``[[faults]]`` tables added to the base scenario's own (none:
    the unfaulted run) and process faults (distributed mode only); ``expect`` is what its cases
    must do for the campaign to pass."""

    name: str
    tables: Tuple[Mapping[str, Any], ...] = ()
    process: Tuple[ProcessFault, ...] = ()
    expect: str = "completed"

    def __post_init__(self) -> None:
        _check_name("faults.name", self.name)
        object.__setattr__(self, "tables", tuple(
            check_fault_table(t, f"faults[{self.name}].tables[{i}]") for i, t in enumerate(self.tables)))
        object.__setattr__(self, "process", tuple(self.process))
        if self.expect not in EXPECTS:
            raise CampaignError(f"`faults[{self.name}].expect` = {self.expect!r}: allowed {', '.join(EXPECTS)}")


@dataclasses.dataclass(frozen=True)
class TerrainLevel:
    """One value of the terrains axis: the scenario's ``[[terrain]]`` tables replaced by these
    (from [s], a1, a2) entries; the first at from = 0."""

    name: str
    entries: Tuple[Tuple[float, float, float], ...]

    def __post_init__(self) -> None:
        _check_name("terrains.name", self.name)
        key = f"terrains[{self.name}].entries"
        entries = []
        if not isinstance(self.entries, (list, tuple)) or not self.entries:
            raise CampaignError(f"`{key}` must be a non-empty list of [from, a1, a2]")
        for i, e in enumerate(self.entries):
            if not isinstance(e, (list, tuple)) or len(e) != 3:
                raise CampaignError(f"`{key}[{i}]` = {e!r} must be [from, a1, a2] (three numbers)")
            _check_number(f"{key}[{i}] from", e[0], "float", 0.0, 1e9)
            for j, a in ((1, "a1"), (2, "a2")):
                _check_number(f"{key}[{i}] {a}", e[j], "float", *FRICTION_RANGE)
            entries.append((e[0], e[1], e[2]))
        if entries[0][0] != 0:
            raise CampaignError(f"`{key}[0]` must start at from = 0 (the terrain at the start)")
        if any(b[0] <= a[0] for a, b in zip(entries, entries[1:])):
            raise CampaignError(f"`{key}`: the `from` times must increase")
        object.__setattr__(self, "entries", tuple(entries))


@dataclasses.dataclass(frozen=True)
class Sample:
    """A random sample of ``cases`` combinations of the grid instead of all of them, drawn with
    ``random.Random(seed)`` (so the same campaign file gives the same cases)."""

    cases: int
    seed: int

    def __post_init__(self) -> None:
        _check_number("sample.cases", self.cases, "int", 1, 10**9)
        _check_number("sample.seed", self.seed, "int", 0, 2**63 - 1)


@dataclasses.dataclass(frozen=True)
class Case:
    """One combination of the axes (``None``: that axis is not in the campaign, the base
    scenario's own value is kept)."""

    index: int
    scenario: ScenarioAxis
    fault: Optional[FaultLevel]
    seed: Optional[int]
    terrain: Optional[TerrainLevel]

    @property
    def name(self) -> str:
        """Unique within a campaign: the names of its axis values joined by ``_``."""
        parts = [self.scenario.name]
        if self.fault is not None:
            parts.append(self.fault.name)
        if self.seed is not None:
            parts.append(f"s{self.seed}")
        if self.terrain is not None:
            parts.append(self.terrain.name)
        return "_".join(parts)

    @property
    def process_faults(self) -> Tuple[ProcessFault, ...]:
        return self.fault.process if self.fault is not None else ()

    @property
    def expect(self) -> str:
        return self.fault.expect if self.fault is not None else "completed"


@dataclasses.dataclass(frozen=True)
class Campaign:
    """A campaign: base scenarios × faults × seeds × terrains, run in ``mode`` with ``timeout``
    seconds of wall time per case.

    Args:
        name: names the run ids (``<name>-<token>-<case>``) and the plot.
        scenarios: the base scenarios (at least one).
        mode: ``"in-process"`` or ``"distributed"`` (Zenoh on loopback; process faults need it).
        timeout: wall seconds per case before its processes are killed and it counts as failed.
        faults, seeds, terrains: the axes; an empty one is left out (the base scenario's own
            faults, noise seeds, terrain).
        sample: a random sample of the grid instead of the full grid.
        jobs: cases at once (``None``: the number of CPUs).
        duration: every case's ``duration`` [s] instead of the scenario's.
        checkpoint_every: every case's ``checkpoint_every`` [s] instead of the scenario's.
        restarts: ``skidsim run --restarts`` (distributed only; ``None``: skidsim's own default).
        formats: the sample files of each case (``skidsim run --formats``): Parquet alone by
            default, since writing samples.csv costs a case about what computing it does
            (docs/formats.md).
    """

    name: str
    scenarios: Tuple[ScenarioAxis, ...]
    mode: str
    timeout: float
    faults: Tuple[FaultLevel, ...] = ()
    seeds: Tuple[int, ...] = ()
    terrains: Tuple[TerrainLevel, ...] = ()
    sample: Optional[Sample] = None
    jobs: Optional[int] = None
    duration: Optional[float] = None
    checkpoint_every: Optional[float] = None
    restarts: Optional[int] = None
    formats: Tuple[str, ...] = ("parquet",)

    def __post_init__(self) -> None:
        _check_name("name", self.name)
        for attr in ("scenarios", "faults", "seeds", "terrains"):
            object.__setattr__(self, attr, tuple(getattr(self, attr)))
        if not self.scenarios:
            raise CampaignError("`scenarios` needs at least one base scenario")
        if self.mode not in MODES:
            raise CampaignError(f"`mode` = {self.mode!r}: allowed {', '.join(MODES)}")
        _check_number("timeout", self.timeout, "float", 1e-3, 1e6)
        for axis, items in (("scenarios", self.scenarios), ("faults", self.faults),
                            ("terrains", self.terrains)):
            names = [i.name for i in items]
            dupes = sorted({n for n in names if names.count(n) > 1})
            if dupes:
                raise CampaignError(f"`{axis}`: the names must differ; repeated: {', '.join(dupes)}")
        for i, s in enumerate(self.seeds):
            _check_number(f"seeds[{i}]", s, "int", 0, 2**63 - 1)
        if len(set(self.seeds)) != len(self.seeds):
            raise CampaignError(f"`seeds` = {list(self.seeds)!r}: the seeds must differ")
        if self.jobs is not None:
            _check_number("jobs", self.jobs, "int", 1, 4096)
        if self.duration is not None:
            _check_number("duration", self.duration, "float", 1e-9, 1e9)
        if self.checkpoint_every is not None:
            _check_number("checkpoint_every", self.checkpoint_every, "float", 0.0, 1e9)
        object.__setattr__(self, "formats", tuple(self.formats))
        unknown = [f for f in self.formats if f not in FORMATS]
        if unknown or not self.formats or len(set(self.formats)) != len(self.formats):
            raise CampaignError(f"`formats` = {list(self.formats)!r}: distinct names of "
                                f"{', '.join(FORMATS)}, at least one")
        if self.restarts is not None:
            _check_number("restarts", self.restarts, "int", 0, 1000)
            if self.mode != "distributed":
                raise CampaignError("`restarts` applies to mode = 'distributed' only")
        if self.mode != "distributed":
            with_process = [f.name for f in self.faults if f.process]
            if with_process:
                raise CampaignError(f"faults {', '.join(with_process)} kill or hang a service: "
                                    "they need mode = 'distributed' (an in-process run has no services)")
        grid = self.grid_size
        if self.sample is not None and self.sample.cases > grid:
            raise CampaignError(f"`sample.cases` = {self.sample.cases} is more than the grid's {grid} cases")

    @property
    def grid_size(self) -> int:
        return (len(self.scenarios) * max(1, len(self.faults)) * max(1, len(self.seeds))
                * max(1, len(self.terrains)))

    def cases(self) -> List[Case]:
        """The grid (scenario-major, then faults, seeds, terrains), or the sample of it in grid
        order; each case's index is its place in that list."""
        axes: Tuple[Sequence[Any], ...] = (
            self.scenarios,
            self.faults or (None,),
            self.seeds or (None,),
            self.terrains or (None,),
        )
        combos = list(itertools.product(*axes))
        if self.sample is not None:
            picked = sorted(random.Random(self.sample.seed).sample(range(len(combos)), self.sample.cases))
            combos = [combos[i] for i in picked]
        return [Case(i, *c) for i, c in enumerate(combos)]

    def to_json(self) -> Dict[str, Any]:
        """The resolved definition (written to ``DIR/campaign.json`` beside the outcomes)."""
        def conv(v: Any) -> Any:
            if isinstance(v, Path):
                return str(v)
            if isinstance(v, tuple):
                return [conv(x) for x in v]
            if isinstance(v, Mapping):
                return {k: conv(x) for k, x in v.items()}
            return v
        return conv(dataclasses.asdict(self))


# --------------------------------------------------------------------------------------------
# Loading a campaign file


class _Table:
    """A TOML table being read: every key must be taken, else the leftovers are an error."""

    def __init__(self, data: Any, key: str, allowed: Sequence[str]) -> None:
        where = f"`{key}`" if key else "the campaign file"
        if not isinstance(data, Mapping):
            raise CampaignError(f"{where} must be a table, not {data!r}")
        unknown = [k for k in data if k not in allowed]
        if unknown:
            prefix = f"{key}." if key else ""
            raise CampaignError(f"unknown key `{prefix}{unknown[0]}`; allowed: {', '.join(allowed)}")
        self.data, self.key = data, key

    def path(self, k: str) -> str:
        return f"{self.key}.{k}" if self.key else k

    def get(self, k: str, types: Tuple[type, ...], what: str, required: bool) -> Any:
        if k not in self.data:
            if required:
                raise CampaignError(f"`{self.path(k)}` is missing: {what}")
            return None
        v = self.data[k]
        if isinstance(v, bool) and bool not in types or not isinstance(v, types):
            raise CampaignError(f"`{self.path(k)}` = {v!r} must be {what}")
        return v


def campaign_from_dict(data: Mapping[str, Any], base_dir: Union[str, Path]) -> Campaign:
    """Builds a campaign from a parsed campaign file; relative scenario paths are taken from
    ``base_dir`` (the campaign file's folder)."""
    top = _Table(data, "", ("name", "description", "mode", "timeout", "jobs", "duration",
                            "checkpoint_every", "restarts", "formats", "sample", "scenarios", "faults",
                            "seeds", "terrains"))
    num = (int, float)
    top.get("description", (str,), "a string", False)
    scenarios = []
    for i, s in enumerate(top.get("scenarios", (list,), "a list of [[scenarios]] tables "
                                  "(name = ..., path = ...)", True)):
        t = _Table(s, f"scenarios[{i}]", ("name", "path"))
        path = Path(t.get("path", (str,), "the scenario file's path (relative to the campaign file)", True))
        scenarios.append(ScenarioAxis(t.get("name", (str,), "a name", True), Path(base_dir) / path))
    faults = []
    for i, f in enumerate(top.get("faults", (list,), "a list of [[faults]] tables", False) or ()):
        t = _Table(f, f"faults[{i}]", ("name", "tables", "kill", "hang", "expect"))
        name = t.get("name", (str,), "a name", True)
        tables = t.get("tables", (list,), "a list of [[faults.tables]] (scenario [[faults]] tables)", False) or []
        process = []
        for action in ("kill", "hang"):
            for j, text in enumerate(t.get(action, (list,), f"a list of 'SERVICE@SECONDS' "
                                           f"({', '.join(SERVICES)})", False) or ()):
                process.append(ProcessFault.parse(action, text, f"faults[{i}].{action}[{j}]"))
        expect = t.get("expect", (str,), f"one of {', '.join(EXPECTS)}", False)
        faults.append(FaultLevel(name, tuple(tables), tuple(process), expect or "completed"))
    terrains = []
    for i, tr in enumerate(top.get("terrains", (list,), "a list of [[terrains]] tables", False) or ()):
        t = _Table(tr, f"terrains[{i}]", ("name", "entries"))
        terrains.append(TerrainLevel(t.get("name", (str,), "a name", True),
                                     t.get("entries", (list,), "a list of [from, a1, a2]", True)))
    sample = None
    if "sample" in data:
        t = _Table(data["sample"], "sample", ("cases", "seed"))
        sample = Sample(t.get("cases", (int,), "the number of cases to draw", True),
                        t.get("seed", (int,), "the seed of the draw (an integer)", True))
    return Campaign(
        name=top.get("name", (str,), "the campaign's name", True),
        scenarios=tuple(scenarios),
        mode=top.get("mode", (str,), f"one of {', '.join(MODES)}", True),
        timeout=top.get("timeout", num, "the wall seconds allowed per case", True),
        faults=tuple(faults),
        seeds=tuple(top.get("seeds", (list,), "a list of integer seeds", False) or ()),
        terrains=tuple(terrains),
        sample=sample,
        jobs=top.get("jobs", (int,), "an integer ≥ 1", False),
        duration=top.get("duration", num, "seconds (a number > 0)", False),
        checkpoint_every=top.get("checkpoint_every", num, "seconds (a number ≥ 0)", False),
        restarts=top.get("restarts", (int,), "an integer ≥ 0", False),
        formats=tuple(top.get("formats", (list,), f"a list of {', '.join(FORMATS)}", False)
                      or Campaign.formats),
    )


def load_campaign(path: Union[str, Path]) -> Campaign:
    """Reads and checks a campaign file (see the module's docstring)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise CampaignError(f"{path}: not valid TOML: {e}") from None
    try:
        return campaign_from_dict(data, path.parent)
    except CampaignError as e:
        raise CampaignError(f"{path}: {e}") from None


# --------------------------------------------------------------------------------------------
# A case's scenario


def derive_seed(case_seed: int, label: str) -> int:
    """The seed a case's seed gives the seeded item ``label`` (``noise.eta1``, ``faults[0]``):
    the first 63 bits of SHA-256 of ``"<seed>/<label>"``. Hashing keeps the streams of the
    channels of one case, and of neighbouring case seeds, unrelated (seed 1's eta2 is not seed 2's
    eta1), and fits TOML's signed 64-bit integers."""
    digest = hashlib.sha256(f"{case_seed}/{label}".encode()).digest()
    return int.from_bytes(digest[:8], "big") >> 1


def case_scenario(case: Case, campaign: Campaign) -> Dict[str, Any]:
    """The case's scenario: the base scenario with the fault level's tables appended to its
    ``[[faults]]``, every noise seed and fault seed derived from the case's seed
    (:func:`derive_seed`), its ``[[terrain]]`` replaced by the terrain level's, and the campaign's
    ``duration`` / ``checkpoint_every``; a Python component it names (``[components]``, so that
    scenarios of the campaign can differ in their controller, plant or trajectory) by its
    absolute path."""
    scenario = tomllib.loads(case.scenario.path.read_text())
    faults = [dict(t) for t in scenario.get("faults", [])]
    if case.fault is not None:
        faults += [dict(t) for t in case.fault.tables]
    if case.seed is not None:
        for channel, table in scenario.get("noise", {}).items():
            table["seed"] = derive_seed(case.seed, f"noise.{channel}")
        for i, t in enumerate(faults):
            if "seed" in t:
                t["seed"] = derive_seed(case.seed, f"faults[{i}]")
    if faults:
        scenario["faults"] = faults
    if case.terrain is not None:
        scenario["terrain"] = [{"from": f, "a": [a1, a2]} for f, a1, a2 in case.terrain.entries]
    if campaign.duration is not None:
        scenario["duration"] = campaign.duration
    if campaign.checkpoint_every is not None:
        scenario["checkpoint_every"] = campaign.checkpoint_every
    components = scenario.get("components", {})
    for role, spec in components.items():
        # Relative to the base scenario's folder, which the case's scenario.toml is not in.
        file, sep, cls = str(spec).rpartition(":")
        if sep:
            components[role] = f"{(case.scenario.path.parent / file).resolve()}:{cls}"
    duration = scenario.get("duration")
    for pf in case.process_faults:
        if _is_number(duration) and pf.at >= duration:
            raise CampaignError(f"case {case.name}: {pf.action} at {pf.at} s is not before the end "
                                f"of the run ({duration} s): it would never happen")
    return scenario


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_key(k: str) -> str:
    return k if _BARE_KEY.match(k) else json.dumps(k)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # the shortest text that reads back as the same double
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # JSON's escapes are TOML basic-string escapes
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} {v!r} as TOML")


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, Mapping) for x in v)


def _dump_table(data: Mapping[str, Any], prefix: str, out: List[str]) -> None:
    for k, v in data.items():
        if not isinstance(v, Mapping) and not _is_table_array(v):
            out.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in data.items():
        path = f"{prefix}{_toml_key(k)}"
        if isinstance(v, Mapping):
            out += ["", f"[{path}]"]
            _dump_table(v, path + ".", out)
        elif _is_table_array(v):
            for item in v:
                out += ["", f"[[{path}]]"]
                _dump_table(item, path + ".", out)


def dumps_toml(data: Mapping[str, Any]) -> str:
    """TOML text for a parsed TOML document (strings, numbers, booleans, arrays, tables, arrays
    of tables), checked by reading it back: the case scenarios must be exactly what was meant."""
    out: List[str] = []
    _dump_table(data, "", out)
    text = "\n".join(out).lstrip("\n") + "\n"
    if tomllib.loads(text) != data:
        raise AssertionError("dumps_toml: the text does not read back as the data")  # a bug here
    return text


# --------------------------------------------------------------------------------------------
# Forks: the cases of a group share the run before their faults


def _step_of(t: float, dt: float) -> int:
    """The step a time falls on as skidsim counts it: round(t / dt), half away from zero."""
    q = t / dt
    whole = math.floor(q)
    return int(whole) + (1 if q - whole >= 0.5 else 0)


@dataclasses.dataclass(frozen=True)
class _ForkPoint:
    """Where a case starts as a fork: ``base`` (its name: the base case's, or ``bases/<group>``),
    whose files are ``folder`` in the campaign's, at its checkpoint of ``step``, ``at`` seconds."""

    base: str
    folder: str
    step: int
    at: float

    @property
    def label(self) -> str:
        """The ``forked_from`` of outcomes.csv."""
        return f"{self.base} @ {self.at:g} s"


@dataclasses.dataclass
class _ForkPlan:
    """Which case forks where (``forks``), why the others run from step 0 (``whole``), the cases
    that are bases (their checkpoints kept: ``kept``) and the bases that are no case
    (``own_bases``: folder → the fault-less case they run)."""

    forks: Dict[str, _ForkPoint] = dataclasses.field(default_factory=dict)
    whole: Dict[str, str] = dataclasses.field(default_factory=dict)
    kept: Set[str] = dataclasses.field(default_factory=set)
    own_bases: Dict[str, Case] = dataclasses.field(default_factory=dict)


def _undisturbed(case: Case) -> bool:
    return case.fault is None or not (case.fault.tables or case.fault.process)


def _fork_point(case: Case, scenario: Mapping[str, Any], ref: Mapping[str, Any], base: str,
                folder: str) -> Union[_ForkPoint, str]:
    """Where ``case`` (its ``scenario``) can fork from the run of ``ref``, its group's undisturbed
    scenario, kept by ``base``: the latest checkpoint at or before its first fault; else why it
    cannot (a reason for the summary)."""
    dt = scenario["dt"]
    steps = _step_of(scenario["duration"], dt)
    every = _step_of(scenario.get("checkpoint_every", DEFAULT_CHECKPOINT_EVERY), dt)
    if every <= 0:
        return "checkpoint_every = 0: no checkpoints to fork from"
    own, theirs = scenario.get("faults", []), ref.get("faults", [])
    if own[:len(theirs)] != theirs or \
            {k: v for k, v in scenario.items() if k != "faults"} != {k: v for k, v in ref.items() if k != "faults"}:
        return f"its scenario is not {base}'s with faults added"
    starts = [float(t["from"]) for t in own[len(theirs):]] + [p.at for p in case.process_faults]
    diverges = min([_step_of(t, dt) for t in starts] + [steps - 1])  # none: the last checkpoint
    k = diverges // every * every
    if k <= 0:
        return f"faults before the first checkpoint, at {every * dt:g} s"
    return _ForkPoint(base, folder, k, k * dt)


def _plan_forks(cases: Sequence[Case], campaign: Campaign,
                scenarios: Mapping[str, Mapping[str, Any]]) -> _ForkPlan:
    """Groups the cases by base scenario, seed and terrain (the campaign has one mode) and finds
    each case's fork point from its group's base (see the module's docstring)."""
    plan = _ForkPlan()
    groups: Dict[str, List[Case]] = {}
    for c in cases:
        groups.setdefault(dataclasses.replace(c, fault=None).name, []).append(c)
    for group, members in groups.items():
        base_case = next((c for c in members if _undisturbed(c)), None)
        if base_case is not None:
            base, folder, ref = base_case.name, f"cases/{base_case.name}", scenarios[base_case.name]
        else:
            own = dataclasses.replace(members[0], fault=None)
            base, folder, ref = f"bases/{group}", f"bases/{group}", case_scenario(own, campaign)
        points = {c.name: _fork_point(c, scenarios[c.name], ref, base, folder)
                  for c in members if c is not base_case}
        forks = {n: p for n, p in points.items() if isinstance(p, _ForkPoint)}
        if base_case is None and sum(p.step for p in forks.values()) <= _step_of(ref["duration"], ref["dt"]):
            # a base of its own is a whole run: worth it only if the forks skip more steps
            why = "no undisturbed case to fork from, and a base of its own would cost more than the forks save"
            points = {n: why if isinstance(p, _ForkPoint) else p for n, p in points.items()}
            forks = {}
        for n, p in points.items():
            if isinstance(p, _ForkPoint):
                plan.forks[n] = p
            else:
                plan.whole[n] = p
        if base_case is not None:
            plan.whole[base_case.name] = ("the base of its group's forks, its checkpoints kept" if forks
                                          else "undisturbed")
            if forks:
                plan.kept.add(base_case.name)
        elif forks:
            plan.own_bases[folder] = dataclasses.replace(members[0], fault=None)
    return plan


# --------------------------------------------------------------------------------------------
# Running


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


#: Run as ``python -c`` between the campaign and a case's ``skidsim run``: it is the leader of the
#: case's process group (``skidsim run`` and its services stay in it), exits as the case did, and
#: kills the group when its stdin closes, that is when the process that started it is gone (a Dask
#: worker lost mid-case, a campaign runner killed by SIGKILL): no case outlives its runner.
_GUARD = """
import os, resource, signal, subprocess, sys, threading
def orphaned():
    while os.read(0, 65536):
        pass
    os.killpg(0, signal.SIGKILL)
threading.Thread(target=orphaned, daemon=True).start()
rc = subprocess.call(sys.argv[1:], stdin=subprocess.DEVNULL)
if rc < 0:
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    signal.signal(-rc, signal.SIG_DFL)
    os.kill(os.getpid(), -rc)
os._exit(rc)
"""


class _Children:
    """The live case processes, each the leader of its own process group (its guard, ``skidsim
    run`` and the services it starts), so that one ``killpg`` ends a case; :meth:`kill_all` ends
    every case and refuses new ones (Ctrl-C, an error)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._procs: Dict[int, subprocess.Popen[bytes]] = {}
        self._stopping = False

    def start(self, cmd: List[str], log: Path) -> Optional[subprocess.Popen[bytes]]:
        with self._lock:
            if self._stopping:
                return None
            with open(log, "wb") as f:
                # stdin: the pipe whose end tells the guard that this process is gone
                proc = subprocess.Popen([sys.executable, "-I", "-S", "-c", _GUARD, *cmd],
                                        stdin=subprocess.PIPE, stdout=f, stderr=subprocess.STDOUT,
                                        start_new_session=True)
            self._procs[proc.pid] = proc
            return proc

    def done(self, proc: subprocess.Popen[bytes]) -> None:
        with self._lock:
            self._procs.pop(proc.pid, None)
        if proc.stdin is not None:
            proc.stdin.close()  # after the case's end: its guard would kill it

    @staticmethod
    def kill(proc: subprocess.Popen[bytes]) -> None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

    def kill_all(self) -> None:
        with self._lock:
            self._stopping = True
            procs = list(self._procs.values())
        for p in procs:
            self.kill(p)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass  # SIGKILLed: it can only be a zombie of an unkillable (D-state) process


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
    keep_checkpoints: bool = False  # a base: --keep-checkpoints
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
              keep_checkpoints: bool = False, fork: Optional[_ForkPoint] = None,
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
            cmd.append("--keep-checkpoints")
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
        try:
            proc.wait(timeout=left if stopped is None else min(left, 2.0))
            return ""
        except subprocess.TimeoutExpired:
            if stopped is not None and stopped():
                return "stopped with the campaign (killed)"


def _execute(job: _CaseJob, case_dir: Path, skidsim: Path, children: _Children,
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


def _launch(job: _CaseJob, case_dir: Path, cmd: List[str], children: _Children,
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
        error = f"exit code {proc.returncode}, no summary.json: {_last_line(log)}"
    elif proc.returncode != 0 and summary.get("error") is None:
        error = f"exit code {proc.returncode}: {_last_line(log)}"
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

    children = _Children()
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


#: How a case ended, as campaign.png shows it: legend text, marker, colour.
_ENDS = {
    "completed": ("completed", "o", "#2b8a3e"),
    "recovered": ("recovered (completed after a restart)", "^", "#1c7ed6"),
    "diverged": ("diverged (the closed loop blew up)", "X", "#e03131"),
    "failed": ("failed otherwise (timeout, crash)", "s", "#212529"),
}
#: The fault levels' colours in campaign.png: none of the green, blue and red of :data:`_ENDS`.
_LEVEL_COLOURS = ("#e8590c", "#7048e8", "#a0522d", "#c2255c", "#f59f00", "#15aabf", "#5f3dc4", "#868e96")
#: Time bins of campaign.png's bands: each bin shows the largest error of a case in it.
_PLOT_BINS = 150


def case_end(row: Mapping[str, str]) -> str:
    """A row of outcomes.csv's end: ``"completed"``, ``"recovered"`` (completed after a restart
    of a killed or hung service), ``"diverged"`` (the plant state stopped being finite) or
    ``"failed"`` (any other failure: a timeout, a crash)."""
    if row["completed"] == "True":
        return "recovered" if row["recovered"] == "True" else "completed"
    return "diverged" if "diverged" in row["error"] else "failed"


def _position_error(run_dir: Path) -> Optional[Tuple[Any, Any]]:
    """(t, |(e_x, e_y)|) of a case's samples (samples.parquet, else samples.csv); None without
    them."""
    import numpy as np

    parquet, samples_csv = run_dir / "samples.parquet", run_dir / "samples.csv"
    if parquet.is_file():
        import pyarrow.parquet as pq

        table = pq.read_table(parquet, columns=["t", "e_x", "e_y"])
        data = np.column_stack([table.column(c).to_numpy() for c in ("t", "e_x", "e_y")])
    elif samples_csv.is_file():
        with open(samples_csv, newline="") as f:
            header = next(csv.reader(f), [])
        if not all(c in header for c in ("t", "e_x", "e_y")):
            return None
        data = np.loadtxt(samples_csv, delimiter=",", skiprows=1, ndmin=2,
                          usecols=[header.index(c) for c in ("t", "e_x", "e_y")])
    else:
        return None
    if not len(data):
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        return data[:, 0], np.hypot(data[:, 1], data[:, 2])


def _rms_position_error(row: Mapping[str, str]) -> Optional[float]:
    """The whole run's RMS of |(e_x, e_y)| from the row's RMS of e_x and e_y."""
    try:
        value = math.hypot(float(row["rms_e_x"]), float(row["rms_e_y"]))
    except (KeyError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _fault_levels(campaign_json: Path) -> Tuple[Optional[List[str]], Dict[str, List[Tuple[float, str]]]]:
    """From campaign.json: the fault levels without fault tables or process faults (None: no
    faults axis, or no campaign.json), and per level the times its faults start and end."""
    try:
        faults = json.loads(campaign_json.read_text())["campaign"]["faults"]
    except (OSError, ValueError, KeyError):
        return None, {}
    events: Dict[str, List[Tuple[float, str]]] = {}
    for f in faults:
        marks = events.setdefault(f["name"], [])
        for t in f.get("tables") or ():
            marks.append((float(t["from"]), f"{t['kind']} from {t['from']:g} s"))
            if "to" in t:
                marks.append((float(t["to"]), f"to {t['to']:g} s"))
        for p in f.get("process") or ():
            marks.append((float(p["at"]), f"{p['action']} {p['service']} at {p['at']:g} s"))
    if not faults:
        return None, events
    return [f["name"] for f in faults if not f.get("tables") and not f.get("process")], events


def plot_campaign(outcomes_csv: Union[str, Path], dest: Union[str, Path], title: str = "") -> Optional[Path]:
    """campaign.png: one panel per fault level, over time, the position error |(e_x, e_y)| of the
    level's cases as a band (from the smallest to the largest case; each time bin shows a case's
    largest error in it) on the undisturbed cases' band (the levels without fault tables or
    process faults), the change of the whole run's RMS error from each case's undisturbed
    counterpart (same scenario, seed, terrain), and where each case ended: completed,
    recovered, diverged or failed (:func:`case_end`). The samples are read from
    ``cases/<case>/run/`` beside ``outcomes_csv`` (samples.parquet, else samples.csv). ``None`` (and a message on stderr)
    when matplotlib is missing."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch
    except ImportError:
        print("campaign: matplotlib is not installed, so no campaign.png "
              "(pip install 'skidsim[plot]'); outcomes.csv has every number", file=sys.stderr)
        return None
    outcomes_csv = Path(outcomes_csv)
    rows = read_outcomes(outcomes_csv)
    levels = list(dict.fromkeys(r["fault"] or "(no faults axis)" for r in rows))
    undisturbed, events = _fault_levels(outcomes_csv.parent / "campaign.json")
    reference = set(undisturbed) if undisturbed is not None else set(levels)
    series = {r["case"]: _position_error(outcomes_csv.parent / "cases" / r["case"] / "run")
              for r in rows}
    t_max = max((float(s[0][-1]) for s in series.values() if s is not None), default=1.0) or 1.0
    edges = np.linspace(0.0, t_max, _PLOT_BINS + 1)

    def binned(s: Tuple[Any, Any]) -> Any:
        out = np.full(_PLOT_BINS, np.nan)
        finite = np.isfinite(s[1])
        i = np.clip(np.searchsorted(edges, s[0][finite], side="right") - 1, 0, _PLOT_BINS - 1)
        np.fmax.at(out, i, s[1][finite])
        return out

    curves = {case: binned(s) for case, s in series.items() if s is not None}
    # the panels' top: a little above every case that did not diverge (a diverged case's error
    # grows without bound: it leaves through the top, where its marker is)
    calm = [float(np.nanmax(curves[r["case"]])) for r in rows if r["case"] in curves
            and case_end(r) != "diverged" and np.isfinite(curves[r["case"]]).any()]
    top = 1.12 * max(calm) if calm else 1.0

    def band(cases: Sequence[str]) -> Optional[Tuple[Any, Any]]:
        stack = np.array([np.minimum(curves[c], top) for c in cases if c in curves])
        if not len(stack):
            return None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the bins no case reached
            lo, hi = np.nanmin(stack, axis=0), np.nanmax(stack, axis=0)
        # as steps over the bins' edges
        return np.repeat(edges, 2)[1:-1], np.repeat(lo, 2), np.repeat(hi, 2)

    def rows_of(level: str) -> List[Dict[str, str]]:
        return [r for r in rows if (r["fault"] or "(no faults axis)") == level]

    ref_rows = [r for r in rows if (r["fault"] or "(no faults axis)") in reference]
    ref_band = band([r["case"] for r in ref_rows]) if undisturbed else None
    ref_rms = {(r["scenario"], r["seed"], r["terrain"]): _rms_position_error(r) for r in ref_rows}
    fig, axes = plt.subplots(len(levels), 1, figsize=(10, 1.3 + 1.75 * len(levels)), sharex=True,
                             sharey=True, squeeze=False)
    others = 0
    for ax, level in zip(axes[:, 0], levels):
        level_rows = rows_of(level)
        is_ref = level in reference
        colour = "#495057" if is_ref else _LEVEL_COLOURS[others % len(_LEVEL_COLOURS)]
        others += 0 if is_ref else 1
        if ref_band is not None and not is_ref:
            ax.fill_between(ref_band[0], ref_band[1], ref_band[2], color="#ced4da", lw=0)
        own = band([r["case"] for r in level_rows])
        if own is not None:
            ax.fill_between(own[0], own[1], own[2], color=colour, alpha=0.3 if is_ref else 0.4, lw=0)
            ax.plot(own[0], own[2], color=colour, lw=1.0)
        counts: Dict[str, int] = {}
        changes: List[float] = []  # the cases' RMS change from their undisturbed counterparts, in %
        diverged_at: List[float] = []
        for r in level_rows:
            end = case_end(r)
            counts[end] = counts.get(end, 0) + 1
            s = series[r["case"]]
            rms, base = _rms_position_error(r), ref_rms.get((r["scenario"], r["seed"], r["terrain"]))
            if not is_ref and end != "diverged" and rms is not None and base:
                changes.append(100.0 * (rms - base) / base)
            if s is None:
                continue
            finite = np.isfinite(s[1])
            t_end = float(s[0][-1])
            y_end = top if end == "diverged" or not finite.any() else min(float(s[1][finite][-1]), top)
            if end == "diverged":
                diverged_at.append(t_end)
            _, marker, c = _ENDS[end]
            ax.plot([t_end], [y_end], marker=marker, color=c, ms=10, mec="white", mew=1.0,
                    ls="none", zorder=5, clip_on=False)
        ends = ", ".join(f"{counts[e]} {e}" for e in _ENDS if e in counts)
        name = f"{level} (undisturbed)" if is_ref and undisturbed else level
        n = len(level_rows)
        ax.set_title(f"{name}: {n} case{'s' if n != 1 else ''}, {ends}", loc="left", fontsize=10,
                     fontweight="bold", color=colour)
        notes = []
        if changes:
            lo, hi = min(changes), max(changes)
            notes.append(f"RMS |e| vs undisturbed: {lo:+.1f} %" + (f" to {hi:+.1f} %" if hi - lo >= 0.05 else ""))
        if diverged_at:
            lo, hi = min(diverged_at), max(diverged_at)
            notes.append(f"diverged at {lo:.1f} s" if hi - lo < 0.05 else f"diverged at {lo:.1f} to {hi:.1f} s")
        if notes:
            ax.text(0.99, 0.93, "; ".join(notes), transform=ax.transAxes, ha="right", va="top",
                    fontsize=9, color="#212529", bbox=dict(fc="white", ec="#dee2e6", alpha=0.9, pad=2.5))
        for k, (t, label) in enumerate(sorted(events.get(level, []))):
            if 0.0 < t < t_max:  # a fault from the start needs no line
                ax.axvline(t, color="#212529", lw=0.9, ls=":", zorder=4)
                ax.text(t, 0.04 + 0.12 * (k % 3), f" {label}", transform=ax.get_xaxis_transform(),
                        fontsize=8, color="#212529", va="bottom")
        ax.set_ylabel("|e| [m]")
        ax.grid(alpha=0.25)
    axes[0, 0].set_ylim(0.0, top)
    axes[0, 0].set_xlim(0.0, t_max)
    axes[-1, 0].set_xlabel("time [s]")
    if undisturbed:
        handles = [Patch(color="#ced4da", label="undisturbed cases"),
                   Patch(color=_LEVEL_COLOURS[0], alpha=0.4, label="the level's cases")]
    else:
        handles = [Patch(color="#495057", alpha=0.3, label="the cases")]
    handles += [Line2D([], [], marker=m, color=c, mec="white", ls="none", ms=9, label=label)
                for label, m, c in _ENDS.values()]
    h = fig.get_figheight()
    fig.legend(handles=handles, loc="upper center", ncol=3, fontsize=8.5, frameon=False,
               bbox_to_anchor=(0.5, 1.0 - 0.55 / h))
    fig.suptitle(f"{title or 'campaign'}: position error |(e_x, e_y)| per fault level, and how each case ended",
                 fontsize=11, y=1.0 - 0.08 / h)
    fig.text(0.5, 1.0 - 0.4 / h, f"bands: from the smallest to the largest case, each case's largest "
             f"|e| in bins of {t_max / _PLOT_BINS:.2g} s; markers: where each case ended",
             ha="center", fontsize=8.5, color="#495057")
    fig.tight_layout(rect=(0, 0, 1, 1.0 - 0.95 / h))
    fig.savefig(dest, dpi=110)
    plt.close(fig)
    return Path(dest)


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
    children = _Children()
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
    """Cases per hour of ``campaign``: run locally (``jobs`` at once) without forks into
    ``out_dir/local-no-forks`` and with forks into ``out_dir/local``, then with forks on a Dask
    cluster into ``out_dir/cluster`` (the one at ``scheduler``, else a LocalCluster of two worker
    processes of one thread started here, with :data:`ALLOWED_FAILURES`). The three tables must
    agree (:func:`same_outcomes`; the forked and the unforked apart from :data:`FORK_COLUMNS`),
    else a CampaignError."""
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise CampaignError(f"--out {out} is not empty: choose a new folder")
    at_once = jobs or campaign.jobs or _cpu_count()
    rows: List[BenchRow] = []
    results: List[CampaignResult] = []
    for label, folder, forks in ((f"local, no forks ({at_once} at once)", "local-no-forks", False),
                                 (f"local, forks ({at_once} at once)", "local", True)):
        row, result = _timed(label, campaign, out / folder, jobs=jobs, skidsim=skidsim, forks=forks)
        rows.append(row)
        results.append(result)
        say(f"{row.label}: {row.cases} cases in {row.seconds:.1f} s")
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
    say(f"campaign {campaign.name} ({campaign.mode}), {rows[0].cases} cases, {n_forked} of them forked, "
        f"{time.strftime('%Y-%m-%d')}: outcomes identical in all three")
    for r in rows:
        say(f"  {r.label:<56} {r.cases_per_hour:10.0f} cases/h")
    say(f"  forks: {rows[1].cases_per_hour / rows[0].cases_per_hour:.2f} x the cases per hour without (local)")
    for line in results[1].fork_report():
        say(f"  {line}")
    return rows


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
    tasks = [_Task(_case_job(c, campaign, token, dumps_toml(case_scenario(c, campaign)), name=folder,
                             keep_checkpoints=True), None)
             for folder, c in plan.own_bases.items()]
    for c in cases:
        job = _case_job(c, campaign, token, scenarios[c.name], keep_checkpoints=c.name in plan.kept,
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


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m skidsim.campaign``: 0 if every case did what its fault level expects (by
    default: completed), 1 if not, 2 for a wrong campaign, 130 on Ctrl-C."""
    parser = argparse.ArgumentParser(
        prog="python -m skidsim.campaign",
        description="Run a fault-experiment campaign: every case of a grid (or random sample) of "
                    "base scenarios x faults x seeds x terrains as a `skidsim run`, several at "
                    "once, the cases that share a run up to a checkpoint forked from it; writes "
                    "DIR/outcomes.csv, DIR/campaign.png and DIR/cases/<case>/.")
    parser.add_argument("campaign", type=Path, help="the campaign file (TOML; see the skidsim.campaign docstring "
                        "or clients/python/README.md)")
    parser.add_argument("--out", type=Path, required=True,
                        help="output folder, new or empty: outcomes.csv, campaign.png, campaign.json, "
                        "cases/<case>/{scenario.toml,skidsim.log,run/}, bases/<group>/ (bases of forks "
                        "that are no case)")
    parser.add_argument("--jobs", type=int, default=None,
                        help="cases run at once (default: the campaign file's `jobs`, else the number of CPUs)")
    parser.add_argument("--skidsim", type=Path, default=None,
                        help="the skidsim binary (default: $SKIDSIM_BIN_DIR/skidsim, else the "
                        "workspace's target/release/skidsim, else on PATH)")
    parser.add_argument("--no-plot", action="store_true", help="do not draw campaign.png")
    parser.add_argument("--no-forks", action="store_true",
                        help="run every case from step 0 (by default the cases of a base scenario, "
                        "seed and terrain start from their undisturbed run's checkpoint before "
                        "their first fault: `skidsim resume BASE --at T`)")
    parser.add_argument("--mode", choices=MODES, default=None,
                        help="run the cases in this mode instead of the campaign file's")
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                        help="run the cases on this Dask scheduler's workers (pip install "
                        "'skidsim[cluster]'), each worker as many at once as it has threads; "
                        "--skidsim is then the binary's path on the workers")
    parser.add_argument("--bench", action="store_true",
                        help="print cases per hour: the campaign run locally without forks "
                        "(DIR/local-no-forks) and with them (DIR/local), and with forks on a Dask "
                        "cluster (DIR/cluster): --scheduler's, else two local workers started here")
    args = parser.parse_args(argv)
    client = None
    try:
        campaign = load_campaign(args.campaign)
        if args.mode is not None:
            try:
                campaign = dataclasses.replace(campaign, mode=args.mode)
            except CampaignError as e:
                raise CampaignError(f"--mode {args.mode}: {e}") from None
        if args.bench:
            bench(campaign, args.out, scheduler=args.scheduler, jobs=args.jobs, skidsim=args.skidsim)
            return 0
        if args.scheduler is not None:
            client = connect_scheduler(args.scheduler)
        result = run_campaign(campaign, args.out, jobs=args.jobs, skidsim=args.skidsim,
                              plot=not args.no_plot, client=client, forks=not args.no_forks)
    except (CampaignError, FileNotFoundError) as e:
        print(f"campaign: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("campaign: interrupted; every case's processes were killed", file=sys.stderr)
        return 130
    finally:
        if client is not None:
            client.close()
    bad = [o for o in result.outcomes if not o.as_expected]
    print(f"{len(result.outcomes) - len(bad)}/{len(result.outcomes)} cases as expected; "
          f"{result.outcomes_csv}" + (f", {result.plot}" if result.plot else ""))
    print("\n".join(result.fork_report()))
    for o in bad:
        print(f"  {o.case.name}: {o.describe()}", file=sys.stderr)
    return 0 if not bad else 1


if __name__ == "__main__":
    # Through the module as imported, not this __main__ copy: the Dask tasks must name
    # skidsim.campaign's functions, which the workers import.
    from skidsim.campaign import main as _main

    sys.exit(_main())
