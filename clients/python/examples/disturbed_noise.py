#!/usr/bin/env python3
"""The paper's disturbed run (section 6.2) with its noise set by a Python client.

``scenarios/paper-disturbed.toml`` is ``paper.toml`` plus Gaussian noise of σ = 0.1 on the
measured η1, η2 (seeds 61, 62) and on the η3r integration (seed 63) from t = 0. Here the run's
scenario has no noise: a blocking federate injects the three noise settings at step 0 before the
run starts, and the digest equals that of paper-disturbed.toml (run in-process).

By default the run's scenario is paper-no-terrain-change.toml and the federate also injects the
terrain change at 40 s, after the noise, so the event log is in step order. (With
``--base scenarios/paper.toml`` only the noise is injected; that gives the same digest once the
services keep injected events in step order: today they apply an injected event only after the
scenario's earlier-listed later ones, i.e. the noise from 40 s on.)

    python examples/disturbed_noise.py [--duration 45]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from skidsim import Federate
from skidsim.launch import LocalRun, run_in_process, scenario_with

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
NOISE = [("eta1", 0.1, 61), ("eta2", 0.1, 62), ("eta3r", 0.1, 63)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=100.0, help="seconds of simulated time")
    ap.add_argument("--base", type=Path, default=HERE / "paper-no-terrain-change.toml",
                    help="the run's scenario (without noise)")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="skidsim-noise-"))
    base = scenario_with(args.base, work / "base.toml", duration=args.duration)
    inject_terrain = "[[terrain]]" in base.read_text() and base.read_text().count("[[terrain]]") == 1

    with LocalRun(base, work / "run", federates=["noise"]) as local:
        t0 = time.monotonic()
        with Federate("noise", local.run_id, local.endpoint) as fed:
            for channel, sigma, seed in NOISE:
                step = fed.inject_noise(channel, sigma, seed, at_step=0)
                print(f"noise on {channel}: sigma {sigma}, seed {seed}, from step {step}")
            if inject_terrain and args.duration > 40.0:
                step = fed.inject_terrain(0.6, 0.4, at_time=40.0)
                print(f"terrain change to (0.6, 0.4) at step {step}")
            fed.advance_to(fed.steps)
        digest = fed.final_digest
        local.wait_success(timeout=120)
    print(f"run of {fed.steps} steps in {time.monotonic() - t0:.1f} s: digest {digest}")

    reference = REPO / "scenarios" / "paper-disturbed.toml"
    if args.duration != 100.0:
        reference = scenario_with(reference, work / "reference.toml", duration=args.duration)
    expected = run_in_process(reference, work / "in-process")["digest"]
    print(f"paper-disturbed in-process: digest {expected}")
    same = expected == digest
    print("same digest" if same else "DIGESTS DIFFER")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
