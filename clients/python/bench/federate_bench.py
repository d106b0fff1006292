#!/usr/bin/env python3
"""Steps per second of a run with a Python force federate in the loop.

The Python federate (:class:`skidsim.ForceFederate`) publishes a force sample at every step,
after it read the previous step's state, and the plant waits for it: each step then costs a
plant → Python → plant round trip beside the plant → controller → plant one. The script runs the
paper's scenario (shortened to ``--duration`` seconds) with the services on loopback, ``--repeat``
times, and reports the median steps/s (as the recorder measured them, and as the federate saw
them), the same run without the federate (``--baseline``), and the round trip of a state-sized
message between two Python Zenoh peers (``--rtt``), the bound a Python federate can approach.
The goal is >= 8000 steps/s.

Placement: ``--cpu N`` pins every process of the run, this one included, to CPU N (a round trip
on one CPU avoids cross-core wake-ups); ``--zenoh-runtime single`` gives every Zenoh runtime one
worker thread (``ZENOH_RUNTIME``), in the services and here; ``--lowlatency`` uses Zenoh's
low-latency transport everywhere.

    python bench/federate_bench.py [--duration 20] [--repeat 3] [--cpu 0] [--baseline] [--rtt 5000]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]

SINGLE_RUNTIME = ("(app: (worker_threads: 1), acc: (worker_threads: 1), tx: (worker_threads: 1), "
                  "rx: (worker_threads: 1), net: (worker_threads: 1))")


def parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds (1000 steps/s)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--cpu", type=int, help="pin every process to this CPU")
    ap.add_argument("--python-cpu", type=int,
                    help="pin this process (the federate) to this CPU instead of --cpu")
    ap.add_argument("--zenoh-runtime", help="ZENOH_RUNTIME for every process, or 'single'")
    ap.add_argument("--lowlatency", action="store_true")
    ap.add_argument("--fast", action="store_true",
                    help="the fastest placement measured here: --cpu 0 --zenoh-runtime single "
                    "--lowlatency")
    ap.add_argument("--state", default="values", choices=["values", "array", "sample"],
                    help="how the force function gets the state")
    ap.add_argument("--direct", action="store_true",
                    help="run the force function on Zenoh's network thread")
    ap.add_argument("--no-recorder", action="store_true", help="run without the recorder")
    ap.add_argument("--baseline", action="store_true", help="also run without the federate")
    ap.add_argument("--rtt", type=int, default=0, metavar="N",
                    help="also measure N Python<->Python Zenoh round trips")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args()
    if args.fast:
        args.cpu = 0 if args.cpu is None else args.cpu
        args.zenoh_runtime = args.zenoh_runtime or "single"
        args.lowlatency = True
    return args


ARGS = parse()
if ARGS.zenoh_runtime:
    os.environ["ZENOH_RUNTIME"] = SINGLE_RUNTIME if ARGS.zenoh_runtime == "single" else ARGS.zenoh_runtime
if ARGS.python_cpu is not None or ARGS.cpu is not None:
    os.sched_setaffinity(0, {ARGS.python_cpu if ARGS.python_cpu is not None else ARGS.cpu})  # before Zenoh starts its threads: they inherit it

import skidsim  # noqa: E402  (after the environment is set)
from skidsim import ForceFederate  # noqa: E402
from skidsim.launch import LocalRun, scenario_with  # noqa: E402


def env() -> Dict[str, str]:
    return {"ZENOH_RUNTIME": os.environ["ZENOH_RUNTIME"]} if "ZENOH_RUNTIME" in os.environ else {}


def one_run(scenario: Path, work: Path, federate: bool) -> Dict[str, Any]:
    recorder = not ARGS.no_recorder
    with LocalRun(scenario, work, federates=["bench"] if federate else [],
                  force_federate="bench" if federate else None, recorder=recorder,
                  cpu=ARGS.cpu, lowlatency=ARGS.lowlatency, env=env()) as local:
        figures: Dict[str, Any] = {}
        if federate:
            fed = ForceFederate("bench", local.run_id, local.endpoint, lambda k, s: (0.0, 0.0, 0.0),
                                state=ARGS.state, direct=ARGS.direct,
                                lowlatency=ARGS.lowlatency)
            fed.start()
            t0 = time.perf_counter()
            fed.run(timeout=600)
            seconds = time.perf_counter() - t0
            figures["federate_steps_per_second"] = fed.steps / seconds
        local.wait_success(timeout=600)
        if recorder:
            s = local.summary()
            figures["steps_per_second"] = s["steps_per_second"]
            figures["digest"] = s["digest"]
        elif federate:
            figures["steps_per_second"] = figures["federate_steps_per_second"]
        return figures


def rtt(n: int) -> Dict[str, float]:
    """Round trips of a state-sized message between this process and a Python echo peer."""
    import subprocess
    import threading

    import zenoh

    from skidsim.launch import free_port
    from skidsim.net import open_session

    port = free_port()
    echo = subprocess.Popen([sys.executable, "-c", f"""
