#!/usr/bin/env bash
# End-to-end test of compose.yaml. Builds the images from nothing (docker/build-images.sh), then
#   1. runs a scenario under docker compose (its own project name, run id, host port, output
#      folder and credentials, made for its participants by `skidsim credentials` in the test's
#      temporary folder), while a client on the host with observer credentials asks the run's
#      status through the published port and sees its injection refused;
#   2. runs the Python package's terrain-change example from the host against a second compose
#      project: a federate that injects the paper's terrain change into the running experiment;
#   3. kills the plant's, controller's and trajectory's containers in turn mid-run (docker kill)
#      and starts each again: the run (the paper's, made 300 s long) recovers from its last
#      checkpoint each time;
# and checks for each run that `up --exit-code-from time-master` returned 0, every container
# exited 0, and the recorder's digest (summary.json) equals the in-process digest of the same
# scenario replaying the run's event log (so injected events count). It prints steps per second
# in-process, for the local distributed run (`skidsim run`, the same services on loopback) and
# under compose. Everything it started is torn down at the end, also on failure or interrupt.
#
# Usage: tests/compose/run.sh [--scenario NAME] [--fresh] [--no-build] [--no-inject] [--keep]
#   --scenario NAME  a scenario of scenarios/ for run 1 (default $SKIDSIM_SCENARIO or paper-clients:
#                    the disturbed experiment with its terrain change and noise injected by the
#                    compose file's Python clients)
#   --fresh          remove the skidsim images first and rebuild the base images too
#   --no-build       use the images and binaries that exist
#   --no-inject      skip run 2 (the host client's injection)
#   --keep           keep the output folder (default: removed on success)
# Environment: SKIDSIM_TEST_TIMEOUT    seconds one run may take (default 600)
#              SKIDSIM_SPEED_STRICT=1  fail when compose is more than 20 % slower than local
set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
SCENARIO=${SKIDSIM_SCENARIO:-paper-clients}
FRESH=0 BUILD=1 INJECT=1 KEEP=0
TIMEOUT=${SKIDSIM_TEST_TIMEOUT:-600}
TAG=${SKIDSIM_IMAGE_TAG:-local}
export SKIDSIM_IMAGE_TAG=$TAG

while [ $# -gt 0 ]; do
    case $1 in
        --scenario) [ $# -ge 2 ] || { echo "--scenario needs a name" >&2; exit 2; }; SCENARIO=$2; shift ;;
        --scenario=*) SCENARIO=${1#--scenario=} ;;
        --fresh) FRESH=1 ;;
        --no-build) BUILD=0 ;;
        --no-inject) INJECT=0 ;;
        --keep) KEEP=1 ;;
        -h|--help) sed -n '2,23p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
    shift
done

say() { echo "compose-test: $*" >&2; }
fail() { echo "compose-test: FAIL: $*" >&2; exit 1; }
elapsed() { echo $(( $(date +%s) - $1 )); }

[ -f "$REPO/scenarios/$SCENARIO.toml" ] || fail "no scenario $REPO/scenarios/$SCENARIO.toml"
if docker compose version >/dev/null 2>&1; then
    COMPOSE=(docker compose)
elif command -v docker-compose >/dev/null; then
    COMPOSE=(docker-compose)
else
    fail "neither 'docker compose' nor 'docker-compose' is available"
fi
command -v python3 >/dev/null || fail "python3 is needed"
SKIDSIM=${CARGO_TARGET_DIR:-$REPO/target}/release/skidsim
WORK=$(mktemp -d "${TMPDIR:-/tmp}/skidsim-compose-test.XXXXXX")
PROJECTS=()    # compose projects to tear down
BG_PIDS=()     # background commands to stop

