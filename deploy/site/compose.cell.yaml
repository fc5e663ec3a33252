# One cell's machine of a multi-cell deployment (deploy/site/README.md): the cell's Zenoh
# router, connected to the site router, and the services of the cell's control loop, each
# `python -m services.<name>`: dispatcher, task_manager, executor, hmi. The loop's messages
# go through this machine's router only; the database is the site's replica set.
#
#   cd deploy/site
#   docker compose -f compose.cell.yaml up -d --build        # with HRC_CELL and HRC_SITE_ADDR set
#
# Secrets (the environment or deploy/site/.env on this machine; this file holds none):
#   MONGO_APP_USERNAME, MONGO_APP_PASSWORD   the services' MongoDB account (URL-safe characters: hex)
#   HRC_HMI_PIN                              the operator's PIN for the HMI page
#   HRC_CELL_ROUTER_PASSWORD                 the cell router's password at the site router, made by
#                                            the site's first start (README.md, "Access control")
# Required: HRC_CELL (this cell's id, lower case: it is part of the compose project name),
#   HRC_SITE_ADDR (the site machine's IP address: the replica set members and the site router).
# Optional: HRC_SITE_ZENOH (tcp/<HRC_SITE_ADDR>:7447; tls/<name>:7447 with TLS, README.md),
#   HRC_HUMANS (human_right_arm), HRC_ZENOH_PUBLISH (127.0.0.1:7447: host address of the cell
#   router for Zenoh clients on the cell's LAN; 0.0.0.0:7447 to let them in), HRC_HMI_PUBLISH
#   (8080), HRC_HMI_MODE (operator), HRC_MONGO_DB (coworkcell), HRC_LOG_LEVEL (INFO),
#   HRC_IMAGE_TAG (latest).
#
# Zenoh access control by identity, as in the one-machine compose.yaml: on first start the
# one-shot `credentials` (deploy/site/credentials.py) gives each service its own Zenoh password
# in a volume of its own, and writes the cell router's configuration, generated from
# services.runtime.access: each service may do only what its identity is granted, the router
# authenticates to the site router as cell-router-<HRC_CELL>, and the site link may carry only
# what the site's services may do on hrc/<HRC_CELL>/. A client without credentials cannot
# connect. Needs Docker Engine >= 24 and Compose >= 2.20 (tests/deploy checks that).

