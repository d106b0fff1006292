#!/usr/bin/env python3
"""Steps per second of the paper's run with the controller as a Python component against the
Rust controller service, in one sitting (docs/components.md, Speed).

Runs ``skidsim run SCENARIO`` (the Rust controller) and ``skidsim run SCENARIO --controller
COMPONENT`` alternately, ``--repeat`` times each, and reports the median steps/s of each (as
the recorder measured them: the loop, without start-up and plots), their ratio, and the
per-step cost of the Python hop: 1/(component steps/s) − 1/(Rust steps/s), in µs. Every run's
digest is checked against the first Rust run's when the component is the paper's law in Python
(``--same-digest``).

The component can be an FMI unit (``--controller unit.fmu``, docs/components.md, "FMUs"); the
bench then also times the unit's calls alone, in this process, outside a run (:func:`unit_timing`:
doStep, the adapter's step, a state get and set, a checkpoint's snapshot and restore), each
the median of ``--unit-rounds`` rounds of ``--unit-calls`` calls.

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
import time
from pathlib import Path
from typing import Dict, List

from skidsim import wire
from skidsim.launch import find_binary
from skidsim.scenario import Scenario

REPO = Path(__file__).resolve().parents[3]


def one_run(skidsim: Path, scenario: Path, out: Path, extra: List[str]) -> Dict:
    done = subprocess.run([str(skidsim), "run", str(scenario), "--out", str(out), "--quiet",
                           *extra], capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"skidsim run {' '.join(extra)} failed: {done.stderr.strip()}")
    return json.loads((out / "summary.json").read_text())


def _median_us(f, calls: int, rounds: int) -> float:
    """The median over ``rounds`` of the time of one call of ``f``, from ``calls`` calls, µs."""
    per_call = []
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(calls):
            f()
        per_call.append((time.perf_counter() - start) / calls)
    return 1e6 * statistics.median(per_call)


def unit_timing(unit: Path, scenario: Path, calls: int, rounds: int) -> Dict[str, float]:
    """µs per call of the unit, outside a run: its doStep alone (fmi2DoStep or fmi3DoStep, as
    FMPy calls it), the adapter's whole step (its inputs gathered, the set, doStep, the get), a
    state get and set in memory (fmi2GetFMUstate + fmi2SetFMUstate, or FMI 3's), and the
    snapshot and the restore of a checkpoint (with the state serialized and deserialized)."""
    from skidsim.fmu import adapter
    s = Scenario.from_toml(scenario.read_text())
    controller = adapter(unit, "controller")(s)
    instance, dt = controller.instance, s.dt
    fmu = instance.fmu
    get_state, set_state, free_state = (getattr(fmu, f"{verb}{instance.STATE}")
                                        for verb in ("get", "set", "free"))
    measured = wire.State(q=s.initial_q, zeta=s.initial_zeta)
    zero = (0.0, 0.0)
    reference = wire.Reference(
        segment=1, x_d=s.initial_q[0], y_d=s.initial_q[1], xdot_d=1.0, ydot_d=0.0, xddot_d=0.0,
        yddot_d=0.0, xdddot_d=0.0, ydddot_d=0.0, theta_d=0.0, v_d=1.0, omega_d=0.0, vdot_d=0.0,
        omegadot_d=0.0, q_rd=s.arm_reference, qdot_rd=zero, qddot_rd=zero)
    k = [0]

    def do_step() -> None:
        fmu.doStep(k[0] * dt, dt)
        k[0] += 1

    def step() -> None:
        controller.step(k[0], measured, reference)
        k[0] += 1

    def get_set() -> None:
        state = get_state()
        set_state(state)
        free_state(state)

    do_step_us = _median_us(do_step, calls, rounds)
    step_us = _median_us(step, calls, rounds)
    get_set_us = _median_us(get_set, calls, rounds)
    snapshot = controller.snapshot()
    snapshot_us = _median_us(controller.snapshot, calls, rounds)
    restore_us = _median_us(lambda: controller.restore(snapshot), calls, rounds)
    return {"do_step_us": do_step_us, "step_us": step_us, "get_set_us": get_set_us,
            "snapshot_us": snapshot_us, "restore_us": restore_us, "state_bytes": len(snapshot)}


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
    ap.add_argument("--unit-calls", type=int, default=10_000)
    ap.add_argument("--unit-rounds", type=int, default=5)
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
    if args.controller.endswith(".fmu"):
        timing = unit_timing(Path(args.controller), args.scenario, args.unit_calls,
                             args.unit_rounds)
        result["unit"] = timing
        print(f"unit doStep       {timing['do_step_us']:8.2f} µs (doStep alone)")
        print(f"unit step         {timing['step_us']:8.2f} µs (the adapter's: inputs, set, "
              "doStep, get)")
        print(f"unit get + set    {timing['get_set_us']:8.2f} µs (the state got and set in "
              "memory)")
        print(f"unit snapshot     {timing['snapshot_us']:8.2f} µs (get + serialize, "
              f"{timing['state_bytes']} bytes)")
        print(f"unit restore      {timing['restore_us']:8.2f} µs (deserialize + set)")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    if args.same_digest and len(digests) != 1:
        print(f"the runs differ: digests {sorted(digests)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