compose() { # project, compose arguments...
    local p=$1; shift
    timeout 120 "${COMPOSE[@]}" -f "$REPO/compose.yaml" -p "$p" "$@"
}
teardown() { # project
    local p=$1 ids nets
    timeout 120 "${COMPOSE[@]}" -f "$REPO/compose.yaml" -p "$p" down -v --remove-orphans --timeout 5 >/dev/null 2>&1
    # Whatever compose did not remove (a killed `up`, a broken compose file).
    ids=$(docker ps -aq --filter "label=com.docker.compose.project=$p")
    [ -z "$ids" ] || timeout 60 docker rm -f $ids >/dev/null 2>&1
    nets=$(docker network ls -q --filter "label=com.docker.compose.project=$p")
    [ -z "$nets" ] || timeout 60 docker network rm $nets >/dev/null 2>&1
    return 0
}
cleanup() {
    local rc=$? p pid
    trap - EXIT INT TERM
    set +e
    for pid in "${BG_PIDS[@]}"; do kill "$pid" 2>/dev/null; done
    for p in "${PROJECTS[@]}"; do say "tearing down project $p"; teardown "$p"; done
    if [ $rc = 0 ] && [ $KEEP = 0 ]; then rm -rf "$WORK"; else say "output kept in $WORK"; fi
    if [ $rc = 0 ]; then say "PASS"; else say "exit $rc"; fi
    exit $rc
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM
# compose.yaml needs the credentials folder for any command; each run sets its own for `up`.
export SKIDSIM_CREDENTIALS_DIR=$WORK/no-credentials
COMPOSE_PARTICIPANTS=plant=plant,controller=controller,trajectory=trajectory,recorder=recorder,terrain=federate,noise=federate

json() { python3 -c 'import json,sys; v=json.load(open(sys.argv[1])).get(sys.argv[2]); print("" if v is None else v)' "$1" "$2"; }
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }

# 0. images (and the host binaries, for the reference runs)
BUILD_SECONDS=""
if [ $BUILD = 1 ]; then
    t=$(date +%s)
    args=(--tag "$TAG")
    if [ $FRESH = 1 ]; then
        say "removing the skidsim images (--fresh)"
        # Images built from docker/*.Dockerfile (also untagged ones) before their bases.
        for filter in "label=org.skidsim.image=services" "label=org.skidsim.image=python" \
                "reference=skidsim/services" "reference=skidsim/python" "reference=skidsim/*"; do
            imgs=$(docker image ls -aq --filter "$filter" | sort -u)
            [ -z "$imgs" ] || timeout 300 docker image rm -f $imgs >/dev/null || fail "could not remove the images ($filter)"
        done
        args+=(--force-base)
    fi
    timeout 3600 "$REPO/docker/build-images.sh" "${args[@]}" || fail "docker/build-images.sh failed"
    BUILD_SECONDS=$(elapsed "$t")
    say "images built in $BUILD_SECONDS s"
fi
for i in services python; do
    docker image inspect "skidsim/$i:$TAG" >/dev/null 2>&1 || fail "image skidsim/$i:$TAG missing (run without --no-build)"
done
[ -x "$SKIDSIM" ] || fail "$SKIDSIM missing (run without --no-build)"

