"""Checks of the multi-cell deployment in deploy/site/ (README.md there).

Static, with no Docker engine: the three compose files (site, site services per cell, cell)
are loaded by deploy/compose-check (compose-go, the loader of `docker compose`) with test
values; deploy/site/credentials.py generates a site's and a cell's credentials and router
configurations, which are parsed by the eclipse-zenoh 1.10 parser and compared with what
services.runtime.access generates; the replica-set init script runs under node against a
stub MongoDB.

Live, with no Docker engine either: a site router and a cell router, each run on the
configuration and passwords credentials.py generated, as separate processes (zenoh-python
sessions in router mode, on loopback), the cell router logged in to the site router as its
own identity, with clients authenticated like the services
(services.runtime.bus.zenoh_config). Results, queries and liveliness cross the two routers;
each identity's rights, and a cell router's limit to its own cell, are exercised; the site
router is killed and restarted and the clients and the cell router reconnect by themselves.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import pytest

from deploy.compose_lib import (assert_bus_healthcheck, bus_name, command_text, mounts, newer_features, published,
                                 run_checker, service_config_classes)

from services.hrc.stack import SERVICES, service_argv
from services.runtime import access
from services.runtime.config import RuntimeConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "deploy" / "site"))
import credentials as site_creds  # noqa: E402  (deploy/site/credentials.py: a script, not a package)

REPO = Path(__file__).resolve().parents[2]
SITE_DIR = REPO / "deploy" / "site"
SITE_FILE = SITE_DIR / "compose.site.yaml"
SITE_CELL_FILE = SITE_DIR / "compose.site-cell.yaml"
CELL_FILE = SITE_DIR / "compose.cell.yaml"
COMPOSE_FILES = (SITE_FILE, SITE_CELL_FILE, CELL_FILE)
CREDENTIALS = SITE_DIR / "credentials.py"
RS_INITIATE = SITE_DIR / "mongo" / "rs-initiate.js"
APP_USER_INITDB = REPO / "deploy" / "mongo" / "initdb"
README = SITE_DIR / "README.md"

CELL, OTHER_CELL = "cell7", "cell8"
ROSTER = access.Roster.of(RuntimeConfig())       # the agents the credentials containers default to
ROUTER_PORT = int(site_creds.ROUTER_LISTEN.rpartition(":")[2])  # both routers' listener in their container
SITE_ADDR = "192.0.2.10"           # TEST-NET-1: an address that is never anyone's machine
MEMBERS = [("mongo1", 27017), ("mongo2", 27018), ("mongo3", 27019)]
RS_NAME = "rs0"
SITE_SERVICES = site_creds.SITE_SERVICES                    # compose.site-cell.yaml
CELL_SERVICES = ("dispatcher", "task_manager", "executor", "hmi")  # compose.cell.yaml
SITE_INFRA = ("mongo1", "mongo2", "mongo3", "mongo-init", "credentials", "site-router")
MUST_BE_REQUIRED = {
    SITE_FILE: {"MONGO_INITDB_ROOT_USERNAME", "MONGO_INITDB_ROOT_PASSWORD", "MONGO_APP_USERNAME",
                "MONGO_APP_PASSWORD", "HRC_MONGO_KEYFILE"},
    SITE_CELL_FILE: {"HRC_CELL", "MONGO_APP_USERNAME", "MONGO_APP_PASSWORD", "HRC_API_TOKEN"},
    CELL_FILE: {"HRC_CELL", "HRC_SITE_ADDR", "MONGO_APP_USERNAME", "MONGO_APP_PASSWORD", "HRC_HMI_PIN",
                "HRC_CELL_ROUTER_PASSWORD"},
}
SECRET_KEY = re.compile(r"(PASSWORD|TOKEN|SECRET|PIN|USERNAME|KEYFILE)\b")


def code_of(path: Path) -> str:
    """YAML without comments."""
    return re.sub(r"(?m)(^|\s)#.*$", "", path.read_text())


def required_vars(path: Path) -> set[str]:
    return set(re.findall(r"\$\{([A-Z0-9_]+):\?", code_of(path)))


# A distinct, traceable test value for every ${VAR:?...} of the three files; the few that
# must have a particular form get one.
SPECIAL_VALUES = {"HRC_CELL": CELL, "HRC_SITE_ADDR": SITE_ADDR,
                  "HRC_MONGO_KEYFILE": "/etc/coworkcell/test-mongo-keyfile"}
TEST_ENV = {name: SPECIAL_VALUES.get(name, f"test-{name.lower().replace('_', '-')}")
            for path in COMPOSE_FILES for name in sorted(required_vars(path))}


# -- loading -------------------------------------------------------------------------------


def load(path: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """A compose file as `docker compose -f <path>` sees it with exactly `env`."""
    env = {k: v for k, v in TEST_ENV.items() if k in required_vars(path)} if env is None else env
    args = ["--file", str(path), "--no-os-env", "--no-dotenv", "--strict"]
    for key, value in env.items():
        args += ["--env", f"{key}={value}"]
    return run_checker(*args)


def loaded(path: Path) -> dict:
    proc = load(path)
    assert proc.returncode == 0, f"{path.name} does not load: {proc.stderr.strip()}"
    return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def site() -> dict:
    return loaded(SITE_FILE)


@pytest.fixture(scope="module")
def site_cell() -> dict:
    return loaded(SITE_CELL_FILE)


@pytest.fixture(scope="module")
def cell() -> dict:
    return loaded(CELL_FILE)


@pytest.fixture(scope="module")
def app_services(site_cell, cell) -> dict[str, dict]:
    """Every coworkcell service of one cell, wherever it runs."""
    return {**site_cell["services"], **{k: v for k, v in cell["services"].items() if k not in ("credentials", "cell-router")}}


def flag_value(command: list[str], flag: str) -> str:
    assert flag in command, f"{flag} missing from {command}"
    return command[command.index(flag) + 1]


# -- what runs where ------------------------------------------------------------------------

def test_project_names(site, site_cell, cell):
    assert site["name"] == "hrc-site"
    # One project per cell on each machine, so cells never share containers or volumes.
    assert site_cell["name"] == f"hrc-site-{CELL}"
    assert cell["name"] == f"hrc-cell-{CELL}"


def test_service_names(site, site_cell, cell):
    assert set(site["services"]) == set(SITE_INFRA)
    assert set(site_cell["services"]) == set(SITE_SERVICES)
    assert set(cell["services"]) == {"credentials", "cell-router", *CELL_SERVICES}


def test_each_stack_service_runs_exactly_once_per_cell():
    # services.hrc.stack.SERVICES is what one cell needs; the deployment splits it between
    # the cell machine and the site, without gaps or duplicates.
    assert not set(SITE_SERVICES) & set(CELL_SERVICES)
    assert set(SITE_SERVICES) | set(CELL_SERVICES) == set(SERVICES), (
        f"SERVICES {sorted(SERVICES)} changed: place the new service in compose.cell.yaml or compose.site-cell.yaml")


@pytest.mark.parametrize("name", SERVICES)
def test_service_runs_the_same_module_as_hrc_up(app_services, name):
    svc = app_services[name]
    assert svc["command"] == ["python", "-m", f"services.{name}"]
    assert svc["command"][1:] == service_argv(name)[1:]
    assert svc.get("entrypoint") in (None, []), f"{name}: entrypoint overridden"


def test_services_share_one_image_built_from_deploy_dockerfile(app_services):
    for name, svc in app_services.items():
        assert Path(svc["build"]["context"]) == REPO, name
        assert svc["build"]["dockerfile"] == "deploy/Dockerfile", name
    assert len({svc["image"] for svc in app_services.values()}) == 1


def test_infrastructure_images(site, cell):
    client = importlib.metadata.version("eclipse-zenoh").split(".")[:2]
    for svc in (site["services"]["site-router"], cell["services"]["cell-router"]):
        match = re.fullmatch(r"eclipse/zenoh:(\d+)\.(\d+)\.(\d+)", svc["image"])
        assert match and list(match.groups()[:2]) == client, f"{svc['image']} does not match the client {client}"
    for name in ("mongo1", "mongo2", "mongo3", "mongo-init"):
        assert site["services"][name]["image"] == "mongo:7"
        assert "build" not in site["services"][name]


# -- environment ----------------------------------------------------------------------------

@pytest.mark.parametrize("name", SERVICES)
def test_environment_points_each_service_at_its_router(app_services, name):
    env = app_services[name]["environment"]
    assert env["HRC_CELL"] == CELL
    assert env["HRC_ZENOH_MODE"] == "client"
    if name in CELL_SERVICES:
        assert env["HRC_ZENOH_CONNECT"] == f"tcp/cell-router:{ROUTER_PORT}"
    else:
        assert env["HRC_ZENOH_CONNECT"] == f"tcp/site-router:{ROUTER_PORT}"
    assert env["HRC_MONGO_DB"] == "coworkcell"
    assert env["HRC_DATA_DIR"] == "/var/lib/hrc"
    assert mounts(app_services[name])["/var/lib/hrc"]["type"] == "volume", f"{name}: state not on a volume"


@pytest.mark.parametrize("name", SERVICES)
def test_environment_is_valid_configuration(app_services, name):
    env = app_services[name]["environment"]
    for cls in service_config_classes(name):
        cfg = cls.from_env(env)  # ConfigError names the variable if a value is unusable
        assert cfg.cell == CELL


@pytest.mark.parametrize("name", SERVICES)
def test_mongo_url_is_the_replica_set_with_majority_writes(site, app_services, name):
    from pymongo import uri_parser

    url = app_services[name]["environment"]["HRC_MONGO_URL"]
    parsed = uri_parser.parse_uri(url)  # pymongo's own parser: what MongoClient will use
    assert parsed["nodelist"] == MEMBERS
    assert (parsed["username"], parsed["password"]) == (TEST_ENV["MONGO_APP_USERNAME"], TEST_ENV["MONGO_APP_PASSWORD"])
    options = {k.lower(): v for k, v in parsed["options"].items()}
    assert options["replicaset"] == RS_NAME
    assert options["authsource"] == "admin"
    assert options["w"] == "majority"
    assert options["retrywrites"] is True
    # Only the API reads from a secondary while there is no primary; the control loop and
    # the statistics read their own writes, from the primary.
    expected = "primaryPreferred" if name == "api" else None
    assert options.get("readpreference") == expected
    # The URL names exactly the members the replica set is initiated with.
    members = site["services"]["mongo-init"]["environment"]["HRC_RS_MEMBERS"].split(",")
    assert members == [f"{h}:{p}" for h, p in MEMBERS]


def test_cell_machine_reaches_the_site_by_address(cell):
    for name in CELL_SERVICES:
        hosts = cell["services"][name]["extra_hosts"]
        entries = dict(re.fullmatch(r"([^=:]+)[=:](.+)", h).groups() for h in hosts)
        assert entries == {host: SITE_ADDR for host, _ in MEMBERS}, f"{name}: extra_hosts {hosts}"
    router_env = cell["services"]["credentials"]["environment"]
    assert router_env["HRC_CELL"] == CELL
    assert router_env["HRC_SITE_ZENOH"] == f"tcp/{SITE_ADDR}:{ROUTER_PORT}"


def test_site_services_share_the_site_network(site, site_cell):
    stack = site["networks"]["stack"]["name"]
    assert site_cell["networks"]["stack"] == {"name": stack, "ipam": {}, "external": True}
    for name, svc in site_cell["services"].items():
        assert list(svc["networks"]) == ["stack"], name
        assert not svc.get("extra_hosts"), f"{name}: the members are resolved by compose DNS on {stack}"
    for name in ("mongo1", "mongo2", "mongo3", "mongo-init", "site-router"):
        assert "stack" in site["services"][name]["networks"], name


def test_ports(site, site_cell, cell):
    assert published(site_cell["services"]["api"]) == [("", 8000, "8000")]
    api_env = site_cell["services"]["api"]["environment"]
    assert (api_env["HRC_API_HOST"], api_env["HRC_API_PORT"]) == ("0.0.0.0", "8000")
    assert api_env["HRC_API_TOKEN"] == TEST_ENV["HRC_API_TOKEN"]
    assert published(cell["services"]["hmi"]) == [("", 8080, "8080")]
    hmi_env = cell["services"]["hmi"]["environment"]
    assert (hmi_env["HRC_HMI_HOST"], hmi_env["HRC_HMI_PORT"], hmi_env["HRC_HMI_PIN"]) == (
        "0.0.0.0", "8080", TEST_ENV["HRC_HMI_PIN"])
    for name in ("statistics", "planner"):
        assert not site_cell["services"][name].get("ports"), name
    for name in ("dispatcher", "task_manager", "executor"):
        assert not cell["services"][name].get("ports"), name
    # Each member on its own port, published as is: one site address serves all three, and
    # the names:ports in the set's configuration work from every machine.
    for host, port in MEMBERS:
        assert published(site["services"][host]) == [("0.0.0.0", port, str(port))]
    site_port = ROUTER_PORT
    assert published(site["services"]["site-router"]) == [("0.0.0.0", site_port, str(site_port))]
    assert not site["services"]["mongo-init"].get("ports")
    # Zenoh clients on a cell's LAN: loopback only unless HRC_ZENOH_PUBLISH says otherwise.
    assert published(cell["services"]["cell-router"]) == [("127.0.0.1", 7447, "7447")]


# -- the replica set --------------------------------------------------------------------------

def member_port(svc: dict) -> int:
    return int(flag_value(svc["command"], "--port"))


def test_replica_set_members(site):
    services = site["services"]
    volumes = set()
    for host, port in MEMBERS:
        svc = services[host]
        command = svc["command"]
        assert command[0] == "mongod"
        assert flag_value(command, "--replSet") == RS_NAME
        assert member_port(svc) == port
        assert "--bind_ip_all" in command
        # Three members share one machine: each gets a bounded cache and oplog, not the
        # defaults (half the machine's memory, 5 % of its disk).
        assert float(flag_value(command, "--wiredTigerCacheSizeGB")) <= 2
        assert int(flag_value(command, "--oplogSize")) >= 1024
        assert svc["restart"] == "unless-stopped"
        data = mounts(svc)["/data/db"]
        assert data["type"] == "volume"
        volumes.add(data["source"])
    assert len(volumes) == 3, "each member needs its own data volume"


def test_members_authenticate_with_the_keyfile_secret(site):
    secret = site["secrets"]["mongo-keyfile"]
    # The keyfile is a file outside the compose files, named by a required variable.
    assert secret["file"] == TEST_ENV["HRC_MONGO_KEYFILE"]
    for host, _ in MEMBERS:
        svc = site["services"][host]
        keyfile = flag_value(svc["command"], "--keyFile")
        assert [s["source"] for s in svc["secrets"]] == ["mongo-keyfile"]
        target = svc["secrets"][0].get("target") or "/run/secrets/mongo-keyfile"
        # mongod refuses a keyfile readable by others; a bind-mounted secret keeps the host
        # file's owner and mode, so the entrypoint installs a private copy first and then
        # runs the image's own entrypoint with the command.
        shell, flag, script, argv0 = svc["entrypoint"]
        assert (shell, flag) == ("bash", "-c")
        assert re.search(rf"\binstall -m 0?400 -o mongodb -g mongodb {re.escape(target)} {re.escape(keyfile)}\b", script), script
        assert script.rstrip().endswith('exec docker-entrypoint.sh "$@"'), script
        assert argv0 and not argv0.startswith("-")


def test_only_the_first_member_runs_the_first_start_init(site):
    first, *others = (site["services"][h] for h, _ in MEMBERS)
    env = first["environment"]
    assert env["MONGO_INITDB_ROOT_USERNAME"] == TEST_ENV["MONGO_INITDB_ROOT_USERNAME"]
    assert env["MONGO_INITDB_ROOT_PASSWORD"] == TEST_ENV["MONGO_INITDB_ROOT_PASSWORD"]
    init = mounts(first)["/docker-entrypoint-initdb.d"]
    assert Path(init["source"]) == APP_USER_INITDB and init.get("read_only")
    script = (APP_USER_INITDB / "10-hrc-app-user.js").read_text()
    used = set(re.findall(r"\benv\.([A-Z_]+)", script))
    assert used and used <= set(env), f"the app-user script needs {used - set(env)}"
    # replSetInitiate needs every member but the initiator empty: no users, no init scripts.
    for svc in others:
        assert not any(k.startswith("MONGO_INITDB_") for k in svc.get("environment") or {})
        assert "/docker-entrypoint-initdb.d" not in mounts(svc)


def test_member_healthchecks_ping_their_own_port(site):
    for host, port in MEMBERS:
        health = site["services"][host]["healthcheck"]
        text = command_text(health["test"])
        assert "mongosh" in text and "ping" in text and f"--port {port}" in text, text
        # Through the container's address: first-start init listens on 127.0.0.1 only.
        assert "$(hostname)" in text
        assert not health.get("disable")


def test_mongo_init_is_a_one_shot_after_healthy_members(site):
    svc = site["services"]["mongo-init"]
    assert svc["restart"] == "no"
    assert svc["entrypoint"][:2] == ["mongosh", "--nodb"]
    script = svc["entrypoint"][-1]
    assert Path(mounts(svc)[script]["source"]) == RS_INITIATE and mounts(svc)[script].get("read_only")
    for host, _ in MEMBERS:
        assert svc["depends_on"][host]["condition"] == "service_healthy"
    env = svc["environment"]
    assert env["HRC_RS_NAME"] == RS_NAME
    assert env["HRC_RS_MEMBERS"] == ",".join(f"{h}:{member_port(site['services'][h])}" for h, _ in MEMBERS)
    assert env["MONGO_INITDB_ROOT_USERNAME"] == TEST_ENV["MONGO_INITDB_ROOT_USERNAME"]
    # The password reaches mongosh in the environment, not on its command line.
    assert TEST_ENV["MONGO_INITDB_ROOT_PASSWORD"] not in " ".join(svc["entrypoint"])


# Runs rs-initiate.js as mongosh would, with Mongo, sleep, print, quit and Date stubbed.
NODE_HARNESS = r"""
const fs = require("fs"), vm = require("vm");
const env = JSON.parse(process.argv[2]), scenario = JSON.parse(process.argv[3]), script = process.argv[4];
const calls = [], printed = [];
let clock = 0, statusCalls = 0;
class Quit extends Error { constructor(code) { super("quit"); this.exitCode = code; } }
function answer(command) {
  if (command.replSetGetStatus) {
    const list = scenario.status;
    const r = list[Math.min(statusCalls++, list.length - 1)];
    if (r.ok !== 1 && scenario.throws) { const e = new Error(r.errmsg); e.code = r.code; throw e; }
    return r;
  }
  if (command.replSetInitiate) { calls.push(["initiate", command.replSetInitiate]); return scenario.initiate || { ok: 1 }; }
  throw new Error("unexpected command " + JSON.stringify(command));
}
class Mongo {
  constructor(uri) { calls.push(["connect", uri]); }
  getDB(name) { calls.push(["getDB", name]); return { runCommand: answer }; }
}
const sandbox = { process: { env }, Mongo, print: (s) => printed.push(String(s)),
                  quit: (code) => { throw new Quit(code); }, sleep: (ms) => { clock += ms; },
                  Date: { now: () => clock } };
