# The images of compose.yaml, built from the repository (the build context is its top folder;
# .dockerignore keeps target/, out/, .venv and .git out):
#
#   target services  skidsim/services: time-master, plant-service, controller-service,
#                    trajectory-service and skidsim on Debian bookworm, with the plots' font
#   target python    skidsim/python: Python 3.11 with a virtual environment at /opt/skidsim (on
#                    PATH) holding eclipse-zenoh, numpy and the skidsim package (its native
#                    module compiled here); and plant-service, controller-service and
#                    trajectory-service with skidsim-role (docker/role.sh), which runs a role's
#                    service or a Python component in its place (docs/components.md)
#
# Both are built from one stage, `build`, which compiles the Rust workspace and the Python
# package's wheel once: whichever image is built first does the work, the other finds it in the
# layer cache. The dependencies are compiled in a layer of their own (the workspace's manifests
# with empty crates), so a change to the sources compiles only the workspace's crates again.
#
# The three public images below are the only inputs from outside besides crates.io, PyPI and
# Debian's archive; docker/offline-bases.sh makes local stand-ins of them under these names on a
# machine that cannot pull. Another image: --build-arg RUST_IMAGE=... (compose: build args).
ARG RUST_IMAGE=rust:1.95-slim-bookworm
ARG DEBIAN_IMAGE=debian:bookworm-slim
ARG PYTHON_IMAGE=python:3.11-slim-bookworm

FROM ${RUST_IMAGE} AS build
# No debug information in the images' binaries (the host's builds keep line tables).
ENV CARGO_PROFILE_RELEASE_DEBUG=false \
    CARGO_INCREMENTAL=0 \
    CARGO_TERM_COLOR=never \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1
