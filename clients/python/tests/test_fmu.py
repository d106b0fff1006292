"""FMI 2.0 and 3.0 co-simulation units in the controller's and the plant's place
(docs/components.md, "FMUs"), run by ``skidsim run SCENARIO --controller unit.fmu``
(``--plant``) with the real services: the PD unit built here from C (fmu/pd_unit.c,
fmu/build_units.py) runs the paper's run under either version with one digest, repeats it,
gives the outputs of the same law as a Python component, survives a SIGKILL and a crash of its
own native code through its serialized state; the unit without state support is refused where
the run takes checkpoints; a plant unit closes the loop; a unit or a mapping that cannot run is
refused before the run (exit 2); a doStep error, or a doStep that never returns, ends the run
naming the step (exit 1)."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path
from typing import Any, Iterator, List

import pytest

from skidsim.launch import scenario_with

from conftest import HERE, REPO, SCENARIOS, TIMEOUT, Ran, diff_runs

try:
    import fmpy
except ImportError:
    if os.environ.get("CI"):
        raise
    pytest.skip("FMPy hosts the units: pip install 'skidsim[fmu]'", allow_module_level=True)

sys.path.insert(0, str(HERE / "fmu"))
from build_units import PLANT, build_unit  # noqa: E402

PAPER = SCENARIOS / "paper.toml"
#: The paper's full run, 100 000 steps: a minute or two on a loaded machine.
FULL = 1200
PLATFORM_PD = REPO / "clients/python/examples/pd_controller.py:PlatformPd"


@pytest.fixture(scope="module")
def units(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if shutil.which("gcc") is None:
        (pytest.fail if os.environ.get("CI") else pytest.skip)("gcc builds the test units")
    d = tmp_path_factory.mktemp("units")
    build_unit(d / "pd.fmu")
    build_unit(d / "pd3.fmu", fmi_version="3.0")
    build_unit(d / "pd-stateless.fmu", state=False)
    build_unit(d / "pd3-stateless.fmu", state=False, fmi_version="3.0")
    build_unit(d / "plant.fmu", PLANT)
    return d


@pytest.fixture(scope="module")
def short(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The paper's run, 3 s, a checkpoint every second."""
    d = tmp_path_factory.mktemp("fmu-scenarios")
    return scenario_with(PAPER, d / "short.toml", duration=3.0, checkpoint_every=1.0)


def _with_mapping(scenario: Path, dest: Path, mapping: str) -> Path:
    dest.write_text(scenario.read_text() + "\n" + mapping)
    return dest


def _paper_killed_or_not(skidsim_run, unit: str, name: str):
    """The paper's run with ``unit`` as the controller, and again with its process SIGKILLed
    at 40 s: both complete with one digest; the first is returned. The killed unit comes back in a
    new process through its serialized state: a restore that lost its time would fail doStep
    (unit.h checks it), one that lost its state would compute other outputs again (the recorder
    fails the run)."""
    plain = skidsim_run(PAPER, "--controller", unit, name=name, timeout=FULL)
    killed = skidsim_run(PAPER, "--controller", unit, "--kill", "controller-service@40",
                         name=f"{name}-killed", timeout=FULL)
    for r in (plain, killed):
        assert r.code == 0, r.stderr
        assert r.summary()["completed"]
    assert plain.rows() == 100_000
    assert killed.summary()["network"]["restarts"] == 1
    assert killed.summary()["digest"] == plain.summary()["digest"]
    return plain


def test_the_pd_unit_runs_the_paper_as_the_pd_law_in_python_does(skidsim_run, units, bin_dir):
    unit = str(units / "pd.fmu")
    first = _paper_killed_or_not(skidsim_run, unit, "first")
    again = skidsim_run(PAPER, "--controller", unit, name="again", timeout=FULL)
    python = skidsim_run(PAPER, "--controller", str(PLATFORM_PD), name="python", timeout=FULL)
    for r in (again, python):
        assert r.code == 0, r.stderr
        assert r.summary()["completed"]
    assert again.summary()["digest"] == first.summary()["digest"]
    # The same law in C, evaluated in the same order, its cos glibc's as Python's math.cos
    # is, no FMA contraction (build_units.py): the same bits.
    report = diff_runs(bin_dir, python.out, first.out)
    assert report["rows"] == 100_000
    assert report["identical"], report
    assert first.summary()["digest"] == python.summary()["digest"]
    assert (first.out / "controller.component").read_text().strip() == unit


