# The site machine of a multi-cell deployment (deploy/site/README.md): a 3-member MongoDB
# replica set with keyFile authentication, a one-shot that initiates it, and the site Zenoh
# router that every cell router connects to. The site's per-cell services (api, statistics,
# planner of each cell) run beside it from compose.site-cell.yaml, one project per cell,
# on this file's network `hrc-site-stack`.
#
#   cd deploy/site
#   docker compose -f compose.site.yaml up -d
#   docker compose -f compose.site.yaml wait mongo-init    # prints its exit code: 0 = initiated, primary + majority up
#
# Secrets: this file holds none. Set these in the environment or in deploy/site/.env (never
# commit it; the repository's .gitignore lists .env), e.g. `openssl rand -hex 24` each:
#   MONGO_INITDB_ROOT_USERNAME, MONGO_INITDB_ROOT_PASSWORD  root account, created on mongo1's first start
#   MONGO_APP_USERNAME, MONGO_APP_PASSWORD   the services' account (readWrite on HRC_MONGO_DB only),
#                                            created on mongo1's first start by deploy/mongo/initdb/
#   HRC_MONGO_KEYFILE   path of the replica set's shared keyfile, outside the repository, made once with
#                       `openssl rand -base64 756 > /etc/coworkcell/mongo-keyfile` (the members copy it
#                       to a private 0400 file owned by mongodb at start; mongod refuses looser ones)
# Optional: HRC_MONGO_DB (coworkcell), HRC_SITE_BIND (0.0.0.0: the address the Zenoh and MongoDB
#   ports are published on; the cell machines must reach them, nothing else should: firewall them),
#   HRC_MONGO_CACHE_GB (1: WiredTiger cache of EACH member; three share this machine's memory),
#   HRC_MONGO_OPLOG_MB (2048: oplog of each member, how long a member may be down and still catch up).
#
# Replica set members are named mongo1:27017, mongo2:27018, mongo3:27019 (one port each, so
# all three can be published on one address). Those names are what drivers connect to after
# discovery: containers here resolve them by compose DNS, cell machines by extra_hosts
# (compose.cell.yaml maps them to HRC_SITE_ADDR).
#
# Zenoh access control by identity, as in the one-machine compose.yaml: on first start the
# one-shot `credentials` (deploy/site/credentials.py; HRC_CELLS lists the cells, default
# cell1) gives the site's services (api, statistics, planner: compose.site-cell.yaml) and each
# cell router (cell-router-<cell>) a Zenoh password, and writes the site router's
# configuration, generated from services.runtime.access: each site service may do only what
# its identity is granted, and a cell router only what its cell's services may do, on
# hrc/<cell>/** only. A client without credentials cannot connect. Each cell router's password
# goes to its cell machine (HRC_CELL_ROUTER_PASSWORD, README.md "Access control"). A cell
# added later: add it to HRC_CELLS and run `credentials` again (`up -d` does), then restart
# site-router. Needs Docker Engine >= 24 and Compose >= 2.20 (tests/deploy checks that).

name: hrc-site

# A replica set member: the image's own entrypoint, after installing the keyfile where
# mongod accepts it (owner mongodb, mode 0400; a bind-mounted secret keeps the host's).
x-mongo-member: &mongo-member
  image: mongo:7
  restart: unless-stopped
  entrypoint:
    - bash
    - -c
    - install -m 0400 -o mongodb -g mongodb /run/secrets/mongo-keyfile /etc/mongo-keyfile && exec docker-entrypoint.sh "$$@"
    - mongo-member
  secrets: [mongo-keyfile]
  networks: [stack]

x-mongo-health: &mongo-health
  interval: 30s
  timeout: 10s
  retries: 3
  start_period: 60s