let exit = 0;
try { vm.runInNewContext(fs.readFileSync(script, "utf8"), sandbox); }
catch (e) { if (e instanceof Quit) exit = e.exitCode; else { printed.push("uncaught: " + e.message); exit = 99; } }
console.log(JSON.stringify({ calls, printed, exit, clock }));
"""

RS_ENV = {"MONGO_INITDB_ROOT_USERNAME": "root", "MONGO_INITDB_ROOT_PASSWORD": "p@ss:w/rd",
          "HRC_RS_NAME": RS_NAME, "HRC_RS_MEMBERS": ",".join(f"{h}:{p}" for h, p in MEMBERS), "HRC_RS_WAIT_S": "30"}
NOT_INITIATED = {"ok": 0, "code": 94, "errmsg": "no replset config has been received"}


def rs_status(*states: str, name: str = RS_NAME) -> dict:
    return {"ok": 1, "set": name, "members": [{"name": f"{h}:{p}", "stateStr": s} for (h, p), s in zip(MEMBERS, states)]}


def run_rs_initiate(tmp_path: Path, env: dict[str, str], status: list[dict], throws: bool = False,
                    initiate: dict | None = None) -> dict:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node not installed: cannot run deploy/site/mongo/rs-initiate.js")
    harness = tmp_path / "harness.js"
    harness.write_text(NODE_HARNESS)
    scenario = {"status": status, "throws": throws, "initiate": initiate}
    proc = subprocess.run([node, str(harness), json.dumps(env), json.dumps(scenario), str(RS_INITIATE)],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


@pytest.mark.parametrize("throws", [False, True], ids=["returns-ok-0", "throws-like-mongosh"])
def test_rs_initiate_initiates_a_new_set_and_waits_for_a_majority(tmp_path, throws):
    status = [NOT_INITIATED, rs_status("STARTUP", "STARTUP", "STARTUP"), rs_status("PRIMARY", "STARTUP2", "STARTUP2"),
              rs_status("PRIMARY", "SECONDARY", "STARTUP2")]
    out = run_rs_initiate(tmp_path, RS_ENV, status, throws=throws)
    assert out["exit"] == 0, out["printed"]
    kinds = [c[0] for c in out["calls"]]
    assert kinds == ["connect", "getDB", "initiate"]
    uri = out["calls"][0][1]
    # Credentials URL-encoded, straight to the first member (there is no set to discover yet).
    assert uri.startswith("mongodb://root:p%40ss%3Aw%2Frd@mongo1:27017/?") and "directConnection=true" in uri
    assert "authSource=admin" in uri
    assert out["calls"][1] == ["getDB", "admin"]
    assert out["calls"][2][1] == {"_id": RS_NAME, "members": [{"_id": i, "host": f"{h}:{p}"} for i, (h, p) in enumerate(MEMBERS)]}
    assert out["clock"] == 2000, "it polls once a second until a primary and a majority are up"
    assert out["printed"][-1].startswith("rs-initiate: ready")


def test_rs_initiate_leaves_an_initiated_set_alone(tmp_path):
    out = run_rs_initiate(tmp_path, RS_ENV, [rs_status("SECONDARY", "PRIMARY", "SECONDARY")])
    assert out["exit"] == 0
    assert "initiate" not in [c[0] for c in out["calls"]]
    assert "already initiated" in out["printed"][0]


@pytest.mark.parametrize("env_change, status, reason", [
    ({"HRC_RS_MEMBERS": "mongo1:27017,mongo2:27018"}, [NOT_INITIATED], "odd number"),
    ({"HRC_RS_MEMBERS": "mongo1:27017,mongo1:27017,mongo3:27019"}, [NOT_INITIATED], "twice"),
    ({"HRC_RS_MEMBERS": "mongo1,mongo2:27018,mongo3:27019"}, [NOT_INITIATED], "host:port"),
    ({"HRC_RS_NAME": "rs 0"}, [NOT_INITIATED], "HRC_RS_NAME"),
    ({"MONGO_INITDB_ROOT_PASSWORD": ""}, [NOT_INITIATED], "MONGO_INITDB_ROOT_PASSWORD"),
    ({"HRC_RS_WAIT_S": "soon"}, [NOT_INITIATED], "HRC_RS_WAIT_S"),
    ({}, [rs_status("PRIMARY", "SECONDARY", "SECONDARY", name="other")], "already belongs to set"),
    ({}, [{"ok": 0, "code": 18, "errmsg": "Authentication failed."}], "Authentication failed"),
    ({}, [NOT_INITIATED], "replSetInitiate failed"),
    ({"HRC_RS_WAIT_S": "5"}, [NOT_INITIATED, rs_status("PRIMARY", "STARTUP2", "STARTUP2")], "no primary with a majority after 5 s"),
])
def test_rs_initiate_fails_with_one_clear_line(tmp_path, env_change, status, reason):
    initiate = {"ok": 0, "errmsg": "member mongo2:27018 has data already"} if reason == "replSetInitiate failed" else None
    out = run_rs_initiate(tmp_path, {**RS_ENV, **env_change}, status, initiate=initiate)
    assert out["exit"] == 1, out
    assert len(out["printed"]) >= 1 and reason in out["printed"][-1] and out["printed"][-1].startswith("rs-initiate: ")
    if reason.startswith("no primary"):
        assert out["clock"] >= 5000


# -- secrets ------------------------------------------------------------------------------------

@pytest.mark.parametrize("path", COMPOSE_FILES, ids=lambda p: p.name)
def test_secrets_are_required_variables(path):
    missing = MUST_BE_REQUIRED[path] - required_vars(path)
    assert not missing, f"{path.name}: not ${{VAR:?...}}: {missing}"


@pytest.mark.parametrize("path, variable", [(p, v) for p in COMPOSE_FILES for v in sorted(required_vars(p))],
                         ids=lambda x: x.name if isinstance(x, Path) else x)
def test_loading_without_a_required_variable_fails(path, variable):
    env = {k: v for k, v in TEST_ENV.items() if k in required_vars(path) and k != variable}
    proc = load(path, env)
    assert proc.returncode == 1, f"{path.name} loads without {variable}"
    assert variable in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr


@pytest.mark.parametrize("path", COMPOSE_FILES, ids=lambda p: p.name)
def test_no_secret_value_is_written_in_the_files(path):
    text = path.read_text()
    for number, line in enumerate(text.splitlines(), 1):
        code = line.split("#", 1)[0]
        key, sep, value = code.partition(":")
        if sep and SECRET_KEY.search(key) and "${" not in key:
            value = value.strip()
            assert re.fullmatch(r"\$\{[A-Z0-9_]+:\?[^}]+\}", value), (
                f"{path.name}:{number}: {key.strip()} must be ${{VAR:?message}}, not {value!r}")
    # Every MongoDB URL takes its user and password from variables.
    code = code_of(path)
    for at in (m.start() for m in re.finditer("mongodb://", code)):
        assert re.match(r"mongodb://\$\{MONGO_APP_USERNAME:\?[^}]+\}:\$\{MONGO_APP_PASSWORD:\?[^}]+\}@", code[at:]), (
            code[at:at + 80])
    for value in TEST_ENV.values():
        if value.startswith("test-"):
            assert value not in text


def test_no_keyfile_or_env_file_would_be_committed():
    git = shutil.which("git")
    if git is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    # Tracked files, and untracked ones `git add` would take (not ignored).
    proc = subprocess.run([git, "-C", str(REPO), "ls-files", "--cached", "--others", "--exclude-standard", "--",
                           "deploy/site"], capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    files = [Path(line) for line in proc.stdout.splitlines()]
    assert files, "git lists nothing under deploy/site"
    for path in files:
        assert path.name != ".env" and "keyfile" not in path.name.lower() and path.suffix not in (".pem", ".key"), (
            f"{path} would be committed: keep secrets outside the repository (README.md)")


# -- health and start order ---------------------------------------------------------------------

@pytest.mark.parametrize("name", SERVICES)
def test_service_healthcheck_asks_the_bus(app_services, name):
    assert_bus_healthcheck(app_services[name].get("healthcheck"), bus_name(name, app_services[name]))


def test_api_healthcheck_also_requires_health_endpoint(site_cell):
    text = command_text(site_cell["services"]["api"]["healthcheck"]["test"])
    assert "urllib.request" in text and "/health" in text and "HRC_API_PORT" in text


def test_cell_services_wait_for_their_router_only(cell):
    for name in CELL_SERVICES:
        # Not for the site: the cell must start (and run) while the site is unreachable.
        assert cell["services"][name]["depends_on"] == {
            "cell-router": {"condition": "service_healthy", "required": True}}, name


def test_router_healthchecks_probe_the_listen_port(site, cell):
    for svc, port in ((site["services"]["site-router"], ROUTER_PORT),
                      (cell["services"]["cell-router"], ROUTER_PORT)):
        assert svc["healthcheck"]["test"] == ["CMD", "nc", "-z", "127.0.0.1", str(port)]


def test_restart_policies(site, site_cell, cell):
    for project in (site, site_cell, cell):
        for name, svc in project["services"].items():
            expected = "no" if name in ("mongo-init", "credentials") else "unless-stopped"
            assert svc.get("restart") == expected, f"{name}: restart {svc.get('restart')!r}"


# -- credentials and router configurations, static ------------------------------------------------

def generate(machine: str, out: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    """deploy/site/credentials.py as its container runs it, importing this checkout's runtime."""
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "PYTHONPATH": str(REPO), "HRC_DATA_DIR": str(out / "data"), **env}
    return subprocess.run([sys.executable, str(CREDENTIALS), machine, "--out", str(out)], env=env,
                          capture_output=True, text=True, timeout=60)


