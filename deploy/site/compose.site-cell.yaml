# The site's services for ONE cell (deploy/site/README.md): api, statistics and planner, each
# `python -m services.<name>` with HRC_CELL of that cell. They run on the site machine,
# beside compose.site.yaml (whose network hrc-site-stack they join: start that first), as
# one compose project per cell, because each of these services serves the one cell of its
# HRC_CELL (statistics and planner answer hrc/<HRC_CELL>/…, and the API sends plans and
# recomputes to its HRC_CELL).
#
#   cd deploy/site
#   HRC_CELL=cell1 HRC_API_PUBLISH=8001 docker compose -f compose.site-cell.yaml up -d --build
#   HRC_CELL=cell2 HRC_API_PUBLISH=8002 docker compose -f compose.site-cell.yaml up -d
#   HRC_CELL=cell2 docker compose -f compose.site-cell.yaml down      # that cell's site services only
#
# Secrets (deploy/site/.env, shared with compose.site.yaml; this file holds none):
#   MONGO_APP_USERNAME, MONGO_APP_PASSWORD   the services' MongoDB account (URL-safe characters: hex)
#   HRC_API_TOKEN                            bearer token for this cell's API write endpoints
# Required: HRC_CELL (lower case: it is part of the compose project name).
# Optional: HRC_API_PUBLISH (8000: host port of this cell's API), HRC_MONGO_DB (coworkcell),
#   HRC_LOG_LEVEL (INFO), HRC_IMAGE_TAG (latest), HRC_PLANNER_WORKERS (2: CP-SAT threads).
# Zenoh: each service authenticates to the site router as its identity (api, statistics,
# planner), with the password compose.site.yaml's `credentials` made in its volume
# (hrc-site-credentials-<name>, shared by every cell's project: start compose.site.yaml first).

name: hrc-site-${HRC_CELL:?set HRC_CELL to the cell these site services serve (see compose.site-cell.yaml)}

x-hrc-env: &hrc-env
  HRC_CELL: ${HRC_CELL:?set HRC_CELL to the cell these site services serve (see compose.site-cell.yaml)}
  HRC_ZENOH_MODE: client
  HRC_ZENOH_CONNECT: tcp/site-router:7447
  # The replica set: any reachable member is enough to discover the others; writes wait for
  # a majority (an acknowledged write survives losing a member) and are retried once on a
  # failover.
  HRC_MONGO_URL: mongodb://${MONGO_APP_USERNAME:?set MONGO_APP_USERNAME in deploy/site/.env}:${MONGO_APP_PASSWORD:?set MONGO_APP_PASSWORD in deploy/site/.env}@mongo1:27017,mongo2:27018,mongo3:27019/?replicaSet=rs0&authSource=admin&w=majority&retryWrites=true
  HRC_MONGO_DB: ${HRC_MONGO_DB:-coworkcell}
  HRC_LOG_LEVEL: ${HRC_LOG_LEVEL:-INFO}
  HRC_DATA_DIR: /var/lib/hrc
  HRC_HUMANS: ${HRC_HUMANS:-human_right_arm}
  HRC_CREDENTIALS_DIR: /run/hrc/credentials

x-hrc-service: &hrc-service
  image: coworkcell:${HRC_IMAGE_TAG:-latest}
  build:
    context: ../..
    dockerfile: deploy/Dockerfile
  init: true
  restart: unless-stopped
  environment: *hrc-env
  networks: [stack]

# `hrc status --expect <name>` exits 0 once the service's liveliness token is on the bus.
x-hrc-health: &hrc-health
  interval: 30s
  timeout: 10s
  retries: 3
  start_period: 30s

services:
  api:
    <<: *hrc-service
    command: ["python", "-m", "services.api"]
    environment:
      <<: *hrc-env
      HRC_ZENOH_USER: api
      # Reads may go to a secondary while there is no primary (a failover), so dashboards
      # keep answering; writes always go to the primary.
      HRC_MONGO_URL: mongodb://${MONGO_APP_USERNAME:?set MONGO_APP_USERNAME in deploy/site/.env}:${MONGO_APP_PASSWORD:?set MONGO_APP_PASSWORD in deploy/site/.env}@mongo1:27017,mongo2:27018,mongo3:27019/?replicaSet=rs0&authSource=admin&w=majority&retryWrites=true&readPreference=primaryPreferred
      HRC_API_HOST: 0.0.0.0
      HRC_API_PORT: "8000"
      HRC_API_TOKEN: ${HRC_API_TOKEN:?set HRC_API_TOKEN in deploy/site/.env}
    ports:
      - ${HRC_API_PUBLISH:-8000}:8000
    volumes:
      - hrc-data:/var/lib/hrc
      - credentials-api:/run/hrc/credentials:ro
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

  planner:
    <<: *hrc-service
    command: ["python", "-m", "services.planner"]
    environment:
      <<: *hrc-env
      HRC_ZENOH_USER: planner
      HRC_PLANNER_WORKERS: ${HRC_PLANNER_WORKERS:-2}
    volumes:
      - hrc-data:/var/lib/hrc
      - credentials-planner:/run/hrc/credentials:ro
    healthcheck:
      <<: *hrc-health
      test: ["CMD", "hrc", "status", "--expect", "planner"]

networks:
  # compose.site.yaml's network: the site router and the replica set are on it.
  stack:
    name: hrc-site-stack
    external: true

volumes:
  hrc-data: {}
  # compose.site.yaml's: each service's own Zenoh password.
  credentials-api:
    name: hrc-site-credentials-api
    external: true
  credentials-statistics:
    name: hrc-site-credentials-statistics
    external: true
  credentials-planner:
    name: hrc-site-credentials-planner
    external: true
