"""``campaign.png``: each fault level's position error over time, and how its cases ended."""

from __future__ import annotations

import csv
import json
import math
import sys
import warnings
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

from .outcomes import case_end, read_outcomes


#: How a case ended, as campaign.png shows it: legend text, marker, colour.
_ENDS = {
    "completed": ("completed", "o", "#2b8a3e"),
    "recovered": ("recovered (completed after a restart)", "^", "#1c7ed6"),
    "diverged": ("diverged (the closed loop blew up)", "X", "#e03131"),
    "failed": ("failed otherwise (timeout, crash)", "s", "#212529"),
}
#: The fault levels' colours in campaign.png: none of the green, blue and red of :data:`_ENDS`.
_LEVEL_COLOURS = ("#e8590c", "#7048e8", "#a0522d", "#c2255c", "#f59f00", "#15aabf", "#5f3dc4", "#868e96")
#: Time bins of campaign.png's bands: each bin shows the largest error of a case in it.
_PLOT_BINS = 150


def _position_error(run_dir: Path) -> Optional[Tuple[Any, Any]]:
    """(t, |(e_x, e_y)|) of a case's samples (samples.parquet, else samples.csv); None without
    them."""
    import numpy as np

    parquet, samples_csv = run_dir / "samples.parquet", run_dir / "samples.csv"
    if parquet.is_file():
        import pyarrow.parquet as pq

        table = pq.read_table(parquet, columns=["t", "e_x", "e_y"])
        data = np.column_stack([table.column(c).to_numpy() for c in ("t", "e_x", "e_y")])
    elif samples_csv.is_file():
        with open(samples_csv, newline="") as f:
            header = next(csv.reader(f), [])
        if not all(c in header for c in ("t", "e_x", "e_y")):
            return None
        data = np.loadtxt(samples_csv, delimiter=",", skiprows=1, ndmin=2,
                          usecols=[header.index(c) for c in ("t", "e_x", "e_y")])
    else:
        return None
    if not len(data):
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        return data[:, 0], np.hypot(data[:, 1], data[:, 2])


def _rms_position_error(row: Mapping[str, str]) -> Optional[float]:
    """The whole run's RMS of |(e_x, e_y)| from the row's RMS of e_x and e_y."""
    try:
        value = math.hypot(float(row["rms_e_x"]), float(row["rms_e_y"]))
    except (KeyError, ValueError):
        return None
    return value if math.isfinite(value) else None


def _fault_levels(campaign_json: Path) -> Tuple[Optional[List[str]], Dict[str, List[Tuple[float, str]]]]:
    """From campaign.json: the fault levels without fault tables or process faults (None: no
    faults axis, or no campaign.json), and per level the times its faults start and end."""
    try:
        faults = json.loads(campaign_json.read_text())["campaign"]["faults"]
    except (OSError, ValueError, KeyError):
        return None, {}
    events: Dict[str, List[Tuple[float, str]]] = {}
    for f in faults:
        marks = events.setdefault(f["name"], [])
        for t in f.get("tables") or ():
            marks.append((float(t["from"]), f"{t['kind']} from {t['from']:g} s"))
            if "to" in t:
                marks.append((float(t["to"]), f"to {t['to']:g} s"))
        for p in f.get("process") or ():
            marks.append((float(p["at"]), f"{p['action']} {p['service']} at {p['at']:g} s"))
    if not faults:
        return None, events
    return [f["name"] for f in faults if not f.get("tables") and not f.get("process")], events


