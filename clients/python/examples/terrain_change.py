#!/usr/bin/env python3
"""The paper's terrain change at 40 s, injected by a Python client.

The run's scenario (paper-no-terrain-change.toml, beside this file) has no terrain schedule. A
blocking federate joins, injects the change to a = (0.6, 0.4) at t = 40 s before the run starts
(the time-master converts it once to step round(40 / 0.001) = 40000), lets the run go to its end
and leaves. Because the federate holds the run at step 0 while it injects, the change lands at
exactly that step, and the run's digest equals that of ``scenarios/paper.toml``, which schedules
the change (run in-process for the comparison).

    python examples/terrain_change.py                  # starts the services on loopback
    python examples/terrain_change.py --duration 45    # a shorter run (the change still applies)
    python examples/terrain_change.py --endpoint tcp/127.0.0.1:7447 --run-id R --name injector
        # joins a run you started (its time-master lists injector=federate)
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from skidsim import Federate
from skidsim.launch import LocalRun, run_in_process, scenario_with

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=100.0, help="seconds of simulated time")
    ap.add_argument("--at-time", type=float, default=40.0, help="when the terrain changes [s]")
    ap.add_argument("--endpoint", help="join this run instead of starting one")
    ap.add_argument("--run-id")
    ap.add_argument("--name", default="injector", help="the federate's name")
    ap.add_argument("--credentials", default=os.environ.get("SKIDSIM_CREDENTIALS"),
                    help="a secured run (with --endpoint): this federate's credentials folder "
                         "[default: $SKIDSIM_CREDENTIALS]")
    args = ap.parse_args()

    work = Path(tempfile.mkdtemp(prefix="skidsim-terrain-"))
    base = HERE / "paper-no-terrain-change.toml"
    if args.duration != 100.0:
        base = scenario_with(base, work / "base.toml", duration=args.duration)
    local = None
    if args.endpoint is None:
        local = LocalRun(base, work / "run", federates=[args.name]).start()
        endpoint, run_id = local.endpoint, local.run_id
    else:
        if not args.run_id:
            ap.error("--endpoint needs --run-id")
        endpoint, run_id = args.endpoint, args.run_id
    try:
        t0 = time.monotonic()
        with Federate(args.name, run_id, endpoint,
                      credentials=args.credentials if local is None else None) as fed:
            step = fed.inject_terrain(0.6, 0.4, at_time=args.at_time)
            print(f"terrain change to a = (0.6, 0.4) at t = {args.at_time} s: step {step}")
            fed.advance_to(fed.steps)  # let the run go to its end; leaving waits for it
        digest = fed.final_digest
        print(f"run of {fed.steps} steps done in {time.monotonic() - t0:.1f} s, digest {digest}")
        if local is None:
            return 0
        local.wait_success(timeout=120)
    finally:
        if local is not None:
            local.close()

    # The scheduled equivalent, in-process.
    if args.duration == 100.0 and args.at_time == 40.0:
        reference = REPO / "scenarios" / "paper.toml"
    else:
        reference = scenario_with(HERE / "paper-no-terrain-change.toml", work / "reference.toml",
                                  duration=args.duration,
                                  append=f"[[terrain]]\nfrom = {args.at_time!r}\na = [0.6, 0.4]")
    expected = run_in_process(reference, work / "in-process")["digest"]
    print(f"{reference.name} in-process:  digest {expected}")
    same = expected == digest
    print("same digest" if same else "DIGESTS DIFFER")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
