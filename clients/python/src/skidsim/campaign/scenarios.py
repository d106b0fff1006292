"""A case's scenario: the base scenario with the case's axes applied, written out in full."""

from __future__ import annotations

import hashlib
from typing import Any, Dict, Mapping

from ..launch import scenario_toml, tomllib
from .spec import Campaign, CampaignError, Case, _is_number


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


def dumps_toml(data: Mapping[str, Any]) -> str:
    """TOML text for a parsed TOML document (strings, numbers, booleans, arrays, tables, arrays
    of tables), written by the scenario crate (:func:`skidsim.launch.scenario_toml`)."""
    return scenario_toml(data)
