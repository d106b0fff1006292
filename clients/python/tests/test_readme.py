"""The Python examples of the READMEs run as written, from the checkout: the repository's prints
the digest of scenarios/paper.toml, and each example of the client's README runs against a run
of the paper's scenario that it fits."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path
from typing import Any, Dict

import pytest

from conftest import HERE, REPO, SCENARIOS
from skidsim.launch import LocalRun

#: The endpoint the client README's examples connect to; a test run listens elsewhere.
README_ENDPOINT = "tcp/127.0.0.1:7447"


def python_blocks(readme: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", readme.read_text(), flags=re.S)


def test_the_readme_example_runs_as_written(bin_dir, tmp_path) -> None:
    blocks = python_blocks(REPO / "README.md")
    assert len(blocks) == 1, "README.md has one Python example"
    # The example writes to out/py-terrain of the checkout; run it there, as a reader would.
    done = subprocess.run(
        [sys.executable, "-c", blocks[0]],
        cwd=REPO,
        env={"SKIDSIM_BIN_DIR": str(bin_dir), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert lines[0] == "terrain change at step 40000", done.stdout
    paper = subprocess.run(
        [str(bin_dir / "skidsim"), "run", "--in-process", "scenarios/paper.toml",
         "--out", str(tmp_path / "paper"), "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    assert paper.returncode == 0, paper.stderr
    digest = re.search(r"digest\s+([0-9a-f]{64})", paper.stdout).group(1)
    assert lines[-1] == digest, f"the example printed {lines[-1]}, the paper's digest is {digest}"


#: The run each example of the client README takes part in, by what it starts with. The Run
#: example is paced (5 times real time) so that its injections at 40 s and later are ahead of
#: the run when they arrive.
CLIENT_EXAMPLES: Dict[str, Dict[str, Any]] = {
    "from skidsim import Run\n\nwith Run(": {"real_time": 5.0},
    "from skidsim import Federate\n": {"federates": ["fed"]},
    "import skidsim\n\nclass Counter(": {"federates": ["counter"]},
    "from skidsim import ForceFederate\n": {"federates": ["wind"], "force_federate": "wind"},
}

#: Examples of connection settings, for runs this machine does not have (secured with
#: credentials elsewhere, or behind a router): not run.
SETTINGS_ONLY = ("credentials=", 'mode="client"')


def client_examples() -> list[str]:
    blocks = python_blocks(HERE.parent / "README.md")
    runnable = [b for b in blocks if not any(s in b for s in SETTINGS_ONLY)]
    assert len(blocks) - len(runnable) == 2 and len(runnable) == len(CLIENT_EXAMPLES)
    return runnable


def run_client_example(block: str, bin_dir: Path, tmp_path: Path) -> str:
    """Runs one example of the client README against the run it fits; returns its digest."""
    settings = next(v for k, v in CLIENT_EXAMPLES.items() if block.startswith(k))
    with LocalRun(SCENARIOS / "paper.toml", tmp_path, run_id="my-run", bin_dir=bin_dir,
                  **settings) as local:
        done = subprocess.run([sys.executable, "-c", block.replace(README_ENDPOINT, local.endpoint)],
                              cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        local.wait_success(timeout=120)
    return local.summary()["digest"]


@pytest.mark.parametrize("block", client_examples(), ids=lambda b: b.split("\n")[0])
def test_the_client_readme_examples_run_as_written(block: str, bin_dir: Path,
                                                   tmp_path: Path) -> None:
    assert len(run_client_example(block, bin_dir, tmp_path)) == 64