def cell_router_password(site_out: Path, cell: str = CELL) -> str:
    return access.read_secret(access.password_file(site_out / site_creds.CELLS_VOLUME, site_creds.cell_router_identity(cell)))


def generate_both(base: Path) -> tuple[Path, Path]:
    """The site's credentials for CELL and OTHER_CELL, then CELL's machine's with its router password."""
    site_out, cell_out = base / "site", base / "cell"
    proc = generate("site", site_out, {"HRC_CELLS": f"{CELL},{OTHER_CELL}"})
    assert proc.returncode == 0, proc.stderr
    proc = generate("cell", cell_out, {"HRC_CELL": CELL, "HRC_SITE_ZENOH": f"tcp/{SITE_ADDR}:{ROUTER_PORT}",
                                       "HRC_CELL_ROUTER_PASSWORD": cell_router_password(site_out)})
    assert proc.returncode == 0, proc.stderr
    return site_out, cell_out


@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> tuple[Path, Path]:
    return generate_both(tmp_path_factory.mktemp("credentials"))


def zenoh_config_file(path: Path):
    import zenoh

    return zenoh.Config.from_file(str(path))  # unknown or misspelt keys are errors


def router_file(out: Path) -> Path:
    return out / "router" / "router.json5"


def dictionary_names(out: Path) -> list[str]:
    return sorted(line.split(":")[0] for line in (out / "router" / access.DICTIONARY).read_text().splitlines())


