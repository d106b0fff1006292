#!/usr/bin/env bash
# Builds skidsim's images from nothing, with no registry:
#   1. the base images (docker/make-base-image.sh; skipped when they exist, or with --public-base)
#   2. the Rust release binaries (cargo build --release on the host, a Debian bookworm userland)
#   3. the build contexts in docker/context/ (gitignored): stripped binaries + scenarios, and
#      the Python wheels (pip download --only-binary=:all: for cp311 manylinux, this architecture)
#      with the client's own, built here by maturin (a cp39-abi3 wheel: its native module is Rust)
#   4. docker build of skidsim/services:$TAG (docker/services.Dockerfile) and
#      skidsim/python:$TAG (docker/python.Dockerfile)
#
# Usage: docker/build-images.sh [--public-base] [--force-base] [--no-cargo] [--tag TAG]
#   --public-base  build FROM debian:bookworm-slim and python:3.11-slim (a machine that can pull)
#                  instead of the local skidsim/debian:bookworm{,-python}
#   --force-base   rebuild the local base images even if they exist
#   --no-cargo     do not run cargo for the services; use the binaries already in target/release
#                  (the client's wheel is still compiled: maturin runs cargo)
#   --tag TAG      image tag (default $SKIDSIM_IMAGE_TAG or "local"; compose.yaml reads the same)
# Environment: SERVICES_BASE, PYTHON_BASE override the base images; CARGO (default cargo),
#              PIP (default "python3 -m pip") for the host tools.
set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
REPO=$(cd "$HERE/.." && pwd)
TAG=${SKIDSIM_IMAGE_TAG:-local}
PUBLIC=0
FORCE_BASE=()
CARGO_BUILD=1
CARGO=${CARGO:-cargo}
PIP=${PIP:-python3 -m pip}
BINARIES=(time-master plant-service controller-service trajectory-service skidsim)

die() { echo "build-images: error: $*" >&2; exit 1; }
log() { echo "build-images: $*" >&2; }

while [ $# -gt 0 ]; do
    case $1 in
        --public-base) PUBLIC=1 ;;
        --force-base) FORCE_BASE=(--force) ;;
        --no-cargo) CARGO_BUILD=0 ;;
        --tag) [ $# -ge 2 ] || die "--tag needs a value"; TAG=$2; shift ;;
        --tag=*) TAG=${1#--tag=} ;;
        -h|--help) sed -n '2,19p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown argument '$1' (see --help)" ;;
    esac
    shift
done

if [ $PUBLIC = 1 ]; then
    SERVICES_BASE=${SERVICES_BASE:-debian:bookworm-slim}
    PYTHON_BASE=${PYTHON_BASE:-python:3.11-slim}
else
    SERVICES_BASE=${SERVICES_BASE:-skidsim/debian:bookworm}
    PYTHON_BASE=${PYTHON_BASE:-skidsim/debian:bookworm-python}
fi
# Without the buildx plugin a recent docker CLI uses the legacy builder anyway; say so
# explicitly so that it does not try BuildKit.
if ! docker buildx version >/dev/null 2>&1; then export DOCKER_BUILDKIT=0; fi

T0=$(date +%s)
step() { # name, then the command
    local name=$1 t; shift
    t=$(date +%s)
    "$@" || die "$name failed"
    log "$name: $(( $(date +%s) - t )) s"
}

docker info >/dev/null 2>&1 || die "cannot talk to the Docker Engine (is dockerd running, may this user use it?)"

# 1. base images
if [ $PUBLIC = 0 ]; then
    step "base images" "$HERE/make-base-image.sh" "${FORCE_BASE[@]}"
fi

# 2. binaries
cargo_build() {
    local args=()
    for b in "${BINARIES[@]}"; do args+=(-p "$b"); done
    (cd "$REPO" && "$CARGO" build --release "${args[@]}")
}
if [ $CARGO_BUILD = 1 ]; then
    command -v "${CARGO%% *}" >/dev/null || die "cargo not found (install Rust, or pass --no-cargo with prebuilt binaries in target/release)"
    step "cargo build --release" cargo_build
