# skidsim under docker compose: the time-master, the plant, controller and trajectory services
# and the recorder, each in its own container on a private network, held together to two cores.
#
# Images (no registry needed; makes skidsim/services:local and skidsim/python:local):
#     docker/build-images.sh                  # here: base image by debootstrap + docker import
#     docker/build-images.sh --public-base    # a machine that can pull: debian:bookworm-slim, python:3.11-slim
#
# The run is secured (mutual TLS, access control: README.md, "Secured runs"): make its
# credentials first, outside the repository, for the participants of the run, and say where:
#     target/release/skidsim credentials ~/.skidsim/compose \
#         --participants plant=plant,controller=controller,trajectory=trajectory,recorder=recorder,terrain=federate,noise=federate
#     export SKIDSIM_CREDENTIALS_DIR=~/.skidsim/compose
# Each container mounts only its own identity's folder, read-only; the time-master refuses to
# start if the credentials were made for other participants than SKIDSIM_PARTICIPANTS.
#
# Run the experiment to completion; the command exits with the run's status:
#     docker compose up --exit-code-from time-master       # Compose v2 plugin
#     docker-compose up --exit-code-from time-master       # Compose v1 (1.29), as on this machine
# --exit-code-from implies --abort-on-container-exit: when the first container exits, compose
# stops the rest and returns the time-master's exit code (0 run completed, 1 failed or aborted:
# a participant died, hung or diverged, 2 bad configuration, 3 a join refused). That is safe:
# every participant exits only after the time-master has announced the end of the run, and the
# services run as PID 1 without a SIGTERM handler, so `stop` cannot cut one short; a straggler
# (the recorder writing its plots) finishes within stop_grace_period. Without the flags,
# `docker compose up` returns when every container has stopped, but always with status 0.
# Then `docker compose ps -a` shows each container's exit code; `docker compose down` cleans up.
#
# Results go to ./out/compose/<run id>/ on the host (SKIDSIM_OUT_ROOT changes ./out/compose):
# samples.csv, the plots, summary.json (digest, steps, steps_per_second) from the recorder, and
# events.json, the run's event log, from the time-master.
#
# Settings, from the environment or a .env file beside this file (defaults in brackets):
#   SKIDSIM_RUN_ID      [compose]          run id: the Zenoh key prefix and the output folder
#   SKIDSIM_SCENARIO    [paper-clients]    a scenario of ./scenarios, by name (no .toml); the
#                                          folder is bind-mounted, so new scenarios need no rebuild
#   SKIDSIM_SCENARIO_DIR [./scenarios]     the folder SKIDSIM_SCENARIO is looked up in
#   SKIDSIM_HOST_PORT   [7447]             host port of the time-master's Zenoh endpoint
#   SKIDSIM_HOST_ADDR   [127.0.0.1]        host address it is published on (0.0.0.0: every
#                                          interface; only holders of the run's credentials
#                                          get a link)
#   SKIDSIM_CREDENTIALS_DIR (required)     the folder `skidsim credentials` made
#   SKIDSIM_CPU         [0]                cpuset of the plant and the controller (the lockstep
#                                          round trip: cheapest with both on one core)
#   SKIDSIM_AUX_CPU     [1]                cpuset of the time-master, trajectory, recorder and
#                                          the Python clients. The two hold the whole network to
#                                          two cores, the layout of `skidsim run --cpu 0
#                                          --aux-cpu 1`; SKIDSIM_CPU=0,1 SKIDSIM_AUX_CPU=0,1
#                                          leaves two cores to the scheduler (slower: docs/speed.md)
#   SKIDSIM_LOWLATENCY  [false]            Zenoh's low-latency transport (all services agree)
#   SKIDSIM_PARTICIPANTS [plant=plant,controller=controller,trajectory=trajectory,recorder=recorder,terrain=federate,noise=federate]
#                                          whom the time-master waits for (add NAME=federate for
#                                          a blocking Python federate)
#   SKIDSIM_IMAGE_TAG   [local]            tag of skidsim/services and skidsim/python
#   SKIDSIM_USER        [0:0]              uid:gid the containers run as (e.g. "$(id -u):$(id -g)",
#                                          with the output folder created beforehand)
#   SKIDSIM_HEARTBEAT_TIMEOUT_MS [5000]    a participant silent this long has hung: the run fails
#   RUST_LOG            [info,zenoh=warn,zenoh_link_tls::utils=error]
#   ZENOH_RUNTIME       [app one thread; tx, acc and net handed to rx, two threads]
#                                          Zenoh's runtime threads (RON), as `skidsim run` gives
#                                          the universal transport (faster than Zenoh's default,
#                                          '()'); with SKIDSIM_LOWLATENCY=true set one thread per
#                                          pool and nothing handed over (docs/speed.md)
#
# A second run beside the first: its own project name (containers, network), run id (keys and
# output folder) and host port:
#     SKIDSIM_RUN_ID=run2 SKIDSIM_HOST_PORT=7448 docker compose -p run2 up --exit-code-from time-master
#
# A client on the host joins the running experiment through the published port, e.g. a Python
# client with eclipse-zenoh connecting to tls/127.0.0.1:7447 with the credentials
# $SKIDSIM_CREDENTIALS_DIR/observer (read only) or .../injector, and the run id as key prefix
# (skidsim/<run id>/...); gossip then also tells it the containers' addresses, which a Linux host
# reaches directly on the bridge network.