def test_site_router_config_is_generated_from_the_access_table(generated):
    site_out, _ = generated
    cfg = zenoh_config_file(router_file(site_out))
    assert json.loads(cfg.get_json("mode")) == "router"
    assert json.loads(cfg.get_json("listen/endpoints")) == [site_creds.ROUTER_LISTEN]
    assert json.loads(cfg.get_json("connect/endpoints")) == []
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("scouting/gossip/enabled")) is False
    assert json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file")) == f"{site_creds.ROUTER_DIR}/{access.DICTIONARY}"
    raw = json.loads(router_file(site_out).read_text())
    cell_side = [i for i in access.identities(ROSTER) if i not in SITE_SERVICES]
    links = {site_creds.cell_router_identity(c): ({"usernames": [site_creds.cell_router_identity(c)]},
                                                   access.link_grants(ROSTER, c, cell_side)) for c in (CELL, OTHER_CELL)}
    assert raw["access_control"] == access.acl_config(ROSTER, links)
    assert raw["access_control"]["default_permission"] == "deny"
    # What a cell router may carry (data, queries, replies, tokens) names its own cell only;
    # only declarations, which carry nothing, may be wider.
    declarations = {m for m, _ in access.VERB_MESSAGES[access.ROUTE]}
    for rule in raw["access_control"]["rules"]:
        if rule["id"].startswith(site_creds.cell_router_identity(CELL) + "/") and not set(rule["messages"]) <= declarations:
            assert all(k.startswith(f"hrc/{CELL}/") for k in rule["key_exprs"]), rule
    assert dictionary_names(site_out) == sorted([*SITE_SERVICES, access.OPERATOR, *(
        site_creds.cell_router_identity(c) for c in (CELL, OTHER_CELL))])


