"""skidsim.campaign: the campaign file is checked key by key, the grid expands to the right cases,
and a tiny campaign runs end to end with the digests of its case scenarios run directly, the same
twice, different under link loss, and recovered from a killed plant in a distributed run."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path
from typing import Any, Dict

import pytest

from conftest import SCENARIOS
from skidsim import campaign as cp
from skidsim.launch import read_summary, run_in_process, scenario_with

PAPER = SCENARIOS / "paper.toml"
DISTURBED = SCENARIOS / "paper-disturbed.toml"

LOSS_20 = {"kind": "link-loss", "link": "state", "probability": 0.2, "seed": 7, "from": 0.0}


def base(**over: Any) -> Dict[str, Any]:
    """A valid campaign (as parsed TOML) with some keys replaced (``None``: removed)."""
    data: Dict[str, Any] = {
        "name": "t",
        "mode": "in-process",
        "timeout": 60.0,
        "duration": 2.0,
        "scenarios": [{"name": "disturbed", "path": str(DISTURBED)}],
        "faults": [{"name": "none"}, {"name": "loss-20", "tables": [dict(LOSS_20)]}],
    }
    for k, v in over.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v
    return data


def with_fault(**fault: Any) -> Dict[str, Any]:
    return base(faults=[{"name": "f", **fault}])


@pytest.mark.parametrize("data, message", [
    (base(mode="inprocess"), "`mode` = 'inprocess': allowed in-process, distributed"),
    (base(timeout=None), "`timeout` is missing"),
    (base(name=None), "`name` is missing"),
    (base(jobz=2), "unknown key `jobz`; allowed: name, description, mode"),
    (base(jobs=0), "`jobs` = 0 is out of range"),
    (base(jobs=True), "`jobs` = True must be an integer"),
    (base(scenarios=[{"name": "p", "path": "nowhere.toml"}]), "nowhere.toml is not a file"),
    (base(scenarios=[{"name": "p", "file": str(PAPER)}]), "unknown key `scenarios[0].file`; allowed: name, path"),
    (base(scenarios=[{"name": "a b", "path": str(PAPER)}]), "`scenarios.name` = 'a b' must be a name"),
    (base(faults=[{"name": "x"}, {"name": "x"}]), "`faults`: the names must differ; repeated: x"),
    (with_fault(tables=[{**LOSS_20, "kind": "link-los"}]), 'kind`: "link-los" is not a fault kind: allowed "link-delay", "link-loss"'),
    (with_fault(tables=[{**LOSS_20, "link": "sensor"}]), "not a fault table: unknown variant `sensor`, expected `state` or `control`"),
    (with_fault(tables=[{**LOSS_20, "probability": 1.5}]), "probability`: 1.5 is out of range: allowed [0, 1]"),
    (with_fault(tables=[{k: v for k, v in LOSS_20.items() if k != "seed"}]), "seed`: missing: a link-loss fault needs link, probability, seed"),
    (with_fault(tables=[{k: v for k, v in LOSS_20.items() if k != "from"}]), "from`: missing: a fault needs from"),
    (with_fault(tables=[{**LOSS_20, "sigma": 0.1}]), 'sigma`: not allowed for kind = "link-loss"'),
    (with_fault(tables=[{"kind": "joint-limit", "joint": 3, "limit": 1.0, "from": 0.0}]), "joint`: 3 is out of range: allowed 1 to 2"),
    (with_fault(expect="recovered"), "expect` = 'recovered': allowed completed, failed, any"),
    (with_fault(kill=["plant@1.0"]), "service 'plant': allowed time-master, plant-service"),
    (with_fault(kill=["plant-service"]), "must be SERVICE@SECONDS"),
    (with_fault(kill=["plant-service@1.0"]), "need mode = 'distributed'"),
    (base(restarts=2), "`restarts` applies to mode = 'distributed' only"),
    (base(seeds=[1, 1]), "the seeds must differ"),
    (base(seeds=[1.5]), "`seeds[0]` = 1.5 must be an integer"),
    (base(terrains=[{"name": "t", "entries": [[1.0, 0.5, 0.5]]}]), "must start at from = 0"),
    (base(terrains=[{"name": "t", "entries": [[0.0, 0.5, 9.0]]}]), "a2` = 9.0 is out of range: allowed [0.0, 5.0]"),
    (base(terrains=[{"name": "t", "entries": [[0.0, 0.5, 0.5], [0.0, 0.4, 0.4]]}]), "the `from` times must increase"),
    (base(sample={"cases": 3, "seed": 1}), "`sample.cases` = 3 is more than the grid's 2 cases"),
    (base(sample={"cases": 1}), "`sample.seed` is missing"),
])
def test_campaign_file_errors_name_the_key(data: Dict[str, Any], message: str) -> None:
    with pytest.raises(cp.CampaignError) as e:
        cp.campaign_from_dict(data, Path("."))
    assert message in str(e.value)


def test_load_campaign_reports_the_file_and_bad_toml(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(f'name = "x"\nmode = "serial"\ntimeout = 1\n[[scenarios]]\nname = "p"\npath = "{PAPER}"\n')
    with pytest.raises(cp.CampaignError, match=r"bad\.toml: `mode` = 'serial'"):
        cp.load_campaign(bad)
    bad.write_text('name = "x\n')
    with pytest.raises(cp.CampaignError, match="not valid TOML"):
        cp.load_campaign(bad)


def test_kill_after_the_end_is_refused() -> None:
    c = cp.campaign_from_dict(base(mode="distributed", faults=[{"name": "k", "kill": ["plant-service@5"]}]), Path("."))
    with pytest.raises(cp.CampaignError, match="not before the end of the run"):
        cp.case_scenario(c.cases()[0], c)


def test_the_grid_expands_to_every_combination_and_a_sample_to_a_fixed_subset() -> None:
    data = base(
        scenarios=[{"name": "paper", "path": str(PAPER)}, {"name": "disturbed", "path": str(DISTURBED)}],
        faults=[{"name": "none"}, {"name": "loss-5", "tables": [{**LOSS_20, "probability": 0.05}]},
                {"name": "loss-20", "tables": [LOSS_20]}],
        seeds=[1, 2],
        terrains=[{"name": "ice", "entries": [[0.0, 0.1, 0.1]]}],
    )
    cases = cp.campaign_from_dict(data, Path(".")).cases()
    assert len(cases) == 2 * 3 * 2 * 1
    assert [c.name for c in cases[:3]] == ["paper_none_s1_ice", "paper_none_s2_ice", "paper_loss-5_s1_ice"]
    assert len({c.name for c in cases}) == 12
    assert {(c.scenario.name, c.fault.name, c.seed) for c in cases} == {  # type: ignore[union-attr]
        (s, f, n) for s in ("paper", "disturbed") for f in ("none", "loss-5", "loss-20") for n in (1, 2)}
    assert [c.index for c in cases] == list(range(12))

    sampled = cp.campaign_from_dict({**data, "sample": {"cases": 5, "seed": 3}}, Path(".")).cases()
    again = cp.campaign_from_dict({**data, "sample": {"cases": 5, "seed": 3}}, Path(".")).cases()
    other = cp.campaign_from_dict({**data, "sample": {"cases": 5, "seed": 4}}, Path(".")).cases()
    names = [c.name for c in sampled]
    assert len(set(names)) == 5 and set(names) <= {c.name for c in cases}
    assert names == [c.name for c in again]
    assert names == sorted(names, key=[c.name for c in cases].index)  # in grid order
    assert names != [c.name for c in other]


def test_case_scenario_applies_the_axes() -> None:
    data = base(seeds=[5], terrains=[{"name": "ice", "entries": [[0.0, 0.1, 0.2], [1.0, 0.3, 0.4]]}],
                checkpoint_every=0.5)
    c = cp.campaign_from_dict(data, Path("."))
    none, loss = c.cases()
    s = cp.case_scenario(loss, c)
    assert s["duration"] == 2.0 and s["checkpoint_every"] == 0.5
    assert s["terrain"] == [{"from": 0.0, "a": [0.1, 0.2]}, {"from": 1.0, "a": [0.3, 0.4]}]
    assert s["noise"]["eta1"]["seed"] == cp.derive_seed(5, "noise.eta1")
    assert len({s["noise"][ch]["seed"] for ch in ("eta1", "eta2", "eta3r")}) == 3
    assert s["faults"] == [{**LOSS_20, "seed": cp.derive_seed(5, "faults[0]")}]
    assert "faults" not in cp.case_scenario(none, c)
    assert cp.derive_seed(5, "noise.eta1") < 2**63
    text = cp.dumps_toml(s)
    import tomllib
    assert tomllib.loads(text) == s


def tiny(tmp_path: Path, **over: Any) -> cp.Campaign:
    return cp.campaign_from_dict(base(**over), tmp_path)


def digests(result: cp.CampaignResult) -> Dict[str, str]:
    return {r["case"]: r["digest"] for r in cp.read_outcomes(result.outcomes_csv)}


def test_a_tiny_campaign_runs_end_to_end_deterministically(tmp_path: Path, bin_dir: Path) -> None:
    skidsim = bin_dir / "skidsim"
    lines: list[str] = []
    first = cp.run_campaign(tiny(tmp_path), tmp_path / "a", jobs=2, skidsim=skidsim, progress=lines.append)
    assert first.ok
    assert sorted(l.split("] ")[1].split(":")[0] for l in lines) == ["disturbed_loss-20", "disturbed_none"]
    assert all(l.startswith(("[1/2] ", "[2/2] ")) and "completed" in l for l in lines)
    rows = {r["case"]: r for r in cp.read_outcomes(first.outcomes_csv)}
    for name, row in rows.items():
        assert row["completed"] == "True" and row["error"] == "" and row["recovered"] == ""
        assert row["steps"] == "2000"
        assert float(row["seg1_max_e_x"]) >= float(row["seg1_rms_e_x"]) > 0
        assert row["seg2_rms_e_x"] == ""  # a 2 s run does not reach the arc at 30 s
        direct = run_in_process(tmp_path / "a" / "cases" / name / "scenario.toml", tmp_path / f"direct-{name}",
                                bin_dir=bin_dir)
        assert row["digest"] == direct["digest"]
    # the written scenario is the base file itself when no axis changes it
    short = scenario_with(DISTURBED, tmp_path / "short.toml", duration=2.0)
    assert rows["disturbed_none"]["digest"] == run_in_process(short, tmp_path / "short", bin_dir=bin_dir)["digest"]
    assert rows["disturbed_loss-20"]["digest"] != rows["disturbed_none"]["digest"]

    second = cp.run_campaign(tiny(tmp_path), tmp_path / "b", jobs=1, skidsim=skidsim, progress=None)
    assert digests(second) == digests(first)
    if first.plot is not None:
        assert first.plot.stat().st_size > 10_000


def test_seeds_change_the_noise(tmp_path: Path, bin_dir: Path) -> None:
    result = cp.run_campaign(tiny(tmp_path, faults=None, seeds=[1, 2]), tmp_path / "out",
                             skidsim=bin_dir / "skidsim", plot=False, progress=None)
    d = digests(result)
    assert len(set(d.values())) == 2 and all(d.values()), d


def test_a_case_over_its_timeout_is_killed_and_fails(tmp_path: Path, bin_dir: Path) -> None:
    c = tiny(tmp_path, duration=None, faults=None, timeout=0.05)  # a 100 s run takes ~1 s
    result = cp.run_campaign(c, tmp_path / "out", skidsim=bin_dir / "skidsim", plot=False, progress=None)
    (o,) = result.outcomes
    assert not o.completed and "timed out after 0.05 s" in o.error and not result.ok
    assert o.wall_seconds < 10


def test_non_empty_out_is_refused(tmp_path: Path, bin_dir: Path) -> None:
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "old.csv").write_text("x")
    with pytest.raises(cp.CampaignError, match="is not empty"):
        cp.run_campaign(tiny(tmp_path), tmp_path / "out", skidsim=bin_dir / "skidsim")


def test_a_killed_plant_is_recovered_with_the_unfaulted_digest(tmp_path: Path, bin_dir: Path) -> None:
    c = tiny(tmp_path, mode="distributed", duration=3.0, checkpoint_every=0.5,
             scenarios=[{"name": "paper", "path": str(PAPER)}],
             faults=[{"name": "none"}, {"name": "kill", "kill": ["plant-service@1.0"]}])
    result = cp.run_campaign(c, tmp_path / "out", skidsim=bin_dir / "skidsim", plot=False, progress=None)
    rows = {r["case"]: r for r in cp.read_outcomes(result.outcomes_csv)}
    assert result.ok, rows
    kill, none = rows["paper_kill"], rows["paper_none"]
    assert kill["recovered"] == "True" and int(kill["restarts"]) >= 1
    assert kill["process_faults"] == "kill:plant-service@1.0"
    assert none["recovered"] == "" and none["restarts"] == "0"
    assert kill["digest"] == none["digest"] != ""
    assert kill["run_id"] != none["run_id"] and kill["run_id"].startswith("t-")


def test_cli_exit_codes(tmp_path: Path, bin_dir: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text(f'name = "cli"\nmode = "in-process"\ntimeout = 60\nduration = 1.0\n'
                 f'[[scenarios]]\nname = "paper"\npath = "{PAPER}"\n'
                 f'[[faults]]\nname = "none"\nexpect = "failed"\n')
    cmd = [sys.executable, "-m", "skidsim.campaign", str(f), "--skidsim", str(bin_dir / "skidsim"), "--no-plot"]
    env = {"PYTHONPATH": str(Path(cp.__file__).parents[2])}
    import os
    env = {**os.environ, **env}
    run = subprocess.run([*cmd, "--out", str(tmp_path / "o1")], capture_output=True, text=True, timeout=60, env=env)
    assert run.returncode == 1, run.stderr  # it completed, but the file says it should fail
    assert "[1/1] paper_none: completed [expected failed]" in run.stdout
    f.write_text(f.read_text().replace('expect = "failed"', 'expect = "completed"'))
    run = subprocess.run([*cmd, "--out", str(tmp_path / "o2")], capture_output=True, text=True, timeout=60, env=env)
    assert run.returncode == 0, run.stderr
    f.write_text(f.read_text().replace('mode = "in-process"', 'mode = "parallel"'))
    run = subprocess.run([*cmd, "--out", str(tmp_path / "o3")], capture_output=True, text=True, timeout=60, env=env)
    assert run.returncode == 2 and "`mode` = 'parallel': allowed in-process, distributed" in run.stderr


def test_case_end_tells_completed_recovered_diverged_failed() -> None:
    def row(**kw: str) -> Dict[str, str]:
        return {"completed": "True", "recovered": "", "error": "", **kw}

    assert cp.case_end(row()) == "completed"
    assert cp.case_end(row(recovered="False")) == "completed"  # a process fault that did not bite
    assert cp.case_end(row(recovered="True")) == "recovered"
    assert cp.case_end(row(completed="False", error="the plant state is no longer finite at step 3 "
                                                    "(t = 0.003 s): the closed loop diverged")) == "diverged"
    assert cp.case_end(row(completed="False", error="timed out after 1 s (killed)")) == "failed"