def test_the_fmi3_pd_unit_gives_the_fmi2_units_run(skidsim_run, units):
    # The same law (pd_unit.c) behind the FMI 3.0 functions: the same bits, its state
    # serialized through fmi3SerializeFMUState across the SIGKILL.
    fmi3 = _paper_killed_or_not(skidsim_run, str(units / "pd3.fmu"), "fmi3")
    fmi2 = skidsim_run(PAPER, "--controller", str(units / "pd.fmu"), name="fmi2", timeout=FULL)
    assert fmi2.code == 0, fmi2.stderr
    assert fmi3.summary()["digest"] == fmi2.summary()["digest"]


def test_a_crash_in_the_units_native_code_kills_only_its_process(skidsim_run, units, short,
                                                                 tmp_path):
    # With an integral term the unit's state changes its outputs: the restored process must
    # get it back to compute the steps after the checkpoint again as they were.
    integral = "[components.fmu.controller.parameters]\nki_x = 50.0\n"
    marker = tmp_path / "crash-marker"
    clean = _with_mapping(short, tmp_path / "clean.toml", integral)
    crash = _with_mapping(short, tmp_path / "crash.toml",
                          f'{integral}crash_at_step = 1500\ncrash_marker = "{marker}"\n')
    unit = str(units / "pd.fmu")
    plain = skidsim_run(short, "--controller", unit, name="plain")
    clean_run = skidsim_run(clean, "--controller", unit, name="clean")
    crashed = skidsim_run(crash, "--controller", unit, name="crashed")
    for r in (plain, clean_run, crashed):
        assert r.code == 0, r.stderr
    assert marker.exists()
    assert crashed.summary()["network"]["restarts"] == 1
    assert crashed.summary()["digest"] == clean_run.summary()["digest"]
    assert clean_run.summary()["digest"] != plain.summary()["digest"]


def test_a_unit_without_state_support_runs_only_without_checkpoints(skidsim_run, units, short,
                                                                    tmp_path):
    stateless = str(units / "pd-stateless.fmu")
    refused = skidsim_run(short, "--controller", stateless, name="refused")
    assert refused.code == 2, refused.stderr
    assert f"{stateless} cannot give its state for the run's checkpoints: " \
           "canGetAndSetFMUstate and canSerializeFMUstate false" in refused.stderr, refused.stderr
    assert "checkpoint_every = 0" in refused.stderr
    plain = scenario_with(short, tmp_path / "no-checkpoints.toml", checkpoint_every=0.0)
    ran = skidsim_run(plain, "--controller", stateless, name="stateless")
    stateful = skidsim_run(plain, "--controller", str(units / "pd.fmu"), name="stateful")
    assert ran.code == 0, ran.stderr
    assert stateful.code == 0, stateful.stderr
    assert ran.summary()["digest"] == stateful.summary()["digest"]
    # FMI 3.0 spells the flags with a capital S.
    stateless3 = str(units / "pd3-stateless.fmu")
    refused = skidsim_run(short, "--controller", stateless3, name="refused3")
    assert refused.code == 2, refused.stderr
    assert "canGetAndSetFMUState and canSerializeFMUState false" in refused.stderr, \
        refused.stderr


def _not_a_zip(d: Path) -> Path:
    (d / "text.fmu").write_text("not a zip\n")
    return d / "text.fmu"


def _no_description(d: Path) -> Path:
    with zipfile.ZipFile(d / "empty.fmu", "w") as z:
        z.writestr("readme.txt", "no model description\n")
    return d / "empty.fmu"


