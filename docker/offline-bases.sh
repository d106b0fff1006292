#!/usr/bin/env bash
# Makes local stand-ins of the public images docker/Dockerfile builds FROM, under the names and
# tags the Dockerfile gives them (its ARG defaults), without any image registry: a machine that
# cannot pull runs `docker compose up` exactly as one that can.
#
#   DEBIAN_IMAGE (debian:bookworm-slim)       debootstrap --variant=minbase bookworm, trimmed as
#                                             Debian's slim images are
#   PYTHON_IMAGE (python:3.11-slim-bookworm)  the same + Debian's python3 (3.11), python3-venv,
#                                             python3-pip, python-is-python3, ca-certificates
#   RUST_IMAGE   (rust:1.95-slim-bookworm)    the same tree + gcc, libc6-dev, ca-certificates and
#                                             this machine's Rust toolchain (rustc --print sysroot,
#                                             without its documentation) with rustup, laid out as
#                                             the official image: RUSTUP_HOME=/usr/local/rustup,
#                                             CARGO_HOME=/usr/local/cargo (on PATH)
#
# Each is debootstrapped once and `docker import`ed; bookworm-updates and bookworm-security are
# applied. The certificate authorities this machine added (/usr/local/share/ca-certificates, e.g.
# an intercepting proxy's) go into the stand-ins, so that a build behind that proxy reaches
# crates.io, PyPI and Debian as the host does. An image that exists under a name is kept (a
# pulled one as well as a stand-in made before) unless --force.
#
# Usage: docker/offline-bases.sh [--force] [--no-upgrade] [--mirror URL]
#   --force       make the stand-ins again even if images of those names exist
#   --no-upgrade  the release only, without bookworm-updates / bookworm-security
#   --mirror URL  Debian mirror (default $SKIDSIM_DEBIAN_MIRROR or http://deb.debian.org/debian)
# Environment: SKIDSIM_DEBIAN_SECURITY_MIRROR, SKIDSIM_DEBOOTSTRAP_CACHE (the kept .debs, default
#   /var/cache/skidsim/debootstrap), RUSTC (default rustc: whose toolchain goes into RUST_IMAGE;
#   its version must be the tag's).
# Needs root (debootstrap, chroot), a Docker Engine and a Debian mirror; installs debootstrap
# with apt-get when it is missing. The build tree is a temporary folder removed on every exit.
set -euo pipefail

HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
DOCKERFILE=$HERE/Dockerfile
SUITE=bookworm
MIRROR=${SKIDSIM_DEBIAN_MIRROR:-http://deb.debian.org/debian}
SECURITY_MIRROR=${SKIDSIM_DEBIAN_SECURITY_MIRROR:-http://deb.debian.org/debian-security}
CACHE=${SKIDSIM_DEBOOTSTRAP_CACHE:-/var/cache/skidsim/debootstrap}
RUSTC=${RUSTC:-rustc}
FORCE=0
UPGRADE=1

die() { echo "offline-bases: error: $*" >&2; exit 1; }
log() { echo "offline-bases: $*" >&2; }

while [ $# -gt 0 ]; do
    case $1 in
        --force) FORCE=1 ;;
        --no-upgrade) UPGRADE=0 ;;
        --mirror) [ $# -ge 2 ] || die "--mirror needs a URL"; MIRROR=$2; shift ;;
        --mirror=*) MIRROR=${1#--mirror=} ;;
        -h|--help) sed -n '2,30p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) die "unknown argument '$1' (see --help)" ;;
    esac
    shift
done

# The names, from the Dockerfile itself, so that the two cannot drift apart.
image_arg() {
    local v
    v=$(sed -n "s/^ARG $1=\(.*\)$/\1/p" "$DOCKERFILE" | head -n 1)
    [ -n "$v" ] || die "$DOCKERFILE has no 'ARG $1=IMAGE'"
    echo "$v"
}
DEBIAN_IMAGE=$(image_arg DEBIAN_IMAGE)
PYTHON_IMAGE=$(image_arg PYTHON_IMAGE)
RUST_IMAGE=$(image_arg RUST_IMAGE)