def test_cell_router_config_is_generated_from_the_access_table(generated):
    site_out, cell_out = generated
    cfg = zenoh_config_file(router_file(cell_out))
    assert json.loads(cfg.get_json("listen/endpoints")) == [site_creds.ROUTER_LISTEN]
    connect = json.loads(cfg.get_json("connect"))
    assert connect["endpoints"] == [f"tcp/{SITE_ADDR}:{ROUTER_PORT}"]
    # A router that never gives up on the site router (the cell runs on meanwhile).
    assert connect["timeout_ms"] == -1 and connect["exit_on_failure"] is False
    assert connect["retry"]["period_max_ms"] <= 10000
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    usrpwd = json.loads(router_file(cell_out).read_text())["transport"]["auth"]["usrpwd"]
    assert usrpwd == {"dictionary_file": f"{site_creds.ROUTER_DIR}/{access.DICTIONARY}",
                      "user": site_creds.cell_router_identity(CELL), "password": cell_router_password(site_out)}
    raw = json.loads(router_file(cell_out).read_text())
    links = {"site-router": ({"zids": [site_creds.SITE_ROUTER_ZID]},
                             access.link_grants(ROSTER, CELL, [*SITE_SERVICES, access.OPERATOR]))}
    assert raw["access_control"] == access.acl_config(ROSTER, links)
    assert dictionary_names(cell_out) == sorted(i for i in access.identities(ROSTER) if i not in SITE_SERVICES)
    # The site router is known to the cell router by its id.
    assert json.loads(zenoh_config_file(router_file(site_out)).get_json("id")) == site_creds.SITE_ROUTER_ZID


