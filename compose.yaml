# skidsim under docker compose: the paper's disturbed experiment, each participant in its own
# container on a private network, held together to two cores. In a fresh clone:
#
#     docker compose up            # Compose v2; `docker-compose up` (v1, 1.29) runs the same file
#
# builds the images (docker/Dockerfile: the Rust workspace and the Python client compiled inside
# docker, FROM rust:1.95-slim-bookworm, debian:bookworm-slim and python:3.11-slim-bookworm;
# docker/offline-bases.sh makes stand-ins of those where nothing can be pulled), makes the run's
# credentials on first use (the one-shot `credentials` service), runs the experiment secured
# (mutual TLS, access control: docs/security.md) and ends with the `result` service's lines: the
# run's steps, digest and where its files are. `up` exits 0 when the run completed, else non-zero
# (the result waits for the time-master and the recorder to exit 0). A participant that dies or
# is killed does not end `up`: start it again (`docker compose start plant`) and the run goes
# back to its last checkpoint; `python -m skidsim.compose fault` does that for you
# (docs/compose.md). Then `docker compose down` removes the containers and the network.
#
# Results go to ./out/compose/<run id>/ (samples.csv, the plots, summary.json from the recorder;
# events.json, the run's event log, from the time-master), owned by the owner of this checkout.
#
# Settings, from the environment or a .env file beside this file (defaults in brackets):
#   SKIDSIM_RUN_ID      [compose]          run id: the Zenoh key prefix and the output folder
#   SKIDSIM_SCENARIO    [paper-clients]    a scenario of SKIDSIM_SCENARIO_DIR by name (no .toml);
#                                          the folder is bind-mounted, so new scenarios need no
#                                          rebuild
#   SKIDSIM_SCENARIO_DIR [./scenarios]     the folder SKIDSIM_SCENARIO is looked up in
#   SKIDSIM_OUT_ROOT    [./out/compose]    where the run's output folder goes
#   SKIDSIM_CREDENTIALS_DIR [./out/compose-credentials]
#                                          the run's credentials, one folder per identity
#                                          (observer/ and injector/ for clients on the host)
#   SKIDSIM_USER        [owner of this file] uid:gid the services run as and the files belong to
#   SKIDSIM_HOST_PORT   [7447]             host port of the time-master's Zenoh endpoint
#   SKIDSIM_HOST_ADDR   [127.0.0.1]        host address it is published on (0.0.0.0: every
#                                          interface; only holders of the run's credentials
#                                          get a link)
#   SKIDSIM_CPU         [0]                cpuset of the plant and the controller (the lockstep
#                                          round trip: cheapest with both on one core)
#   SKIDSIM_AUX_CPU     [1]                cpuset of the time-master, trajectory, recorder and
#                                          the Python clients: the layout of `skidsim run --cpu 0
#                                          --aux-cpu 1` (SKIDSIM_CPU=0,1 SKIDSIM_AUX_CPU=0,1 leaves
#                                          two cores to the scheduler; one core: SKIDSIM_AUX_CPU=0)
#   SKIDSIM_LOWLATENCY  [false]            Zenoh's low-latency transport (all services agree)
#   SKIDSIM_CONTROLLER_COMPONENT, SKIDSIM_PLANT_COMPONENT, SKIDSIM_TRAJECTORY_COMPONENT [unset]
#                                          FILE.py:CLASS, a Python class in the place of that
#                                          role's service (docs/components.md), FILE relative
#                                          to SKIDSIM_COMPONENTS_DIR; unset: the service
#   SKIDSIM_COMPONENTS_DIR [./clients/python/examples]
#                                          the folder of the components' files, bind-mounted
#                                          read-only at /components (no rebuild for a new one)
#   SKIDSIM_PARTICIPANTS [plant=plant,controller=controller,trajectory=trajectory,recorder=recorder,terrain=federate,noise=federate]
#                                          whom the time-master waits for, and whom the
#                                          credentials are made for
#   SKIDSIM_IMAGE_TAG   [local]            tag of skidsim/services and skidsim/python
#   SKIDSIM_HEARTBEAT_TIMEOUT_MS [5000]    a participant silent this long has hung
#   SKIDSIM_RECOVERY_TIMEOUT_MS [30000]    how long the run waits for a lost participant's
#                                          replacement
#   SKIDSIM_JOIN_TIMEOUT [60]              seconds a participant waits for the time-master
#   RUST_LOG            [info,zenoh=warn,zenoh_link_tls::utils=error]
#   ZENOH_RUNTIME       [one thread for each of app, tx, acc and net; rx two threads]
#                                          Zenoh's runtime threads (RON), as `skidsim run` gives
#                                          the universal transport; with SKIDSIM_LOWLATENCY=true
#                                          set one thread per pool and nothing handed over
#
# A second run beside the first: its own project name, run id and host port:
#     SKIDSIM_RUN_ID=run2 SKIDSIM_HOST_PORT=7448 docker compose -p run2 up