command -v docker >/dev/null || die "docker is not installed"
docker info >/dev/null 2>&1 || die "cannot talk to the Docker Engine (is dockerd running, may this user use it?)"

have_image() { docker image inspect "$1" >/dev/null 2>&1; }
want() { [ $FORCE = 1 ] || ! have_image "$1"; }
if ! want "$DEBIAN_IMAGE" && ! want "$PYTHON_IMAGE" && ! want "$RUST_IMAGE"; then
    log "$DEBIAN_IMAGE, $PYTHON_IMAGE and $RUST_IMAGE exist; nothing to do (--force makes them again)"
    exit 0
fi

# The Rust toolchain to carry, checked against the tag before anything is made.
RUST_TAG_VERSION=${RUST_IMAGE#*:}
RUST_TAG_VERSION=${RUST_TAG_VERSION%%-*}
if want "$RUST_IMAGE"; then
    command -v "$RUSTC" >/dev/null || die "no $RUSTC: $RUST_IMAGE carries this machine's Rust toolchain"
    RUST_VERSION=$("$RUSTC" --version | awk '{print $2}')
    case $RUST_VERSION in
        "$RUST_TAG_VERSION"|"$RUST_TAG_VERSION".*) ;;
        *) die "this machine's $RUSTC is $RUST_VERSION, $DOCKERFILE builds with $RUST_IMAGE: install that toolchain (rustup toolchain install $RUST_TAG_VERSION) and set RUSTC" ;;
    esac
    SYSROOT=$(readlink -f "$("$RUSTC" --print sysroot)")
    TRIPLE=$("$RUSTC" -vV | sed -n 's/^host: //p')
    [ -x "$SYSROOT/bin/cargo" ] || die "$SYSROOT has no cargo"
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
WORK=$(mktemp -d /var/tmp/skidsim-bases.XXXXXX)
ROOT=$WORK/root
cleanup() {
    local rc=$? r m
    for r in "$WORK/root" "$WORK/rust"; do
        for m in "$r/proc" "$r/dev/pts" "$r/dev"; do
            mountpoint -q "$m" 2>/dev/null && umount -l "$m" || true
        done
    done
    rm -rf "$WORK"
    [ $rc = 0 ] || log "FAILED (exit $rc); removed $WORK"
}
trap cleanup EXIT
mkdir -p "$CACHE"

log "debootstrap $SUITE ($ARCH, minbase) from $MIRROR"
if ! debootstrap --variant=minbase --arch="$ARCH" --cache-dir="$CACHE" "$SUITE" "$ROOT" "$MIRROR" \
        >"$WORK/debootstrap.log" 2>&1; then
    tail -n 30 "$WORK/debootstrap.log" >&2
    [ -f "$ROOT/debootstrap/debootstrap.log" ] && tail -n 30 "$ROOT/debootstrap/debootstrap.log" >&2
    die "debootstrap failed (mirror $MIRROR reachable? set --mirror or SKIDSIM_DEBIAN_MIRROR)"
fi