@pytest.mark.parametrize("make, says", [
    (lambda d: d / "missing.fmu", "missing.fmu: no such file"),
    (_not_a_zip, "is not an FMU: not a zip archive"),
    (_no_description, "is not an FMU: no modelDescription.xml in it"),
    (lambda d: build_unit(d / "nobin.fmu", binary=False),
     f"has no binary for this platform: binaries/{fmpy.platform}/skidsim_pd"),
    (lambda d: build_unit(d / "nobin3.fmu", fmi_version="3.0", binary=False),
     f"has no binary for this platform: binaries/{fmpy.platform_tuple}/skidsim_pd"),
    (lambda d: build_unit(d / "fmi1.fmu", fmi_version="1.0"),
     "is an FMI 1.0 unit: skidsim hosts FMI 2.0 and 3.0 co-simulation units"),
    (lambda d: build_unit(d / "me.fmu", cosimulation=False),
     "has no co-simulation interface (model exchange only)"),
    (lambda d: build_unit(d / "me3.fmu", fmi_version="3.0", cosimulation=False),
     "has no co-simulation interface (model exchange only)"),
])
def test_a_unit_that_cannot_be_hosted_is_refused_before_the_run(skidsim_run, units, short,
                                                                tmp_path, make, says: str):
    unit = make(tmp_path)
    r = skidsim_run(short, "--controller", str(unit), name="refused")
    assert r.code == 2, r.stderr
    assert f"the controller component {unit} does not load" in r.stderr, r.stderr
    assert f"{unit}" in r.stderr and says in r.stderr, r.stderr
    assert not (tmp_path / "refused" / "samples.csv").exists()


@pytest.mark.parametrize("mapping, says", [
    ('inputs = { e_x = "nope" }', "has no variable `nope` (the controller's input `e_x`)"),
    ('outputs = { u1 = "e_x" }',
     "the controller's output `u1` is the unit's `e_x`, whose causality is input, not output"),
    ('inputs = { segment = "e_x" }',
     "the controller's input `segment` is the unit's `e_x`, of type Real, not Integer"),
    ('inputs = { eta1 = "e_x" }',
     "the controller's input `eta1` is in m/s, the unit's `e_x` in m"),
    ('inputs = { e_x = "e_y" }', "its input `e_x` is fed by nothing"),
    ('inputs = { e_x = "e_y", e_y = "e_y" }',
     "its input `e_y` is fed twice, by the controller's `e_x` and `e_y`"),
    ('inputs = { speed = "e_x" }', "the controller has no input `speed`"),
    ("parameters = { fail_at_step = 1.5 }",
     "parameter `fail_at_step` is Integer, and is given 1.5"),
    ("parameters = { u1 = 1.0 }", "sets `u1`, a variable of causality output of the unit"),
])
def test_a_mapping_that_does_not_fit_the_unit_is_refused_before_the_run(skidsim_run, units,
                                                                        short, tmp_path,
                                                                        mapping: str,
                                                                        says: str):
    scenario = _with_mapping(short, tmp_path / "mapped.toml",
                             f"[components.fmu.controller]\n{mapping}\n")
    r = skidsim_run(scenario, "--controller", str(units / "pd.fmu"), name="refused")
    assert r.code == 2, r.stderr
    assert says in r.stderr, r.stderr


def test_a_mapping_names_the_fmi3_units_types(skidsim_run, units, short, tmp_path):
    scenario = _with_mapping(short, tmp_path / "mapped.toml",
                             '[components.fmu.controller]\ninputs = { segment = "e_x" }\n')
    r = skidsim_run(scenario, "--controller", str(units / "pd3.fmu"), name="refused")
    assert r.code == 2, r.stderr
    assert "the controller's input `segment` is the unit's `e_x`, of type Float64, not Int32" \
        in r.stderr, r.stderr


def test_a_unit_takes_no_role_but_the_controllers_or_the_plants(skidsim_run, units, short):
    r = skidsim_run(short, "--trajectory", str(units / "pd.fmu"), name="trajectory")
    assert r.code == 2, r.stderr
    assert "an FMU takes the controller's or the plant's place, not the trajectory's" in r.stderr
    # The PD unit as a plant: it has none of the plant's inputs and outputs.
    r = skidsim_run(short, "--plant", str(units / "pd.fmu"), name="plant")
    assert r.code == 2, r.stderr
    assert "its input `e_x` is fed by nothing" in r.stderr, r.stderr


