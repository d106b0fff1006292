#!/usr/bin/env python3
"""Plots a run's tracking errors from its samples.csv with matplotlib.

    python examples/plot_errors.py out/paper/samples.csv [--out errors.png] [--show]

samples.csv is what ``skidsim run`` and ``skidsim record`` write (one row per step: the columns
of ``skidsim.samples.COLUMNS``, then ``step``). The figure has the platform's errors e_x, e_y
[m] and e_θ [rad], the arm's e_q1, e_q2 [rad], and the true friction (a1, a2) against time, so a
terrain change shows where it happens, and the disturbance ε (e.g. a force federate's).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from skidsim.samples import read_samples_csv


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("samples", type=Path, help="a samples.csv")
    ap.add_argument("--out", type=Path, help="the PNG to write [default: errors.png beside it]")
    ap.add_argument("--show", action="store_true", help="also open a window")
    args = ap.parse_args()

    import matplotlib

    if not args.show:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = read_samples_csv(args.samples)
    t = s["t"]
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(9, 10))
    for name, label in [("e_x", "$e_x$ [m]"), ("e_y", "$e_y$ [m]"), ("e_theta", r"$e_\theta$ [rad]")]:
        axes[0].plot(t, s[name], label=label)
    axes[0].set_title("platform tracking errors")
    for name, label in [("e_q1", "$e_{q1}$ [rad]"), ("e_q2", "$e_{q2}$ [rad]")]:
        axes[1].plot(t, s[name], label=label)
    axes[1].set_title("arm tracking errors")
    for name, label in [("a1", "$a_1$"), ("a2", "$a_2$"), ("ahat1", r"$\hat a_1$"), ("ahat2", r"$\hat a_2$")]:
        axes[2].plot(t, s[name], label=label, linestyle="--" if "hat" in name else "-")
    axes[2].set_title("terrain friction (true and estimated)")
    for name, label in [("eps_eta1", r"$\varepsilon_1$ [N]"), ("eps_eta2", r"$\varepsilon_2$ [N]"),
                        ("eps_eta3", r"$\varepsilon_3$ [N]")]:
        axes[3].plot(t, s[name], label=label)
    axes[3].set_title(r"disturbance $\varepsilon$ on the platform rows")
    axes[3].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    fig.tight_layout()
    out = args.out or args.samples.with_name("errors.png")
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
    if args.show:
        plt.show()
    return 0


if __name__ == "__main__":
    sys.exit(main())
