"""``python -m skidsim.campaign``: the campaign's command line."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Optional, Sequence

from .spec import CampaignError, MODES, load_campaign
from .cluster import connect_scheduler
from .bench import bench
from .run import run_campaign


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m skidsim.campaign``: 0 if every case did what its fault level expects (by
    default: completed), 1 if not, 2 for a wrong campaign, 130 on Ctrl-C."""
    parser = argparse.ArgumentParser(
        prog="python -m skidsim.campaign",
        description="Run a fault-experiment campaign: every case of a grid (or random sample) of "
                    "base scenarios x faults x seeds x terrains as a `skidsim run`, several at "
                    "once, the cases that share a run up to a checkpoint forked from it; writes "
                    "DIR/outcomes.csv, DIR/campaign.png and DIR/cases/<case>/.")
    parser.add_argument("campaign", type=Path, help="the campaign file (TOML; see the skidsim.campaign docstring "
                        "or clients/python/README.md)")
    parser.add_argument("--out", type=Path, required=True,
                        help="output folder, new or empty: outcomes.csv, campaign.png, campaign.json, "
                        "cases/<case>/{scenario.toml,skidsim.log,run/}, bases/<group>/ (bases of forks "
                        "that are no case)")
    parser.add_argument("--jobs", type=int, default=None,
                        help="cases run at once (default: the campaign file's `jobs`, else the number of CPUs)")
    parser.add_argument("--skidsim", type=Path, default=None,
                        help="the skidsim binary (default: $SKIDSIM_BIN_DIR/skidsim, else the "
                        "workspace's target/release/skidsim, else on PATH)")
    parser.add_argument("--no-plot", action="store_true", help="do not draw campaign.png")
    parser.add_argument("--no-forks", action="store_true",
                        help="run every case from step 0 (by default the cases of a base scenario, "
                        "seed and terrain start from their undisturbed run's checkpoint before "
                        "their first fault: `skidsim resume BASE --at T`)")
    parser.add_argument("--mode", choices=MODES, default=None,
                        help="run the cases in this mode instead of the campaign file's")
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                        help="run the cases on this Dask scheduler's workers (pip install "
                        "'skidsim[cluster]'), each worker as many at once as it has threads; "
                        "--skidsim is then the binary's path on the workers")
    parser.add_argument("--bench", action="store_true",
                        help="print cases per hour: the campaign run locally without forks "
                        "(DIR/local-no-forks) and with them (DIR/local), and with forks on a Dask "
                        "cluster (DIR/cluster): --scheduler's, else two local workers started here")
    args = parser.parse_args(argv)
    client = None
    try:
        campaign = load_campaign(args.campaign)
        if args.mode is not None:
            try:
                campaign = dataclasses.replace(campaign, mode=args.mode)
            except CampaignError as e:
                raise CampaignError(f"--mode {args.mode}: {e}") from None
        if args.bench:
            bench(campaign, args.out, scheduler=args.scheduler, jobs=args.jobs, skidsim=args.skidsim)
            return 0
        if args.scheduler is not None:
            client = connect_scheduler(args.scheduler)
        result = run_campaign(campaign, args.out, jobs=args.jobs, skidsim=args.skidsim,
                              plot=not args.no_plot, client=client, forks=not args.no_forks)
    except (CampaignError, FileNotFoundError) as e:
        print(f"campaign: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("campaign: interrupted; every case's processes were killed", file=sys.stderr)
        return 130
    finally:
        if client is not None:
            client.close()
    bad = [o for o in result.outcomes if not o.as_expected]
    print(f"{len(result.outcomes) - len(bad)}/{len(result.outcomes)} cases as expected; "
          f"{result.outcomes_csv}" + (f", {result.plot}" if result.plot else ""))
    print("\n".join(result.fork_report()))
    for o in bad:
        print(f"  {o.case.name}: {o.describe()}", file=sys.stderr)
    return 0 if not bad else 1
