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
# Required: HRC_CELL (this cell's id, lower case: it is part of the compose project name),
#   HRC_SITE_ADDR (the site machine's IP address: the replica set members and the site router).
# Optional: HRC_SITE_ZENOH (tcp/<HRC_SITE_ADDR>:7447; tls/<name>:7447 with TLS, README.md),
#   HRC_ZENOH_PUBLISH (127.0.0.1:7447: host address of the cell router for Zenoh clients on
#   the cell's LAN; 0.0.0.0:7447 to let them in), HRC_HMI_PUBLISH (8080), HRC_HMI_MODE
#   (operator), HRC_MONGO_DB (coworkcell), HRC_LOG_LEVEL (INFO), HRC_IMAGE_TAG (latest).
#
# Zenoh access control (zenoh-cell-router.json5, rendered with HRC_CELL by
# zenoh-cell-router.sh) tells this cell's services from everything else by the router's
# interface: stack0 (network `stack`: the containers here) or edge0 (network `edge`: the
# published port and the default route, so also the link to the site router). Only stack0
# may publish hrc/<cell>/results/**, and stack0 may use nothing but hrc/<cell>/**.
# Fixed interface names need Docker Engine >= 28.1 and Compose >= 2.36.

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
  # Service state under HRC_DATA_DIR (the task manager's outbox, the HMI's sessions)
  # survives re-creating containers; each service keeps its own subfolder.
  volumes:
    - hrc-data:/var/lib/hrc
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
  start_interval: 2s

services:
  cell-router:
    # Same Zenoh release as the eclipse-zenoh Python client (pyproject: >=1.10,<1.11).
    image: eclipse/zenoh:1.10.2
    # Renders the template with HRC_CELL and HRC_SITE_ZENOH, then runs /zenohd on it.
    entrypoint: ["/bin/sh", "/etc/zenoh/cell-router.sh"]
    init: true
    restart: unless-stopped
    environment:
      HRC_CELL: ${HRC_CELL:?set HRC_CELL to this cell's id (see compose.cell.yaml)}
      HRC_SITE_ZENOH: ${HRC_SITE_ZENOH:-tcp/${HRC_SITE_ADDR:?set HRC_SITE_ADDR to the site machine's IP address (see compose.cell.yaml)}:7447}
    volumes:
      - ./zenoh-cell-router.json5:/etc/zenoh/cell-router.json5:ro
      - ./zenoh-cell-router.sh:/etc/zenoh/cell-router.sh:ro
    networks:
      stack:
        interface_name: stack0
      edge:
        interface_name: edge0
        # The published port is mapped into the gateway network, and outgoing links (to the
        # site router) leave through it: make that `edge`, so neither arrives on stack0.
        gw_priority: 1
    ports:
      - ${HRC_ZENOH_PUBLISH:-127.0.0.1:7447}:7447
    healthcheck:
      test: ["CMD", "nc", "-z", "127.0.0.1", "7447"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 10s
      start_interval: 1s

  dispatcher:
    <<: *hrc-service
    command: ["python", "-m", "services.dispatcher"]
    healthcheck:
      <<: *hrc-health
      test: ["CMD", "hrc", "status", "--expect", "dispatcher"]

  task_manager:
    <<: *hrc-service
    command: ["python", "-m", "services.task_manager"]
    healthcheck:
      <<: *hrc-health
      test: ["CMD", "hrc", "status", "--expect", "task_manager"]

  executor:
    <<: *hrc-service
    command: ["python", "-m", "services.executor"]
    healthcheck:
      <<: *hrc-health
      test: ["CMD", "hrc", "status", "--expect", "executor"]

  hmi:
    <<: *hrc-service
    command: ["python", "-m", "services.hmi"]
    environment:
      <<: *hrc-env
      HRC_HMI_AGENT: human_right_arm
      HRC_HMI_HOST: 0.0.0.0
      HRC_HMI_PORT: "8080"
      HRC_HMI_PIN: ${HRC_HMI_PIN:?set HRC_HMI_PIN (see compose.cell.yaml)}
      HRC_HMI_MODE: ${HRC_HMI_MODE:-operator}
    ports:
      - ${HRC_HMI_PUBLISH:-8080}:8080
    healthcheck:
      <<: *hrc-health
      test: ["CMD", "hrc", "status", "--expect", "hmi-human_right_arm"]

networks:
  # The cell's containers; the only network the cell router's ACL trusts.
  stack: {}
  # The cell router's side for everything else: Zenoh clients on the cell's LAN through the
  # published port, and the outgoing link to the site router.
  edge: {}

volumes:
  hrc-data: {}
