#!/usr/bin/env python3
"""Runs one scenario with the paper's controller (the Rust service) and with a Python component,
and compares them: the tracking errors per trajectory segment side by side (a Markdown table)
and a figure of the paths and the platform's errors (matplotlib: ``pip install
'./clients/python[plot]'``).

    python clients/python/examples/compare_controllers.py scenarios/paper-disturbed.toml \\
        --controller clients/python/examples/pd_controller.py:PlatformPd --out out/compare

writes ``OUT/paper/`` and ``OUT/component/`` (each a whole run: samples.csv, summary.json, …),
``OUT/comparison.md`` and ``OUT/comparison.png``. Both runs see the same terrain, noise and
faults (the scenario's); the errors are those the recorder records for either law
(docs/components.md).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Dict, List

from skidsim.launch import find_binary
from skidsim.samples import read_samples_csv

ERRORS = ("e_x", "e_y", "e_theta", "e_q1", "e_q2")


def run(skidsim: Path, scenario: Path, out: Path, extra: List[str]) -> Dict:
    cmd = [str(skidsim), "run", str(scenario), "--out", str(out), "--quiet", *extra]
    print("$", " ".join(cmd), file=sys.stderr)
    done = subprocess.run(cmd, capture_output=True, text=True)
    summary = json.loads((out / "summary.json").read_text())
    if done.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({done.returncode}): {done.stderr.strip()}")
    return summary


def table(names: List[str], summaries: List[Dict]) -> str:
    head = "| segment | error | " + " | ".join(f"{n}: max | {n}: RMS" for n in names) + " |"
    lines = [head, "|" + "---|" * (2 + 2 * len(names))]
    for i, segment in enumerate(summaries[0]["segments"]):
        for e in ERRORS:
            cells = []
            for s in summaries:
                seg = s["segments"][i]
                cells += [f"{seg['max_abs'][e]:.4f}", f"{seg['rms'][e]:.4f}"]
            lines.append(f"| {segment['segment']} (from {segment['from']:g} s) | {e} | "
                         + " | ".join(cells) + " |")
    lines.append("")
    lines.append("| | " + " | ".join(names) + " |")
    lines.append("|" + "---|" * (1 + len(names)))
    for key in ("u1", "u2", "tau1", "tau2"):
        lines.append(f"| peak abs {key} [N m] | "
                     + " | ".join(f"{s['peak_abs'][key]:.1f}" for s in summaries) + " |")
    lines.append("| digest | " + " | ".join(f"`{s['digest'][:16]}…`" for s in summaries) + " |")
    return "\n".join(lines) + "\n"


def figure(names: List[str], outs: List[Path], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [read_samples_csv(o / "samples.csv") for o in outs]
    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    ax = axes[0][0]
    ax.plot(runs[0]["x_d"], runs[0]["y_d"], "k--", lw=1, label="desired")
    for name, r in zip(names, runs):
        ax.plot(r["x"], r["y"], lw=1, label=name)
    ax.set(xlabel="x [m]", ylabel="y [m]", title="platform path", aspect="equal")
    ax.legend()
    for ax, (col, unit) in zip((axes[0][1], axes[1][0], axes[1][1]),
                               (("e_x", "m"), ("e_y", "m"), ("e_theta", "rad"))):
        for name, r in zip(names, runs):
            ax.plot(r["t"], r[col], lw=0.8, label=name)
        ax.set(xlabel="t [s]", ylabel=f"{col} [{unit}]", title=col)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scenario", type=Path)
    ap.add_argument("--controller", required=True, help="the component, FILE.py:CLASS")
    ap.add_argument("--out", type=Path, default=Path("out/compare"))
    ap.add_argument("--python", default=sys.executable, help="the component's interpreter")
    args = ap.parse_args()
    skidsim = find_binary("skidsim")
    outs = [args.out / "paper", args.out / "component"]
    names = ["paper (Rust service)", args.controller.rsplit(":", 1)[1]]
    summaries = [run(skidsim, args.scenario, outs[0], []),
                 run(skidsim, args.scenario, outs[1],
                     ["--controller", args.controller, "--python", args.python])]
    text = table(names, summaries)
    (args.out / "comparison.md").write_text(text)
    print(text)
    figure(names, outs, args.out / "comparison.png")
    print(f"figure: {args.out / 'comparison.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
