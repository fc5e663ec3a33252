# coworkcell in containers: MongoDB, a Zenoh router and one container per entry of
# services.hrc.stack.SERVICES, each running `python -m services.<name>` (the same command
# `hrc up` starts). tests/deploy/test_compose.py keeps this file and SERVICES in step.
#
#   docker compose up -d --build                          # the stack
#   docker compose logs credentials                       # where the API token and the HMI PIN are
#   docker compose --profile experiment up experiment     # one-shot learning run into /out
#   docker compose --profile experiment cp experiment:/out ./out   # its results (volume experiment-out)
#
# Needs Docker Engine >= 24 and Compose >= 2.20 (tests/deploy checks that nothing newer is used).
#
# Secrets: none in this file, and none to write by hand. On first start the one-shot
# `credentials` container (`hrc credentials compose`) generates them into one volume per
# container (credentials-<name>), so each container holds only its own: the MongoDB accounts
# (the mongo image reads them through its *_FILE variables), each service's Zenoh password, the
# MongoDB URL, the API token and the HMI PIN, and the router's configuration with every
# identity's password. Later starts keep them. To choose a value, put it in the environment or
# in a `.env` file next to this file (never commit it): MONGO_INITDB_ROOT_USERNAME,
# MONGO_INITDB_ROOT_PASSWORD, MONGO_APP_USERNAME, MONGO_APP_PASSWORD, HRC_API_TOKEN, HRC_HMI_PIN;
# it replaces the stored one at the next start. MongoDB accounts are created only while the
# mongo-data volume is empty: changing them later does not change the accounts.
# Optional: HRC_CELL (cell1), HRC_MONGO_DB (coworkcell), HRC_LOG_LEVEL (INFO), HRC_IMAGE_TAG
#   (latest), HRC_ZENOH_PUBLISH (127.0.0.1:7447: host address of the router for Zenoh clients
#   outside compose; 0.0.0.0:7447 to let other machines in).
#
# Zenoh access control: every service authenticates to the router with its own user and
# password (HRC_ZENOH_USER, its password in its credentials volume), and the router lets each
# identity do only what services.runtime.access grants it: only the task manager publishes
# hrc/*/results/**, only the dispatcher sends task requests, the executor answers only its
# robot's goals, the HMI only its human's. A client without credentials cannot connect.
#
# Adding a service to SERVICES: copy the `statistics` block below, rename it (its
# HRC_ZENOH_USER and credentials volume too), add the volume to `credentials` and to the
# volumes list, and the service to `experiment.depends_on`. A second human: an `hmi` block
# named hmi-<human> with HRC_HMI_AGENT, HRC_ZENOH_USER hmi-<human>, another host port and
# volume credentials-hmi-<human>, and HRC_HUMANS listing both humans.

name: coworkcell

x-hrc-env: &hrc-env
  HRC_CELL: ${HRC_CELL:-cell1}
  HRC_ZENOH_MODE: client
  HRC_ZENOH_CONNECT: tcp/router:7447
  HRC_HUMANS: ${HRC_HUMANS:-human_right_arm}
  # This container's own credentials volume: its Zenoh password and the MongoDB URL.
  HRC_CREDENTIALS_DIR: /run/hrc/credentials
  HRC_MONGO_URL_FILE: /run/hrc/credentials/mongo-url
  HRC_MONGO_DB: ${HRC_MONGO_DB:-coworkcell}
  HRC_LOG_LEVEL: ${HRC_LOG_LEVEL:-INFO}
  HRC_DATA_DIR: /var/lib/hrc

# What every service container shares: the one image, restart policy and start order. Each
# sets its own environment (HRC_ZENOH_USER: its identity on the bus) and volumes (its own
# credentials volume, read-only).
x-hrc-service: &hrc-service
  image: coworkcell:${HRC_IMAGE_TAG:-latest}
  build:
    context: .
    dockerfile: deploy/Dockerfile
  init: true
  restart: unless-stopped
  networks: [stack]
  depends_on:
    credentials:
      condition: service_completed_successfully
    mongo:
      condition: service_healthy
    router:
      condition: service_healthy

# `hrc status --expect <name>` exits 0 once the service's liveliness token is on the bus.
x-hrc-health: &hrc-health
  interval: 10s
  timeout: 10s
  retries: 3
  start_period: 60s