fi
TARGET_DIR=${CARGO_TARGET_DIR:-$REPO/target}
for b in "${BINARIES[@]}"; do
    [ -x "$TARGET_DIR/release/$b" ] || die "$TARGET_DIR/release/$b is missing (run without --no-cargo)"
done

# 3. contexts
stage_services() {
    local ctx=$HERE/context/services
    rm -rf "$ctx" && mkdir -p "$ctx/bin" "$ctx/scenarios"
    for b in "${BINARIES[@]}"; do
        if command -v strip >/dev/null; then
            # Debug info out (5x smaller), symbols kept for backtraces.
            strip --strip-debug -o "$ctx/bin/$b" "$TARGET_DIR/release/$b"
        else
            cp "$TARGET_DIR/release/$b" "$ctx/bin/$b"
        fi
    done
    cp "$REPO"/scenarios/*.toml "$ctx/scenarios/"
}
stage_python() {
    local ctx=$HERE/context/python machine platforms=()
    mkdir -p "$ctx/wheels"
    machine=$(uname -m)
    for p in manylinux_2_36 manylinux_2_28 manylinux_2_17 manylinux2014; do
        platforms+=(--platform "${p}_${machine}")
    done
    cp "$HERE/python-requirements.txt" "$ctx/wheels/requirements.txt"
    # Downloaded once, kept (pip skips files already there); stale versions removed.
    $PIP download --quiet --disable-pip-version-check --only-binary=:all: \
        --python-version 3.11 --implementation cp --abi cp311 --abi abi3 "${platforms[@]}" \
        --dest "$ctx/wheels" -r "$ctx/wheels/requirements.txt" \
        || die "pip download of the wheels failed (is PyPI reachable? is pip installed on the host?)"
    rm -rf "$ctx/wheels/local"
    # The repository's own Python package, as a wheel built on the host: pip runs its build
    # backend, maturin, in the source tree (the native module's crate is a member of this
    # workspace, built in its target directory; the tree is left as it was), which compiles
    # skidsim._native in release and packs it with the Python sources: cp39-abi3, for the
    # image's 3.11 as for any CPython >= 3.9 on this architecture and glibc.
    command -v "${CARGO%% *}" >/dev/null \
        || die "cargo not found: the Python client's wheel compiles its native module (Rust)"
    $PIP wheel --quiet --disable-pip-version-check --no-deps --wheel-dir "$ctx/wheels/local" \
        "$REPO/clients/python" || die "building the wheel of clients/python (maturin) failed"
    compgen -G "$ctx/wheels/local/skidsim-*-cp39-abi3-*.whl" >/dev/null \
        || die "no cp39-abi3 wheel of clients/python in $ctx/wheels/local"
}
step "stage docker/context/services" stage_services
step "stage docker/context/python (wheels)" stage_python

# 4. images
build() { # tag, dockerfile, base, context
    local out old new
    out=$(mktemp)
    old=$(docker image inspect -f '{{.Id}}' "$1" 2>/dev/null || true)
    if ! docker build --build-arg "BASE=$3" -f "$2" -t "$1" "$4" >"$out" 2>&1; then
        tail -n 40 "$out" >&2; rm -f "$out"
        return 1
    fi
    rm -f "$out"
    new=$(docker image inspect -f '{{.Id}}' "$1")
    # The image this one replaces, unless a container still uses it.
    if [ -n "$old" ] && [ "$old" != "$new" ]; then docker image rm "$old" >/dev/null 2>&1 || true; fi
}
step "docker build skidsim/services:$TAG (FROM $SERVICES_BASE)" \
    build "skidsim/services:$TAG" "$HERE/services.Dockerfile" "$SERVICES_BASE" "$HERE/context/services"
step "docker build skidsim/python:$TAG (FROM $PYTHON_BASE)" \
    build "skidsim/python:$TAG" "$HERE/python.Dockerfile" "$PYTHON_BASE" "$HERE/context/python"

docker image ls --format '{{.Repository}}:{{.Tag}}  {{.Size}}' | grep '^skidsim/' >&2 || true
log "done in $(( $(date +%s) - T0 )) s"
