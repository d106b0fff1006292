"""Python components in the place of the controller, the plant and the trajectory services
(docs/components.md), run by ``skidsim run --controller/--plant/--trajectory FILE.py:CLASS``
with the real services: the paper's law, plant and trajectory in Python give the Rust services'
run (``skidsim diff``, the digest), a run repeats its digest, a SIGKILL of the component's
process is recovered from the last checkpoint to the unkilled digest, and a broken component
ends the run with exit 1 naming the step, keeping what was recorded."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import List

import pytest

from skidsim.launch import scenario_with

from conftest import REPO, SCENARIOS, TIMEOUT, Ran, diff_runs

PAPER_CONTROLLER = REPO / "clients/python/examples/paper_controller.py:PaperController"
PAPER_PLANT = REPO / "clients/python/examples/paper_plant.py:PaperPlant"
PAPER_TRAJECTORY = REPO / "clients/python/examples/paper_trajectory.py:PaperTrajectory"
#: 3000 steps with a checkpoint every second: the kill at 1.5 s goes back to step 1000.
DURATION = 3.0
EVERY = 1.0

@pytest.fixture(scope="module")
def paper(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("components")
    return scenario_with(SCENARIOS / "paper.toml", d / "paper.toml", duration=DURATION,
                         checkpoint_every=EVERY)


def test_the_paper_law_in_python_gives_the_rust_controllers_run(skidsim_run, paper, bin_dir):
    rust = skidsim_run(paper, name="rust")
    python = skidsim_run(paper, "--controller", str(PAPER_CONTROLLER), name="python")
    assert rust.code == 0, rust.stderr
    assert python.code == 0, python.stderr
    report = diff_runs(bin_dir, rust.out, python.out)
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

class Loops(skidsim.Controller):
    # A step that never returns ends the run once it has taken a second.
    call_timeout = 1.0

    def step(self, k, measured, reference):
        while k == 1200:
            pass
        return (0.0, 0.0, 0.0, 0.0)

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
    ("Loops", 1200, "step() did not return within 1 s"),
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


@pytest.fixture(scope="module")
def turns(paper: Path) -> Path:
    """The short paper run on a path with all three segments: the arc from 1 s (tangent to the
    first line, 10 m in radius), the second line from 2 s."""
    path = paper.parent / "turns.toml"
    text = paper.read_text()
    edits = {"from = 30.0": "from = 1.0", "from = 61.5": "from = 2.0",
             "center = [20.0, -20.0]": "center = [-9.0, -20.0]"}
    for old, new in edits.items():
        assert old in text
        text = text.replace(old, new)
    path.write_text(text)
    return path


def _column(run: Ran, name: str) -> List[float]:
    lines = (run.out / "samples.csv").read_text().splitlines()
    column = lines[0].split(",").index(name)
    return [float(line.split(",")[column]) for line in lines[1:]]


def test_the_paper_plant_and_trajectory_in_python_give_the_services_run(skidsim_run, turns,
                                                                        bin_dir, tmp_path):
    rust = skidsim_run(turns, name="rust")
    plant = skidsim_run(turns, "--plant", str(PAPER_PLANT), name="plant")
    trajectory = skidsim_run(turns, "--trajectory", str(PAPER_TRAJECTORY), name="trajectory")
    # Every role a component at once, named by the scenario file.
    named = tmp_path / "named.toml"
    named.write_text(turns.read_text() + f'\n[components]\ncontroller = "{PAPER_CONTROLLER}"\n'
                     f'plant = "{PAPER_PLANT}"\ntrajectory = "{PAPER_TRAJECTORY}"\n')
    python = skidsim_run(named, name="python")
    for r in (rust, plant, trajectory, python):
        assert r.code == 0, r.stderr
    # The path's three pieces: a line along x, the arc (turning at ω_d = −0.1 rad/s), a line
    # along −y.
    omega_d, theta_d = _column(rust, "omega_d"), _column(rust, "theta_d")
    assert omega_d[0] == 0.0 and min(omega_d) == pytest.approx(-0.1)
    assert theta_d[0] == 0.0 and theta_d[-1] == pytest.approx(-math.pi / 2)
    for r in (plant, trajectory, python):
        report = diff_runs(bin_dir, rust.out, r.out)
        assert report["identical"], report
        assert r.summary()["digest"] == rust.summary()["digest"]
    for role in ("controller", "plant", "trajectory"):
        assert (python.out / f"{role}.component").exists()
    assert (plant.out / "plant.component").exists()
    assert not (plant.out / "trajectory.component").exists()


@pytest.mark.parametrize("role, component", [("plant", PAPER_PLANT),
                                             ("trajectory", PAPER_TRAJECTORY)])
def test_a_python_plant_or_trajectory_repeats_its_digest_and_survives_a_sigkill(
        skidsim_run, turns, role: str, component: Path):
    args = (f"--{role}", str(component))
    first = skidsim_run(turns, *args, name="first")
    again = skidsim_run(turns, *args, name="again")
    killed = skidsim_run(turns, *args, "--kill", f"{role}-service@1.5", name="killed")
    for r in (first, again, killed):
        assert r.code == 0, r.stderr
    assert again.summary()["digest"] == first.summary()["digest"]
    assert killed.summary()["network"]["restarts"] == 1
    assert killed.summary()["digest"] == first.summary()["digest"]


BROKEN_ROLES = '''
import math
import skidsim


class Still(skidsim.Plant):
    """A plant that does not move."""
    def step(self, k, u, state, env):
        return state


class PlantRaises(Still):
    def step(self, k, u, state, env):
        if k == 1200:
            raise RuntimeError("broken on purpose")
        return state


class PlantNan(Still):
    def step(self, k, u, state, env):
        return (state.q, state.zeta[:1] + (math.nan if k == 700 else 0.0,) + state.zeta[2:])


class PlantShape(Still):
    def step(self, k, u, state, env):
        return (state.q[:6], state.zeta)


def reference(k, **changed):
    r = dict(segment=1, x_d=-10.0 + 0.001 * k, y_d=-10.0, xdot_d=1.0, ydot_d=0.0, xddot_d=0.0,
             yddot_d=0.0, xdddot_d=0.0, ydddot_d=0.0, theta_d=0.0, v_d=1.0, omega_d=0.0,
             vdot_d=0.0, omegadot_d=0.0, q_rd=(2.0, 1.0), qdot_rd=(0.0, 0.0),
             qddot_rd=(0.0, 0.0))
    r.update(changed)
    return r


class TrajectoryRaises(skidsim.Trajectory):
    def step(self, k):
        if k == 1200:
            raise RuntimeError("broken on purpose")
        return reference(k)


class TrajectoryNan(skidsim.Trajectory):
    def step(self, k):
        return reference(k, theta_d=math.nan) if k == 700 else reference(k)


class TrajectorySegment(skidsim.Trajectory):
    def step(self, k):
        # paper.toml has three segments.
        return reference(k, segment=4 if k == 10 else 1)


class TrajectoryMissing(skidsim.Trajectory):
    def step(self, k):
        r = reference(k)
        del r["v_d"]
        return r


class NotAPlant(skidsim.Controller):
    pass
'''


@pytest.fixture(scope="module")
def broken_roles(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("broken") / "broken_roles.py"
    path.write_text(BROKEN_ROLES)
    return path


@pytest.mark.parametrize("role, cls, step, says", [
    ("plant", "PlantRaises", 1200, "step() raised RuntimeError: broken on purpose"),
    ("plant", "PlantNan", 700, "step() returned a wrong value: eta2 is nan"),
    ("plant", "PlantShape", 0, "q has 6 values, not 7"),
    ("trajectory", "TrajectoryRaises", 1200, "step() raised RuntimeError: broken on purpose"),
    ("trajectory", "TrajectoryNan", 700, "step() returned a wrong value: theta_d is nan"),
    ("trajectory", "TrajectorySegment", 10,
     "segment = 4 is out of range: the scenario's segments are 1 to 3"),
    ("trajectory", "TrajectoryMissing", 0, "v_d is missing"),
])
def test_a_broken_plant_or_trajectory_ends_the_run_naming_the_step(
        skidsim_run, paper, broken_roles, role: str, cls: str, step: int, says: str):
    r = skidsim_run(paper, f"--{role}", f"{broken_roles}:{cls}", name=cls)
    assert r.code == 1, r.stderr
    assert f"{role} component `{broken_roles}:{cls}` at step {step}" in r.stderr, r.stderr
    assert says in r.stderr, r.stderr
    assert r.rows() <= step
    assert not r.summary()["completed"]


def test_a_plant_or_trajectory_that_cannot_run_is_refused_before_the_run(skidsim_run, paper,
                                                                         broken_roles):
    r = skidsim_run(paper, "--plant", f"{broken_roles}:NotAPlant", name="refused")
    assert r.code == 2, r.stderr
    assert "is not a subclass of skidsim.Plant" in r.stderr, r.stderr
    r = skidsim_run(paper, "--trajectory", f"{broken_roles}:Still", name="refused2")
    assert r.code == 2, r.stderr
    assert "is not a subclass of skidsim.Trajectory" in r.stderr, r.stderr


def test_a_python_plant_refuses_what_only_the_plant_service_simulates(skidsim_run, tmp_path):
    # paper-disturbed has noise on the measured eta1 and eta2 from the start.
    noisy = scenario_with(SCENARIOS / "paper-disturbed.toml", tmp_path / "noisy.toml",
                          duration=DURATION, checkpoint_every=EVERY)
    r = skidsim_run(noisy, "--plant", str(PAPER_PLANT), name="noisy")
    assert r.code == 1, r.stderr
    assert f"plant component `{PAPER_PLANT}` at step 0: noise on eta1 applies from step 0" \
        in r.stderr, r.stderr
