# The image of skidsim's Python clients (run control, injections, federates): Python 3.11 with
# eclipse-zenoh and numpy in a virtual environment at /opt/skidsim (on PATH), installed offline
# from wheels that docker/build-images.sh downloads on the host into docker/context/python:
#   wheels/requirements.txt   a copy of docker/python-requirements.txt
#   wheels/*.whl              its wheels, for cp311 manylinux on this architecture
#   wheels/local/*.whl        the wheel of this repository's client (clients/python), built on the
#                             host by maturin: the skidsim package with its native module
#                             (skidsim._native, cp39-abi3)
#
# BASE: skidsim/debian:bookworm-python (made here by docker/make-base-image.sh), or on a machine
#       that can pull: --build-arg BASE=python:3.11-slim
ARG BASE=skidsim/debian:bookworm-python
FROM ${BASE}

ENV VIRTUAL_ENV=/opt/skidsim \
    PATH=/opt/skidsim/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PYTHONUNBUFFERED=1

COPY wheels/ /tmp/wheels/
RUN python3 -m venv /opt/skidsim \
    && pip install --no-index --find-links /tmp/wheels -r /tmp/wheels/requirements.txt \
    && pip install --no-index --find-links /tmp/wheels /tmp/wheels/local/*.whl \
    && rm -rf /tmp/wheels \
    && python -c "import zenoh, numpy, skidsim.wire; print('zenoh', zenoh.__version__ if hasattr(zenoh, '__version__') else '?', 'numpy', numpy.__version__, 'skidsim protocol', skidsim.wire.PROTOCOL_VERSION)"

WORKDIR /work
LABEL org.skidsim.image=python \
      org.opencontainers.image.title="skidsim python" \
      org.opencontainers.image.description="Python 3.11 with eclipse-zenoh, numpy and skidsim's client"
CMD ["python"]
