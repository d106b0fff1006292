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
applied, written out in full), ``skidsim.log`` and ``run/`` (``samples.csv``, ``summary.json``,
plots).

Why a subprocess per case rather than the library: ``skidsim run`` is the product a user runs, so
a campaign measures exactly that, and a crashed or hung case cannot take the campaign with it
(its whole process group is killed at its timeout, on Ctrl-C and on any error).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import csv
import dataclasses
import hashlib
import itertools
import json
import math
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

from .errors import SkidsimError
from .launch import find_binary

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
    "read_outcomes",
    "plot_campaign",
    "main",
]

MODES = ("in-process", "distributed")
#: What a fault level expects of its cases: the exit code is 0 only if every case met it.
EXPECTS = ("completed", "failed", "any")
#: The services ``skidsim run --kill/--hang`` accepts (skidsim/src/network.rs).
SERVICES = ("time-master", "plant-service", "controller-service", "trajectory-service")
LINKS = ("state", "control")
MEASUREMENTS = ("x", "y", "theta", "phi1", "phi2", "q1", "q2", "eta1", "eta2", "eta3", "dq1", "dq2")
#: The errors of each segment written to outcomes.csv.
ERRORS = ("e_x", "e_y", "e_theta")
#: Friction coefficients a1, a2 are accepted in [0, 5] (the time-master's range).
FRICTION_RANGE = (0.0, 5.0)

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
                            "checkpoint_every", "restarts", "sample", "scenarios", "faults",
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
    ``duration`` / ``checkpoint_every``."""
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


class _Children:
    """The live case processes, each the leader of its own process group (``skidsim run`` and the
    services it starts), so that one ``killpg`` ends a case; :meth:`kill_all` ends every case and
    refuses new ones (Ctrl-C, an error)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._procs: Dict[int, subprocess.Popen[bytes]] = {}
        self._stopping = False

    def start(self, cmd: List[str], log: Path) -> Optional[subprocess.Popen[bytes]]:
        with self._lock:
            if self._stopping:
                return None
            with open(log, "wb") as f:
                proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=f,
                                        stderr=subprocess.STDOUT, start_new_session=True)
            self._procs[proc.pid] = proc
            return proc

    def done(self, proc: subprocess.Popen[bytes]) -> None:
        with self._lock:
            self._procs.pop(proc.pid, None)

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


