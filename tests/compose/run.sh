#!/usr/bin/env bash
# End-to-end test of the compose path a user takes (README.md, docs/compose.md), in a copy of the
# repository without anything built or ignored:
#   0. the copy: a clone of the committed HEAD (in CI, and whenever the working tree is clean),
#      else the working tree's files as git lists them (tracked and untracked, none it ignores),
#      owned by an unprivileged uid when the test runs as root (the output must become its);
#   1. docker/offline-bases.sh in it: stand-ins of the public base images where none exist;
#   2. `docker compose up` in it (v2 where present, else `docker-compose up`), exactly as the
#      README gives it, no variable set: it builds the images, makes the credentials, runs the
#      paper's disturbed experiment with its two Python clients and exits 0 with the result's
#      lines. Meanwhile tests/compose/host_client.py on the host, with the run's observer
#      credentials, reads the status through the published port and sees its injection dropped.
#      Checked: every container exited 0; the files are there and belong to the checkout's owner;
#      the digest equals `skidsim run --in-process scenarios/paper-disturbed.toml`'s and the
#      in-process replay of the run's events.json;
#   3. `docker compose build` again: the cached build;
#   4. `python -m skidsim.compose fault --kill plant@30 --hang controller@60` in it (run id
#      faults): both recovered, the run completed with the same digest, two restores;
#      summary.json's `restarts` is 2 (0 is the recorder's known gap under compose: a warning);
#  4b. `SKIDSIM_CONTROLLER_COMPONENT=pd_controller.py:PlatformPd docker compose up` (run id
#      component): the controller's container runs the Python component, and the digest equals
#      the host's distributed run of the same component with the run's events.json;
#   5. the same scenario and events by `skidsim run --secure` on the host, for the speed figure.
# It prints the times of the first build, the cached build and the run. Everything it started is
# torn down at the end, also on failure or interrupt; the copy is kept on failure or with --keep.
#
# Usage: tests/compose/run.sh [--clone | --worktree] [--fresh] [--keep]
#   --clone / --worktree  force the copy's kind (default: as above)
#   --fresh               remove the skidsim images, their build cache and the stand-ins first,
#                         so that the build is a first one
#   --keep                keep the temporary folder
# Environment: SKIDSIM_TEST_TIMEOUT  seconds a step may take (default 600; the first build 3600)
#              SKIDSIM_SPEED_STRICT=1  fail when compose is more than 20 % slower than local
# Needs: a Docker Engine, Compose, git, python3, target/release/skidsim (scripts/test builds it)
# and for step 4 a Python with the skidsim package and `docker` (.venv: scripts/lib/setup.sh).
set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
TIMEOUT=${SKIDSIM_TEST_TIMEOUT:-600}
COPY="" FRESH=0 KEEP=0
while [ $# -gt 0 ]; do
    case $1 in
        --clone) COPY=clone ;;
        --worktree) COPY=worktree ;;
        --fresh) FRESH=1 ;;
        --keep) KEEP=1 ;;
        -h|--help) sed -n '2,37p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
    shift
done

say() { echo "compose-test: $*" >&2; }
fail() { echo "compose-test: FAIL: $*" >&2; exit 1; }
now() { date +%s.%N; }
since() { python3 -c 'import sys, time; print(f"{time.time() - float(sys.argv[1]):.0f}")' "$1"; }
json() { python3 -c 'import json,sys; v=json.load(open(sys.argv[1])).get(sys.argv[2]); print("" if v is None else v)' "$1" "$2"; }
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
port_free() { python3 -c 'import socket,sys; s=socket.socket(); s.bind(("127.0.0.1", int(sys.argv[1])))' "$1" 2>/dev/null; }

if docker compose version >/dev/null 2>&1; then
    COMPOSE=(docker compose)
elif command -v docker-compose >/dev/null; then
    COMPOSE=(docker-compose)
else
    fail "neither 'docker compose' nor 'docker-compose' is available"