# compose_run NAME SCENARIO_DIR SCENARIO CLIENT_FN SERVICES...
# Runs `up --exit-code-from time-master` for the services in the background, calls CLIENT_FN
# (a client on the host, given the endpoint and run id) while it runs, and checks the end.
# Sets RUN_OUT (the run's output folder) and RUN_SECONDS.
compose_run() {
    local name=$1 dir=$2 scenario=$3 client=$4; shift 4
    local project=skidsim-test-$$-$name run_id port t up_pid up_rc=0
    run_id=ctest-$name-$$-$(date +%s)
    local services=("$@") s ids id status code oom bad=0 client_rc=0
    port=$(free_port)
    RUN_OUT=$WORK/$name/$run_id
    mkdir -p "$RUN_OUT"
    # The run's credentials, for its participants, outside the repository (removed with $WORK).
    "$SKIDSIM" credentials "$WORK/$name/credentials" --days 1 \
        --participants "${SKIDSIM_PARTICIPANTS:-$COMPOSE_PARTICIPANTS}" >/dev/null \
        || fail "run '$name': skidsim credentials failed"
    PROJECTS+=("$project")
    say "run '$name': project $project, run id $run_id, scenario $dir/$scenario.toml, host port $port"
    t=$(date +%s)
    SKIDSIM_RUN_ID=$run_id SKIDSIM_SCENARIO_DIR=$dir SKIDSIM_SCENARIO=$scenario \
        SKIDSIM_OUT_ROOT=$WORK/$name SKIDSIM_HOST_PORT=$port SKIDSIM_CREDENTIALS_DIR=$WORK/$name/credentials \
        timeout "$TIMEOUT" "${COMPOSE[@]}" -f "$REPO/compose.yaml" -p "$project" up --no-color \
        --exit-code-from time-master "${services[@]}" >"$WORK/$name/compose-up.log" 2>&1 &
    up_pid=$!
    BG_PIDS+=("$up_pid")
    "$client" "tcp/127.0.0.1:$port" "$run_id" "$WORK/$name" || client_rc=$?
    wait "$up_pid" || up_rc=$?
    RUN_SECONDS=$(elapsed "$t")
    for s in "${services[@]}"; do
        for id in $(compose "$project" ps -q "$s" 2>/dev/null); do
            timeout 60 docker logs -t "$id" >"$WORK/$name/$s.log" 2>&1 || true
        done
    done
    if [ $up_rc != 0 ]; then
        tail -n 40 "$WORK/$name/compose-up.log" >&2
        [ $up_rc = 124 ] && fail "run '$name' did not end within $TIMEOUT s"
        fail "run '$name': docker compose up exited $up_rc (the time-master's status)"
    fi
    [ $client_rc = 0 ] || fail "run '$name': the client on the host failed (exit $client_rc)"
    for s in "${services[@]}"; do
        ids=$(compose "$project" ps -q "$s" 2>/dev/null)
        [ -n "$ids" ] || { say "service $s has no container"; bad=1; continue; }
        for id in $ids; do
            read -r status code oom < <(docker inspect -f '{{.State.Status}} {{.State.ExitCode}} {{.State.OOMKilled}}' "$id")
            if [ "$status" != exited ] || [ "$code" != 0 ] || [ "$oom" != false ]; then
                say "service $s: status $status, exit code $code, OOM killed $oom"
                tail -n 20 "$WORK/$name/$s.log" >&2 || true
                bad=1
            fi
        done
    done
    [ $bad = 0 ] || fail "run '$name': not every container exited cleanly"
    say "run '$name': completed in $RUN_SECONDS s (compose up to exit); every container exited 0: ${services[*]}"
    teardown "$project"
    [ -s "$RUN_OUT/events.json" ] || fail "run '$name': the time-master wrote no event log"
    [ -s "$RUN_OUT/summary.json" ] || fail "run '$name': the recorder wrote no summary.json"
    [ -s "$RUN_OUT/samples.csv" ] || fail "run '$name': the recorder wrote no samples.csv"
    ls "$RUN_OUT"/*.png >/dev/null 2>&1 || fail "run '$name': the recorder wrote no plots"
}

# reference NAME SCENARIO_FILE EVENTS: the in-process digest and speed, replaying EVENTS
reference() {
    timeout "$TIMEOUT" "$SKIDSIM" run --in-process --quiet --events "$3" --out "$WORK/$1/in-process" "$2" \
        >"$WORK/$1/in-process.log" 2>&1 || { tail -n 20 "$WORK/$1/in-process.log" >&2; fail "skidsim run --in-process failed"; }
    REF_DIGEST=$(json "$WORK/$1/in-process/summary.json" digest)
    REF_RATE=$(json "$WORK/$1/in-process/summary.json" steps_per_second)
}
check_digest() { # name
    local digest
    digest=$(json "$RUN_OUT/summary.json" digest)
    [ -n "$digest" ] || fail "run '$1': summary.json has no digest"
    [ "$digest" = "$REF_DIGEST" ] || fail "run '$1': compose digest $digest != in-process $REF_DIGEST"
    grep -q "digest $REF_DIGEST" "$WORK/$1/time-master.log" \
        || say "WARNING: run '$1': the time-master's log does not show digest $REF_DIGEST"
    say "run '$1': digest matches the in-process run: $REF_DIGEST"
}

# A Python client on the host: host Python if it has eclipse-zenoh and numpy and the package's own
# source, on PYTHONPATH, has its native module (an editable install compiled it there:
# scripts/lib/setup.sh), else the Python image on the host's network (it has the package).
if PYTHONPATH=$REPO/clients/python/src python3 -c 'import zenoh, numpy, skidsim._native' 2>/dev/null; then
    HOST_PY=(env "PYTHONPATH=$REPO/clients/python/src${PYTHONPATH:+:$PYTHONPATH}" python3)
else
    HOST_PY=(docker run --rm --network host -v "$HERE:$HERE:ro" -v "$REPO/clients/python:$REPO/clients/python:ro" -v "$WORK:$WORK:ro"
             "skidsim/python:$TAG" python)
fi

# Run 1: the scenario, all services of compose.yaml; the client, an observer, reads the status
# and tries to inject, which the run's access control must refuse.
status_client() { # endpoint, run id, dir
    local answer
    answer=$(timeout 120 "${HOST_PY[@]}" "$HERE/host_client.py" --endpoint "$1" --run-id "$2" --timeout 90 \
            --credentials "$3/credentials/observer" --try-inject 2>"$3/host-client.log") \
        || { cat "$3/host-client.log" >&2; say "the host client could not reach the run through $1"; return 1; }
    say "host client via $1: $answer; $(grep -m1 'injection' "$3/host-client.log")"
}
mkdir -p "$WORK/run1"
mapfile -t SERVICES < <(compose skidsim-test-$$-config config --services)
[ ${#SERVICES[@]} -gt 0 ] || fail "compose config lists no services"
compose_run run1 "$REPO/scenarios" "$SCENARIO" status_client "${SERVICES[@]}"
RUN1_OUT=$RUN_OUT RUN1_SECONDS=$RUN_SECONDS
reference run1 "$REPO/scenarios/$SCENARIO.toml" "$RUN1_OUT/events.json"
check_digest run1
if [ "$SCENARIO" = paper-clients ]; then
    # The clients' injections make it the paper's disturbed run, to the bit.
    timeout "$TIMEOUT" "$SKIDSIM" run --in-process --quiet --out "$WORK/run1/disturbed" "$REPO/scenarios/paper-disturbed.toml" \
        >"$WORK/run1/disturbed.log" 2>&1 || fail "skidsim run --in-process paper-disturbed failed"
    DISTURBED=$(json "$WORK/run1/disturbed/summary.json" digest)
    [ "$DISTURBED" = "$REF_DIGEST" ] || fail "run 'run1': digest $REF_DIGEST != paper-disturbed.toml in-process $DISTURBED"
    say "run 'run1': the clients' injections give paper-disturbed.toml's digest"
fi
COMPOSE_RATE=$(json "$RUN1_OUT/summary.json" steps_per_second)
RUN1_REF_RATE=$REF_RATE RUN1_DIGEST=$REF_DIGEST

# The local distributed run of the same scenario and events, for the speed comparison only (its
# correctness is the distributed tests' business): a failure here is a warning.
mkdir -p "$WORK/local"
LOCAL_RATE=""
if timeout "$TIMEOUT" "$SKIDSIM" run --quiet --events "$RUN1_OUT/events.json" --out "$WORK/local/out" \
        "$REPO/scenarios/$SCENARIO.toml" >"$WORK/local/run.log" 2>&1; then
    LOCAL_RATE=$(json "$WORK/local/out/summary.json" steps_per_second)
    LOCAL_DIGEST=$(json "$WORK/local/out/summary.json" digest)
    [ "$LOCAL_DIGEST" = "$RUN1_DIGEST" ] \
        || say "WARNING: local distributed digest $LOCAL_DIGEST != in-process $RUN1_DIGEST"
else
    tail -n 3 "$WORK/local/run.log" >&2
    say "WARNING: the local distributed run (skidsim run) failed: no speed comparison"
fi

# Run 2: a federate on the host injects the paper's terrain change into a running experiment
# whose scenario has none (the Python package's example).
EXAMPLES=$REPO/clients/python/examples
if [ $INJECT = 1 ] && [ -f "$EXAMPLES/terrain_change.py" ] && [ -f "$EXAMPLES/paper-no-terrain-change.toml" ]; then
    inject_client() { # endpoint, run id, dir
        timeout "$TIMEOUT" "${HOST_PY[@]}" "$EXAMPLES/terrain_change.py" --endpoint "$1" --run-id "$2" --name injector \
            --credentials "$3/credentials/injector" \
            >"$3/host-client.log" 2>&1 || { tail -n 20 "$3/host-client.log" >&2; return 1; }
        say "host client: $(grep -m1 'terrain change' "$3/host-client.log")"
    }
    mkdir -p "$WORK/run2"
    SKIDSIM_PARTICIPANTS=plant=plant,controller=controller,trajectory=trajectory,recorder=recorder,injector=federate \
        compose_run run2 "$EXAMPLES" paper-no-terrain-change inject_client time-master plant controller trajectory recorder
    grep -q '"Terrain"' "$RUN_OUT/events.json" || fail "run 'run2': the injected terrain change is not in the event log"
    reference run2 "$EXAMPLES/paper-no-terrain-change.toml" "$RUN_OUT/events.json"
    check_digest run2
elif [ $INJECT = 1 ]; then
    say "SKIPPED run 2: no clients/python/examples/terrain_change.py"
fi

# Run 3: real faults under compose. The plant's, the controller's and the trajectory's containers
# are killed in turn (docker kill, SIGKILL), each after a new checkpoint, and started again; each
# time the time-master sees the service vanish, the new one joins, every participant goes back to
# the last checkpoint, and the run ends with the digest of the run without the faults. The run is
# the paper's, made 300 simulated seconds long: the kills go by the recorder's file, which trails
# the loop by up to 40 000 steps, and on a fast run the paper's 100 s ended before the third
# kill (the trajectory, done with its work, was then not missed).
LONG_PAPER=300
fault_run() {
    local name=run3 project=skidsim-test-$$-run3 run_id port t lines tm rec code
    run_id=ctest-run3-$$-$(date +%s)
    port=$(free_port)
    RUN_OUT=$WORK/$name/$run_id
    mkdir -p "$RUN_OUT"
    local participants=plant=plant,controller=controller,trajectory=trajectory,recorder=recorder
    "$SKIDSIM" credentials "$WORK/$name/credentials" --days 1 --participants "$participants" >/dev/null \
        || fail "run '$name': skidsim credentials failed"
    PROJECTS+=("$project")
    export SKIDSIM_RUN_ID=$run_id SKIDSIM_SCENARIO_DIR=$WORK/$name/scenarios SKIDSIM_SCENARIO=paper \
        SKIDSIM_OUT_ROOT=$WORK/$name SKIDSIM_HOST_PORT=$port SKIDSIM_CREDENTIALS_DIR=$WORK/$name/credentials \
        SKIDSIM_PARTICIPANTS=$participants
    say "run '$name': project $project, run id $run_id, paper.toml for $LONG_PAPER s, each service killed and restarted"
    t=$(date +%s)
    compose "$project" up -d --no-color time-master plant controller trajectory recorder \
        >"$WORK/$name/compose-up.log" 2>&1 || { tail -n 20 "$WORK/$name/compose-up.log" >&2; fail "run '$name': up -d failed"; }
    tm=$(compose "$project" ps -q time-master)
    rec=$(compose "$project" ps -q recorder)
    # Each service in turn, each time past a new checkpoint (every 10 s), as the recorder's file
    # shows: killed, then started again.
    local service id at
    for service in plant:30000 controller:100000 trajectory:170000; do
        at=${service#*:} service=${service%%:*}
        lines=0
        until [ "$lines" -gt "$at" ]; do
            [ "$(elapsed "$t")" -lt "$TIMEOUT" ] || fail "run '$name': no $at samples within $TIMEOUT s"
            [ "$(docker inspect -f '{{.State.Running}}' "$tm")" = true ] \
                || fail "run '$name': the time-master ended before $at samples ($(docker logs --tail 3 "$tm" 2>&1))"
            lines=$(wc -l <"$RUN_OUT/samples.csv" 2>/dev/null || echo 0)
            sleep 0.2
        done
        id=$(compose "$project" ps -q "$service")
        timeout 60 docker kill "$id" >/dev/null || fail "run '$name': docker kill $service failed"
        say "run '$name': killed the $service's container at $lines recorded samples; starting it again"
        timeout 60 docker start "$id" >/dev/null || fail "run '$name': docker start $service failed"
    done
    code=$(timeout "$TIMEOUT" docker wait "$tm") || fail "run '$name': the time-master did not end within $TIMEOUT s"
    timeout 60 docker logs -t "$tm" >"$WORK/$name/time-master.log" 2>&1
    [ "$code" = 0 ] || { tail -n 20 "$WORK/$name/time-master.log" >&2; fail "run '$name': the time-master exited $code"; }
    code=$(timeout 120 docker wait "$rec") || fail "run '$name': the recorder did not end"
    [ "$code" = 0 ] || fail "run '$name': the recorder exited $code"
    grep -q "went back to a checkpoint 3 time" "$WORK/$name/time-master.log" \
        || fail "run '$name': the time-master's log does not show the 3 restores"
    RUN_SECONDS=$(elapsed "$t")
    teardown "$project"
    unset SKIDSIM_RUN_ID SKIDSIM_SCENARIO_DIR SKIDSIM_SCENARIO SKIDSIM_OUT_ROOT SKIDSIM_HOST_PORT \
        SKIDSIM_PARTICIPANTS
    export SKIDSIM_CREDENTIALS_DIR=$WORK/no-credentials
    say "run '$name': recovered and completed in $RUN_SECONDS s"
}
mkdir -p "$WORK/run3/scenarios"
sed "s/^duration = .*/duration = $LONG_PAPER.0/" "$REPO/scenarios/paper.toml" >"$WORK/run3/scenarios/paper.toml"
grep -q "^duration = $LONG_PAPER.0\$" "$WORK/run3/scenarios/paper.toml" || fail "could not lengthen paper.toml"
fault_run
timeout "$TIMEOUT" "$SKIDSIM" run --in-process --quiet --out "$WORK/run3/in-process" "$WORK/run3/scenarios/paper.toml" \
    >"$WORK/run3/in-process.log" 2>&1 || fail "skidsim run --in-process paper failed"
REF_DIGEST=$(json "$WORK/run3/in-process/summary.json" digest)
check_digest run3

# Speed
say "$(printf '%-28s %10s' run steps/s)"
say "$(printf '%-28s %10.0f' in-process "$RUN1_REF_RATE")"
[ -z "$LOCAL_RATE" ] || say "$(printf '%-28s %10.0f' 'local distributed' "$LOCAL_RATE")"
say "$(printf '%-28s %10.0f' compose "$COMPOSE_RATE")"
[ -z "$BUILD_SECONDS" ] || say "image build: $BUILD_SECONDS s"
say "compose run 1 ($SCENARIO): $RUN1_SECONDS s from 'up' to the last exit"
if [ -n "$LOCAL_RATE" ]; then
    ratio=$(python3 -c 'import sys; print(f"{float(sys.argv[1]) / float(sys.argv[2]):.2f}")' "$COMPOSE_RATE" "$LOCAL_RATE")
    say "compose / local distributed speed: $ratio (goal >= 0.80)"
    if ! python3 -c 'import sys; sys.exit(0 if float(sys.argv[1]) >= 0.8 else 1)' "$ratio"; then
        [ "${SKIDSIM_SPEED_STRICT:-0}" = 1 ] && fail "compose is more than 20 % slower than the local distributed run"
        say "WARNING: compose is more than 20 % slower than the local distributed run"
    fi
fi
