"""A client outside the compose network: connects to the time-master's published port and asks
the run's status queryable (skidsim/<run>/status, JSON) until the run is running or over.

Usage: python3 host_client.py --endpoint tcp/127.0.0.1:7447 --run-id ID [--timeout 60]
Prints the last status as one JSON line; exit 0 when the run answered as running or finished,
1 otherwise. Used by tests/compose/run.sh; needs eclipse-zenoh.
"""

import argparse
import json
import sys
import time

import zenoh


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--endpoint", required=True)
    ap.add_argument("--run-id", required=True)
    ap.add_argument("--timeout", type=float, default=60.0)
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([args.endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    deadline = time.monotonic() + args.timeout
    last = None
    while True:  # the time-master may not listen yet
        try:
            session = zenoh.open(conf)
            break
        except zenoh.ZError as e:
            if time.monotonic() > deadline:
                print(f"host client: cannot connect to {args.endpoint}: {e}", file=sys.stderr)
                return 1
            time.sleep(0.5)
    with session:
        key = f"skidsim/{args.run_id}/status"
        while time.monotonic() < deadline:
            for reply in session.get(key, timeout=2.0):
                if reply.ok is not None:
                    last = json.loads(reply.ok.payload.to_bytes())
                    break
            if last is not None and last.get("phase") in ("running", "finished", "failed"):
                break
            time.sleep(0.2)
    if last is None:
        print(f"host client: no answer on {key} via {args.endpoint}", file=sys.stderr)
        return 1
    print(json.dumps({k: last.get(k) for k in ("run", "phase", "failure", "steps", "granted")}))
    return 0 if last.get("phase") in ("running", "finished") else 1


if __name__ == "__main__":
    sys.exit(main())
