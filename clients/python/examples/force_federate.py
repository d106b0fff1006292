#!/usr/bin/env python3
"""A per-step disturbance computed in Python: wind gusts on the platform.

A :class:`skidsim.ForceFederate` publishes ε(k) = (ε1, ε2, ε3) [N] for every step k, computed
from the state of step k − 1: a gust along the platform's heading that grows and fades with a
period of 8 s, plus a drag opposing the platform's velocities η1, η2 and its rotation η3. The
time-master is started with ``--force-federate gusts``, so the plant waits for the force at every
step and applies it over that step. The run stays bit-deterministic: run it twice (``--repeat
2``) and the digests agree.

    python examples/force_federate.py [--duration 20] [--repeat 2] [--fast]

``--fast`` runs every process on CPU 0 with one thread per Zenoh runtime and Zenoh's
low-latency transport: the fastest placement measured on a 2-core machine (see
``bench/federate_bench.py``).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Dict, Optional, Tuple

if TYPE_CHECKING:
    from skidsim.wire import StateSample

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
DT = 0.001


SINGLE_RUNTIME = ("(app: (worker_threads: 1), acc: (worker_threads: 1), tx: (worker_threads: 1), "
                  "rx: (worker_threads: 1), net: (worker_threads: 1))")


def gusts(k: int, state: "Optional[StateSample]") -> Tuple[float, float, float]:
    """ε for step k from the state of step k − 1 (None at step 0)."""
    if state is None:
        return (0.0, 0.0, 0.0)
    eta1, eta2, eta3 = state.truth.zeta[:3]
    t = k * DT
    gust = 150.0 * math.sin(math.pi * t / 8.0) ** 2
    return (gust - 20.0 * eta1, -20.0 * eta2, -5.0 * eta3)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of simulated time")
    ap.add_argument("--repeat", type=int, default=1, help="runs (their digests must agree)")
    ap.add_argument("--fast", action="store_true", help="pin to CPU 0, single-thread Zenoh "
                    "runtimes, low-latency transport")
    args = ap.parse_args()
    env: Dict[str, str] = {}
    if args.fast:  # before Zenoh starts: its threads inherit the CPU and read ZENOH_RUNTIME
        os.environ["ZENOH_RUNTIME"] = env["ZENOH_RUNTIME"] = SINGLE_RUNTIME
        os.sched_setaffinity(0, {0})
    from skidsim import ForceFederate
    from skidsim.launch import LocalRun, scenario_with

    work = Path(tempfile.mkdtemp(prefix="skidsim-gusts-"))
    scenario = scenario_with(REPO / "scenarios" / "paper.toml", work / "paper.toml",
                             duration=args.duration)
    digests = []
    for i in range(args.repeat):
        with LocalRun(scenario, work / f"run{i}", federates=["gusts"], force_federate="gusts",
                      cpu=0 if args.fast else None, lowlatency=args.fast, env=env) as local:
            fed = ForceFederate("gusts", local.run_id, local.endpoint, gusts,
                                lowlatency=args.fast)
            t0 = time.monotonic()
            fed.run()
            seconds = time.monotonic() - t0
            local.wait_success(timeout=120)
            summary = local.summary()
        digests.append(summary["digest"])
        print(f"run {i + 1}: {fed.forces_published} forces in {seconds:.2f} s "
              f"({fed.forces_published / seconds:.0f} steps/s), digest {summary['digest']}")
        print(f"        samples in {local.out_dir / 'samples.csv'} "
              f"(plot them: python examples/plot_errors.py {local.out_dir / 'samples.csv'})")
    if len(set(digests)) > 1:
        print("DIGESTS DIFFER")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
