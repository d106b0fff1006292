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

The package: :mod:`.spec` (what a campaign is, its file), :mod:`.scenarios` (a case's
scenario), :mod:`.plan` (forks), :mod:`.execute` (running a case, locally), :mod:`.cluster`
(on Dask), :mod:`.outcomes` (``outcomes.csv``), :mod:`.plot` (``campaign.png``), :mod:`.bench`,
:mod:`.run` (:func:`run_campaign`) and :mod:`.cli` (``python -m skidsim.campaign``).
"""

from .bench import BenchRow, bench
from .cli import main
from .cluster import connect_scheduler
from .outcomes import CampaignResult, Outcome, case_end, read_outcomes, same_outcomes
from .plot import plot_campaign
from .run import run_campaign
from .scenarios import case_scenario, derive_seed, dumps_toml
from .spec import (ALLOWED_FAILURES, FORK_COLUMNS, TIMING_COLUMNS, Campaign, CampaignError, Case,
                   FaultLevel, ProcessFault, Sample, ScenarioAxis, TerrainLevel, campaign_from_dict,
                   load_campaign)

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
