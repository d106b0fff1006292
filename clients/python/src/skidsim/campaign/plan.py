"""Forks: the cases of a group share the run before their faults, so that prefix is run once
and the others start from its checkpoint (``skidsim resume BASE --at T``)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, List, Mapping, Sequence, Set, Tuple, Union

from .spec import Campaign, Case, DEFAULT_CHECKPOINT_EVERY
from .scenarios import case_scenario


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
    """Which case forks where (``forks``), why the others run from step 0 (``whole``) and the
    bases that are no case (``own_bases``: folder → the fault-less case they run)."""

    forks: Dict[str, _ForkPoint] = dataclasses.field(default_factory=dict)
    whole: Dict[str, str] = dataclasses.field(default_factory=dict)
    own_bases: Dict[str, Case] = dataclasses.field(default_factory=dict)

    def kept_times(self) -> Dict[str, Tuple[float, ...]]:
        """Each base's folder (``cases/<case>`` or ``bases/<group>``) → the times of the
        checkpoints its forks start from, in order: the ones it keeps (``skidsim run
        --keep-checkpoints=T,...``). A folder that is no base is not in it."""
        times: Dict[str, Set[float]] = {}
        for p in self.forks.values():
            times.setdefault(p.folder, set()).add(p.at)
        return {folder: tuple(sorted(ts)) for folder, ts in times.items()}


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
        elif forks:
            plan.own_bases[folder] = dataclasses.replace(members[0], fault=None)
    return plan