def test_credentials_are_private_and_kept_on_the_next_start(tmp_path):
    site_out, cell_out = generate_both(tmp_path)
    files = sorted(p for p in tmp_path.rglob("*") if p.is_file() and "data" not in p.parts)
    before = {p: p.read_bytes() for p in files}
    assert all(p.stat().st_mode & 0o777 == 0o600 for p in files)
    site_out, cell_out = generate_both(tmp_path)
    assert {p: p.read_bytes() for p in files} == before
    # Each service's volume holds its own password only.
    for out in (site_out, cell_out):
        for home in out.iterdir():
            if home.name not in ("router", site_creds.CELLS_VOLUME, "data"):
                assert [p.name for p in home.rglob("*") if p.is_file()] == [home.name]


@pytest.mark.parametrize("env, variable", [
    ({"HRC_CELL": "cell 7"}, "HRC_CELL"),
    ({"HRC_CELL": 'cell"7'}, "HRC_CELL"),
    ({"HRC_CELL": "c" * 65}, "HRC_CELL"),
    ({"HRC_SITE_ZENOH": ""}, "HRC_SITE_ZENOH"),
    ({"HRC_SITE_ZENOH": "192.0.2.10:7447"}, "HRC_SITE_ZENOH"),
    ({"HRC_SITE_ZENOH": "udp/192.0.2.10:7447"}, "HRC_SITE_ZENOH"),
    ({"HRC_SITE_ZENOH": 'tcp/a"],x:["b:7447'}, "HRC_SITE_ZENOH"),
    ({"HRC_CELL_ROUTER_PASSWORD": " "}, "HRC_CELL_ROUTER_PASSWORD"),
])
def test_cell_credentials_refuse_bad_values(tmp_path, env, variable):
    good = {"HRC_CELL": CELL, "HRC_SITE_ZENOH": f"tcp/{SITE_ADDR}:7447", "HRC_CELL_ROUTER_PASSWORD": "x"}
    proc = generate("cell", tmp_path, {**good, **env})
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith(f"credentials: {variable}"), proc.stderr
    assert not (tmp_path / "router" / "router.json5").exists()


@pytest.mark.parametrize("which", ["site", "cell"])
def test_credentials_container_fills_each_containers_own_volume(site, site_cell, cell, which):
    project, router = (site, "site-router") if which == "site" else (cell, "cell-router")
    init = project["services"]["credentials"]
    assert init["command"] == ["python", "/opt/site/credentials.py", which, "--out", "/secrets"]
    assert init["user"] == "0:0" and init["network_mode"] == "none" and init["restart"] == "no"
    script = mounts(init)["/opt/site/credentials.py"]
    assert Path(script["source"]) == CREDENTIALS and script.get("read_only")
    filled = {v["source"]: v["target"] for v in init["volumes"] if v["type"] == "volume"}
    # The router runs the generated configuration, from its own volume, after `credentials`.
    svc = project["services"][router]
    assert svc["command"] == ["-c", f"{site_creds.ROUTER_DIR}/router.json5"]
    assert filled["credentials-router"] == "/secrets/router"
    assert mounts(svc)[site_creds.ROUTER_DIR] == {**mounts(svc)[site_creds.ROUTER_DIR], "source": "credentials-router",
                                                  "read_only": True}
    assert svc["depends_on"]["credentials"]["condition"] == "service_completed_successfully"
    services = {n: s for n, s in (site_cell if which == "site" else cell)["services"].items() if n in SERVICES}
    for name, s in services.items():
        identity = bus_name(name, s)
        assert s["environment"]["HRC_ZENOH_USER"] == identity
        assert s["environment"]["HRC_CREDENTIALS_DIR"] == site_creds.SERVICE_DIR
        volume = mounts(s)[site_creds.SERVICE_DIR]
        assert volume.get("read_only"), name
        # By the volume's name: the site-cell projects mount the site project's named volumes.
        apps = site_cell if which == "site" else cell
        by_name = {project["volumes"][k]["name"]: target for k, target in filled.items()}
        assert by_name[apps["volumes"][volume["source"]]["name"]] == f"/secrets/{identity}", name


def test_no_interface_rules_and_nothing_newer_than_engine_24_and_compose_2_20(site, site_cell, cell):
    for project, path in ((site, SITE_FILE), (site_cell, SITE_CELL_FILE), (cell, CELL_FILE)):
        assert newer_features(project, path.read_text()) == [], path.name
        assert "interface_name" not in path.read_text(), path.name
        for name, svc in project["services"].items():
            assert list(svc.get("networks") or {}) in ([], ["stack"]), f"{name}: one network is enough"


def test_tls_examples_in_readme_are_valid_zenoh_configuration(generated):
    """The README's TLS snippets parse, and merge into the generated router files."""
    import zenoh

    blocks = dict(re.findall(r"<!-- zenoh-config: ([a-z-]+) -->\s*```json5\n(.*?)```", README.read_text(), re.S))
    assert set(blocks) == {"site-tls", "cell-tls"}, "README.md lost its TLS snippets"
    defaults = zenoh.Config()
    for name, out in zip(("site-tls", "cell-tls"), generated):
        fragment = zenoh.Config.from_json5(blocks[name])  # unknown or misspelt keys are errors here too
        merged = zenoh_config_file(router_file(out))
        changed = [key for key in ("listen/endpoints", "transport/link/tls")
                   if fragment.get_json(key) != defaults.get_json(key)]
        assert "transport/link/tls" in changed, name
        for key in changed:
            merged.insert_json5(key, fragment.get_json(key))
        tls = json.loads(merged.get_json("transport/link/tls"))
        assert tls["root_ca_certificate"], name
        if name == "site-tls":
            assert tls["listen_private_key"] and tls["listen_certificate"]
            assert any(e.startswith("tls/") for e in json.loads(merged.get_json("listen/endpoints")))
        # Authentication stays the generated usrpwd: TLS only adds encryption.
        assert json.loads(merged.get_json("transport/auth/usrpwd/dictionary_file")), name


