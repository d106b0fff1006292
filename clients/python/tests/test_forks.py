"""Campaigns with forks (skidsim.campaign's default): the cases of a group that share their run up
to a checkpoint start from their undisturbed case's (or a base of their own), and the outcome
table is the one without forks, digest for digest, but for the column that names the prefix; a
case whose faults start before the first checkpoint runs from step 0, and the report says so."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from typing import Any, Dict, List, Tuple

import pytest

from conftest import SCENARIOS
from skidsim import campaign as cp
from skidsim.campaign import execute, plan
from skidsim.processes import ProcessGroups

PAPER = SCENARIOS / "paper.toml"
DISTURBED = SCENARIOS / "paper-disturbed.toml"


def table(kind: str, start: float, **params: Any) -> Dict[str, Any]:
    return {"kind": kind, **params, "from": start}


#: Faults of several kinds from 4 s (the checkpoint at 4 s), one from 4.5 s (forked at 4 s too),
#: one from 3 s (forked at 2 s) and one from 1 s (before the first checkpoint: from step 0).
LATE = [
    {"name": "none"},
    {"name": "loss", "tables": [table("link-loss", 4.0, link="state", probability=0.2, seed=7)]},
    {"name": "delay", "tables": [{**table("link-delay", 4.0, link="control", steps=3), "to": 5.0}]},
    {"name": "bias", "tables": [table("sensor-bias", 4.5, measurement="x", bias=0.05)]},
    {"name": "drive", "tables": [table("drive-loss", 3.0, side="left")]},
    {"name": "early", "tables": [table("sensor-noise", 1.0, measurement="dq1", sigma=0.01, seed=3)]},
]


def campaign(tmp_path: Path, **over: Any) -> cp.Campaign:
    """6 s runs with a checkpoint every 2 s (at 2 and 4 s)."""
    data: Dict[str, Any] = {
        "name": "fk", "mode": "in-process", "timeout": 120.0, "duration": 6.0, "checkpoint_every": 2.0,
        "scenarios": [{"name": "disturbed", "path": str(DISTURBED)}], "faults": copy.deepcopy(LATE),
    }
    data.update(over)
    return cp.campaign_from_dict(data, tmp_path)


def both(c: cp.Campaign, tmp_path: Path, bin_dir: Path) -> Tuple[cp.CampaignResult, cp.CampaignResult]:
    """The campaign with forks and without; their tables must agree but for FORK_COLUMNS."""
    run = dict(jobs=2, skidsim=bin_dir / "skidsim", plot=False, progress=None)
    forked = cp.run_campaign(c, tmp_path / "forks", **run)  # type: ignore[arg-type]
    whole = cp.run_campaign(c, tmp_path / "whole", forks=False, **run)  # type: ignore[arg-type]
    assert cp.same_outcomes(whole.outcomes_csv, forked.outcomes_csv, cp.FORK_COLUMNS) == []
    a, b = (rows(r) for r in (whole, forked))
    assert {n: r["digest"] for n, r in a.items()} == {n: r["digest"] for n, r in b.items()}
    assert all(r["digest"] and r["as_expected"] == "True" for r in a.values()), a
    assert all(r["forked_from"] == "" for r in a.values())
    assert not list((tmp_path / "whole").rglob("checkpoints"))  # nothing kept without forks
    return forked, whole


def rows(result: cp.CampaignResult) -> Dict[str, Dict[str, str]]:
    return {r["case"]: r for r in cp.read_outcomes(result.outcomes_csv)}


def assert_ran_as_fork(case_dir: Path, step: int) -> None:
    """The case's log is that of `skidsim resume --at`, from the checkpoint of ``step``."""
    log = (case_dir / "skidsim.log").read_text()
    assert f"at its checkpoint of step {step} " in log, log


def test_a_base_keeps_only_the_checkpoints_its_forks_start_from(tmp_path: Path, bin_dir: Path) -> None:
    c = campaign(tmp_path, faults=copy.deepcopy(LATE[:2]))  # the loss from 4 s: a fork at 4 s
    result = cp.run_campaign(c, tmp_path / "out", jobs=2, skidsim=bin_dir / "skidsim", plot=False,
                             progress=None)
    assert rows(result)["disturbed_loss"]["forked_from"] == "disturbed_none @ 4 s"
    kept = sorted(p.name for p in (tmp_path / "out" / "cases" / "disturbed_none" / "run" / "checkpoints").iterdir())
    assert kept == ["step-4000.bin", "step-4000.recorder"]  # not the one at 2 s