x-service: &service
  image: skidsim/services:${SKIDSIM_IMAGE_TAG:-local}
  cpuset: "${SKIDSIM_AUX_CPU:-1}"
  user: "${SKIDSIM_USER:-0:0}"
  networks: [lockstep]
  restart: "no"
  stop_grace_period: 15s
  environment: &environment
    SKIDSIM_RUN_ID: ${SKIDSIM_RUN_ID:-compose}
    SKIDSIM_LOWLATENCY: ${SKIDSIM_LOWLATENCY:-false}
    SKIDSIM_JOIN_TIMEOUT: ${SKIDSIM_JOIN_TIMEOUT:-60}
    RUST_LOG: ${RUST_LOG:-info,zenoh=warn,zenoh_link_tls::utils=error}
    ZENOH_RUNTIME: "${ZENOH_RUNTIME:-(app:(worker_threads:1),rx:(worker_threads:2),tx:(handover:rx),acc:(handover:rx),net:(handover:rx))}"
    SKIDSIM_CREDENTIALS: /credentials

# Every participant connects to the time-master by service name and listens on a free port of
# its own container address, which Zenoh gossip passes on so that the participants connect to
# each other directly (the plant-controller round trip does not go through the time-master).
x-participant: &participant
  <<: *service
  depends_on: [time-master]
  environment:
    <<: *environment
    SKIDSIM_CONNECT: tls/time-master:7447
    SKIDSIM_LISTEN: tls/0.0.0.0:0

