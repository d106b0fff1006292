"""What a campaign is: its axes (base scenarios, fault levels, seeds, terrains, process faults),
its cases, and the campaign file that defines them (:func:`load_campaign`, every key checked)."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import random
import re
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

from .. import _native
from ..errors import SkidsimError
from ..launch import tomllib
from ..wire import LIMITS


MODES = ("in-process", "distributed")
#: The sample files ``skidsim run --formats`` writes (skidsim/src/formats.rs).
FORMATS = ("csv", "parquet", "mcap")
#: What a fault level expects of its cases: the exit code is 0 only if every case met it.
EXPECTS = ("completed", "failed", "any")
#: The services ``skidsim run --kill/--hang`` accepts (skidsim/src/process_faults.rs).
SERVICES = ("time-master", "plant-service", "controller-service", "trajectory-service")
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
# Fault tables: a scenario's [[faults]] table, checked by the scenario crate through the binding,
# so that a typo fails the campaign at load time instead of every case at run time.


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
    """Checks one ``[[faults]]`` table (kind, its parameters, ``from``, optional ``to``) as the
    scenario crate checks a scenario's, and returns a copy; ``key`` names it in the errors (e.g.
    ``faults[1].tables[0]``)."""
    if not isinstance(table, Mapping):
        raise CampaignError(f"`{key}` must be a table (kind = ..., from = ...), not {table!r}")
    try:
        text = json.dumps(dict(table), allow_nan=False)
    except (TypeError, ValueError) as e:
        raise CampaignError(f"`{key}`: {e}") from None
    why = _native.model.fault_table_error(text, key)
    if why is not None:
        raise CampaignError(why)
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