fi
docker info >/dev/null 2>&1 || fail "no Docker Engine answers"
command -v git >/dev/null || fail "git is needed"
SKIDSIM=${CARGO_TARGET_DIR:-$REPO/target}/release/skidsim
[ -x "$SKIDSIM" ] || fail "$SKIDSIM is missing (cargo build --release --workspace --bins)"
PY=python3
[ -x "$REPO/.venv/bin/python" ] && PY=$REPO/.venv/bin/python
"$PY" -c 'import skidsim.compose, docker, zenoh' 2>/dev/null \
    || fail "$PY lacks the skidsim package with its compose extra (scripts/lib/setup.sh: python_env)"

WORK=$(mktemp -d "${TMPDIR:-/tmp}/skidsim-compose-test.XXXXXX")
CLONE=$WORK/skidsim-ctest-$$
BG_PIDS=()
# Containers, networks of what was started in the copy (by the project's working folder, which
# both Compose versions label), whatever the project's name.
teardown() {
    local ids nets
    [ -f "$CLONE/compose.yaml" ] && (cd "$CLONE" && timeout 120 "${COMPOSE[@]}" down --remove-orphans --timeout 5 >/dev/null 2>&1)
    ids=$(docker ps -aq --filter "label=com.docker.compose.project.working_dir=$CLONE")
    [ -z "$ids" ] || timeout 60 docker rm -f $ids >/dev/null 2>&1
    nets=$(docker network ls -q --filter "label=com.docker.compose.project.working_dir=$CLONE" 2>/dev/null)
    [ -z "$nets" ] || timeout 60 docker network rm $nets >/dev/null 2>&1
    return 0
}
cleanup() {
    local rc=$? pid
    trap - EXIT INT TERM
    set +e
    for pid in "${BG_PIDS[@]}"; do kill "$pid" 2>/dev/null; done
    teardown
    if [ $rc = 0 ] && [ $KEEP = 0 ]; then rm -rf "$WORK"; else say "kept $WORK"; fi
    if [ $rc = 0 ]; then say "PASS"; else say "exit $rc"; fi
    exit $rc
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# 0. the copy
if [ -z "$COPY" ]; then
    if [ -n "${CI:-}" ] || [ -z "$(git -C "$REPO" status --porcelain)" ]; then COPY=clone; else COPY=worktree; fi
fi
if [ $COPY = clone ]; then
    timeout 300 git clone --quiet --no-hardlinks "$REPO" "$CLONE" || fail "git clone failed"
    say "a clone of $(git -C "$CLONE" rev-parse --short HEAD) in $CLONE"
else
    mkdir -p "$CLONE"
    (cd "$REPO" && git ls-files -z -co --exclude-standard | python3 -c '
import os, shutil, sys
dest = sys.argv[1]
for p in sys.stdin.buffer.read().split(b"\0"):
    p = p.decode()
    if p and os.path.lexists(p):
        os.makedirs(os.path.join(dest, os.path.dirname(p)), exist_ok=True)
        shutil.copy2(p, os.path.join(dest, p), follow_symlinks=False)
' "$CLONE") || fail "copying the working tree failed"
    say "the working tree (uncommitted changes included, nothing ignored) in $CLONE"
fi
OWNER=$(stat -c %u:%g "$REPO")
if [ "$(id -u)" = 0 ]; then
    OWNER=4242:4242
    chown -R "$OWNER" "$CLONE"
fi
compose() { (cd "$CLONE" && timeout "$TIMEOUT" "${COMPOSE[@]}" "$@"); }
container() { # service: its container in the copy's project
    docker ps -aq --filter "label=com.docker.compose.project.working_dir=$CLONE" \
        --filter "label=com.docker.compose.service=$1" | head -n 1
}
state() { docker inspect -f "$2" "$(container "$1")"; }
seconds_between() { # two RFC 3339 times of docker inspect
    python3 -c '
import sys
from datetime import datetime
t = [datetime.fromisoformat(s[:26].rstrip("Z") if "." in s else s.rstrip("Z")) for s in sys.argv[1:]]
print(f"{(t[1] - t[0]).total_seconds():.0f}")' "$1" "$2"
}

if [ $FRESH = 1 ]; then
    say "removing the skidsim images, their build cache and the base stand-ins (--fresh)"
    for filter in reference=skidsim/services reference=skidsim/python label=org.skidsim.image=build \
            label=org.skidsim.image=offline-base; do
        imgs=$(docker image ls -aq --filter "$filter" | sort -u)
        [ -z "$imgs" ] || timeout 300 docker image rm -f $imgs >/dev/null 2>&1 || true
    done
fi

# Images left by an earlier build would be used as they are: `up` builds only missing images,
# and a fresh clone on a fresh machine has none. Untagged (their layers stay in the build cache),
# so that `up` builds them from this clone, fast where nothing changed.
for image in skidsim/services skidsim/python; do
    docker image rm --no-prune "$image:${SKIDSIM_IMAGE_TAG:-local}" >/dev/null 2>&1 || true
done

# 1. the base images
t=$(now)
timeout 1800 "$CLONE/docker/offline-bases.sh" || fail "docker/offline-bases.sh failed"
BASES_SECONDS=$(since "$t")

# The references: the in-process disturbed run.
mkdir -p "$WORK/ref"
timeout "$TIMEOUT" "$SKIDSIM" run --in-process --quiet --out "$WORK/ref/disturbed" "$REPO/scenarios/paper-disturbed.toml" \
    >"$WORK/ref/disturbed.log" 2>&1 || fail "skidsim run --in-process paper-disturbed failed"
REF_DIGEST=$(json "$WORK/ref/disturbed/summary.json" digest)
REF_RATE=$(json "$WORK/ref/disturbed/summary.json" steps_per_second)

# 2. `docker compose up`, as the README says
if ! port_free 7447; then
    export SKIDSIM_HOST_PORT
    SKIDSIM_HOST_PORT=$(free_port)
    say "port 7447 is taken here: SKIDSIM_HOST_PORT=$SKIDSIM_HOST_PORT"
fi
PORT=${SKIDSIM_HOST_PORT:-7447}
OUT=$CLONE/out/compose/compose
say "run 1: '${COMPOSE[*]} up' in the copy (builds the images first)"
t_up=$(now)
(cd "$CLONE" && timeout 3600 "${COMPOSE[@]}" up --no-color) >"$WORK/up.log" 2>&1 &
UP_PID=$!
BG_PIDS+=("$UP_PID")
# The host client, once the time-master runs (after the build).
(
    deadline=$(( $(date +%s) + 3600 ))
    until [ -n "$(container time-master)" ] && [ "$(state time-master '{{.State.Status}}')" != created ]; do
        [ "$(date +%s)" -lt $deadline ] || exit 1
        kill -0 "$UP_PID" 2>/dev/null || exit 1
        sleep 0.5
    done
    timeout 120 "$PY" "$HERE/host_client.py" --endpoint "tcp/127.0.0.1:$PORT" --run-id compose --timeout 90 \
        --credentials "$CLONE/out/compose-credentials/observer" --try-inject
) >"$WORK/host-client.out" 2>"$WORK/host-client.log" &
CLIENT_PID=$!
BG_PIDS+=("$CLIENT_PID")
up_rc=0
wait "$UP_PID" || up_rc=$?
[ $up_rc != 124 ] || fail "run 1: compose up did not end within 3600 s"
client_rc=0
wait "$CLIENT_PID" || client_rc=$?
if [ $up_rc != 0 ]; then
    tail -n 40 "$WORK/up.log" >&2
    fail "run 1: compose up exited $up_rc"
fi
UP_SECONDS=$(since "$t_up")
grep -q "run compose completed: .* digest $REF_DIGEST" "$WORK/up.log" \
    || { tail -n 20 "$WORK/up.log" >&2; fail "run 1: the result's line with digest $REF_DIGEST is not in compose up's output"; }
grep -q "results in ./out/compose/compose" "$WORK/up.log" || fail "run 1: the result does not say where the files are"
[ $client_rc = 0 ] || { cat "$WORK/host-client.log" >&2; fail "run 1: the host client failed (exit $client_rc)"; }
say "run 1: host client: $(cat "$WORK/host-client.out"); $(grep -m1 injection "$WORK/host-client.log" || true)"
for s in credentials time-master plant controller trajectory recorder terrain noise result; do
    [ -n "$(container "$s")" ] || fail "run 1: service $s has no container"
    read -r status code oom < <(state "$s" '{{.State.Status}} {{.State.ExitCode}} {{.State.OOMKilled}}')
    if [ "$status" != exited ] || [ "$code" != 0 ] || [ "$oom" != false ]; then
        docker logs --tail 20 "$(container "$s")" >&2 || true
        fail "run 1: service $s: status $status, exit code $code, OOM killed $oom"
    fi
done
for f in events.json summary.json samples.csv path.png; do
    [ -s "$OUT/$f" ] || fail "run 1: no $f in $OUT"
    [ "$(stat -c %u:%g "$OUT/$f")" = "$OWNER" ] || fail "run 1: $OUT/$f belongs to $(stat -c %u:%g "$OUT/$f"), not the checkout's owner $OWNER"
done
DIGEST=$(json "$OUT/summary.json" digest)
[ "$DIGEST" = "$REF_DIGEST" ] || fail "run 1: compose digest $DIGEST != paper-disturbed.toml in-process $REF_DIGEST"
timeout "$TIMEOUT" "$SKIDSIM" run --in-process --quiet --events "$OUT/events.json" --out "$WORK/ref/replay" \
    "$REPO/scenarios/paper-clients.toml" >"$WORK/ref/replay.log" 2>&1 || fail "the in-process replay of events.json failed"
[ "$(json "$WORK/ref/replay/summary.json" digest)" = "$DIGEST" ] || fail "run 1: the in-process replay of its events.json differs"
COMPOSE_RATE=$(json "$OUT/summary.json" steps_per_second)
FIRST_BUILD=$(seconds_between "$(python3 -c 'import datetime,sys; print(datetime.datetime.fromtimestamp(float(sys.argv[1]), datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%f"))' "$t_up")" \
    "$(state credentials '{{.State.StartedAt}}')")
RUN_SECONDS=$(seconds_between "$(state credentials '{{.State.StartedAt}}')" "$(state result '{{.State.FinishedAt}}')")
say "run 1: completed, every container exited 0, digest $DIGEST = paper-disturbed.toml in-process; files owned by $OWNER"
(cd "$CLONE" && timeout 120 "${COMPOSE[@]}" down --timeout 5 >/dev/null 2>&1) || fail "compose down failed"

# 3. the cached build
t=$(now)
compose build >"$WORK/build2.log" 2>&1 || { tail -n 20 "$WORK/build2.log" >&2; fail "compose build (cached) failed"; }
CACHED_BUILD=$(since "$t")

# 4. a kill and a hang from Python, each recovered
say "run 2: python -m skidsim.compose fault --kill plant@30 --hang controller@60 (run id faults)"
FAULT_OUT=$CLONE/out/compose/faults
rc=0
(cd "$CLONE" && SKIDSIM_RUN_ID=faults timeout "$TIMEOUT" "$PY" -m skidsim.compose fault \
    --kill plant@30 --hang controller@60 --log "$WORK/faults-up.log" --json "$WORK/faults.json" \
    --timeout "$TIMEOUT") 2>"$WORK/faults.log" || rc=$?
cat "$WORK/faults.log" >&2
[ $rc = 0 ] || { tail -n 30 "$WORK/faults-up.log" >&2; fail "run 2: the fault experiment exited $rc"; }
read -r restores recovered < <(python3 -c '
import json, sys
r = json.load(open(sys.argv[1]))
print(r["restores"], sum(1 for f in r["faults"] if f["recovered"]))' "$WORK/faults.json")
[ "$restores" = 2 ] && [ "$recovered" = 2 ] || fail "run 2: $recovered of 2 faults recovered, $restores restore(s)"
FAULT_DIGEST=$(json "$FAULT_OUT/summary.json" digest)
[ "$FAULT_DIGEST" = "$REF_DIGEST" ] || fail "run 2: digest $FAULT_DIGEST != the unfaulted $REF_DIGEST"
grep -q "went back to a checkpoint 2 time" <(docker logs "$(container time-master)" 2>&1) \
    || fail "run 2: the time-master's log does not show the 2 restores"
RESTARTS=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["network"].get("restarts", ""))' "$FAULT_OUT/summary.json")
[ "$RESTARTS" = 2 ] || fail "run 2: summary.json says restarts ${RESTARTS:-(none)}, the run made 2"
say "run 2: summary.json counts the 2 restarts"
say "run 2: kill and hang recovered, digest $FAULT_DIGEST = the unfaulted run's"
teardown

# 4b. a Python component in the controller's place (docs/compose.md, Python components)
COMPONENT=pd_controller.py:PlatformPd
say "run 3: SKIDSIM_CONTROLLER_COMPONENT=$COMPONENT compose up (run id component)"
COMPONENT_OUT=$CLONE/out/compose/component
rc=0
(cd "$CLONE" && SKIDSIM_RUN_ID=component SKIDSIM_CONTROLLER_COMPONENT=$COMPONENT \
    timeout "$TIMEOUT" "${COMPOSE[@]}" up --no-color) >"$WORK/component-up.log" 2>&1 || rc=$?
[ $rc = 0 ] || { tail -n 40 "$WORK/component-up.log" >&2; fail "run 3: compose up exited $rc"; }
grep -q "the controller is the Python component $COMPONENT" <(docker logs "$(container controller)" 2>&1) \
    || fail "run 3: the controller's container did not run the component"
[ "$(state controller '{{.State.ExitCode}}')" = 0 ] || fail "run 3: the component's container exited $(state controller '{{.State.ExitCode}}')"
COMPONENT_DIGEST=$(json "$COMPONENT_OUT/summary.json" digest)
[ -n "$COMPONENT_DIGEST" ] || fail "run 3: no digest in $COMPONENT_OUT/summary.json"
# The same component and events on the host, distributed: the same digest.
timeout "$TIMEOUT" "$SKIDSIM" run --quiet --events "$COMPONENT_OUT/events.json" --out "$WORK/ref/component" \
    --controller "$REPO/clients/python/examples/$COMPONENT" --python "$PY" \
    "$REPO/scenarios/paper-clients.toml" >"$WORK/ref/component.log" 2>&1 \
    || { tail -n 5 "$WORK/ref/component.log" >&2; fail "run 3: the host run of the component failed"; }
[ "$(json "$WORK/ref/component/summary.json" digest)" = "$COMPONENT_DIGEST" ] \
    || fail "run 3: compose's digest $COMPONENT_DIGEST != the host run's of the same component and events"
say "run 3: the component ran under compose, digest $COMPONENT_DIGEST = the host run's"
teardown

# 5. the local distributed run, secured as compose's is, for the speed figure
LOCAL_RATE=""
if timeout "$TIMEOUT" "$SKIDSIM" run --quiet --secure --events "$OUT/events.json" --out "$WORK/local" \
        "$REPO/scenarios/paper-clients.toml" >"$WORK/local.log" 2>&1; then
    LOCAL_RATE=$(json "$WORK/local/summary.json" steps_per_second)
else
    tail -n 3 "$WORK/local.log" >&2
    say "WARNING: the local secured run (skidsim run --secure) failed: no speed comparison"
fi

say "$(printf '%-34s %10s' 'run (paper-disturbed)' steps/s)"
say "$(printf '%-34s %10.0f' in-process "$REF_RATE")"
[ -z "$LOCAL_RATE" ] || say "$(printf '%-34s %10.0f' 'local distributed, secured' "$LOCAL_RATE")"
say "$(printf '%-34s %10.0f' 'compose, secured' "$COMPOSE_RATE")"
say "base stand-ins (docker/offline-bases.sh): $BASES_SECONDS s"
say "first build (compose up to the first container): $FIRST_BUILD s; cached build (compose build): $CACHED_BUILD s"
say "the run (first container to the result's end): $RUN_SECONDS s; compose up in all: $UP_SECONDS s"
if [ -n "$LOCAL_RATE" ]; then
    ratio=$(python3 -c 'import sys; print(f"{float(sys.argv[1]) / float(sys.argv[2]):.2f}")' "$COMPOSE_RATE" "$LOCAL_RATE")
    say "compose / local distributed speed, both secured: $ratio (goal >= 0.80)"
    if ! python3 -c 'import sys; sys.exit(0 if float(sys.argv[1]) >= 0.8 else 1)' "$ratio"; then
        [ "${SKIDSIM_SPEED_STRICT:-0}" = 1 ] && fail "compose is more than 20 % slower than the local distributed run"
        say "WARNING: compose is more than 20 % slower than the local distributed run"
    fi
fi
