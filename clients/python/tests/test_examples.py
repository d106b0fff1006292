"""An example of each kind of client runs as its docstring says, from the checkout, so that the
examples keep working: a federate that injects (examples/terrain_change.py), a force federate
(examples/force_federate.py), a component in the place of a service (examples/figure_eight.py
under ``skidsim run --trajectory``) and a campaign (examples/paper_campaign.toml). The observer's
and injector's example (``Run``) is the client README's, run by test_readme.py."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Dict, List

from conftest import HERE, SCENARIOS
from skidsim.launch import run_in_process, scenario_with

EXAMPLES = HERE.parent / "examples"


def _run(cmd: List[str], bin_dir: Path, cwd: Path, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    env: Dict[str, str] = {**os.environ, "SKIDSIM_BIN_DIR": str(bin_dir)}
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{cmd}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
    return done


def test_the_federate_example_injects_and_gives_the_scheduled_run_s_digest(bin_dir: Path, tmp_path: Path) -> None:
    done = _run([sys.executable, str(EXAMPLES / "terrain_change.py"), "--duration", "3", "--at-time", "1.5"],
                bin_dir, tmp_path)
    assert "terrain change to a = (0.6, 0.4) at t = 1.5 s: step 1500" in done.stdout, done.stdout
    assert done.stdout.rstrip().endswith("same digest"), done.stdout


def test_the_force_federate_example_gives_one_digest_over_two_runs(bin_dir: Path, tmp_path: Path) -> None:
    done = _run([sys.executable, str(EXAMPLES / "force_federate.py"), "--duration", "2", "--repeat", "2"],
                bin_dir, tmp_path)
    digests = [line.rsplit("digest ", 1)[1] for line in done.stdout.splitlines() if ", digest " in line]
    assert len(digests) == 2 and digests[0] == digests[1] and len(digests[0]) == 64, done.stdout


def test_the_trajectory_component_example_runs_in_the_place_of_the_service(bin_dir: Path, tmp_path: Path) -> None:
    scenario = scenario_with(SCENARIOS / "paper.toml", tmp_path / "short.toml", duration=2.0)
    out = tmp_path / "run"
    _run([str(bin_dir / "skidsim"), "run", str(scenario), "--out", str(out), "--quiet", "--no-pin",
          "--python", sys.executable, "--trajectory", f"{EXAMPLES / 'figure_eight.py'}:FigureEight"],
         bin_dir, tmp_path)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["steps"] == 2000, summary
    # Not the scenario's own trajectory: the figure eight's digest differs from the service's.
    assert summary["digest"] != run_in_process(scenario, tmp_path / "in-process", bin_dir=bin_dir)["digest"]


def test_the_campaign_example_runs_every_case_and_its_undisturbed_cases_are_the_scenarios(
        bin_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "campaign"
    _run([sys.executable, "-m", "skidsim.campaign", str(EXAMPLES / "paper_campaign.toml"), "--out", str(out),
          "--skidsim", str(bin_dir / "skidsim"), "--no-plot"], bin_dir, tmp_path, timeout=900)
    with open(out / "outcomes.csv") as f:
        rows = {r["case"]: r for r in csv.DictReader(f)}
    assert len(rows) == 6 and all(r["completed"] == "True" for r in rows.values()), rows
    for case, scenario in (("paper_loss-0", "paper.toml"), ("disturbed_loss-0", "paper-disturbed.toml")):
        direct = run_in_process(SCENARIOS / scenario, tmp_path / case, bin_dir=bin_dir)["digest"]
        assert rows[case]["digest"] == direct, case
