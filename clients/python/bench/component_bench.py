#!/usr/bin/env python3
"""Steps per second of the paper's run with the controller as a Python component against the
Rust controller service, in one sitting (docs/components.md, Speed).

Runs ``skidsim run SCENARIO`` (the Rust controller) and ``skidsim run SCENARIO --controller
COMPONENT`` alternately, ``--repeat`` times each, and reports the median steps/s of each (as
the recorder measured them: the loop, without start-up and plots), their ratio, and the
per-step cost of the Python hop: 1/(component steps/s) − 1/(Rust steps/s), in µs. Every run's
digest is checked against the first Rust run's when the component is the paper's law in Python
(``--same-digest``).

    python clients/python/bench/component_bench.py [--scenario scenarios/paper.toml] [--repeat 3] \\
        [--controller clients/python/examples/paper_controller.py:PaperController] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Dict, List

from skidsim.launch import find_binary

REPO = Path(__file__).resolve().parents[3]


def one_run(skidsim: Path, scenario: Path, out: Path, extra: List[str]) -> Dict:
    done = subprocess.run([str(skidsim), "run", str(scenario), "--out", str(out), "--quiet",
                           *extra], capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"skidsim run {' '.join(extra)} failed: {done.stderr.strip()}")
    return json.loads((out / "summary.json").read_text())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", type=Path, default=REPO / "scenarios/paper.toml")
    ap.add_argument("--controller", default=str(
        REPO / "clients/python/examples/paper_controller.py:PaperController"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--same-digest", action="store_true",
                    help="require every run's digest to be the Rust run's")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args()
    skidsim = find_binary("skidsim")
    component = ["--controller", args.controller, "--python", sys.executable]
    rates: Dict[str, List[float]] = {"rust": [], "python": []}
    digests = set()
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            for name, extra in (("rust", []), ("python", component)):
                s = one_run(skidsim, args.scenario, Path(tmp) / f"{name}{i}", extra)
                rates[name].append(s["steps_per_second"])
                digests.add(s["digest"])
                print(f"{name} run {i + 1}: {s['steps_per_second']:.0f} steps/s", file=sys.stderr)
    rust, python = (statistics.median(rates[n]) for n in ("rust", "python"))
    result = {
        "scenario": str(args.scenario), "controller": args.controller, "repeat": args.repeat,
        "rust_steps_per_second": rust, "python_steps_per_second": python,
        "ratio": python / rust, "python_hop_us": 1e6 * (1.0 / python - 1.0 / rust),
        "runs": rates, "digests": sorted(digests),
    }
    print(f"Rust controller   {rust:8.0f} steps/s (median of {args.repeat})")
    print(f"Python component  {python:8.0f} steps/s (median of {args.repeat})")
    print(f"ratio             {python / rust:8.3f}")
    print(f"Python hop        {result['python_hop_us']:8.1f} µs per step")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    if args.same_digest and len(digests) != 1:
        print(f"the runs differ: digests {sorted(digests)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