# -- live: two routers, real processes -----------------------------------------------------------------

# A router process: the configuration file through zenoh's parser, then the given
# overrides (key, JSON5 value); "ready <zid>" once open; closed when stdin closes.
ROUTER_MAIN = r"""
import json, sys, zenoh
cfg = zenoh.Config.from_file(sys.argv[1])
for key, value in json.loads(sys.argv[2]):
    cfg.insert_json5(key, value)
session = zenoh.open(cfg)
print("ready", session.zid(), flush=True)
sys.stdin.read()
session.close()
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def eventually(predicate: Callable[[], Any], timeout: float = 10.0, every: float = 0.05) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() >= deadline:
            return value
        time.sleep(every)


class RouterProcess:
    def __init__(self, config: Path, overrides: list[tuple[str, Any]], log: Path):
        self.argv = [sys.executable, "-c", ROUTER_MAIN, str(config),
                     json.dumps([(k, json.dumps(v)) for k, v in overrides])]
        self.log = log
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        with self.log.open("a") as log:
            self.proc = subprocess.Popen(self.argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=log, text=True)
        line = self.proc.stdout.readline()
        if not line.startswith("ready"):
            self.proc.kill()
            self.proc.wait()
            pytest.fail(f"router did not start: {line!r} {self.log.read_text()[-2000:]}")

    def stop(self) -> None:
        """Graceful: the session closes its links."""
        if self.proc and self.proc.poll() is None:
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def kill(self) -> None:
        """A crash: links just drop."""
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()


class Topology:
    """deploy/site's two routers on loopback, run on the configurations and passwords
    credentials.py generated (listeners, the site endpoint and the dictionaries' paths moved
    to this machine); clients authenticate like the services (services.runtime.bus.zenoh_config)."""

    def __init__(self, tmp_path: Path):
        self.site_out, self.cell_out = generate_both(tmp_path)
        self.site_port, self.cell_port = free_port(), free_port()

        def moved(out: Path, port: int) -> list[tuple[str, Any]]:
            return [("listen/endpoints", [f"tcp/127.0.0.1:{port}"]),
                    ("transport/auth/usrpwd/dictionary_file", str(out / "router" / access.DICTIONARY))]

        self.site_router = RouterProcess(router_file(self.site_out), moved(self.site_out, self.site_port),
                                         tmp_path / "site-router.log")
        self.cell_router = RouterProcess(router_file(self.cell_out), [
            *moved(self.cell_out, self.cell_port), ("connect/endpoints", [f"tcp/127.0.0.1:{self.site_port}"])],
            tmp_path / "cell-router.log")
        self.sessions: list = []
        self.entities: list = []
        self.received: dict[str, list[str]] = {}

    def start(self) -> None:
        self.site_router.start()
        self.cell_router.start()

    def password(self, identity: str, machine: str) -> str:
        """`identity`'s password as the site's or the cell's credentials container made it."""
        out = self.site_out if machine == "site" else self.cell_out
        for home in (out / identity, out / site_creds.CELLS_VOLUME):
            if found := access.read_secret(access.password_file(home, identity)):
                return found
        raise KeyError(identity)

    def client(self, at: str, identity: str | None, password: str | None = None):
        """A session on the site or the cell router as `identity` (None: no credentials)."""
        import zenoh

        from services.runtime.bus import zenoh_config

        port = self.site_port if at == "site" else self.cell_port
        cfg = RuntimeConfig(cell=CELL, zenoh_mode="client", zenoh_connect=f"tcp/127.0.0.1:{port}",
                            zenoh_password=(password or self.password(identity, at)) if identity else "")
        session = zenoh.open(zenoh_config(cfg, identity or ""))
        self.sessions.append(session)
        return session

    def record(self, session, name: str, key_expr: str) -> list[str]:
        got = self.received.setdefault(name, [])
        self.keep(session.declare_subscriber(key_expr, lambda s: got.append(str(s.key_expr))))
        return got

    def keep(self, entity):
        """Holds a declared entity: a token or queryable that is garbage-collected is undeclared."""
        self.entities.append(entity)
        return entity

    def close(self) -> None:
        self.entities.clear()
        for s in self.sessions:
            try:
                s.close()
            except Exception:  # its router is already gone; nothing left to release
                pass
        self.cell_router.stop()
        self.site_router.stop()


@pytest.fixture
def topology(tmp_path):
    t = Topology(tmp_path)
    try:
        t.start()
        yield t
    finally:
        t.close()


def flows(publisher, key: str, *received: list[str], timeout: float = 10.0) -> bool:
    """Publish `key` until every subscriber in `received` has it (declarations take a moment to cross
    the routers, and each subscriber's crosses on its own)."""
    def attempt():
        publisher.put(key, b"{}")
        return eventually(lambda: all(key in r for r in received), timeout=0.25)
    return bool(eventually(attempt, timeout=timeout, every=0))


def replies(session, key: str) -> list[str]:
    return [r.ok.payload.to_string() for r in session.get(key, timeout=2.0) if r.ok is not None]


def alive(session, key: str) -> list[str]:
    return sorted(str(r.ok.key_expr) for r in session.liveliness().get(key, timeout=2.0) if r.ok is not None)


HMI = access.hmi_identity("human_right_arm")
RESULTS = f"hrc/{CELL}/results/stored"