def test_in_process_forks_give_the_outcomes_of_the_runs_from_step_0(tmp_path: Path, bin_dir: Path) -> None:
    forked, whole = both(campaign(tmp_path, seeds=[1, 2]), tmp_path, bin_dir)
    got = {n: r["forked_from"] for n, r in rows(forked).items()}
    for seed in (1, 2):
        base = f"disturbed_none_s{seed}"
        assert got[f"disturbed_loss_s{seed}"] == got[f"disturbed_delay_s{seed}"] == \
            got[f"disturbed_bias_s{seed}"] == f"{base} @ 4 s"
        assert got[f"disturbed_drive_s{seed}"] == f"{base} @ 2 s"
        assert got[f"disturbed_early_s{seed}"] == got[base] == ""
        kept = sorted(p.name for p in (tmp_path / "forks" / "cases" / base / "run" / "checkpoints").iterdir())
        # each checkpoint with the recorder's state at its step, which the forks resume
        assert kept == ["step-2000.bin", "step-2000.recorder", "step-4000.bin", "step-4000.recorder"]
        for level, step in (("loss", 4000), ("delay", 4000), ("bias", 4000), ("drive", 2000)):
            assert_ran_as_fork(tmp_path / "forks" / "cases" / f"disturbed_{level}_s{seed}", step)
    # the faults change the runs (so equal digests are no accident), and the seeds the noise
    assert len({r["digest"] for r in rows(whole).values()}) == 12
    # the fork's samples cover the whole run, as the run from step 0's
    for case in ("disturbed_loss_s1", "disturbed_drive_s2"):
        assert (tmp_path / "forks" / "cases" / case / "run" / "samples.parquet").read_bytes() == \
            (tmp_path / "whole" / "cases" / case / "run" / "samples.parquet").read_bytes()

    report = forked.fork_report()
    assert report[0] == "forks: 8 of 12 cases forked from a shared prefix"
    assert "  from disturbed_none_s1 @ 4 s: disturbed_loss_s1, disturbed_delay_s1, disturbed_bias_s1" in report
    assert "  from disturbed_none_s2 @ 2 s: disturbed_drive_s2" in report
    assert "  from step 0 (faults before the first checkpoint, at 2 s): disturbed_early_s1, " \
        "disturbed_early_s2" in report
    assert "  from step 0 (the base of its group's forks, its checkpoints kept): disturbed_none_s1, " \
        "disturbed_none_s2" in report
    assert whole.fork_report()[0] == "forks: no case was forked, every case ran from step 0"


def test_a_distributed_campaign_forks_faults_and_process_faults(tmp_path: Path, bin_dir: Path) -> None:
    # 12 s: a service may run up to the grant window (4.096 s) ahead of the samples recorded, by
    # which --kill and --hang are timed; a shorter run could be done before its fault fires.
    c = campaign(tmp_path, mode="distributed", duration=12.0,
                 scenarios=[{"name": "paper", "path": str(PAPER)}],
                 faults=[LATE[0], LATE[1], LATE[4],
                         {"name": "kill", "kill": ["plant-service@4.5"]},
                         {"name": "hang", "hang": ["controller-service@5.0"]}])
    forked, _ = both(c, tmp_path, bin_dir)
    got = rows(forked)
    assert {n: r["forked_from"] for n, r in got.items()} == {
        "paper_none": "", "paper_loss": "paper_none @ 4 s", "paper_drive": "paper_none @ 2 s",
        "paper_kill": "paper_none @ 4 s", "paper_hang": "paper_none @ 4 s"}
    for level in ("kill", "hang"):  # the process fault bit the fork, which recovered
        assert got[f"paper_{level}"]["recovered"] == "True", got[f"paper_{level}"]
        assert got[f"paper_{level}"]["digest"] == got["paper_none"]["digest"]
        assert_ran_as_fork(tmp_path / "forks" / "cases" / f"paper_{level}", 4000)
    # each fork ran under its case's run id
    for name, r in got.items():
        assert r["run_id"].startswith("fk-") and r["run_id"].endswith(f"-{name}")
        log = (tmp_path / "forks" / "cases" / name / "skidsim.log").read_text()
        assert f"run {r['run_id']}" in log, log