@pytest.mark.parametrize("unit, prefix", [("pd.fmu", "fmi2"), ("pd3.fmu", "fmi3")])
def test_a_dostep_error_ends_the_run_naming_the_step(skidsim_run, units, short, tmp_path,
                                                     unit: str, prefix: str):
    scenario = _with_mapping(short, tmp_path / "fails.toml",
                             "[components.fmu.controller.parameters]\nfail_at_step = 1200\n")
    r = skidsim_run(scenario, "--controller", str(units / unit), name="fails")
    assert r.code == 1, r.stderr
    assert f"controller component `{units / unit}` at step 1200: the unit's {prefix}DoStep " \
           "from t = 1.2 s failed" in r.stderr, r.stderr
    assert "fail_at_step reached" in r.stderr, r.stderr
    assert r.rows() <= 1200
    assert not r.summary()["completed"]


#: Far more than a run that fails within the watchdog's 2 s takes; a run that hung would go
#: on past it (the time-master's recovery timeout alone is 30 s).
HANG_TIMEOUT = 120


@pytest.mark.parametrize("unit, prefix", [("pd.fmu", "fmi2"), ("pd3.fmu", "fmi3")])
@pytest.mark.parametrize("checkpoint_every", [1.0, 0.0])
def test_a_dostep_that_never_returns_ends_the_run_naming_the_step(
        skidsim_run, units, short, tmp_path, unit: str, prefix: str, checkpoint_every: float):
    # The unit blocks in doStep at step 1200 while its process's heartbeats go on: the runner's
    # watchdog ends it, with or without a checkpoint to go back to.
    base = scenario_with(short, tmp_path / "base.toml", checkpoint_every=checkpoint_every)
    scenario = _with_mapping(base, tmp_path / "hangs.toml",
                             "[components.fmu.controller.parameters]\nhang_at_step = 1200\n")
    r = skidsim_run(scenario, "--controller", str(units / unit), name="hangs",
                    timeout=HANG_TIMEOUT)
    assert r.code == 1, r.stderr
    assert f"controller component `{units / unit}` at step 1200: step() did not return within " \
           f"2 s (in the unit's {prefix}DoStep from t = 1.2 s)" in r.stderr, r.stderr
    assert r.rows() <= 1200
    assert not r.summary()["completed"]


def test_a_plant_unit_takes_the_plants_place(skidsim_run, units, short, tmp_path):
    # The PD law closes the loop around the plain plant unit (the paper's law, tuned for the
    # paper's model, drives it out of range).
    plant = ("--plant", str(units / "plant.fmu"))
    pd = ("--controller", str(PLATFORM_PD))
    first = skidsim_run(short, *plant, *pd, name="first")
    again = skidsim_run(short, *plant, *pd, name="again")
    killed = skidsim_run(short, *plant, *pd, "--kill", "plant-service@1.5", name="killed")
    both = skidsim_run(short, *plant, "--controller", str(units / "pd.fmu"), name="both")
    for r in (first, again, killed, both):
        assert r.code == 0, r.stderr
    assert first.rows() == 3000
    assert again.summary()["digest"] == first.summary()["digest"]
    assert killed.summary()["network"]["restarts"] == 1
    assert killed.summary()["digest"] == first.summary()["digest"]
    # Two units in the loop: the PD unit gives the Python law's bits here too.
    assert both.summary()["digest"] == first.summary()["digest"]
    # The unit starts where the scenario says, or is refused.
    moved = _with_mapping(short, tmp_path / "moved.toml",
                          "[components.fmu.plant.parameters]\ninitial_x = 5.0\n")
    r = skidsim_run(moved, *plant, *pd, name="moved")
    assert r.code == 2, r.stderr
    assert "its `x` starts at 5.0, the scenario's initial x is -10.0" in r.stderr, r.stderr


@contextlib.contextmanager
def _group(cmd: List[str], **kwargs: Any) -> Iterator[subprocess.Popen]:
    """``cmd`` in a process group of its own, the whole group killed on the way out."""
    p = subprocess.Popen(cmd, start_new_session=True, **kwargs)
    try:
        yield p
    finally:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait()