x-services-image: &services-image
  image: skidsim/services:${SKIDSIM_IMAGE_TAG:-local}
  # Built by the `credentials` service (everything starts after it); never pulled.
  pull_policy: never

x-environment: &environment
  SKIDSIM_RUN_ID: ${SKIDSIM_RUN_ID:-compose}
  SKIDSIM_LOWLATENCY: ${SKIDSIM_LOWLATENCY:-false}
  SKIDSIM_JOIN_TIMEOUT: ${SKIDSIM_JOIN_TIMEOUT:-60}
  RUST_LOG: ${RUST_LOG:-info,zenoh=warn,zenoh_link_tls::utils=error}
  ZENOH_RUNTIME: "${ZENOH_RUNTIME:-(app:(worker_threads:1),rx:(worker_threads:2),tx:(worker_threads:1),acc:(worker_threads:1),net:(worker_threads:1))}"
  SKIDSIM_CREDENTIALS: /credentials

# Every participant connects to the time-master by service name and listens on a free port of
# its own container address, which Zenoh gossip passes on so that the participants connect to
# each other directly (the plant-controller round trip does not go through the time-master).
# Each mounts only its own identity's folder of the credentials, read-only, at /credentials.
x-participant: &participant
  <<: *services-image
  cpuset: "${SKIDSIM_AUX_CPU:-1}"
  networks: [lockstep]
  restart: "no"
  stop_grace_period: 15s
  depends_on: &after-time-master
    credentials:
      condition: service_completed_successfully
    time-master:
      condition: service_started
  environment:
    <<: *environment
    SKIDSIM_CONNECT: tls/time-master:7447
    SKIDSIM_LISTEN: tls/0.0.0.0:0

# The plant, the controller and the trajectory: a participant from the python image, built
# here too (the same image as the Python clients'), told which roles are Python components.
x-loop-role: &loop-role
  <<: *participant
  image: skidsim/python:${SKIDSIM_IMAGE_TAG:-local}
  build:
    context: .
    dockerfile: docker/Dockerfile
    target: python
  environment:
    <<: *environment
    SKIDSIM_CONNECT: tls/time-master:7447
    SKIDSIM_LISTEN: tls/0.0.0.0:0
    SKIDSIM_CONTROLLER_COMPONENT: ${SKIDSIM_CONTROLLER_COMPONENT:-}
    SKIDSIM_PLANT_COMPONENT: ${SKIDSIM_PLANT_COMPONENT:-}
    SKIDSIM_TRAJECTORY_COMPONENT: ${SKIDSIM_TRAJECTORY_COMPONENT:-}

