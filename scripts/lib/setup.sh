# Set-up shared by scripts/paper and scripts/test (sourced, not run): what the two commands need
# beyond Rust and Python 3, installed on first use so that a fresh machine needs no other step.
#   need_packages [--optional] CMD_OR_PATH=DEBIAN_PACKAGE ...
#                                                 installs the packages whose command (or file
#                                                 glob) is missing; --optional: where they cannot
#                                                 be installed, a warning instead of exit 2
#   install_packages DEBIAN_PACKAGE ...           apt-get installs them when run as root;
#                                                 otherwise names them and exits 2
#   python_env                                    the Python client and its test tools in .venv
#                                                 under the checkout, put first on PATH

setup_say() { echo "setup: $*" >&2; }

need_packages() {
    local missing=() spec what pkg optional=0
    [ "${1:-}" = --optional ] && { optional=1; shift; }
    for spec in "$@"; do
        what=${spec%%=*} pkg=${spec#*=}
        if [[ $what == /* ]]; then
            compgen -G "$what" >/dev/null && continue
        else
            command -v "$what" >/dev/null && continue
        fi
        missing+=("$pkg")
    done
    [ ${#missing[@]} -eq 0 ] && return 0
    if [ $optional = 1 ] && ! can_install; then
        setup_say "warning: missing Debian packages: ${missing[*]} (sudo apt-get install ${missing[*]})"
        return 0
    fi
    install_packages "${missing[@]}"
}

can_install() { [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; }

install_packages() {
    if ! can_install; then
        setup_say "missing Debian packages: $*"
        setup_say "install them (sudo apt-get install $*) and run this again"
        exit 2
    fi
    setup_say "installing $* with apt-get"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q >/dev/null
    apt-get install -y -q --no-install-recommends "$@" >/dev/null
}

# The virtual environment is made again when clients/python/pyproject.toml changes (its hash is
# kept in .venv/skidsim-stamp). The package is installed editable, so edits to its Python source
# count at once; its native module (skidsim._native: clients/python/native, the protocol crate
# through PyO3) is compiled by maturin at install, into the source tree, and compiled again when
# the Rust it is made of changes (the hash of those sources in .venv/skidsim-native-stamp).
python_env() {
    local repo venv stamp want native_stamp native_want
    repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
    venv=$repo/.venv
    stamp=$venv/skidsim-stamp
    native_stamp=$venv/skidsim-native-stamp
    want=$(sha256sum "$repo/clients/python/pyproject.toml" | cut -d' ' -f1)
    native_want=$(native_sources_hash "$repo")
    if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
        command -v python3 >/dev/null || { setup_say "python3 is needed"; exit 2; }
        command -v cargo >/dev/null || { setup_say "cargo is needed (the client's native module is Rust)"; exit 2; }
        if ! python3 -c 'import ensurepip, venv' 2>/dev/null; then
            install_packages python3-venv
        fi
        setup_say "making the Python environment in $venv (the skidsim client and its test tools)"
        rm -rf "$venv"
        python3 -m venv "$venv"
        "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
        "$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
            -e "$repo/clients/python[test,compose,fmu]"
        echo "$want" >"$stamp"
        echo "$native_want" >"$native_stamp"
    elif [ "$(cat "$native_stamp" 2>/dev/null)" != "$native_want" ] \
        || ! compgen -G "$repo/clients/python/src/skidsim/_native*.so" >/dev/null; then
        setup_say "compiling the Python client's native module again (its Rust sources changed)"
        "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps \
            -e "$repo/clients/python"
        echo "$native_want" >"$native_stamp"
    fi
    export VIRTUAL_ENV=$venv
    export PATH=$venv/bin:$PATH
}

# The hash of what the Python client's native module is compiled from: its crate, the crates it
# depends on in this workspace (protocol, model, scenario), the workspace's manifest and lock.
native_sources_hash() {
    (
        cd "$1"
        find clients/python/native protocol model scenario -name target -prune -o -type f \
            \( -name '*.rs' -o -name Cargo.toml \) -not -path '*/tests/*' -print 2>/dev/null \
            | LC_ALL=C sort | xargs sha256sum Cargo.toml Cargo.lock
    ) | sha256sum | cut -d' ' -f1
}