# Python for maturin, which builds the client's wheel (Debian's 3.11, as the python image's).
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3-venv \
    && rm -rf /var/lib/apt/lists/* \
    && python3 -m venv /opt/build
WORKDIR /src

# The dependencies: the workspace's manifests, the patched crate in vendor/, and an empty crate
# for each member (the only target a manifest names is the model's bench).
ARG CRATES="model scenario protocol lockstep services skidsim time-master plant-service controller-service trajectory-service clients/python/native test-support"
COPY Cargo.toml Cargo.lock ./
COPY vendor/ vendor/
COPY model/Cargo.toml model/
COPY scenario/Cargo.toml scenario/
COPY protocol/Cargo.toml protocol/
COPY lockstep/Cargo.toml lockstep/
COPY services/Cargo.toml services/
COPY skidsim/Cargo.toml skidsim/
COPY time-master/Cargo.toml time-master/
COPY plant-service/Cargo.toml plant-service/
COPY controller-service/Cargo.toml controller-service/
COPY trajectory-service/Cargo.toml trajectory-service/
COPY clients/python/native/Cargo.toml clients/python/native/
COPY test-support/Cargo.toml test-support/
ARG BINS="-p time-master -p plant-service -p controller-service -p trajectory-service -p skidsim"
RUN for c in $CRATES; do mkdir -p "$c/src" && : >"$c/src/lib.rs"; done \
    && mkdir -p model/benches && echo 'fn main() {}' >model/benches/steps.rs \
    && cargo fetch --locked --target "$(rustc -vV | sed -n 's/^host: //p')" \
    && cargo build --release --locked $BINS \
    && for c in $CRATES; do rm -rf "$c/src"; done && rm -rf model/benches

# The client's Python dependencies, as wheels for the python image (same Python, same platform).
COPY docker/python-requirements.txt /wheels/requirements.txt
RUN /opt/build/bin/pip download --only-binary=:all: --dest /wheels -r /wheels/requirements.txt

# The sources. Touched, so that cargo compiles them rather than trusting the empty crates' builds.
COPY model/ model/
COPY scenario/ scenario/
COPY protocol/ protocol/
COPY lockstep/ lockstep/
COPY services/ services/
COPY skidsim/ skidsim/
COPY time-master/ time-master/
COPY plant-service/ plant-service/
COPY controller-service/ controller-service/
COPY trajectory-service/ trajectory-service/
COPY clients/python/native/ clients/python/native/
COPY test-support/ test-support/
RUN find $CRATES -name '*.rs' -exec touch {} + \
    && cargo build --release --locked --offline $BINS \
    && mkdir -p /dist/bin \
    && for b in time-master plant-service controller-service trajectory-service skidsim; do \
        cp "target/release/$b" /dist/bin/; done
# The client's wheel, its Python sources copied after the services' build (an edit of them
# builds the wheel again, not the services): pip runs its build backend, maturin (fetched from
# PyPI into an isolated environment), which compiles skidsim._native in this workspace: one
# cp39-abi3 wheel. Not offline: maturin's `cargo metadata` wants every platform's manifests.
COPY clients/python/ clients/python/
RUN /opt/build/bin/pip wheel --no-deps --wheel-dir /wheels/local ./clients/python \
    && ls /wheels/local/skidsim-*-cp39-abi3-*.whl
# The stage's last layer, labelled so that its chain of layers can be found and removed
# (tests/compose/run.sh --fresh): removing it removes the unnamed layers below it.
LABEL org.skidsim.image=build

FROM ${DEBIAN_IMAGE} AS services
# The plots' text needs a TrueType font.
RUN apt-get update \
    && apt-get install -y --no-install-recommends fonts-dejavu-core \
    && rm -rf /var/lib/apt/lists/*
COPY docker/entrypoint.sh /usr/local/bin/skidsim-entrypoint
COPY docker/compose-init.sh /usr/local/bin/skidsim-compose-init
COPY docker/compose-result.sh /usr/local/bin/skidsim-compose-result
COPY scenarios/ /scenarios/
COPY --from=build /dist/bin/ /usr/local/bin/
RUN mkdir -p /out && chmod 1777 /out \
    && for b in time-master plant-service controller-service trajectory-service skidsim; do \
        "$b" --version >/dev/null || { echo "services image: $b does not run here" >&2; exit 1; }; \
    done
ENV RUST_LOG=info,zenoh=warn
WORKDIR /out
LABEL org.skidsim.image=services \
      org.opencontainers.image.title="skidsim services" \
      org.opencontainers.image.description="skidsim time-master, plant, controller, trajectory services and the skidsim tool"
ENTRYPOINT ["skidsim-entrypoint"]
CMD ["time-master", "--help"]

FROM ${PYTHON_IMAGE} AS python
ENV VIRTUAL_ENV=/opt/skidsim \
    PATH=/opt/skidsim/bin:$PATH \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1
COPY docker/entrypoint.sh /usr/local/bin/skidsim-entrypoint
COPY docker/role.sh /usr/local/bin/skidsim-role
COPY --from=build /wheels/ /tmp/wheels/
RUN python3 -m venv /opt/skidsim \
    && pip install --no-index --find-links /tmp/wheels -c /tmp/wheels/requirements.txt /tmp/wheels/local/*.whl \
    && rm -rf /tmp/wheels \
    && python -c "import zenoh, numpy, skidsim.wire; print('numpy', numpy.__version__, 'skidsim protocol', skidsim.wire.PROTOCOL_VERSION)"
# The loop's services, so that one image runs a role's service or a component in its place.
COPY --from=build /dist/bin/plant-service /dist/bin/controller-service /dist/bin/trajectory-service /usr/local/bin/
RUN for b in plant-service controller-service trajectory-service; do \
        "$b" --version >/dev/null || { echo "python image: $b does not run here" >&2; exit 1; }; \
    done \
    && python -m skidsim.component --help >/dev/null
WORKDIR /work
LABEL org.skidsim.image=python \
      org.opencontainers.image.title="skidsim python" \
      org.opencontainers.image.description="Python 3.11 with eclipse-zenoh, numpy and skidsim's client; the loop's services and skidsim-role"
ENTRYPOINT ["skidsim-entrypoint"]
CMD ["python"]