services:
  time-master:
    <<: *service
    command:
      - time-master
      - --listen=tls/0.0.0.0:7447
      - --scenario=/scenarios/${SKIDSIM_SCENARIO:-paper-clients}.toml
      - --event-log=/out/events.json
      # More slack than the default 1.5 s: containers on a loaded two-core machine.
      - --heartbeat-timeout-ms=${SKIDSIM_HEARTBEAT_TIMEOUT_MS:-5000}
    environment:
      <<: *environment
      SKIDSIM_PARTICIPANTS: ${SKIDSIM_PARTICIPANTS:-plant=plant,controller=controller,trajectory=trajectory,recorder=recorder,terrain=federate,noise=federate}
    ports:
      - "${SKIDSIM_HOST_ADDR:-127.0.0.1}:${SKIDSIM_HOST_PORT:-7447}:7447"
    volumes:
      - ${SKIDSIM_SCENARIO_DIR:-./scenarios}:/scenarios:ro
      - ${SKIDSIM_OUT_ROOT:-./out/compose}/${SKIDSIM_RUN_ID:-compose}:/out
      - ${SKIDSIM_CREDENTIALS_DIR:?make credentials with skidsim credentials DIR and set SKIDSIM_CREDENTIALS_DIR}/time-master:/credentials:ro

  # The loop's two share a core under batch scheduling (chrt --batch 0, as `skidsim run` does):
  # a thread one of them wakes does not preempt its waker (docs/speed.md).
  plant:
    <<: *participant
    cpuset: "${SKIDSIM_CPU:-0}"
    command: [chrt, --batch, "0", plant-service, --name=plant]
    volumes:
      - ${SKIDSIM_CREDENTIALS_DIR:?}/plant:/credentials:ro

  controller:
    <<: *participant
    cpuset: "${SKIDSIM_CPU:-0}"
    command: [chrt, --batch, "0", controller-service, --name=controller]
    volumes:
      - ${SKIDSIM_CREDENTIALS_DIR:?}/controller:/credentials:ro

  trajectory:
    <<: *participant
    command: [trajectory-service, --name=trajectory]
    volumes:
      - ${SKIDSIM_CREDENTIALS_DIR:?}/trajectory:/credentials:ro

  recorder:
    <<: *participant
    # Flags spelled out (the other services read the same settings from the environment).
    command:
      - skidsim
      - record
      - --run-id=${SKIDSIM_RUN_ID:-compose}
      - --connect=tls/time-master:7447
      - --listen=tls/0.0.0.0:0
      - --out=/out
      - --credentials=/credentials
    volumes:
      - ${SKIDSIM_OUT_ROOT:-./out/compose}/${SKIDSIM_RUN_ID:-compose}:/out
      - ${SKIDSIM_CREDENTIALS_DIR:?}/recorder:/credentials:ro

  # The Python clients of the paper's disturbed experiment (docs/model.md §9): the terrain change at
  # 40 s and the noise on eta1, eta2 and eta3r, injected through the time-master by two blocking
  # federates at exact steps, so the run is deterministic (a federate may inject: each mounts its
  # own identity, terrain/ or noise/, of the credentials): with the default scenario
  # (paper-clients: paper.toml without either) it equals scenarios/paper-disturbed.toml.
  # Another scenario that schedules its own disturbances runs without them:
  #     SKIDSIM_SCENARIO=paper SKIDSIM_PARTICIPANTS=plant=plant,controller=controller,trajectory=trajectory,recorder=recorder \
  #         docker compose up --exit-code-from time-master --scale terrain=0 --scale noise=0
  terrain: &client
    image: skidsim/python:${SKIDSIM_IMAGE_TAG:-local}
    cpuset: "${SKIDSIM_AUX_CPU:-1}"
    user: "${SKIDSIM_USER:-0:0}"
    networks: [lockstep]
    restart: "no"
    depends_on: [time-master]
    environment:
      SKIDSIM_CREDENTIALS: /credentials
    volumes:
      - ./clients/python/examples:/examples:ro
      - ${SKIDSIM_CREDENTIALS_DIR:?}/terrain:/credentials:ro
    command:
      - python3
      - /examples/experiment_client.py
      - terrain
      - --endpoint=tls/time-master:7447
      - --listen=tls/0.0.0.0:0
      - --run-id=${SKIDSIM_RUN_ID:-compose}

  noise:
    <<: *client
    volumes:
      - ./clients/python/examples:/examples:ro
      - ${SKIDSIM_CREDENTIALS_DIR:?}/noise:/credentials:ro
    command:
      - python3
      - /examples/experiment_client.py
      - noise
      - --endpoint=tls/time-master:7447
      - --listen=tls/0.0.0.0:0
      - --run-id=${SKIDSIM_RUN_ID:-compose}

networks:
  lockstep:
    driver: bridge