def test_the_services_work_across_the_cell_router_and_the_site_router(topology):
    t = topology
    task_manager, dispatcher, cell_operator = (t.client("cell", i) for i in ("task_manager", "dispatcher", "operator"))
    statistics, api, planner = (t.client("site", i) for i in ("statistics", "api", "planner"))
    # The task manager's stored result reaches the site's statistics, through both routers.
    at_statistics = t.record(statistics, "statistics", "hrc/*/results/stored")
    assert flows(task_manager, RESULTS, at_statistics)
    # The dispatcher's plan events reach the site's planner.
    at_planner = t.record(planner, "planner", "hrc/*/plan/*/event")
    assert flows(dispatcher, f"hrc/{CELL}/plan/r1/event", at_planner)
    # The site's statistics reach an operator's tool on the cell's LAN.
    at_operator = t.record(cell_operator, "operator", "hrc/*/statistics/updated")
    assert flows(statistics, f"hrc/{CELL}/statistics/updated", at_operator)
    # The API's query is answered by the cell's dispatcher.
    t.keep(dispatcher.declare_queryable(f"hrc/{CELL}/dispatcher/command", lambda q: q.reply(q.key_expr, b'{"status": "running"}')))
    assert eventually(lambda: replies(api, f"hrc/{CELL}/dispatcher/command"), timeout=5) == ['{"status": "running"}']
    # `hrc status` at the site sees the cell's services.
    t.keep(dispatcher.liveliness().declare_token(f"hrc/{CELL}/alive/dispatcher"))
    assert eventually(lambda: alive(api, f"hrc/{CELL}/alive/*"), timeout=5) == [f"hrc/{CELL}/alive/dispatcher"]


@pytest.mark.parametrize("at, identity, password", [
    ("site", None, None), ("cell", None, None),                      # no credentials
    ("site", "api", "wrong"), ("cell", "dispatcher", "wrong"),       # a wrong password
    ("site", "dispatcher", None), ("cell", "api", None),             # an identity of the other machine
    ("site", "cell-router-nocell", "x"),                             # a cell the site does not know
])
def test_without_valid_credentials_a_client_cannot_connect(topology, at, identity, password):
    import zenoh

    if identity and password is None:  # the right password, for the wrong router
        password = topology.password(identity, "cell" if at == "site" else "site")
    with pytest.raises(zenoh.ZError):
        topology.client(at, identity, password)


def test_only_the_task_manager_publishes_results(topology):
    t = topology
    at_statistics = t.record(t.client("site", "statistics"), "statistics", "hrc/*/results/stored")
    at_dispatcher = t.record(t.client("cell", "dispatcher"), "dispatcher", "hrc/*/results/stored")
    task_manager = t.client("cell", "task_manager")
    assert flows(task_manager, RESULTS, at_statistics, at_dispatcher)
    at_statistics.clear(), at_dispatcher.clear()
    forgers = [t.client("cell", i) for i in ("dispatcher", "executor", HMI, "operator")]
    forgers += [t.client("site", i) for i in ("api", "planner", "operator")]
    for forger in forgers:
        forger.put(f"hrc/{CELL}/results/forged", b"{}")
        forger.put(RESULTS, b"forged")
    # The next, allowed message arrives: the refused ones are not merely late.
    task_manager.put(f"hrc/{CELL}/results/stored", b"ok")
    assert eventually(lambda: at_statistics and at_dispatcher)
    time.sleep(0.5)
    assert at_statistics == [RESULTS] and at_dispatcher == [RESULTS]


def test_a_cell_router_cannot_speak_for_another_cell(topology):
    t = topology
    at_statistics = t.record(t.client("site", "statistics"), "statistics", "hrc/*/results/stored")
    other_cell = site_creds.cell_router_identity(OTHER_CELL)
    at_other_cell = t.record(t.client("site", other_cell), "other cell", f"hrc/{OTHER_CELL}/results/stored")
    # Through the real cell router: its task manager's result for another cell stops at the site.
    task_manager = t.client("cell", "task_manager")
    assert flows(task_manager, RESULTS, at_statistics)
    at_statistics.clear()
    task_manager.put(f"hrc/{OTHER_CELL}/results/stored", b"forged")
    # A host on the site LAN holding this cell router's credentials gets no further.
    impostor = t.client("site", site_creds.cell_router_identity(CELL))
    impostor.put(f"hrc/{OTHER_CELL}/results/stored", b"forged")
    # Nor may it serve or claim what the site's services own.
    planner = t.client("site", "planner")
    t.keep(planner.declare_queryable(f"hrc/{CELL}/planner/solve", lambda q: q.reply(q.key_expr, b'"site planner"')))
    t.keep(impostor.declare_queryable(f"hrc/{CELL}/planner/solve", lambda q: q.reply(q.key_expr, b'"impostor"')))
    t.keep(impostor.liveliness().declare_token(f"hrc/{CELL}/alive/planner"))
    t.keep(impostor.liveliness().declare_token(f"hrc/{OTHER_CELL}/alive/task_manager"))
    task_manager.put(RESULTS, b"ok")
    assert eventually(lambda: at_statistics)
    time.sleep(0.5)
    assert at_statistics == [RESULTS] and at_other_cell == []
    api = t.client("site", "api")
    assert replies(api, f"hrc/{CELL}/planner/solve") == ['"site planner"']
    assert alive(api, f"hrc/{CELL}/alive/*") == [] and alive(api, f"hrc/{OTHER_CELL}/alive/*") == []


@pytest.mark.parametrize("how", ["crash", "graceful"])
def test_site_link_loss_and_recovery(topology, how):
    t = topology
    task_manager, dispatcher = t.client("cell", "task_manager"), t.client("cell", "dispatcher")
    statistics, api = t.client("site", "statistics"), t.client("site", "api")
    at_site = t.record(statistics, "site", "hrc/*/results/stored")
    at_cell = t.record(task_manager, "cell", "hrc/*/task/*/request")
    at_operator = t.record(t.client("cell", "operator"), "operator", "hrc/*/statistics/updated")
    t.keep(task_manager.liveliness().declare_token(f"hrc/{CELL}/alive/task_manager"))
    assert flows(task_manager, RESULTS, at_site)
    assert flows(statistics, f"hrc/{CELL}/statistics/updated", at_operator)

    t.site_router.kill() if how == "crash" else t.site_router.stop()
    # The cell runs on: its loop's messages go through its own router only.
    assert flows(dispatcher, f"hrc/{CELL}/task/ur5/request", at_cell, timeout=5)

    t.site_router.start()
    started = time.monotonic()
    # Nothing is touched but the restarted router: the cell router and the site's clients
    # reconnect by themselves, and their declarations are restored.
    at_site.clear()
    at_operator.clear()
    assert flows(task_manager, RESULTS, at_site, timeout=15), "cell -> site did not resume"
    assert flows(statistics, f"hrc/{CELL}/statistics/updated", at_operator, timeout=15), "site -> cell did not resume"
    assert eventually(lambda: alive(api, f"hrc/{CELL}/alive/*"), timeout=10) == [f"hrc/{CELL}/alive/task_manager"]
    print(f"site router {how}: messages flowed again {time.monotonic() - started:.1f} s after its restart")