def test_without_an_undisturbed_case_a_base_of_its_own_is_run_when_it_pays(tmp_path: Path, bin_dir: Path) -> None:
    lines: List[str] = []
    c = campaign(tmp_path, faults=copy.deepcopy(LATE[1:4]))  # 3 cases from 4 s: 12000 steps skipped > 6000
    result = cp.run_campaign(c, tmp_path / "own", jobs=2, skidsim=bin_dir / "skidsim", plot=False,
                             progress=lines.append)
    whole = cp.run_campaign(c, tmp_path / "whole", forks=False, jobs=2, skidsim=bin_dir / "skidsim",
                            plot=False, progress=None)
    assert cp.same_outcomes(whole.outcomes_csv, result.outcomes_csv, cp.FORK_COLUMNS) == []
    assert {r["forked_from"] for r in rows(result).values()} == {"bases/disturbed @ 4 s"}
    assert any(l.startswith("[base] bases/disturbed: completed") for l in lines), lines
    base = tmp_path / "own" / "bases" / "disturbed"
    assert (base / "run" / "checkpoints" / "step-4000.bin").is_file()
    case = tomllib.loads((tmp_path / "own" / "cases" / "disturbed_loss" / "scenario.toml").read_text())
    assert tomllib.loads((base / "scenario.toml").read_text()) == {k: v for k, v in case.items() if k != "faults"}
    assert [r["case"] for r in cp.read_outcomes(result.outcomes_csv)] == ["disturbed_loss", "disturbed_delay",
                                                                         "disturbed_bias"]

    # one case from 4 s: a base of its own would cost 6000 steps to save 4000
    single = cp.run_campaign(campaign(tmp_path, faults=copy.deepcopy(LATE[1:2])), tmp_path / "single",
                             skidsim=bin_dir / "skidsim", plot=False, progress=None)
    assert single.outcomes[0].forked_from == "" and not (tmp_path / "single" / "bases").exists()
    assert "a base of its own would cost more than the forks save" in single.fork_report()[1]


def test_a_campaign_with_faults_from_0_runs_without_forks_and_says_so(tmp_path: Path, bin_dir: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "c.toml"
    f.write_text(f'name = "zero"\nmode = "in-process"\ntimeout = 60\nduration = 6.0\ncheckpoint_every = 2.0\n'
                 f'[[scenarios]]\nname = "paper"\npath = "{PAPER}"\n[[faults]]\nname = "none"\n'
                 f'[[faults]]\nname = "loss"\n[[faults.tables]]\nkind = "link-loss"\nlink = "state"\n'
                 f'probability = 0.2\nseed = 7\nfrom = 0.0\n')
    common = [str(f), "--skidsim", str(bin_dir / "skidsim"), "--no-plot"]
    assert cp.main([*common, "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "forks: no case was forked, every case ran from step 0\n" \
           "  from step 0 (undisturbed): paper_none\n" \
           "  from step 0 (faults before the first checkpoint, at 2 s): paper_loss\n" in out, out
    assert "forked from" not in out
    assert all(r["forked_from"] == "" for r in cp.read_outcomes(tmp_path / "o" / "outcomes.csv"))
    assert not list((tmp_path / "o").rglob("checkpoints"))

    assert cp.main([*common, "--out", str(tmp_path / "n"), "--no-forks"]) == 0
    assert "  from step 0 (forks off): paper_none, paper_loss\n" in capsys.readouterr().out
    # --mode runs the file's cases in another mode, but a kill cannot run in-process
    f.write_text(f.read_text().replace('mode = "in-process"', 'mode = "distributed"') +
                 '[[faults]]\nname = "crash"\nkill = ["plant-service@4"]\n')
    assert cp.main([*common, "--out", str(tmp_path / "m"), "--mode", "in-process"]) == 2
    assert "--mode in-process: faults crash kill or hang a service" in capsys.readouterr().err


def test_a_refused_fork_runs_from_step_0_and_says_why(tmp_path: Path, bin_dir: Path) -> None:
    c = campaign(tmp_path, faults=copy.deepcopy(LATE[:2]))
    job = execute._case_job(c.cases()[1], c, "0-0", cp.dumps_toml(cp.case_scenario(c.cases()[1], c)),
                            fork=plan._ForkPoint("nowhere", "cases/nowhere", 4000, 4.0))
    base = tmp_path / "not-a-run"
    base.mkdir()
    run = execute._execute(job, tmp_path / "case", bin_dir / "skidsim", ProcessGroups(), base=base)
    assert run.completed and run.forked_from == "" and run.digest
    assert run.fork_note.startswith("skidsim refused its fork from nowhere @ 4 s: exit code 1"), run.fork_note
    assert "summary.json" in (tmp_path / "case" / "fork-refused.log").read_text()
