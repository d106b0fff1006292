"""A client outside the compose network: connects to the time-master's published port and asks
the run's status queryable (skidsim/<run>/status, JSON) until the run is running or over.

Usage: python3 host_client.py --endpoint tcp/127.0.0.1:7447 --run-id ID [--timeout 60]
                              [--credentials DIR/observer] [--try-inject]
Prints the last status as one JSON line; exit 0 when the run answered as running or finished,
1 otherwise. With --try-inject (a secured run, observer credentials) it also sends an injection,
which the run's access control must drop: exit 1 if the time-master answers it. Used by
tests/compose/run.sh; needs eclipse-zenoh (and the skidsim package for --credentials).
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
    ap.add_argument("--credentials", help="a secured run: this client's credentials folder")
    ap.add_argument("--try-inject", action="store_true",
                    help="also send an injection, which must get no answer")
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    endpoint = args.endpoint
    if args.credentials:
        from skidsim.net import secure_settings

        endpoint = endpoint.replace("tcp/", "tls/", 1)
        for key, value in secure_settings(args.credentials):
            conf.insert_json5(key, value)
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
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
        if args.try_inject and last is not None and last.get("phase") == "running":
            request = b'{"event": {"noise": {"channel": "eta1", "sigma": 0.5, "seed": 1}}}'
            answers = [r for r in session.get(f"skidsim/{args.run_id}/inject", payload=request,
                                               timeout=3.0)]
            if answers:
                print("host client: the run answered an injection it must refuse", file=sys.stderr)
                return 1
            print("host client: injection refused (no answer), as the access control requires",
                  file=sys.stderr)
    if last is None:
        print(f"host client: no answer on {key} via {args.endpoint}", file=sys.stderr)
        return 1
    print(json.dumps({k: last.get(k) for k in ("run", "phase", "failure", "steps", "granted")}))
    return 0 if last.get("phase") in ("running", "finished") else 1


if __name__ == "__main__":
    sys.exit(main())