services:
  mongo1:
    <<: *mongo-member
    command: [mongod, --replSet, rs0, --keyFile, /etc/mongo-keyfile, --port, "27017", --bind_ip_all,
              --wiredTigerCacheSizeGB, "${HRC_MONGO_CACHE_GB:-1}", --oplogSize, "${HRC_MONGO_OPLOG_MB:-2048}"]
    # Only the first member runs the image's first-start init (root account, then the
    # services' account): replSetInitiate needs every other member empty.
    environment:
      MONGO_INITDB_ROOT_USERNAME: ${MONGO_INITDB_ROOT_USERNAME:?set MONGO_INITDB_ROOT_USERNAME in deploy/site/.env (see compose.site.yaml)}
      MONGO_INITDB_ROOT_PASSWORD: ${MONGO_INITDB_ROOT_PASSWORD:?set MONGO_INITDB_ROOT_PASSWORD in deploy/site/.env (see compose.site.yaml)}
      MONGO_APP_USERNAME: ${MONGO_APP_USERNAME:?set MONGO_APP_USERNAME in deploy/site/.env (see compose.site.yaml)}
      MONGO_APP_PASSWORD: ${MONGO_APP_PASSWORD:?set MONGO_APP_PASSWORD in deploy/site/.env (see compose.site.yaml)}
      HRC_MONGO_DB: ${HRC_MONGO_DB:-coworkcell}
    volumes:
      - mongo1-data:/data/db
      - ../mongo/initdb:/docker-entrypoint-initdb.d:ro
    ports:
      - ${HRC_SITE_BIND:-0.0.0.0}:27017:27017
    healthcheck:
      <<: *mongo-health
      # Through the container's own address: during first-start init mongod listens on
      # 127.0.0.1 only and is then restarted. ping needs no authentication.
      test: ["CMD-SHELL", "mongosh --quiet --norc --host \"$$(hostname)\" --port 27017 --eval 'quit(db.adminCommand({ping: 1}).ok === 1 ? 0 : 1)'"]

  mongo2:
    <<: *mongo-member
    command: [mongod, --replSet, rs0, --keyFile, /etc/mongo-keyfile, --port, "27018", --bind_ip_all,
              --wiredTigerCacheSizeGB, "${HRC_MONGO_CACHE_GB:-1}", --oplogSize, "${HRC_MONGO_OPLOG_MB:-2048}"]
    volumes:
      - mongo2-data:/data/db
    ports:
      - ${HRC_SITE_BIND:-0.0.0.0}:27018:27018
    healthcheck:
      <<: *mongo-health
      test: ["CMD-SHELL", "mongosh --quiet --norc --host \"$$(hostname)\" --port 27018 --eval 'quit(db.adminCommand({ping: 1}).ok === 1 ? 0 : 1)'"]

  mongo3:
    <<: *mongo-member
    command: [mongod, --replSet, rs0, --keyFile, /etc/mongo-keyfile, --port, "27019", --bind_ip_all,
              --wiredTigerCacheSizeGB, "${HRC_MONGO_CACHE_GB:-1}", --oplogSize, "${HRC_MONGO_OPLOG_MB:-2048}"]
    volumes:
      - mongo3-data:/data/db
    ports:
      - ${HRC_SITE_BIND:-0.0.0.0}:27019:27019
    healthcheck:
      <<: *mongo-health
      test: ["CMD-SHELL", "mongosh --quiet --norc --host \"$$(hostname)\" --port 27019 --eval 'quit(db.adminCommand({ping: 1}).ok === 1 ? 0 : 1)'"]

  # One-shot: initiates the set (once; a no-op later) and exits 0 when a primary and a
  # majority are up. Credentials come from the environment, never the command line.
  mongo-init:
    image: mongo:7
    restart: "no"
    entrypoint: [mongosh, --nodb, --quiet, --norc, /init/rs-initiate.js]
    environment:
      MONGO_INITDB_ROOT_USERNAME: ${MONGO_INITDB_ROOT_USERNAME:?set MONGO_INITDB_ROOT_USERNAME in deploy/site/.env (see compose.site.yaml)}
      MONGO_INITDB_ROOT_PASSWORD: ${MONGO_INITDB_ROOT_PASSWORD:?set MONGO_INITDB_ROOT_PASSWORD in deploy/site/.env (see compose.site.yaml)}
      HRC_RS_NAME: rs0
      HRC_RS_MEMBERS: mongo1:27017,mongo2:27018,mongo3:27019
      HRC_RS_WAIT_S: "120"
    volumes:
      - ./mongo/rs-initiate.js:/init/rs-initiate.js:ro
    networks: [stack]
    depends_on:
      mongo1:
        condition: service_healthy
      mongo2:
        condition: service_healthy
      mongo3:
        condition: service_healthy

  credentials:
    image: coworkcell:${HRC_IMAGE_TAG:-latest}
    build:
      context: ../..
      dockerfile: deploy/Dockerfile
    # Root, to hand each file to the user of the container that reads it; no network.
    user: "0:0"
    network_mode: none
    restart: "no"
    command: ["python", "/opt/site/credentials.py", "site", "--out", "/secrets"]
    environment:
      HRC_CELLS: ${HRC_CELLS:-cell1}
      HRC_HUMANS: ${HRC_HUMANS:-human_right_arm}
      HRC_DATA_DIR: /tmp/hrc
    volumes:
      - ./credentials.py:/opt/site/credentials.py:ro
      - credentials-router:/secrets/router
      - credentials-cells:/secrets/cells
      - credentials-api:/secrets/api
      - credentials-statistics:/secrets/statistics
      - credentials-planner:/secrets/planner
      - credentials-operator:/secrets/operator

  site-router:
    # Same Zenoh release as the eclipse-zenoh Python client (pyproject: >=1.10,<1.11).
    image: eclipse/zenoh:1.10.2
    # The configuration `credentials` generated, with the dictionary of the site's identities.
    command: ["-c", "/etc/zenoh/hrc/router.json5"]
    init: true
    restart: unless-stopped
    volumes:
      - credentials-router:/etc/zenoh/hrc:ro
    networks: [stack]
    ports:
      - ${HRC_SITE_BIND:-0.0.0.0}:7447:7447
    depends_on:
      credentials:
        condition: service_completed_successfully
    healthcheck:
      # The image is alpine with busybox; zenohd has no health command of its own.
      test: ["CMD", "nc", "-z", "127.0.0.1", "7447"]
      interval: 30s
      timeout: 5s
      retries: 3
      start_period: 10s

networks:
  # The site's containers, this project's and every compose.site-cell.yaml project's. Fixed
  # name so other projects can join. Who may do what on the bus is decided by identity.
  stack:
    name: hrc-site-stack

volumes:
  mongo1-data: {}
  mongo2-data: {}
  mongo3-data: {}
  # One per container: only its own secrets (credentials.py). Fixed names: the services of
  # compose.site-cell.yaml (other projects) mount theirs.
  credentials-router: {}
  credentials-cells: {}
  credentials-api:
    name: hrc-site-credentials-api
  credentials-statistics:
    name: hrc-site-credentials-statistics
  credentials-planner:
    name: hrc-site-credentials-planner
  credentials-operator: {}

secrets:
  mongo-keyfile:
    file: ${HRC_MONGO_KEYFILE:?set HRC_MONGO_KEYFILE to the replica set keyfile path (see compose.site.yaml)}
