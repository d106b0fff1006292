"""The Python example of the repository's README.md runs as written, from the checkout, and
prints what it says it prints: the digest of scenarios/paper.toml."""

from __future__ import annotations

import re
import subprocess
import sys

from conftest import REPO


def readme_python_blocks() -> list[str]:
    text = (REPO / "README.md").read_text()
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_the_readme_example_runs_as_written(bin_dir, tmp_path) -> None:
    blocks = readme_python_blocks()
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