services:
  credentials:
    image: coworkcell:${HRC_IMAGE_TAG:-latest}
    build:
      context: .
      dockerfile: deploy/Dockerfile
    # Root, to hand each file to the user of the container that reads it; no network.
    user: "0:0"
    network_mode: none
    restart: "no"
    command: ["hrc", "credentials", "compose", "--out", "/secrets"]
    environment:
      HRC_HUMANS: ${HRC_HUMANS:-human_right_arm}
      HRC_DATA_DIR: /tmp/hrc
      # Optional: a value set here (or in .env) replaces the generated one.
      MONGO_INITDB_ROOT_USERNAME: ${MONGO_INITDB_ROOT_USERNAME:-}
      MONGO_INITDB_ROOT_PASSWORD: ${MONGO_INITDB_ROOT_PASSWORD:-}
      MONGO_APP_USERNAME: ${MONGO_APP_USERNAME:-}
      MONGO_APP_PASSWORD: ${MONGO_APP_PASSWORD:-}
      HRC_API_TOKEN: ${HRC_API_TOKEN:-}
      HRC_HMI_PIN: ${HRC_HMI_PIN:-}
    volumes:
      - credentials-mongo:/secrets/mongo
      - credentials-router:/secrets/router
      - credentials-api:/secrets/api
      - credentials-statistics:/secrets/statistics
      - credentials-dispatcher:/secrets/dispatcher
      - credentials-task_manager:/secrets/task_manager
      - credentials-executor:/secrets/executor
      - credentials-hmi:/secrets/hmi-human_right_arm
      - credentials-planner:/secrets/planner
      - credentials-operator:/secrets/operator

  mongo:
    image: mongo:7
    restart: unless-stopped
    environment:
      MONGO_INITDB_ROOT_USERNAME_FILE: /run/hrc/credentials/root_username
      MONGO_INITDB_ROOT_PASSWORD_FILE: /run/hrc/credentials/root_password
      # read by deploy/mongo/initdb/10-hrc-app-user.js on first start
      MONGO_APP_USERNAME_FILE: /run/hrc/credentials/app_username
      MONGO_APP_PASSWORD_FILE: /run/hrc/credentials/app_password
      HRC_MONGO_DB: ${HRC_MONGO_DB:-coworkcell}
    volumes:
      - mongo-data:/data/db
      - ./deploy/mongo/initdb:/docker-entrypoint-initdb.d:ro
      - credentials-mongo:/run/hrc/credentials:ro
    networks: [stack]
    depends_on:
      credentials:
        condition: service_completed_successfully
    healthcheck:
      # Ping through the container's own address, not 127.0.0.1: during first-start
      # initialisation mongod listens on 127.0.0.1 only and is then restarted.
      test: ["CMD-SHELL", "mongosh --quiet --norc --host \"$$(hostname)\" --eval 'quit(db.adminCommand({ping: 1}).ok === 1 ? 0 : 1)'"]
      interval: 5s
      timeout: 10s
      retries: 5
      start_period: 60s

  router:
    # Same Zenoh release as the eclipse-zenoh Python client (pyproject: >=1.10,<1.11).
    image: eclipse/zenoh:1.10.2
    # The configuration `credentials` generated from services.runtime.access, with the
    # dictionary of every identity's password beside it.
    command: ["-c", "/etc/zenoh/hrc/router.json5"]
    init: true
    restart: unless-stopped
    volumes:
      - credentials-router:/etc/zenoh/hrc:ro
    networks: [stack]
    ports:
      - ${HRC_ZENOH_PUBLISH:-127.0.0.1:7447}:7447
    depends_on:
      credentials:
        condition: service_completed_successfully
    healthcheck:
      # The image is alpine with busybox; zenohd has no health command of its own.
      test: ["CMD", "nc", "-z", "127.0.0.1", "7447"]
      interval: 5s
      timeout: 5s
      retries: 3
      start_period: 10s

  api:
    <<: *hrc-service
    command: ["python", "-m", "services.api"]
    environment:
      <<: *hrc-env
      HRC_ZENOH_USER: api
      HRC_API_HOST: 0.0.0.0
      HRC_API_PORT: "8000"
      HRC_API_TOKEN_FILE: /run/hrc/credentials/api-token
    volumes:
      - hrc-data:/var/lib/hrc
      - credentials-api:/run/hrc/credentials:ro
    ports:
      - "8000:8000"
    healthcheck:
      <<: *hrc-health
      # On the bus, and /health answers 200 (store reachable); slim has no curl.
      test: ["CMD-SHELL", "hrc status --expect api > /dev/null && python -c 'import os, urllib.request; urllib.request.urlopen(\"http://127.0.0.1:\" + os.environ[\"HRC_API_PORT\"] + \"/health\", timeout=5)'"]

  statistics:
    <<: *hrc-service
    command: ["python", "-m", "services.statistics"]
    environment:
      <<: *hrc-env
      HRC_ZENOH_USER: statistics
    volumes:
      - hrc-data:/var/lib/hrc
      - credentials-statistics:/run/hrc/credentials:ro
    healthcheck:
      <<: *hrc-health
      test: ["CMD", "hrc", "status", "--expect", "statistics"]

  dispatcher:
    <<: *hrc-service
    command: ["python", "-m", "services.dispatcher"]
    environment:
      <<: *hrc-env
      HRC_ZENOH_USER: dispatcher
    volumes:
      - hrc-data:/var/lib/hrc
      - credentials-dispatcher:/run/hrc/credentials:ro
    healthcheck:
      <<: *hrc-health
      test: ["CMD", "hrc", "status", "--expect", "dispatcher"]

  task_manager:
    <<: *hrc-service
    command: ["python", "-m", "services.task_manager"]
    environment:
      <<: *hrc-env
      HRC_ZENOH_USER: task_manager
    volumes:
      - hrc-data:/var/lib/hrc
      - credentials-task_manager:/run/hrc/credentials:ro
    healthcheck:
      <<: *hrc-health
      test: ["CMD", "hrc", "status", "--expect", "task_manager"]

  executor:
    <<: *hrc-service
    command: ["python", "-m", "services.executor"]
    environment:
      <<: *hrc-env
      HRC_ZENOH_USER: executor
    volumes:
      - hrc-data:/var/lib/hrc
      - credentials-executor:/run/hrc/credentials:ro
    healthcheck:
      <<: *hrc-health
      test: ["CMD", "hrc", "status", "--expect", "executor"]

  hmi:
    <<: *hrc-service
    command: ["python", "-m", "services.hmi"]
    environment:
      <<: *hrc-env
      HRC_ZENOH_USER: hmi-human_right_arm
      HRC_HMI_AGENT: human_right_arm
      HRC_HMI_HOST: 0.0.0.0
      HRC_HMI_PORT: "8080"
      HRC_HMI_PIN_FILE: /run/hrc/credentials/hmi-pin
      HRC_HMI_MODE: ${HRC_HMI_MODE:-operator}
    volumes:
      - hrc-data:/var/lib/hrc
      - credentials-hmi:/run/hrc/credentials:ro
    ports:
      - "8080:8080"
    healthcheck:
      <<: *hrc-health
      test: ["CMD", "hrc", "status", "--expect", "hmi-human_right_arm"]

  planner:
    <<: *hrc-service
    command: ["python", "-m", "services.planner"]
    environment:
      <<: *hrc-env
      HRC_ZENOH_USER: planner
    volumes:
      - hrc-data:/var/lib/hrc
      - credentials-planner:/run/hrc/credentials:ro
    healthcheck:
      <<: *hrc-health
      test: ["CMD", "hrc", "status", "--expect", "planner"]

  experiment:
    <<: *hrc-service
    profiles: [experiment]
    command: ["hrc", "experiment", "learn", "--plans", "50", "--exit", "--out", "/out"]
    restart: "no"
    environment:
      <<: *hrc-env
      HRC_ZENOH_USER: operator
    volumes:
      - experiment-out:/out
      - credentials-operator:/run/hrc/credentials:ro
    # Runs against the whole stack: every service of SERVICES healthy first.
    depends_on:
      mongo:
        condition: service_healthy
      router:
        condition: service_healthy
      api:
        condition: service_healthy
      statistics:
        condition: service_healthy
      dispatcher:
        condition: service_healthy
      task_manager:
        condition: service_healthy
      executor:
        condition: service_healthy
      hmi:
        condition: service_healthy
      planner:
        condition: service_healthy

networks:
  # Every container of the stack. Who may do what on the bus is decided by identity (the
  # router's access control), not by network.
  stack: {}

volumes:
  mongo-data: {}
  hrc-data: {}
  experiment-out: {}
  # One per container: only its own secrets (services.hrc.credentials).
  credentials-mongo: {}
  credentials-router: {}
  credentials-api: {}
  credentials-statistics: {}
  credentials-dispatcher: {}
  credentials-task_manager: {}
  credentials-executor: {}
  credentials-hmi: {}
  credentials-planner: {}
  credentials-operator: {}
