#!/usr/bin/env python3
"""One client of the paper's disturbed experiment (section 6.2), joining a running network.

The run's scenario (scenarios/paper-clients.toml) has neither the terrain change nor the noise:
two of these clients bring them, each a blocking federate that injects at an exact step before
the run gets there, so the run is deterministic and equals scenarios/paper-disturbed.toml.

    experiment_client.py terrain --endpoint tcp/time-master:7447 --run-id compose
    experiment_client.py noise   --endpoint tcp/time-master:7447 --run-id compose

``terrain`` injects a = (0.6, 0.4) at t = 40 s; ``noise`` injects σ = 0.1 on eta1, eta2 and
eta3r (seeds 61, 62, 63) from step 0. Used by compose.yaml; the time-master must list the
client as NAME=federate among its participants.
"""

from __future__ import annotations

import argparse
import os
import sys

from skidsim import Federate

NOISE = [("eta1", 0.1, 61), ("eta2", 0.1, 62), ("eta3r", 0.1, 63)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["terrain", "noise"], help="what this client injects")
    ap.add_argument("--endpoint", required=True, help="the time-master's Zenoh endpoint")
    ap.add_argument("--run-id", required=True)
    ap.add_argument("--name", help="the federate's name [default: WHAT]")
    ap.add_argument("--listen", default="tcp/0.0.0.0:0",
                    help="where this client listens (reachable by the other peers)")
    ap.add_argument("--credentials", default=os.environ.get("SKIDSIM_CREDENTIALS"),
                    help="a secured run: this federate's credentials folder "
                         "[default: $SKIDSIM_CREDENTIALS]")
    args = ap.parse_args()
    with Federate(args.name or args.what, args.run_id, args.endpoint, listen=(args.listen,),
                  credentials=args.credentials) as fed:
        if args.what == "terrain":
            step = fed.inject_terrain(0.6, 0.4, at_time=40.0)
            print(f"terrain change to a = (0.6, 0.4) at step {step}", flush=True)
        else:
            for channel, sigma, seed in NOISE:
                step = fed.inject_noise(channel, sigma, seed, at_step=0)
                print(f"noise on {channel}: sigma {sigma}, seed {seed}, from step {step}", flush=True)
        fed.advance_to(fed.steps)
    print(f"run of {fed.steps} steps done, digest {fed.final_digest}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
