"""Fixtures: the service binaries, short scenarios, and runs of the real services on loopback
(free ports chosen at run time; every child killed at teardown, whatever the test did)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Callable, Dict, Iterator, List

import pytest

from skidsim.launch import LocalRun, find_binary, scenario_with

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
SCENARIOS = REPO / "scenarios"
GOLDEN = REPO / "protocol" / "tests" / "golden" / "messages.json"
GOLDEN_CONSTANTS = REPO / "protocol" / "tests" / "golden" / "constants.json"

#: Seconds of simulated time of the tests' runs (5000 steps at dt = 1 ms).
DURATION = 5.0


@pytest.fixture(scope="session")
def bin_dir() -> Path:
    """$SKIDSIM_BIN_DIR, else cargo's release folder ($CARGO_TARGET_DIR or the checkout's
    target/), else PATH."""
    env = os.environ.get("SKIDSIM_BIN_DIR")
    target = Path(os.environ.get("CARGO_TARGET_DIR") or REPO / "target")
    candidates = [Path(env)] if env else [target / "release"]
    for d in candidates:
        if (d / "time-master").exists():
            return d
    try:
        return find_binary("time-master").parent
    except FileNotFoundError as e:
        if os.environ.get("CI"):
            pytest.fail(str(e))
        pytest.skip(f"service binaries not built: {e}")


#: Faults of the ``faults`` scenario: a state link loss over [1, 2) s and a left drive loss from
#: 3 s on.
FAULT_TABLES = """
[[faults]]
kind = "link-loss"
link = "state"
probability = 0.3
seed = 7
from = 1.0
to = 2.0

[[faults]]
kind = "drive-loss"
side = "left"
from = 3.0
"""


@pytest.fixture(scope="session")
def scenarios(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Short copies of the paper's scenarios."""
    d = tmp_path_factory.mktemp("scenarios")
    paper = SCENARIOS / "paper.toml"
    return {
        # The paper's run, 5 s: the terrain change at 40 s never applies.
        "paper": scenario_with(paper, d / "paper.toml", duration=DURATION),
        # No terrain change at all.
        "no_change": scenario_with(paper, d / "no-change.toml", duration=DURATION,
                                   drop_terrain_changes=True),
        # The terrain change scheduled at 2 s (step 2000).
        "change_2s": scenario_with(paper, d / "change-2s.toml", duration=DURATION,
                                   drop_terrain_changes=True,
                                   append="[[terrain]]\nfrom = 2.0\na = [0.6, 0.4]"),
        # The paper's disturbed run (noise on eta1, eta2, eta3r), 5 s.
        "disturbed": scenario_with(SCENARIOS / "paper-disturbed.toml", d / "disturbed.toml",
                                   duration=DURATION),
        # The disturbed run without its terrain change.
        "disturbed_no_change": scenario_with(SCENARIOS / "paper-disturbed.toml",
                                             d / "disturbed-no-change.toml", duration=DURATION,
                                             drop_terrain_changes=True),
        # Faults scheduled as a federate injects them in test_determinism.
        "faults": scenario_with(paper, d / "faults.toml", duration=DURATION,
                                drop_terrain_changes=True, append=FAULT_TABLES),
        # A constant disturbance force from step 0.
        "force_const": scenario_with(paper, d / "force-const.toml", duration=DURATION,
                                     append="[[disturbance]]\nfrom = 0.0\nforce = [20.0, -10.0, 50.0]"),
    }


#: Long enough for a loaded machine; a run of 3000 steps takes a few seconds, the paper's full
#: run with a component tens of seconds.
TIMEOUT = 300


class Ran:
    """A finished ``skidsim run``: its exit code, its output and its folder."""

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

    def run(scenario: Path, *args: str, name: str = "run", timeout: float = TIMEOUT) -> Ran:
        out = tmp_path / name
        cmd = [str(bin_dir / "skidsim"), "run", str(scenario), "--out", str(out), "--quiet",
               "--python", sys.executable, *args]
        p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
        groups.append(p)
        stdout, stderr = p.communicate(timeout=timeout)
        return Ran(subprocess.CompletedProcess(cmd, p.returncode, stdout, stderr), out)

    try:
        yield run
    finally:
        for p in groups:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def diff_runs(bin_dir: Path, a: Path, b: Path) -> Dict:
    """``skidsim diff A B --json -``: the report of two runs' samples."""
    p = subprocess.run([str(bin_dir / "skidsim"), "diff", str(a), str(b), "--json", "-"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode in (0, 1), p.stderr
    return json.loads(p.stdout)


@pytest.fixture
def launch(tmp_path: Path, bin_dir: Path) -> Iterator[Callable[..., LocalRun]]:
    """Starts runs of the real services; kills every child at teardown."""
    runs: List[LocalRun] = []

    def start(scenario: Path, **kwargs: object) -> LocalRun:
        run = LocalRun(scenario, tmp_path / f"run{len(runs)}", bin_dir=bin_dir, **kwargs)  # type: ignore[arg-type]
        runs.append(run)
        return run.start()

    try:
        yield start
    finally:
        for r in runs:
            r.close()