# No documentation, man pages or translations in later installs, as in Debian's slim images; no
# apt caches; no recommends.
cat >"$ROOT/etc/dpkg/dpkg.cfg.d/docker-slim" <<'EOF'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/info/*
path-exclude /usr/share/locale/*
path-include /usr/share/locale/locale.alias
path-exclude /usr/share/lintian/*
EOF
cat >"$ROOT/etc/apt/apt.conf.d/docker-slim" <<'EOF'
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
# The host's own certificate authorities: used once ca-certificates is installed (its postinst
# runs update-ca-certificates, which reads this folder).
if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
    mkdir -p "$ROOT/usr/local/share/ca-certificates"
    cp /usr/local/share/ca-certificates/*.crt "$ROOT/usr/local/share/ca-certificates/"
    log "with this machine's certificate authorities: $(cd /usr/local/share/ca-certificates && echo *.crt)"
fi

in_root() { # dir, command...
    local r=$1; shift
    chroot "$r" /usr/bin/env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin DEBIAN_FRONTEND=noninteractive LANG=C.UTF-8 "$@"
}
prepare_chroot() { # dir
    cp -L /etc/resolv.conf "$1/etc/resolv.conf"
    mountpoint -q "$1/proc" || mount -t proc proc "$1/proc"
    printf '#!/bin/sh\nexit 101\n' >"$1/usr/sbin/policy-rc.d"; chmod +x "$1/usr/sbin/policy-rc.d"
}
release_chroot() { # dir
    mountpoint -q "$1/proc" && umount -l "$1/proc"
    rm -f "$1/usr/sbin/policy-rc.d"
    : >"$1/etc/resolv.conf"
}
apt_install() { # dir, packages...
    local r=$1; shift
    prepare_chroot "$r"
    in_root "$r" apt-get update -qq >"$WORK/apt.log" 2>&1 \
        && in_root "$r" apt-get install -y -qq "$@" >>"$WORK/apt.log" 2>&1 \
        || { tail -n 20 "$WORK/apt.log" >&2; die "apt-get install $* in the new tree failed"; }
    release_chroot "$r"
}
trim() { # dir
    local r=$1
    in_root "$r" apt-get clean
    rm -rf "$r"/var/lib/apt/lists/* "$r"/var/cache/apt/*.bin "$r"/var/cache/debconf/*-old \
        "$r"/var/lib/dpkg/*-old "$r"/var/log/* "$r"/tmp/* "$r"/var/tmp/* "$r"/root/.cache \
        "$r"/usr/share/man/* "$r"/usr/share/info/* "$r"/usr/share/lintian/* "$r"/debootstrap
    find "$r/usr/share/doc" -mindepth 1 -not -name copyright -not -type d -delete 2>/dev/null || true
    find "$r/usr/share/doc" -mindepth 1 -type d -empty -delete 2>/dev/null || true
    find "$r/usr/share/locale" -mindepth 1 -maxdepth 1 -not -name locale.alias -exec rm -rf {} + 2>/dev/null || true
    find "$r/usr/lib" -name __pycache__ -type d -prune -exec rm -rf {} + 2>/dev/null || true
}
import() { # dir, name, message, docker import --change options...
    local r=$1 name=$2 message=$3 old; shift 3
    old=$(docker image inspect -f '{{.Id}}' "$name" 2>/dev/null || true)
    log "importing $name"
    tar --numeric-owner --xattrs -C "$r" --exclude=./dev/* --exclude=./proc/* --exclude=./sys/* -c . |
    docker import --change 'ENV LANG=C.UTF-8' --change 'LABEL org.skidsim.image=offline-base' \
        "$@" --message "$message" - "$name" >/dev/null || die "docker import of $name failed"
    log "$name: $(docker image inspect -f '{{.Size}}' "$name") bytes"
    # The image this one replaces, unless images built on it still need it.
    if [ -n "$old" ] && [ "$old" != "$(docker image inspect -f '{{.Id}}' "$name")" ]; then
        docker image rm "$old" >/dev/null 2>&1 || true
    fi
}
PATH_ENV=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin

if [ $UPGRADE = 1 ]; then
    log "applying $SUITE-updates and $SUITE-security"
    prepare_chroot "$ROOT"
    in_root "$ROOT" apt-get update -qq >"$WORK/apt.log" 2>&1 \
        && in_root "$ROOT" apt-get -y -qq dist-upgrade >>"$WORK/apt.log" 2>&1 \
        || { tail -n 20 "$WORK/apt.log" >&2; die "apt-get dist-upgrade in the new tree failed"; }
    release_chroot "$ROOT"
fi
trim "$ROOT"
echo "$SUITE" >"$ROOT/etc/hostname"
if want "$DEBIAN_IMAGE"; then
    import "$ROOT" "$DEBIAN_IMAGE" "stand-in: debootstrap --variant=minbase $SUITE" \
        --change "ENV PATH=$PATH_ENV" --change 'CMD ["bash"]'
fi

# The Rust image's tree is a copy of the Debian one, before Python goes into that one.
if want "$RUST_IMAGE"; then
    log "the Rust tree: gcc, libc6-dev, ca-certificates and rustc $RUST_VERSION from $SYSROOT"
    cp -a "$ROOT" "$WORK/rust"
    apt_install "$WORK/rust" gcc libc6-dev ca-certificates
    trim "$WORK/rust"
    toolchain=$RUST_VERSION-$TRIPLE
    mkdir -p "$WORK/rust/usr/local/rustup/toolchains/$toolchain" "$WORK/rust/usr/local/cargo/bin"
    tar -C "$SYSROOT" --exclude=./share/doc -c . | tar -C "$WORK/rust/usr/local/rustup/toolchains/$toolchain" -x
    if command -v rustup >/dev/null; then
        # rustup and its proxies, as rustup-init leaves them (one binary under several names).
        install -m 0755 "$(command -v rustup)" "$WORK/rust/usr/local/cargo/bin/rustup"
        for p in cargo rustc rustdoc; do
            ln "$WORK/rust/usr/local/cargo/bin/rustup" "$WORK/rust/usr/local/cargo/bin/$p"
        done
        printf 'version = "12"\ndefault_toolchain = "%s"\nprofile = "minimal"\nauto_self_update = "disable"\n\n[overrides]\n' \
            "$toolchain" >"$WORK/rust/usr/local/rustup/settings.toml"
    else
        for p in cargo rustc rustdoc; do
            ln -s "/usr/local/rustup/toolchains/$toolchain/bin/$p" "$WORK/rust/usr/local/cargo/bin/$p"
        done
    fi
    chmod -R a+rX,go-w "$WORK/rust/usr/local/rustup" "$WORK/rust/usr/local/cargo"
    import "$WORK/rust" "$RUST_IMAGE" "stand-in: $DEBIAN_IMAGE + gcc libc6-dev ca-certificates + rustc $RUST_VERSION ($toolchain)" \
        --change 'ENV RUSTUP_HOME=/usr/local/rustup' --change 'ENV CARGO_HOME=/usr/local/cargo' \
        --change "ENV PATH=/usr/local/cargo/bin:$PATH_ENV" --change "ENV RUST_VERSION=$RUST_VERSION" \
        --change 'CMD ["bash"]'
    rm -rf "$WORK/rust"
fi

if want "$PYTHON_IMAGE"; then
    log "the Python tree: python3, python3-venv, python3-pip, python-is-python3, ca-certificates"
    apt_install "$ROOT" python3 python3-venv python3-pip python-is-python3 ca-certificates
    trim "$ROOT"
    py_version=$(in_root "$ROOT" python3 -c 'import platform; print(platform.python_version())')
    case $py_version in
        "${PYTHON_IMAGE#python:}"|"$(echo "${PYTHON_IMAGE#python:}" | cut -d- -f1)".*) ;;
        *) die "Debian $SUITE's python3 is $py_version, not the ${PYTHON_IMAGE#python:} of $PYTHON_IMAGE" ;;
    esac
    import "$ROOT" "$PYTHON_IMAGE" "stand-in: $DEBIAN_IMAGE + python3 $py_version python3-venv python3-pip" \
        --change "ENV PATH=$PATH_ENV" --change "ENV PYTHON_VERSION=$py_version" --change 'CMD ["python3"]'
fi

docker image ls --filter label=org.skidsim.image=offline-base \
    --format '{{.Repository}}:{{.Tag}}  {{.Size}}' >&2 || true
log "done in $(( $(date +%s) - START )) s"
