# One image for every Rust service of skidsim (time-master, plant-service, controller-service,
# trajectory-service, skidsim); compose.yaml picks the command. The binaries are built on the
# host (a Debian bookworm / glibc 2.36 userland) and copied in, so the base must be bookworm too.
#
# Built by docker/build-images.sh from the context it stages in docker/context/services:
#   bin/        the stripped release binaries
#   scenarios/  the repository's scenarios (compose.yaml bind-mounts ./scenarios over them)
#
# BASE: skidsim/debian:bookworm (made here without a registry by docker/make-base-image.sh), or
#       on a machine that can pull: --build-arg BASE=debian:bookworm-slim
ARG BASE=skidsim/debian:bookworm
FROM ${BASE}

# The plots' text needs a TrueType font: skidsim/debian has fonts-dejavu-core; a public slim
# image gets it from Debian's archive (needs the network only then).
RUN if [ ! -e /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ]; then \
        apt-get update && apt-get install -y --no-install-recommends fonts-dejavu-core \
        && rm -rf /var/lib/apt/lists/*; \
    fi

COPY bin/ /usr/local/bin/
COPY scenarios/ /scenarios/
RUN mkdir -p /out && chmod 1777 /out \
    && for b in time-master plant-service controller-service trajectory-service skidsim; do \
        "$b" --version >/dev/null || { echo "services image: $b does not run here" >&2; exit 1; }; \
    done

ENV RUST_LOG=info,zenoh=warn
WORKDIR /out
LABEL org.skidsim.image=services \
      org.opencontainers.image.title="skidsim services" \
      org.opencontainers.image.description="skidsim time-master, plant, controller, trajectory services and the skidsim tool"
CMD ["time-master", "--help"]