name: hrc-cell-${HRC_CELL:?set HRC_CELL to this cell's id (see compose.cell.yaml)}

x-hrc-env: &hrc-env
  HRC_CELL: ${HRC_CELL:?set HRC_CELL to this cell's id (see compose.cell.yaml)}
  HRC_ZENOH_MODE: client
  HRC_ZENOH_CONNECT: tcp/cell-router:7447
  # The site's replica set (names resolved by extra_hosts below); majority writes, retried
  # once on a failover. While the site is unreachable the task manager keeps results in its
  # outbox under HRC_DATA_DIR (a volume) and stores them when the site is back.
  HRC_MONGO_URL: mongodb://${MONGO_APP_USERNAME:?set MONGO_APP_USERNAME (see compose.cell.yaml)}:${MONGO_APP_PASSWORD:?set MONGO_APP_PASSWORD (see compose.cell.yaml)}@mongo1:27017,mongo2:27018,mongo3:27019/?replicaSet=rs0&authSource=admin&w=majority&retryWrites=true
  HRC_MONGO_DB: ${HRC_MONGO_DB:-coworkcell}
  HRC_LOG_LEVEL: ${HRC_LOG_LEVEL:-INFO}
  HRC_DATA_DIR: /var/lib/hrc
  HRC_HUMANS: ${HRC_HUMANS:-human_right_arm}
  # This container's own credentials volume (its Zenoh password), mounted read-only.
  HRC_CREDENTIALS_DIR: /run/hrc/credentials

x-hrc-service: &hrc-service
  image: coworkcell:${HRC_IMAGE_TAG:-latest}
  build:
    context: ../..
    dockerfile: deploy/Dockerfile
  init: true
  restart: unless-stopped
  environment: *hrc-env
  # The replica set's member names (as in its configuration) point at the site machine.
  extra_hosts:
    - mongo1=${HRC_SITE_ADDR:?set HRC_SITE_ADDR to the site machine's IP address (see compose.cell.yaml)}
    - mongo2=${HRC_SITE_ADDR:?set HRC_SITE_ADDR to the site machine's IP address (see compose.cell.yaml)}
    - mongo3=${HRC_SITE_ADDR:?set HRC_SITE_ADDR to the site machine's IP address (see compose.cell.yaml)}
  networks: [stack]
  # No dependency on the site: the cell starts, and keeps running, without it.
  depends_on:
    cell-router:
      condition: service_healthy

# `hrc status --expect <name>` exits 0 once the service's liveliness token is on the bus.
x-hrc-health: &hrc-health
  interval: 30s
  timeout: 10s
  retries: 3
  start_period: 30s

services:
  credentials:
    image: coworkcell:${HRC_IMAGE_TAG:-latest}
    build:
      context: ../..
      dockerfile: deploy/Dockerfile
    # Root, to hand each file to the user of the container that reads it; no network.
    user: "0:0"
    network_mode: none
    restart: "no"
    command: ["python", "/opt/site/credentials.py", "cell", "--out", "/secrets"]
    environment:
      HRC_CELL: ${HRC_CELL:?set HRC_CELL to this cell's id (see compose.cell.yaml)}
      HRC_HUMANS: ${HRC_HUMANS:-human_right_arm}
      HRC_DATA_DIR: /tmp/hrc
      HRC_SITE_ZENOH: ${HRC_SITE_ZENOH:-tcp/${HRC_SITE_ADDR:?set HRC_SITE_ADDR to the site machine's IP address (see compose.cell.yaml)}:7447}
      HRC_CELL_ROUTER_PASSWORD: ${HRC_CELL_ROUTER_PASSWORD:?set HRC_CELL_ROUTER_PASSWORD to this cell router's password from the site (deploy/site/README.md)}
    volumes:
      - ./credentials.py:/opt/site/credentials.py:ro
      - credentials-router:/secrets/router
      - credentials-dispatcher:/secrets/dispatcher
      - credentials-task_manager:/secrets/task_manager
      - credentials-executor:/secrets/executor
      - credentials-hmi:/secrets/hmi-human_right_arm
      - credentials-operator:/secrets/operator

  cell-router:
    # Same Zenoh release as the eclipse-zenoh Python client (pyproject: >=1.10,<1.11).
    image: eclipse/zenoh:1.10.2
    # The configuration `credentials` generated, with the dictionary of the cell's identities.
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
      test: ["CMD", "nc", "-z", "127.0.0.1", "7447"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 10s

  dispatcher:
    <<: *hrc-service
    command: ["python", "-m", "services.dispatcher"]
    environment:
      <<: *hrc-env
      HRC_ZENOH_USER: dispatcher
    # Service state under HRC_DATA_DIR (the task manager's outbox, the HMI's sessions)
    # survives re-creating containers; each service keeps its own subfolder.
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
    # Service state under HRC_DATA_DIR (the task manager's outbox, the HMI's sessions)
    # survives re-creating containers; each service keeps its own subfolder.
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
    # Service state under HRC_DATA_DIR (the task manager's outbox, the HMI's sessions)
    # survives re-creating containers; each service keeps its own subfolder.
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
      HRC_HMI_PIN: ${HRC_HMI_PIN:?set HRC_HMI_PIN (see compose.cell.yaml)}
      HRC_HMI_MODE: ${HRC_HMI_MODE:-operator}
    volumes:
      - hrc-data:/var/lib/hrc
      - credentials-hmi:/run/hrc/credentials:ro
    ports:
      - ${HRC_HMI_PUBLISH:-8080}:8080
    healthcheck:
      <<: *hrc-health
      test: ["CMD", "hrc", "status", "--expect", "hmi-human_right_arm"]

networks:
  # The cell's containers. Who may do what on the bus is decided by identity (the cell
  # router's access control), not by network.
  stack: {}

volumes:
  hrc-data: {}
  # One per container: only its own secrets (credentials.py).
  credentials-router: {}
  credentials-dispatcher: {}
  credentials-task_manager: {}
  credentials-executor: {}
  credentials-hmi: {}
  # For Zenoh clients on the cell's LAN (`hrc` on a laptop): user `operator`.
  credentials-operator: {}