import sys, time, zenoh
from skidsim.net import open_session
s = open_session([], ["tcp/127.0.0.1:{port}"], lowlatency={ARGS.lowlatency})
pub = s.declare_publisher("bench/pong", express=True, congestion_control=zenoh.CongestionControl.BLOCK)
sub = s.declare_subscriber("bench/ping", zenoh.handlers.Callback(lambda x: pub.put(x.payload), indirect=True))
sys.stdout.write("ready\\n"); sys.stdout.flush()
sys.stdin.read()
sub.undeclare(); s.close()
"""], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert echo.stdout is not None and echo.stdout.readline().strip() == "ready"
        s = open_session([f"tcp/127.0.0.1:{port}"], lowlatency=ARGS.lowlatency)
        got = threading.Event()
        sub = s.declare_subscriber("bench/pong", zenoh.handlers.Callback(lambda x: got.set(), indirect=True))
        pub = s.declare_publisher("bench/ping", express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        payload = bytes(172)
        deadline = time.monotonic() + 10
        while True:  # until the route exists
            got.clear()
            pub.put(payload)
            if got.wait(0.1) or time.monotonic() > deadline:
                break
        times: List[float] = []
        for _ in range(n):
            got.clear()
            t0 = time.perf_counter()
            pub.put(payload)
            got.wait(1.0)
            times.append(time.perf_counter() - t0)
        sub.undeclare()
        s.close()
        times.sort()
        return {"rtt_median_us": 1e6 * times[len(times) // 2],
                "rtt_p99_us": 1e6 * times[int(len(times) * 0.99)]}
    finally:
        if echo.stdin:
            echo.stdin.close()
        try:
            echo.wait(timeout=10)
        except subprocess.TimeoutExpired:
            echo.kill()
            echo.wait()


def main() -> int:
    work = Path(tempfile.mkdtemp(prefix="skidsim-fedbench-"))
    scenario = scenario_with(REPO / "scenarios" / "paper.toml", work / "paper.toml",
                             duration=ARGS.duration)
    steps = int(round(ARGS.duration * 1000))
    out: Dict[str, Any] = {
        "steps": steps, "repeat": ARGS.repeat, "cpu": ARGS.cpu, "python_cpu": ARGS.python_cpu, "lowlatency": ARGS.lowlatency,
        "zenoh_runtime": os.environ.get("ZENOH_RUNTIME"), "state": ARGS.state,
        "direct": ARGS.direct,
        "recorder": not ARGS.no_recorder, "cpus": os.cpu_count(),
        "loadavg": os.getloadavg(),
    }
    runs: List[Dict[str, Any]] = []
    failures: List[str] = []
    for i in range(ARGS.repeat):
        try:
            runs.append(one_run(scenario, work / f"fed{i}", True))
        except skidsim.SkidsimError as e:  # reported, and the others still measured
            failures.append(f"{type(e).__name__}: {e}")
            print(f"run {i + 1} failed: {type(e).__name__}: {e}", file=sys.stderr)
    out["with_federate"] = runs
    out["failures"] = failures
    if not runs:
        print("every run failed")
        return 1
    out["steps_per_second"] = statistics.median(r["steps_per_second"] for r in runs)
    digests = {r.get("digest") for r in runs}
    out["digests_agree"] = len(digests) == 1
    each = ", ".join(f"{r['steps_per_second']:.0f}" for r in runs)
    print(f"with a Python force federate: {out['steps_per_second']:.0f} steps/s (median of "
          f"{len(runs)}: {each}); "
          f"digests {'agree' if out['digests_agree'] else 'DIFFER'}")
    if ARGS.baseline:
        base = [one_run(scenario, work / f"base{i}", False) for i in range(ARGS.repeat)]
        out["baseline"] = base
        if not ARGS.no_recorder:
            out["baseline_steps_per_second"] = statistics.median(r["steps_per_second"] for r in base)
            out["digest_equals_baseline"] = digests == {r.get("digest") for r in base}
            print(f"without it (Rust services only): {out['baseline_steps_per_second']:.0f} steps/s; "
                  f"same digest (a zero force): {out['digest_equals_baseline']}")
    if ARGS.rtt:
        out.update(rtt(ARGS.rtt))
        print(f"Python<->Python Zenoh round trip (172 B): median {out['rtt_median_us']:.1f} us, "
              f"p99 {out['rtt_p99_us']:.1f} us (bound: {1e6 / out['rtt_median_us']:.0f} round trips/s)")
    print(f"goal >= 8000 steps/s: {'met' if out['steps_per_second'] >= 8000 else 'not met'} "
          f"(load average {out['loadavg'][0]:.1f} on {out['cpus']} CPUs)")
    if ARGS.json:
        ARGS.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