services:
  # One-shot: the run's credentials (made on first use, kept in SKIDSIM_CREDENTIALS_DIR) and
  # output folder, owned by the user (docker/compose-init.sh). It builds the services image.
  credentials:
    image: skidsim/services:${SKIDSIM_IMAGE_TAG:-local}
    build:
      context: .
      dockerfile: docker/Dockerfile
      target: services
    network_mode: none
    restart: "no"
    command: [skidsim-compose-init]
    environment:
      SKIDSIM_RUN_ID: ${SKIDSIM_RUN_ID:-compose}
      SKIDSIM_PARTICIPANTS: ${SKIDSIM_PARTICIPANTS:-plant=plant,controller=controller,trajectory=trajectory,recorder=recorder,terrain=federate,noise=federate}
      SKIDSIM_USER: ${SKIDSIM_USER:-}
    volumes:
      - ./compose.yaml:/project/compose.yaml:ro
      - ./out:/project/out
      - ${SKIDSIM_OUT_ROOT:-./out/compose}:/outroot
      - ${SKIDSIM_CREDENTIALS_DIR:-./out/compose-credentials}:/store

  time-master:
    <<: *services-image
    cpuset: "${SKIDSIM_AUX_CPU:-1}"
    networks: [lockstep]
    restart: "no"
    stop_grace_period: 15s
    depends_on:
      credentials:
        condition: service_completed_successfully
    command:
      - time-master
      - --listen=tls/0.0.0.0:7447
      - --scenario=/scenarios/${SKIDSIM_SCENARIO:-paper-clients}.toml
      - --event-log=/out/events.json
      # More slack than the default 1.5 s: containers on a loaded two-core machine.
      - --heartbeat-timeout-ms=${SKIDSIM_HEARTBEAT_TIMEOUT_MS:-5000}
      - --recovery-timeout-ms=${SKIDSIM_RECOVERY_TIMEOUT_MS:-30000}
    environment:
      <<: *environment
      SKIDSIM_PARTICIPANTS: ${SKIDSIM_PARTICIPANTS:-plant=plant,controller=controller,trajectory=trajectory,recorder=recorder,terrain=federate,noise=federate}
    ports:
      - "${SKIDSIM_HOST_ADDR:-127.0.0.1}:${SKIDSIM_HOST_PORT:-7447}:7447"
    volumes:
      - ${SKIDSIM_SCENARIO_DIR:-./scenarios}:/scenarios:ro
      - ${SKIDSIM_OUT_ROOT:-./out/compose}/${SKIDSIM_RUN_ID:-compose}:/out
      - ${SKIDSIM_CREDENTIALS_DIR:-./out/compose-credentials}/time-master:/credentials:ro

  # The loop's two share a core under batch scheduling (chrt --batch 0, as `skidsim run` does):
  # a thread one of them wakes does not preempt its waker (docs/speed.md). The three roles run
  # from the python image, whose skidsim-role (docker/role.sh) starts the role's service, or the
  # Python class SKIDSIM_<ROLE>_COMPONENT names in its place.
  plant:
    <<: *loop-role
    cpuset: "${SKIDSIM_CPU:-0}"
    command: [chrt, --batch, "0", skidsim-role, plant]
    volumes:
      - ${SKIDSIM_COMPONENTS_DIR:-./clients/python/examples}:/components:ro
      - ${SKIDSIM_CREDENTIALS_DIR:-./out/compose-credentials}/plant:/credentials:ro

  controller:
    <<: *loop-role
    cpuset: "${SKIDSIM_CPU:-0}"
    command: [chrt, --batch, "0", skidsim-role, controller]
    volumes:
      - ${SKIDSIM_COMPONENTS_DIR:-./clients/python/examples}:/components:ro
      - ${SKIDSIM_CREDENTIALS_DIR:-./out/compose-credentials}/controller:/credentials:ro

  trajectory:
    <<: *loop-role
    command: [skidsim-role, trajectory]
    volumes:
      - ${SKIDSIM_COMPONENTS_DIR:-./clients/python/examples}:/components:ro
      - ${SKIDSIM_CREDENTIALS_DIR:-./out/compose-credentials}/trajectory:/credentials:ro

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
      - --quiet
    environment:
      <<: *environment
      SKIDSIM_HOST_OUT: ${SKIDSIM_OUT_ROOT:-./out/compose}/${SKIDSIM_RUN_ID:-compose}
    volumes:
      - ${SKIDSIM_OUT_ROOT:-./out/compose}/${SKIDSIM_RUN_ID:-compose}:/out
      - ${SKIDSIM_CREDENTIALS_DIR:-./out/compose-credentials}/recorder:/credentials:ro

  # The Python clients of the paper's disturbed experiment (docs/model.md §9): the terrain change at
  # 40 s and the noise on eta1, eta2 and eta3r, injected through the time-master by two blocking
  # federates at exact steps, so the run is deterministic: with the default scenario
  # (paper-clients: paper.toml without either) it equals scenarios/paper-disturbed.toml.
  # A scenario that schedules its own disturbances runs without them (docs/compose.md):
  #     SKIDSIM_SCENARIO=paper SKIDSIM_PARTICIPANTS=plant=plant,controller=controller,trajectory=trajectory,recorder=recorder \
  #         docker compose up --scale terrain=0 --scale noise=0
  terrain: &client
    image: skidsim/python:${SKIDSIM_IMAGE_TAG:-local}
    build:
      context: .
      dockerfile: docker/Dockerfile
      target: python
    cpuset: "${SKIDSIM_AUX_CPU:-1}"
    networks: [lockstep]
    restart: "no"
    depends_on: *after-time-master
    environment:
      SKIDSIM_CREDENTIALS: /credentials
    volumes:
      - ./clients/python/examples:/examples:ro
      - ${SKIDSIM_CREDENTIALS_DIR:-./out/compose-credentials}/terrain:/credentials:ro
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
      - ${SKIDSIM_CREDENTIALS_DIR:-./out/compose-credentials}/noise:/credentials:ro
    command:
      - python3
      - /examples/experiment_client.py
      - noise
      - --endpoint=tls/time-master:7447
      - --listen=tls/0.0.0.0:0
      - --run-id=${SKIDSIM_RUN_ID:-compose}

  # One-shot, last: once the time-master and the recorder have exited 0, the run's digest and
  # where its files are on the host (docker/compose-result.sh). Were either to fail, compose
  # reports it and `up` exits non-zero.
  result:
    <<: *services-image
    network_mode: none
    restart: "no"
    depends_on:
      time-master:
        condition: service_completed_successfully
      recorder:
        condition: service_completed_successfully
    command: [skidsim-compose-result]
    environment:
      SKIDSIM_RUN_ID: ${SKIDSIM_RUN_ID:-compose}
      SKIDSIM_HOST_OUT: ${SKIDSIM_OUT_ROOT:-./out/compose}/${SKIDSIM_RUN_ID:-compose}
    volumes:
      - ${SKIDSIM_OUT_ROOT:-./out/compose}/${SKIDSIM_RUN_ID:-compose}:/out:ro

networks:
  lockstep:
    driver: bridge