def _run_case(case: Case, campaign: Campaign, out_dir: Path, token: str, skidsim: Path,
              children: _Children) -> Outcome:
    case_dir = out_dir / "cases" / case.name
    run_dir = case_dir / "run"
    scenario = case_dir / "scenario.toml"
    cmd = [str(skidsim), "run", str(scenario), "--out", str(run_dir), "--quiet"]
    run_id = ""
    if campaign.mode == "in-process":
        cmd.append("--in-process")
    else:
        run_id = f"{campaign.name}-{token}-{case.name}"
        # --no-pin: skidsim pins every run's plant and controller to CPU 0, which would
        # serialise the cases of a campaign that runs several at once.
        cmd += ["--run-id", run_id, "--no-pin"]
        if campaign.restarts is not None:
            cmd += ["--restarts", str(campaign.restarts)]
        for pf in case.process_faults:
            cmd += pf.argument()
    log = case_dir / "skidsim.log"
    started = time.monotonic()
    proc = children.start(cmd, log)
    if proc is None:
        return Outcome(case, run_id, False, "not started: the campaign was stopped", "", None, 0.0, None)
    timed_out = False
    try:
        proc.wait(timeout=campaign.timeout)
    except subprocess.TimeoutExpired:
        timed_out = True
        children.kill(proc)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:  # an exception in this thread: never leave the case running
            children.kill(proc)
        children.done(proc)
    wall = time.monotonic() - started
    summary = None
    if not timed_out and (run_dir / "summary.json").is_file():
        with open(run_dir / "summary.json") as f:
            summary = json.load(f)
    if timed_out:
        error = f"timed out after {campaign.timeout} s (killed)"
    elif summary is None:
        error = f"exit code {proc.returncode}, no summary.json: {_last_line(log)}"
    elif proc.returncode != 0 and summary.get("error") is None:
        error = f"exit code {proc.returncode}: {_last_line(log)}"
    else:
        error = summary.get("error") or ""
    completed = bool(summary and summary.get("completed")) and proc.returncode == 0 and not timed_out
    network = (summary or {}).get("network") or {}
    restarts = network.get("restarts") if campaign.mode == "distributed" else None
    return Outcome(case, run_id, completed, error, (summary or {}).get("digest") or "",
                   restarts, wall, summary)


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
    wall_seconds (the case's process, start to exit), steps_per_second, the whole run's RMS of
    e_x, e_y, e_theta, and per segment their max |.| and RMS (empty where a run did not reach the
    segment)."""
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


def plot_campaign(outcomes_csv: Union[str, Path], dest: Union[str, Path], title: str = "") -> Optional[Path]:
    """The summary plot: the whole run's RMS of e_x, e_y and e_theta per case, grouped by fault
    level, failed cases marked; ``None`` (and a message on stderr) when matplotlib is missing."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("campaign: matplotlib is not installed, so no campaign.png "
              "(pip install 'skidsim[plot]'); outcomes.csv has every number", file=sys.stderr)
        return None
    rows = read_outcomes(outcomes_csv)
    faults = list(dict.fromkeys(r["fault"] or "(base)" for r in rows))
    others = list(dict.fromkeys((r["scenario"], r["seed"], r["terrain"]) for r in rows))
    fig, axes = plt.subplots(len(ERRORS), 1, figsize=(max(6.0, 1.6 * len(faults) * max(1, len(others)) ** 0.5 + 3), 8),
                             sharex=True, squeeze=False)
    width = 0.8 / len(others)
    cmap = plt.get_cmap("tab10")
    for ax, err, unit in zip(axes[:, 0], ERRORS, ("m", "m", "rad")):
        for j, other in enumerate(others):
            label = " ".join(x if i != 1 else f"seed {x}" for i, x in enumerate(other) if x)
            for i, fault in enumerate(faults):
                match = [r for r in rows if (r["fault"] or "(base)") == fault
                         and (r["scenario"], r["seed"], r["terrain"]) == other]
                if not match:
                    continue
                r = match[0]
                x = i - 0.4 + width * (j + 0.5)
                value = float(r[f"rms_{err}"]) if r[f"rms_{err}"] else 0.0
                ax.bar(x, value, width * 0.9, color=cmap(j % 10), label=label if i == 0 else None,
                       hatch="" if r["completed"] == "True" else "xx", edgecolor="black", linewidth=0.5)
                ax.annotate("failed" if r["completed"] != "True" else f"{value:.3f}", (x, value),
                            ha="center", va="bottom", fontsize=7,
                            color="red" if r["completed"] != "True" else "black")
        ax.set_ylabel(f"RMS {err} [{unit}]")
        ax.margins(y=0.15)  # room for the value labels
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # off the bars
    axes[-1, 0].set_xticks(range(len(faults)))
    axes[-1, 0].set_xticklabels(faults)
    axes[-1, 0].set_xlabel("fault level")
    fig.suptitle(title or "tracking error over the whole run, per case")
    fig.tight_layout()
    fig.savefig(dest, dpi=110)
    plt.close(fig)
    return Path(dest)


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def run_campaign(campaign: Campaign, out_dir: Union[str, Path], *, jobs: Optional[int] = None,
                 skidsim: Optional[Union[str, Path]] = None, plot: bool = True,
                 progress: Optional[Callable[[str], None]] = print) -> CampaignResult:
    """Runs every case of ``campaign`` into ``out_dir`` (which must be new or empty): writes
    ``campaign.json``, each case's scenario, ``outcomes.csv`` and ``campaign.png``.

    Args:
        jobs: cases at once (default: the campaign's ``jobs``, else the number of CPUs).
        skidsim: the ``skidsim`` binary (default: :func:`skidsim.launch.find_binary`).
        plot: draw ``campaign.png`` (needs matplotlib).
        progress: called with one line per finished case (``None``: quiet).

    Raises:
        CampaignError: the definition does not fit the scenarios (e.g. a kill after the end),
            or ``out_dir`` holds files.
        KeyboardInterrupt: after every case's processes were killed (the outcomes so far are
            written).
    """
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise CampaignError(f"--out {out} is not empty: choose a new folder (a campaign's outcomes "
                            "must come from its own runs)")
    binary = Path(skidsim) if skidsim is not None else find_binary("skidsim")
    if not (binary.is_file() and os.access(binary, os.X_OK)):
        raise CampaignError(f"--skidsim {binary} is not an executable file")
    n_jobs = jobs if jobs is not None else (campaign.jobs or _cpu_count())
    _check_number("jobs", n_jobs, "int", 1, 4096)
    cases = campaign.cases()
    scenarios = {c.name: case_scenario(c, campaign) for c in cases}  # every error before any run
    out.mkdir(parents=True, exist_ok=True)
    (out / "campaign.json").write_text(json.dumps(
        {"campaign": campaign.to_json(), "cases": [c.name for c in cases]}, indent=2) + "\n")
    for c in cases:
        (out / "cases" / c.name).mkdir(parents=True)
        (out / "cases" / c.name / "scenario.toml").write_text(dumps_toml(scenarios[c.name]))
    token = f"{os.getpid()}-{time.time_ns() % 10**9}"
    children = _Children()
    outcomes: List[Outcome] = []
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=n_jobs, thread_name_prefix="campaign")
    try:
        futures = [pool.submit(_run_case, c, campaign, out, token, binary, children) for c in cases]
        for fut in concurrent.futures.as_completed(futures):
            o = fut.result()
            outcomes.append(o)
            if progress is not None:
                progress(f"[{len(outcomes)}/{len(cases)}] {o.case.name}: {o.describe()} "
                         f"({o.wall_seconds:.1f} s)")
    finally:
        children.kill_all()  # nothing left running after Ctrl-C or an error (a no-op when done)
        pool.shutdown(wait=True, cancel_futures=True)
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
                    "once; writes DIR/outcomes.csv, DIR/campaign.png and DIR/cases/<case>/.")
    parser.add_argument("campaign", type=Path, help="the campaign file (TOML; see the skidsim.campaign docstring "
                        "or clients/python/README.md)")
    parser.add_argument("--out", type=Path, required=True,
                        help="output folder, new or empty: outcomes.csv, campaign.png, campaign.json, "
                        "cases/<case>/{scenario.toml,skidsim.log,run/}")
    parser.add_argument("--jobs", type=int, default=None,
                        help="cases run at once (default: the campaign file's `jobs`, else the number of CPUs)")
    parser.add_argument("--skidsim", type=Path, default=None,
                        help="the skidsim binary (default: $SKIDSIM_BIN_DIR/skidsim, else the "
                        "workspace's target/release/skidsim, else on PATH)")
    parser.add_argument("--no-plot", action="store_true", help="do not draw campaign.png")
    args = parser.parse_args(argv)
    try:
        campaign = load_campaign(args.campaign)
        result = run_campaign(campaign, args.out, jobs=args.jobs, skidsim=args.skidsim,
                              plot=not args.no_plot)
    except (CampaignError, FileNotFoundError) as e:
        print(f"campaign: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("campaign: interrupted; every case's processes were killed", file=sys.stderr)
        return 130
    bad = [o for o in result.outcomes if not o.as_expected]
    print(f"{len(result.outcomes) - len(bad)}/{len(result.outcomes)} cases as expected; "
          f"{result.outcomes_csv}" + (f", {result.plot}" if result.plot else ""))
    for o in bad:
        print(f"  {o.case.name}: {o.describe()}", file=sys.stderr)
    return 0 if not bad else 1


if __name__ == "__main__":
    sys.exit(main())
