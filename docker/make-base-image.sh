#!/usr/bin/env bash
# Makes skidsim's base images from Debian's packages, without any container registry:
# debootstrap a minimal bookworm tree, trim it, and `docker import` it.
#
#   skidsim/debian:bookworm          minbase + fonts-dejavu-core (the plots' font); the base of
#                                    docker/services.Dockerfile (drop-in for debian:bookworm-slim)
#   skidsim/debian:bookworm-python   the above + python3 (3.11) + python3-venv; the base of
#                                    docker/python.Dockerfile (drop-in for python:3.11-slim)
#
# Usage: docker/make-base-image.sh [--force] [--no-upgrade] [--mirror URL]
#   --force       rebuild even if both images exist (default: skip the ones that exist)
#   --no-upgrade  do not apply bookworm-updates / bookworm-security on top of the release
#   --mirror URL  Debian mirror (default $SKIDSIM_DEBIAN_MIRROR or http://deb.debian.org/debian)
#
# Needs root (debootstrap, chroot) and a Docker Engine; installs debootstrap with apt-get if it
# is missing. Downloaded .debs are kept in $SKIDSIM_DEBOOTSTRAP_CACHE
# (default /var/cache/skidsim/debootstrap) so that --force is quick; the build tree is a
# temporary directory removed on every exit.
set -euo pipefail

BASE_TAG=skidsim/debian:bookworm
PYTHON_TAG=skidsim/debian:bookworm-python
SUITE=bookworm
MIRROR=${SKIDSIM_DEBIAN_MIRROR:-http://deb.debian.org/debian}
SECURITY_MIRROR=${SKIDSIM_DEBIAN_SECURITY_MIRROR:-http://deb.debian.org/debian-security}
CACHE=${SKIDSIM_DEBOOTSTRAP_CACHE:-/var/cache/skidsim/debootstrap}
FORCE=0
UPGRADE=1

die() { echo "make-base-image: error: $*" >&2; exit 1; }
log() { echo "make-base-image: $*" >&2; }

while [ $# -gt 0 ]; do
    case $1 in
        --force) FORCE=1 ;;
        --no-upgrade) UPGRADE=0 ;;
        --mirror) [ $# -ge 2 ] || die "--mirror needs a URL"; MIRROR=$2; shift ;;
        --mirror=*) MIRROR=${1#--mirror=} ;;
        -h|--help) sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown argument '$1' (see --help)" ;;
    esac
    shift
done

command -v docker >/dev/null || die "docker is not installed"
docker info >/dev/null 2>&1 || die "cannot talk to the Docker Engine (is dockerd running, may this user use it?)"

have_image() { docker image inspect "$1" >/dev/null 2>&1; }
if [ $FORCE = 0 ] && have_image "$BASE_TAG" && have_image "$PYTHON_TAG"; then
    log "$BASE_TAG and $PYTHON_TAG exist; nothing to do (--force rebuilds them)"
    exit 0
fi

[ "$(id -u)" = 0 ] || die "debootstrap and chroot need root; run this script as root (sudo $0)"
if ! command -v debootstrap >/dev/null; then
    log "installing debootstrap"
    apt-get install -y --no-install-recommends debootstrap >/dev/null 2>&1 \
        || { apt-get update >/dev/null && apt-get install -y --no-install-recommends debootstrap >/dev/null; } \
        || die "debootstrap is missing and apt-get could not install it"
fi

case $(dpkg --print-architecture 2>/dev/null || uname -m) in
    amd64|x86_64) ARCH=amd64 ;;
    arm64|aarch64) ARCH=arm64 ;;
    *) ARCH=$(dpkg --print-architecture) ;;
esac

START=$(date +%s)
WORK=$(mktemp -d /var/tmp/skidsim-base.XXXXXX)
ROOT=$WORK/root
cleanup() {
    local rc=$?
    for m in "$ROOT/proc" "$ROOT/dev/pts" "$ROOT/dev"; do
        mountpoint -q "$m" 2>/dev/null && umount -l "$m" || true
    done
    rm -rf "$WORK"
    [ $rc = 0 ] || log "FAILED (exit $rc); removed $WORK"
}
trap cleanup EXIT
mkdir -p "$CACHE"

log "debootstrap $SUITE ($ARCH, minbase) from $MIRROR into $ROOT"
if ! debootstrap --variant=minbase --arch="$ARCH" --include=fonts-dejavu-core \
        --cache-dir="$CACHE" "$SUITE" "$ROOT" "$MIRROR" >"$WORK/debootstrap.log" 2>&1; then
    tail -n 30 "$WORK/debootstrap.log" >&2
    [ -f "$ROOT/debootstrap/debootstrap.log" ] && tail -n 30 "$ROOT/debootstrap/debootstrap.log" >&2
    die "debootstrap failed (mirror $MIRROR reachable? set --mirror or SKIDSIM_DEBIAN_MIRROR)"
fi