def _group_gone(pgid: int, within: float) -> bool:
    """Whether every process of group ``pgid`` is gone within ``within`` seconds."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)  # polling the process group
    return False


def test_a_run_with_a_unit_resumes_after_its_supervisor_is_killed(skidsim_run, units, bin_dir,
                                                                   tmp_path):
    # SIGKILL of `skidsim run` (no handler runs) past its checkpoint of step 4000: the unit's
    # process stops by itself with the services, and `skidsim resume` (which runs the unit
    # named in controller.component) completes the run from the checkpoint, the unit's state
    # deserialized in a new process, to the digest of the run that was not killed.
    scenario = scenario_with(PAPER, tmp_path / "ten.toml", duration=10.0, checkpoint_every=2.0)
    unit = str(units / "pd3.fmu")
    reference = skidsim_run(scenario, "--controller", unit, name="reference")
    assert reference.code == 0, reference.stderr
    out = tmp_path / "killed"
    skidsim = str(bin_dir / "skidsim")
    # Paced at twice real time, so that it is still running when it is killed.
    with _group([skidsim, "run", str(scenario), "--out", str(out), "--quiet", "--python",
                 sys.executable, "--controller", unit, "--real-time", "2"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) as run:
        deadline = time.monotonic() + TIMEOUT
        samples = out / "samples.csv"
        while not ((out / "checkpoint.bin").exists() and samples.exists()
                   and len(samples.read_bytes().splitlines()) > 4500):
            assert time.monotonic() < deadline, "no checkpoint of step 4000 in time"
            assert run.poll() is None, "the run ended before it was killed"
            time.sleep(0.05)  # polling the output folder
        run.kill()
        run.wait(timeout=30)
        assert _group_gone(run.pid, 30), "the run's processes did not stop by themselves"
    with _group([skidsim, "resume", str(out), "--quiet"], stdout=subprocess.PIPE,
                stderr=subprocess.PIPE, text=True,
                env={**os.environ, "SKIDSIM_PYTHON": sys.executable}) as resume:
        stdout, stderr = resume.communicate(timeout=TIMEOUT)
    assert resume.returncode == 0, stderr
    assert "from its checkpoint of step" in stdout, stdout
    done = Ran(subprocess.CompletedProcess(resume.args, resume.returncode, stdout, stderr), out)
    assert done.summary()["completed"]
    assert done.rows() == 10_000
    assert done.summary()["digest"] == reference.summary()["digest"]


def test_a_fork_of_a_run_with_a_unit_gives_the_case_run_from_step_0(skidsim_run, units,
                                                                    bin_dir, tmp_path):
    # The fork starts from the base's kept checkpoint of 2 s, the unit's state deserialized in
    # its new process, and runs the case (a disturbance from 2.5 s on) to the digest of the
    # case run from step 0 with the unit.
    base = scenario_with(PAPER, tmp_path / "base.toml", duration=4.0, checkpoint_every=1.0)
    case = tmp_path / "case.toml"
    case.write_text(base.read_text()
                    + "\n[[disturbance]]\nfrom = 2.5\nforce = [20.0, -10.0, 50.0]\n")
    unit = ("--controller", str(units / "pd3.fmu"))
    based = skidsim_run(base, *unit, "--keep-checkpoints", name="base")
    from_zero = skidsim_run(case, *unit, name="case")
    for r in (based, from_zero):
        assert r.code == 0, r.stderr
    assert from_zero.summary()["digest"] != based.summary()["digest"]
    out = tmp_path / "fork"
    with _group([str(bin_dir / "skidsim"), "resume", str(based.out), "--at", "2", "--scenario",
                 str(case), "--out", str(out), "--quiet"], stdout=subprocess.PIPE,
                stderr=subprocess.PIPE, text=True,
                env={**os.environ, "SKIDSIM_PYTHON": sys.executable}) as fork:
        stdout, stderr = fork.communicate(timeout=TIMEOUT)
    assert fork.returncode == 0, stderr
    forked = Ran(subprocess.CompletedProcess(fork.args, fork.returncode, stdout, stderr), out)
    assert forked.summary()["completed"]
    assert forked.summary()["digest"] == from_zero.summary()["digest"]
    assert (out / "controller.component").read_text().strip() == unit[1]