def plot_campaign(outcomes_csv: Union[str, Path], dest: Union[str, Path], title: str = "") -> Optional[Path]:
    """campaign.png: one panel per fault level, over time, the position error |(e_x, e_y)| of the
    level's cases as a band (from the smallest to the largest case; each time bin shows a case's
    largest error in it) on the undisturbed cases' band (the levels without fault tables or
    process faults), the change of the whole run's RMS error from each case's undisturbed
    counterpart (same scenario, seed, terrain), and where each case ended: completed,
    recovered, diverged or failed (:func:`case_end`). The samples are read from
    ``cases/<case>/run/`` beside ``outcomes_csv`` (samples.parquet, else samples.csv). ``None`` (and a message on stderr)
    when matplotlib is missing."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch
    except ImportError:
        print("campaign: matplotlib is not installed, so no campaign.png "
              "(pip install 'skidsim[plot]'); outcomes.csv has every number", file=sys.stderr)
        return None
    outcomes_csv = Path(outcomes_csv)
    rows = read_outcomes(outcomes_csv)
    levels = list(dict.fromkeys(r["fault"] or "(no faults axis)" for r in rows))
    undisturbed, events = _fault_levels(outcomes_csv.parent / "campaign.json")
    reference = set(undisturbed) if undisturbed is not None else set(levels)
    series = {r["case"]: _position_error(outcomes_csv.parent / "cases" / r["case"] / "run")
              for r in rows}
    t_max = max((float(s[0][-1]) for s in series.values() if s is not None), default=1.0) or 1.0
    edges = np.linspace(0.0, t_max, _PLOT_BINS + 1)

    def binned(s: Tuple[Any, Any]) -> Any:
        out = np.full(_PLOT_BINS, np.nan)
        finite = np.isfinite(s[1])
        i = np.clip(np.searchsorted(edges, s[0][finite], side="right") - 1, 0, _PLOT_BINS - 1)
        np.fmax.at(out, i, s[1][finite])
        return out

    curves = {case: binned(s) for case, s in series.items() if s is not None}
    # the panels' top: a little above every case that did not diverge (a diverged case's error
    # grows without bound: it leaves through the top, where its marker is)
    calm = [float(np.nanmax(curves[r["case"]])) for r in rows if r["case"] in curves
            and case_end(r) != "diverged" and np.isfinite(curves[r["case"]]).any()]
    top = 1.12 * max(calm) if calm else 1.0

    def band(cases: Sequence[str]) -> Optional[Tuple[Any, Any]]:
        stack = np.array([np.minimum(curves[c], top) for c in cases if c in curves])
        if not len(stack):
            return None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # the bins no case reached
            lo, hi = np.nanmin(stack, axis=0), np.nanmax(stack, axis=0)
        # as steps over the bins' edges
        return np.repeat(edges, 2)[1:-1], np.repeat(lo, 2), np.repeat(hi, 2)

    def rows_of(level: str) -> List[Dict[str, str]]:
        return [r for r in rows if (r["fault"] or "(no faults axis)") == level]

    ref_rows = [r for r in rows if (r["fault"] or "(no faults axis)") in reference]
    ref_band = band([r["case"] for r in ref_rows]) if undisturbed else None
    ref_rms = {(r["scenario"], r["seed"], r["terrain"]): _rms_position_error(r) for r in ref_rows}
    fig, axes = plt.subplots(len(levels), 1, figsize=(10, 1.3 + 1.75 * len(levels)), sharex=True,
                             sharey=True, squeeze=False)
    others = 0
    for ax, level in zip(axes[:, 0], levels):
        level_rows = rows_of(level)
        is_ref = level in reference
        colour = "#495057" if is_ref else _LEVEL_COLOURS[others % len(_LEVEL_COLOURS)]
        others += 0 if is_ref else 1
        if ref_band is not None and not is_ref:
            ax.fill_between(ref_band[0], ref_band[1], ref_band[2], color="#ced4da", lw=0)
        own = band([r["case"] for r in level_rows])
        if own is not None:
            ax.fill_between(own[0], own[1], own[2], color=colour, alpha=0.3 if is_ref else 0.4, lw=0)
            ax.plot(own[0], own[2], color=colour, lw=1.0)
        counts: Dict[str, int] = {}
        changes: List[float] = []  # the cases' RMS change from their undisturbed counterparts, in %
        diverged_at: List[float] = []
        for r in level_rows:
            end = case_end(r)
            counts[end] = counts.get(end, 0) + 1
            s = series[r["case"]]
            rms, base = _rms_position_error(r), ref_rms.get((r["scenario"], r["seed"], r["terrain"]))
            if not is_ref and end != "diverged" and rms is not None and base:
                changes.append(100.0 * (rms - base) / base)
            if s is None:
                continue
            finite = np.isfinite(s[1])
            t_end = float(s[0][-1])
            y_end = top if end == "diverged" or not finite.any() else min(float(s[1][finite][-1]), top)
            if end == "diverged":
                diverged_at.append(t_end)
            _, marker, c = _ENDS[end]
            ax.plot([t_end], [y_end], marker=marker, color=c, ms=10, mec="white", mew=1.0,
                    ls="none", zorder=5, clip_on=False)
        ends = ", ".join(f"{counts[e]} {e}" for e in _ENDS if e in counts)
        name = f"{level} (undisturbed)" if is_ref and undisturbed else level
        n = len(level_rows)
        ax.set_title(f"{name}: {n} case{'s' if n != 1 else ''}, {ends}", loc="left", fontsize=10,
                     fontweight="bold", color=colour)
        notes = []
        if changes:
            lo, hi = min(changes), max(changes)
            notes.append(f"RMS |e| vs undisturbed: {lo:+.1f} %" + (f" to {hi:+.1f} %" if hi - lo >= 0.05 else ""))
        if diverged_at:
            lo, hi = min(diverged_at), max(diverged_at)
            notes.append(f"diverged at {lo:.1f} s" if hi - lo < 0.05 else f"diverged at {lo:.1f} to {hi:.1f} s")
        if notes:
            ax.text(0.99, 0.93, "; ".join(notes), transform=ax.transAxes, ha="right", va="top",
                    fontsize=9, color="#212529", bbox=dict(fc="white", ec="#dee2e6", alpha=0.9, pad=2.5))
        for k, (t, label) in enumerate(sorted(events.get(level, []))):
            if 0.0 < t < t_max:  # a fault from the start needs no line
                ax.axvline(t, color="#212529", lw=0.9, ls=":", zorder=4)
                ax.text(t, 0.04 + 0.12 * (k % 3), f" {label}", transform=ax.get_xaxis_transform(),
                        fontsize=8, color="#212529", va="bottom")
        ax.set_ylabel("|e| [m]")
        ax.grid(alpha=0.25)
    axes[0, 0].set_ylim(0.0, top)
    axes[0, 0].set_xlim(0.0, t_max)
    axes[-1, 0].set_xlabel("time [s]")
    if undisturbed:
        handles = [Patch(color="#ced4da", label="undisturbed cases"),
                   Patch(color=_LEVEL_COLOURS[0], alpha=0.4, label="the level's cases")]
    else:
        handles = [Patch(color="#495057", alpha=0.3, label="the cases")]
    handles += [Line2D([], [], marker=m, color=c, mec="white", ls="none", ms=9, label=label)
                for label, m, c in _ENDS.values()]
    h = fig.get_figheight()
    fig.legend(handles=handles, loc="upper center", ncol=3, fontsize=8.5, frameon=False,
               bbox_to_anchor=(0.5, 1.0 - 0.55 / h))
    fig.suptitle(f"{title or 'campaign'}: position error |(e_x, e_y)| per fault level, and how each case ended",
                 fontsize=11, y=1.0 - 0.08 / h)
    fig.text(0.5, 1.0 - 0.4 / h, f"bands: from the smallest to the largest case, each case's largest "
             f"|e| in bins of {t_max / _PLOT_BINS:.2g} s; markers: where each case ended",
             ha="center", fontsize=8.5, color="#495057")
    fig.tight_layout(rect=(0, 0, 1, 1.0 - 0.95 / h))
    fig.savefig(dest, dpi=110)
    plt.close(fig)
    return Path(dest)