# Keep documentation, man pages and translations out of every later install, as Debian's slim
# images do; no apt caches; no recommends.
cat >"$ROOT/etc/dpkg/dpkg.cfg.d/01-skidsim-slim" <<'EOF'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/info/*
path-exclude /usr/share/locale/*
path-include /usr/share/locale/locale.alias
path-exclude /usr/share/lintian/*
EOF
cat >"$ROOT/etc/apt/apt.conf.d/01-skidsim-slim" <<'EOF'
APT::Install-Recommends "false";
APT::Install-Suggests "false";
Acquire::Languages "none";
Dir::Cache::pkgcache "";
Dir::Cache::srcpkgcache "";
DPkg::Post-Invoke { "rm -f /var/cache/apt/archives/*.deb /var/cache/apt/archives/partial/*.deb || true"; };
EOF
cat >"$ROOT/etc/apt/sources.list" <<EOF
deb $MIRROR $SUITE main
deb $MIRROR $SUITE-updates main
deb $SECURITY_MIRROR $SUITE-security main
EOF
echo skidsim >"$ROOT/etc/hostname"

in_root() { chroot "$ROOT" /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin DEBIAN_FRONTEND=noninteractive LANG=C.UTF-8 "$@"; }
prepare_chroot() {
    cp -L /etc/resolv.conf "$ROOT/etc/resolv.conf"
    mountpoint -q "$ROOT/proc" || mount -t proc proc "$ROOT/proc"
    printf '#!/bin/sh\nexit 101\n' >"$ROOT/usr/sbin/policy-rc.d"; chmod +x "$ROOT/usr/sbin/policy-rc.d"
}
release_chroot() {
    mountpoint -q "$ROOT/proc" && umount -l "$ROOT/proc"
    rm -f "$ROOT/usr/sbin/policy-rc.d"
    : >"$ROOT/etc/resolv.conf"
}
trim() {
    in_root apt-get clean
    rm -rf "$ROOT"/var/lib/apt/lists/* "$ROOT"/var/cache/apt/*.bin "$ROOT"/var/cache/debconf/*-old \
        "$ROOT"/var/lib/dpkg/*-old "$ROOT"/var/log/* "$ROOT"/tmp/* "$ROOT"/var/tmp/* \
        "$ROOT"/usr/share/man/* "$ROOT"/usr/share/info/* "$ROOT"/usr/share/lintian/* "$ROOT"/debootstrap
    find "$ROOT/usr/share/doc" -mindepth 1 -not -name copyright -not -type d -delete 2>/dev/null || true
    find "$ROOT/usr/share/doc" -mindepth 1 -type d -empty -delete 2>/dev/null || true
    find "$ROOT/usr/share/locale" -mindepth 1 -maxdepth 1 -not -name locale.alias -exec rm -rf {} + 2>/dev/null || true
}
import() { # tag, message
    local old
    old=$(docker image inspect -f '{{.Id}}' "$1" 2>/dev/null || true)
    log "importing $1"
    tar --numeric-owner --xattrs -C "$ROOT" \
        --exclude=./dev/* --exclude=./proc/* --exclude=./sys/* -c . |
    docker import \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'ENV LANG=C.UTF-8' \
        --change 'CMD ["bash"]' \
        --change 'LABEL org.skidsim.image=base' \
        --message "$2" - "$1" >/dev/null || die "docker import of $1 failed"
    log "$1: $(docker image inspect -f '{{.Id}}, {{.Size}} bytes' "$1")"
    # The image this one replaces, unless images built on it still need it.
    if [ -n "$old" ] && [ "$old" != "$(docker image inspect -f '{{.Id}}' "$1")" ]; then
        docker image rm "$old" >/dev/null 2>&1 || true
    fi
}

prepare_chroot
if [ $UPGRADE = 1 ]; then
    log "applying $SUITE-updates and $SUITE-security"
    in_root apt-get update -qq >"$WORK/apt.log" 2>&1 || { tail -n 20 "$WORK/apt.log" >&2; die "apt-get update in the new tree failed"; }
    in_root apt-get -y -qq dist-upgrade >>"$WORK/apt.log" 2>&1 || { tail -n 20 "$WORK/apt.log" >&2; die "apt-get dist-upgrade in the new tree failed"; }
fi
release_chroot
trim
import "$BASE_TAG" "skidsim: debootstrap --variant=minbase $SUITE + fonts-dejavu-core"

log "adding python3 and python3-venv"
prepare_chroot
in_root apt-get update -qq >"$WORK/apt.log" 2>&1 \
    && in_root apt-get install -y -qq python3 python3-venv >>"$WORK/apt.log" 2>&1 \
    || { tail -n 20 "$WORK/apt.log" >&2; die "apt-get install python3 python3-venv in the new tree failed"; }
release_chroot
trim
import "$PYTHON_TAG" "skidsim: $BASE_TAG + python3 python3-venv"

log "done in $(( $(date +%s) - START )) s: $BASE_TAG, $PYTHON_TAG"
