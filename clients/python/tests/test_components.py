"""Python components in the place of the controller service (docs/components.md), run by
``skidsim run --controller FILE.py:CLASS`` with the real services: the paper's law in Python
gives the Rust controller's run (``skidsim diff``), a run repeats its digest, a SIGKILL of the
component's process is recovered from the last checkpoint to the unkilled digest, and a broken
component ends the run with exit 1 naming the step, keeping what was recorded."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Dict, List

import pytest

from skidsim.launch import scenario_with

from conftest import REPO, SCENARIOS

PAPER_CONTROLLER = REPO / "clients/python/examples/paper_controller.py:PaperController"
#: 3000 steps with a checkpoint every second: the kill at 1.5 s goes back to step 1000.
DURATION = 3.0
EVERY = 1.0
#: Long enough for a loaded machine; a run of 3000 steps takes a few seconds.
TIMEOUT = 300


class Ran:
    def __init__(self, proc: subprocess.CompletedProcess, out: Path) -> None:
        self.code, self.stdout, self.stderr, self.out = (proc.returncode, proc.stdout,
                                                         proc.stderr, out)

    def summary(self) -> Dict:
        return json.loads((self.out / "summary.json").read_text())

    def rows(self) -> int:
        return len((self.out / "samples.csv").read_text().splitlines()) - 1


@pytest.fixture
def skidsim_run(tmp_path: Path, bin_dir: Path):
    """``skidsim run`` in a process group of its own, killed whole if a test gives up."""
    groups: List[subprocess.Popen] = []

    def run(scenario: Path, *args: str, name: str = "run") -> Ran:
        out = tmp_path / name
        cmd = [str(bin_dir / "skidsim"), "run", str(scenario), "--out", str(out), "--quiet",
               "--python", sys.executable, *args]
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
        groups.append(p)
        stdout, stderr = p.communicate(timeout=TIMEOUT)
        return Ran(subprocess.CompletedProcess(cmd, p.returncode, stdout, stderr), out)

    try:
        yield run
    finally:
        for p in groups:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("components")
    return scenario_with(SCENARIOS / "paper.toml", d / "paper.toml", duration=DURATION,
                         checkpoint_every=EVERY)


def _diff(bin_dir: Path, a: Path, b: Path) -> Dict:
    p = subprocess.run([str(bin_dir / "skidsim"), "diff", str(a), str(b), "--json", "-"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode in (0, 1), p.stderr
    return json.loads(p.stdout)


def test_the_paper_law_in_python_gives_the_rust_controllers_run(skidsim_run, paper, bin_dir):
    rust = skidsim_run(paper, name="rust")
    python = skidsim_run(paper, "--controller", str(PAPER_CONTROLLER), name="python")
    assert rust.code == 0, rust.stderr
    assert python.code == 0, python.stderr
    report = _diff(bin_dir, rust.out, python.out)
    assert report["rows"] == int(DURATION * 1000)
    worst = {c["column"]: c["max_abs"] for c in report["columns"]}
    assert max(worst.get("x", 0.0), worst.get("y", 0.0)) <= 1e-9, report
    # The model's own trigonometry and the Rust order of operations: the same bits.
    assert report["identical"], report
    assert python.summary()["digest"] == rust.summary()["digest"]


def test_a_python_controller_repeats_its_digest_and_survives_a_sigkill(skidsim_run, paper):
    args = ("--controller", str(PAPER_CONTROLLER))
    first = skidsim_run(paper, *args, name="first")
    again = skidsim_run(paper, *args, name="again")
    killed = skidsim_run(paper, *args, "--kill", "controller-service@1.5", name="killed")
    for r in (first, again, killed):
        assert r.code == 0, r.stderr
    assert again.summary()["digest"] == first.summary()["digest"]
    assert killed.summary()["network"]["restarts"] == 1
    assert killed.summary()["digest"] == first.summary()["digest"]


BROKEN = '''
import math
import skidsim

class Raises(skidsim.Controller):
    def step(self, k, measured, reference):
        if k == 1200:
            raise RuntimeError("broken on purpose")
        return (0.0, 0.0, 0.0, 0.0)

class Nan(skidsim.Controller):
    def step(self, k, measured, reference):
        return (0.0, math.nan if k == 700 else 0.0, 0.0, 0.0)

class Shape(skidsim.Controller):
    def step(self, k, measured, reference):
        return (0.0, 0.0, 0.0)

class Big(skidsim.Controller):
    def step(self, k, measured, reference):
        return (0.0, 0.0, 2e5 if k == 10 else 0.0, 0.0)

class Unpicklable(skidsim.Controller):
    def __init__(self, scenario):
        super().__init__(scenario)
        self.law = lambda k: 0.0
    def step(self, k, measured, reference):
        return (0.0, 0.0, 0.0, 0.0)

class NotAController:
    pass
'''


@pytest.fixture(scope="module")
def broken(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("broken") / "broken.py"
    path.write_text(BROKEN)
    return path


@pytest.mark.parametrize("cls, step, says", [
    ("Raises", 1200, "step() raised RuntimeError: broken on purpose"),
    ("Nan", 700, "u2 is nan"),
    ("Shape", 0, "has 3 values, not 4"),
    ("Big", 10, "tau1 = 200000.0 N m is out of range"),
])
def test_a_broken_controller_ends_the_run_naming_the_step(skidsim_run, paper, broken, cls,
                                                          step: int, says: str):
    r = skidsim_run(paper, "--controller", f"{broken}:{cls}", name=cls)
    assert r.code == 1, r.stderr
    assert f"controller component `{broken}:{cls}` at step {step}" in r.stderr, r.stderr
    assert says in r.stderr, r.stderr
    # What was recorded is kept: every step before the failing one at most.
    assert r.rows() <= step
    assert not r.summary()["completed"]


@pytest.mark.parametrize("spec, says", [
    ("{dir}/missing.py:Pd", "no such file"),
    ("{broken}:Absent", "has no `Absent`"),
    ("{broken}:NotAController", "is not a subclass of skidsim.Controller"),
    ("{broken}:Unpicklable", "must snapshot its state for recovery"),
])
def test_a_component_that_cannot_run_is_refused_before_the_run(skidsim_run, paper, broken,
                                                               spec: str, says: str):
    r = skidsim_run(paper, "--controller", spec.format(dir=broken.parent, broken=broken),
                    name="refused")
    assert r.code == 2, r.stderr
    assert says in r.stderr, r.stderr


def test_the_scenario_can_name_the_controller(skidsim_run, paper, bin_dir, tmp_path):
    named = tmp_path / "named.toml"
    named.write_text(paper.read_text() + f'\n[components]\ncontroller = "{PAPER_CONTROLLER}"\n')
    rust = skidsim_run(paper, name="rust")
    python = skidsim_run(named, name="named")
    assert python.code == 0, python.stderr
    assert (python.out / "controller.component").exists()
    assert python.summary()["digest"] == rust.summary()["digest"]


def test_a_python_controller_takes_the_controllers_place_in_a_secured_run(skidsim_run, paper):
    rust = skidsim_run(paper, name="rust")
    secured = skidsim_run(paper, "--secure", "--controller", str(PAPER_CONTROLLER), name="secure")
    assert secured.code == 0, secured.stderr
    assert secured.summary()["network"]["secured"]
    assert secured.summary()["digest"] == rust.summary()["digest"]


def test_a_campaign_varies_the_controller_through_its_scenarios(tmp_path, paper, bin_dir):
    laws = tmp_path / "laws"
    laws.mkdir()
    pd = REPO / "clients/python/examples/pd_controller.py"
    (laws / pd.name).write_text(pd.read_text())
    (tmp_path / "paper.toml").write_text(paper.read_text())
    (tmp_path / "pd.toml").write_text(
        paper.read_text() + '\n[components]\ncontroller = "laws/pd_controller.py:PlatformPd"\n')
    (tmp_path / "campaign.toml").write_text(
        'name = "laws"\nmode = "distributed"\ntimeout = 300.0\nduration = 1.0\n'
        '[[scenarios]]\nname = "paper"\npath = "paper.toml"\n'
        '[[scenarios]]\nname = "pd"\npath = "pd.toml"\n'
        '[[faults]]\nname = "none"\n')
    env = dict(os.environ, SKIDSIM_BIN_DIR=str(bin_dir), SKIDSIM_PYTHON=sys.executable)
    done = subprocess.run([sys.executable, "-m", "skidsim.campaign", str(tmp_path / "campaign.toml"),
                           "--out", str(tmp_path / "out")], capture_output=True, text=True,
                          env=env, timeout=TIMEOUT)
    assert done.returncode == 0, done.stderr + done.stdout
    runs = {c: tmp_path / "out/cases" / c / "run" for c in ("paper_none", "pd_none")}
    assert (runs["pd_none"] / "controller.component").read_text().strip() == \
        f"{(laws / pd.name).resolve()}:PlatformPd"
    assert not (runs["paper_none"] / "controller.component").exists()
    digests = {c: json.loads((r / "summary.json").read_text())["digest"] for c, r in runs.items()}
    assert digests["paper_none"] != digests["pd_none"]
