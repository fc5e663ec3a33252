"""Checks of the multi-cell deployment in deploy/site/ (README.md there).

Static, with no Docker engine: the three compose files (site, site services per cell, cell)
are loaded by deploy/compose-check (compose-go, the loader of `docker compose`) with test
values; the router configurations are parsed by the eclipse-zenoh 1.10 parser, the cell
router's template after rendering by its own entrypoint script; the replica-set init
script runs under node against a stub MongoDB.

Live, with no Docker engine either: a site router and a cell router, each loaded from the
deployment's own configuration file, run as separate processes (zenoh-python sessions in
router mode, on loopback) with clients configured exactly like the services'
(services.runtime.bus.zenoh_config). Messages, queries and liveliness cross the two routers;
the access control of both routers is exercised; the site router is killed and restarted
and the clients and the cell router reconnect by themselves. The ACL subjects are matched
by Zenoh id instead of network interface (every link here is on loopback), so the rules
and policies under test are the shipped ones.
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

from compose.compose_lib import assert_bus_healthcheck, bus_name, command_text, mounts, published, run_checker, service_config_classes

from services.hrc.stack import SERVICES, service_argv
from services.runtime.config import RuntimeConfig

REPO = Path(__file__).resolve().parents[2]
SITE_DIR = REPO / "deploy" / "site"
SITE_FILE = SITE_DIR / "compose.site.yaml"
SITE_CELL_FILE = SITE_DIR / "compose.site-cell.yaml"
CELL_FILE = SITE_DIR / "compose.cell.yaml"
COMPOSE_FILES = (SITE_FILE, SITE_CELL_FILE, CELL_FILE)
SITE_ROUTER = SITE_DIR / "zenoh-site-router.json5"
CELL_ROUTER_TEMPLATE = SITE_DIR / "zenoh-cell-router.json5"
CELL_ROUTER_SCRIPT = SITE_DIR / "zenoh-cell-router.sh"
RS_INITIATE = SITE_DIR / "mongo" / "rs-initiate.js"
APP_USER_INITDB = REPO / "deploy" / "mongo" / "initdb"
README = SITE_DIR / "README.md"

CELL = "cell7"
SITE_ADDR = "192.0.2.10"           # TEST-NET-1: an address that is never anyone's machine
MEMBERS = [("mongo1", 27017), ("mongo2", 27018), ("mongo3", 27019)]
RS_NAME = "rs0"
SITE_SERVICES = ("api", "statistics", "planner")            # compose.site-cell.yaml
CELL_SERVICES = ("dispatcher", "task_manager", "executor", "hmi")  # compose.cell.yaml
SITE_INFRA = ("mongo1", "mongo2", "mongo3", "mongo-init", "site-router")
MUST_BE_REQUIRED = {
    SITE_FILE: {"MONGO_INITDB_ROOT_USERNAME", "MONGO_INITDB_ROOT_PASSWORD", "MONGO_APP_USERNAME",
                "MONGO_APP_PASSWORD", "HRC_MONGO_KEYFILE"},
    SITE_CELL_FILE: {"HRC_CELL", "MONGO_APP_USERNAME", "MONGO_APP_PASSWORD", "HRC_API_TOKEN"},
    CELL_FILE: {"HRC_CELL", "HRC_SITE_ADDR", "MONGO_APP_USERNAME", "MONGO_APP_PASSWORD", "HRC_HMI_PIN"},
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
    return {**site_cell["services"], **{k: v for k, v in cell["services"].items() if k != "cell-router"}}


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
    assert set(cell["services"]) == {"cell-router", *CELL_SERVICES}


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

def router_listen_port(config: Path) -> int:
    endpoints = json.loads(zenoh_config_file(config).get_json("listen/endpoints"))
    assert len(endpoints) == 1
    return int(endpoints[0].rpartition(":")[2])


@pytest.mark.parametrize("name", SERVICES)
def test_environment_points_each_service_at_its_router(app_services, cell_router_file, name):
    env = app_services[name]["environment"]
    assert env["HRC_CELL"] == CELL
    assert env["HRC_ZENOH_MODE"] == "client"
    if name in CELL_SERVICES:
        assert env["HRC_ZENOH_CONNECT"] == f"tcp/cell-router:{router_listen_port(cell_router_file)}"
    else:
        assert env["HRC_ZENOH_CONNECT"] == f"tcp/site-router:{router_listen_port(SITE_ROUTER)}"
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
    router_env = cell["services"]["cell-router"]["environment"]
    assert router_env["HRC_CELL"] == CELL
    assert router_env["HRC_SITE_ZENOH"] == f"tcp/{SITE_ADDR}:{router_listen_port(SITE_ROUTER)}"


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
    site_port = router_listen_port(SITE_ROUTER)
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


def test_router_healthchecks_probe_the_listen_port(site, cell, cell_router_file):
    for svc, port in ((site["services"]["site-router"], router_listen_port(SITE_ROUTER)),
                      (cell["services"]["cell-router"], router_listen_port(cell_router_file))):
        assert svc["healthcheck"]["test"] == ["CMD", "nc", "-z", "127.0.0.1", str(port)]


def test_restart_policies(site, site_cell, cell):
    for project in (site, site_cell, cell):
        for name, svc in project["services"].items():
            expected = "no" if name == "mongo-init" else "unless-stopped"
            assert svc.get("restart") == expected, f"{name}: restart {svc.get('restart')!r}"


# -- router configurations, static ------------------------------------------------------------------

def zenoh_config_file(path: Path):
    import zenoh

    return zenoh.Config.from_file(str(path))  # unknown or misspelt keys are errors


def render_cell_router(tmp_path: Path, shell: str = "sh", cell: str = CELL,
                       site_endpoint: str = f"tcp/{SITE_ADDR}:7447") -> tuple[subprocess.CompletedProcess, Path]:
    """Runs the cell router's entrypoint script with `echo` as zenohd: (the process, the rendered file)."""
    rendered = tmp_path / "cell-router.json5"
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HRC_CELL": cell, "HRC_SITE_ZENOH": site_endpoint,
           "HRC_ZENOH_TEMPLATE": str(CELL_ROUTER_TEMPLATE), "HRC_ZENOH_RENDERED": str(rendered), "ZENOHD": "echo"}
    argv = shell.split() + [str(CELL_ROUTER_SCRIPT), "--extra-arg"]
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=30)
    return proc, rendered


@pytest.fixture(scope="module")
def cell_router_file(tmp_path_factory) -> Path:
    """The cell router configuration as the container renders it."""
    proc, rendered = render_cell_router(tmp_path_factory.mktemp("cell-router"))
    assert proc.returncode == 0, proc.stderr
    return rendered


def shells() -> list[str]:
    found = ["sh"]
    if shutil.which("busybox"):  # what the eclipse/zenoh image (alpine) runs the script with
        found.append("busybox sh")
    return found


def test_site_router_config_parses_with_multicast_scouting_off():
    cfg = zenoh_config_file(SITE_ROUTER)
    assert json.loads(cfg.get_json("mode")) == "router"
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/[::]:7447"]
    assert json.loads(cfg.get_json("connect/endpoints")) == []
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("scouting/gossip/enabled")) is False
    acl = json.loads(cfg.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"


@pytest.mark.parametrize("shell", shells())
def test_cell_router_template_renders_into_a_valid_config(tmp_path, shell):
    proc, rendered = render_cell_router(tmp_path, shell)
    assert proc.returncode == 0, proc.stderr
    # zenohd is run on the rendered file, with the container's extra arguments.
    assert proc.stdout.split() == ["-c", str(rendered), "--extra-arg"]
    assert proc.stderr.count("\n") == 1 and CELL in proc.stderr
    assert not re.search(r"\$\{[A-Za-z_][A-Za-z0-9_]*\}", rendered.read_text()), "a placeholder was left"
    cfg = zenoh_config_file(rendered)
    assert json.loads(cfg.get_json("mode")) == "router"
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/[::]:7447"]
    connect = json.loads(cfg.get_json("connect"))
    assert connect["endpoints"] == [f"tcp/{SITE_ADDR}:7447"]
    # A router that never gives up on the site router (the cell runs on meanwhile).
    assert connect["timeout_ms"] == -1 and connect["exit_on_failure"] is False
    assert connect["retry"]["period_max_ms"] <= 10000
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    assert json.loads(cfg.get_json("scouting/gossip/enabled")) is False
    acl = json.loads(cfg.get_json("access_control"))
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    policies = {p["id"]: p for p in acl["policies"]}
    # The cell's services: their own cell's keys only.
    assert policies["cell"]["rules"] == ["own-cell"]
    assert rules["own-cell"]["key_exprs"] == [f"hrc/{CELL}/**"] and rules["own-cell"]["permission"] == "allow"
    # Everything else (LAN clients and the site link): no result publication.
    assert set(policies["edge"]["rules"]) == {"everything", "no-result-publishing"}
    deny = rules["no-result-publishing"]
    assert deny["permission"] == "deny" and deny["flows"] == ["ingress"]
    assert set(deny["messages"]) == {"put", "delete"} and deny["key_exprs"] == ["hrc/*/results/**"]


def test_raw_cell_router_template_is_refused_by_zenoh():
    import zenoh

    # Run without its entrypoint, the template fails to load instead of running unconfigured.
    with pytest.raises(zenoh.ZError):
        zenoh.Config.from_file(str(CELL_ROUTER_TEMPLATE))


@pytest.mark.parametrize("cell_id, endpoint, variable", [
    ("", "tcp/192.0.2.10:7447", "HRC_CELL"),
    ('cell"7', "tcp/192.0.2.10:7447", "HRC_CELL"),
    ("cell 7", "tcp/192.0.2.10:7447", "HRC_CELL"),
    ("cell7\nx", "tcp/192.0.2.10:7447", "HRC_CELL"),
    ("c" * 65, "tcp/192.0.2.10:7447", "HRC_CELL"),
    ("cell7", "", "HRC_SITE_ZENOH"),
    ("cell7", "192.0.2.10:7447", "HRC_SITE_ZENOH"),
    ("cell7", "udp/192.0.2.10:7447", "HRC_SITE_ZENOH"),
    ("cell7", "tcp/192.0.2.10", "HRC_SITE_ZENOH"),
    ("cell7", 'tcp/a"],x:["b:7447', "HRC_SITE_ZENOH"),
    ("cell7", "tcp/a|b:7447", "HRC_SITE_ZENOH"),
])
def test_cell_router_script_refuses_bad_values(tmp_path, cell_id, endpoint, variable):
    proc, rendered = render_cell_router(tmp_path, cell=cell_id, site_endpoint=endpoint)
    assert proc.returncode == 2
    assert proc.stdout == "", "zenohd must not be started"
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith(f"cell-router: {variable}")
    assert not rendered.exists()


def test_cell_router_container_runs_the_script_on_the_template(cell):
    router = cell["services"]["cell-router"]
    shell, script = router["entrypoint"]
    assert shell == "/bin/sh"
    volumes = mounts(router)
    assert Path(volumes[script]["source"]) == CELL_ROUTER_SCRIPT and volumes[script].get("read_only")
    text = CELL_ROUTER_SCRIPT.read_text()
    template_target = re.search(r'HRC_ZENOH_TEMPLATE:-([^}"]+)\}', text).group(1)
    assert Path(volumes[template_target]["source"]) == CELL_ROUTER_TEMPLATE and volumes[template_target].get("read_only")
    assert re.search(r'ZENOHD:-/zenohd\}', text), "the eclipse/zenoh image has zenohd at /zenohd"
    assert not router.get("command"), "zenohd's arguments come from the script"


def test_site_router_runs_the_mounted_config(site):
    router = site["services"]["site-router"]
    flag, path = router["command"]
    assert flag == "-c"
    assert Path(mounts(router)[path]["source"]) == SITE_ROUTER and mounts(router)[path].get("read_only")


@pytest.mark.parametrize("which", ["site", "cell"])
def test_acl_interfaces_are_the_router_networks(site, cell, cell_router_file, which):
    project, router, config = (site, "site-router", SITE_ROUTER) if which == "site" else (cell, "cell-router", cell_router_file)
    acl = json.loads(zenoh_config_file(config).get_json("access_control"))
    subjects = {s["id"]: s for s in acl["subjects"]}
    trusted = "site-services" if which == "site" else "cell-services"
    nets = project["services"][router]["networks"]
    assert set(subjects) == {trusted, "edge"}
    assert subjects[trusted]["interfaces"] == [nets["stack"]["interface_name"]]
    assert subjects["edge"]["interfaces"] == [nets["edge"]["interface_name"]]
    for name, svc in project["services"].items():
        if name != router:
            assert list(svc["networks"]) == ["stack"], f"{name} must be on the stack network only"
    # Published ports and outgoing links use the gateway network: the highest gw_priority,
    # and on engines without gw_priority the first network name in lexical order.
    assert (nets["edge"] or {}).get("gw_priority", 0) > (nets["stack"] or {}).get("gw_priority", 0)
    assert project["networks"]["edge"]["name"] < project["networks"]["stack"]["name"]


def test_tls_examples_in_readme_are_valid_zenoh_configuration(tmp_path):
    """The README's mTLS snippets parse, and merge into the shipped router files."""
    import zenoh

    blocks = dict(re.findall(r"<!-- zenoh-config: ([a-z-]+) -->\s*```json5\n(.*?)```", README.read_text(), re.S))
    assert set(blocks) == {"site-tls", "cell-tls"}, "README.md lost its TLS snippets"
    proc, cell_tls_file = render_cell_router(tmp_path, site_endpoint="tls/site.example.org:7447")
    assert proc.returncode == 0, proc.stderr
    defaults = zenoh.Config()
    for name, base in (("site-tls", SITE_ROUTER), ("cell-tls", cell_tls_file)):
        fragment = zenoh.Config.from_json5(blocks[name])  # unknown or misspelt keys are errors here too
        merged = zenoh_config_file(base)
        changed = [key for key in ("listen/endpoints", "transport/link/tls", "access_control/subjects")
                   if fragment.get_json(key) != defaults.get_json(key)]
        assert "transport/link/tls" in changed, name
        for key in changed:
            merged.insert_json5(key, fragment.get_json(key))
        tls = json.loads(merged.get_json("transport/link/tls"))
        assert tls["enable_mtls"] is True and tls["root_ca_certificate"], name
        side = "listen" if name == "site-tls" else "connect"
        assert tls[f"{side}_private_key"] and tls[f"{side}_certificate"], name
        endpoints = json.loads(merged.get_json(f"{side}/endpoints"))
        assert any(e.startswith("tls/") for e in endpoints), f"{name}: no tls/ endpoint in {endpoints}"
        if name == "site-tls":
            subjects = {s["id"]: s for s in json.loads(merged.get_json("access_control/subjects"))}
            assert subjects["edge"]["cert_common_names"], "cell routers must be told apart by certificate"
            assert subjects["edge"]["interfaces"] == ["edge0"] and subjects["site-services"]["interfaces"] == ["stack0"]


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

SITE_ROUTER_ID, CELL_ROUTER_ID = "a5170001", "ce110001"
CELL_CLIENT_IDS = ("ce110a01", "ce110a02")     # the cell's services
SITE_CLIENT_IDS = ("a5170a01", "a5170a02")     # the site's services
CELL_LAN_ID, SITE_LAN_ID = "ed9e0001", "ed9e0002"  # other clients: on a cell's LAN, on the site LAN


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
    """deploy/site's two routers on loopback, each with two service-like clients and one
    other client, subscribers recording what arrives."""

    def __init__(self, tmp_path: Path):
        proc, rendered = render_cell_router(tmp_path)
        assert proc.returncode == 0, proc.stderr
        self.site_port, self.cell_port = free_port(), free_port()
        site_acl = json.loads(zenoh_config_file(SITE_ROUTER).get_json("access_control"))
        cell_acl = json.loads(zenoh_config_file(rendered).get_json("access_control"))
        # Interfaces become Zenoh ids: every link here is on loopback.
        by_zid = {"site-services": list(SITE_CLIENT_IDS), "cell-services": list(CELL_CLIENT_IDS)}
        for acl, edge in ((site_acl, [CELL_ROUTER_ID, SITE_LAN_ID]), (cell_acl, [SITE_ROUTER_ID, CELL_LAN_ID])):
            for subject in acl["subjects"]:
                subject.pop("interfaces")
                subject["zids"] = edge if subject["id"] == "edge" else by_zid[subject["id"]]
        self.site_router = RouterProcess(SITE_ROUTER, [
            ("id", SITE_ROUTER_ID), ("listen/endpoints", [f"tcp/127.0.0.1:{self.site_port}"]),
            ("access_control", site_acl)], tmp_path / "site-router.log")
        self.cell_router = RouterProcess(rendered, [
            ("id", CELL_ROUTER_ID), ("listen/endpoints", [f"tcp/127.0.0.1:{self.cell_port}"]),
            ("connect/endpoints", [f"tcp/127.0.0.1:{self.site_port}"]), ("access_control", cell_acl)],
            tmp_path / "cell-router.log")
        self.sessions: list = []
        self.entities: list = []
        self.received: dict[str, list[str]] = {}

    def start(self) -> None:
        self.site_router.start()
        self.cell_router.start()
        self.cell_a, self.cell_b = (self.client(self.cell_port, z) for z in CELL_CLIENT_IDS)
        self.site_a, self.site_b = (self.client(self.site_port, z) for z in SITE_CLIENT_IDS)
        self.cell_lan = self.client(self.cell_port, CELL_LAN_ID)
        self.site_lan = self.client(self.site_port, SITE_LAN_ID)

    def client(self, port: int, zid: str):
        import zenoh

        from services.runtime.bus import zenoh_config

        cfg = zenoh_config(RuntimeConfig(cell=CELL, zenoh_mode="client", zenoh_connect=f"tcp/127.0.0.1:{port}"))
        cfg.insert_json5("id", json.dumps(zid))
        session = zenoh.open(cfg)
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


def flows(publisher, key: str, received: list[str], timeout: float = 10.0) -> bool:
    """Publish `key` until it arrives (declarations take a moment to cross the routers)."""
    def attempt():
        publisher.put(key, b"{}")
        return eventually(lambda: key in received, timeout=0.25)
    return bool(eventually(attempt, timeout=timeout, every=0))


def replies(session, key: str) -> list[str]:
    return [r.ok.payload.to_string() for r in session.get(key, timeout=2.0) if r.ok is not None]


def alive(session, key: str) -> list[str]:
    return sorted(str(r.ok.key_expr) for r in session.liveliness().get(key, timeout=2.0) if r.ok is not None)


def test_messages_queries_and_liveliness_cross_the_two_routers(topology):
    t = topology
    at_site = t.record(t.site_a, "site", f"hrc/{CELL}/**")
    at_cell = t.record(t.cell_b, "cell", f"hrc/{CELL}/**")
    # A cell service's result reaches the site's statistics, through both routers.
    assert flows(t.cell_a, f"hrc/{CELL}/results/stored", at_site)
    # The site (API, planner) reaches the cell's services.
    assert flows(t.site_b, f"hrc/{CELL}/dispatcher/probe", at_cell)
    # A query from the site (API -> dispatcher) is answered by the cell.
    t.keep(t.cell_b.declare_queryable(f"hrc/{CELL}/dispatcher/command", lambda q: q.reply(q.key_expr, b'{"status": "running"}')))
    assert eventually(lambda: replies(t.site_a, f"hrc/{CELL}/dispatcher/command"), timeout=5) == ['{"status": "running"}']
    # `hrc status` at the site sees the cell's services.
    t.keep(t.cell_a.liveliness().declare_token(f"hrc/{CELL}/alive/dispatcher"))
    assert eventually(lambda: alive(t.site_a, f"hrc/{CELL}/alive/*"), timeout=5) == [f"hrc/{CELL}/alive/dispatcher"]


def test_cell_router_acl(topology):
    t = topology
    at_cell = t.record(t.cell_b, "cell", f"hrc/{CELL}/**")
    at_site = t.record(t.site_a, "site", "hrc/**")
    assert flows(t.site_b, f"hrc/{CELL}/plan/r1/event", at_cell)
    assert flows(t.cell_lan, f"hrc/{CELL}/hmi/event", at_cell)
    assert flows(t.cell_a, f"hrc/{CELL}/results/stored", at_site)
    # Results published from outside the cell network (the site, a client on the cell's
    # LAN) never reach the cell; the next, allowed message on the same link does, so the
    # refused ones are not merely late.
    at_cell.clear()
    t.site_b.put(f"hrc/{CELL}/results/forged-by-site", b"{}")
    t.site_b.delete(f"hrc/{CELL}/results/stored")
    t.site_b.put(f"hrc/{CELL}/plan/r1/event", b"{}")
    t.cell_lan.put(f"hrc/{CELL}/results/forged-on-lan", b"{}")
    t.cell_lan.put(f"hrc/{CELL}/hmi/event", b"{}")
    assert eventually(lambda: {f"hrc/{CELL}/plan/r1/event", f"hrc/{CELL}/hmi/event"} <= set(at_cell))
    assert sorted(at_cell) == sorted([f"hrc/{CELL}/plan/r1/event", f"hrc/{CELL}/hmi/event"])
    # The cell's services may use their own cell's keys only: another cell's result (or
    # any other key) they publish goes nowhere, and they cannot watch another cell.
    other_cell = t.record(t.cell_b, "other cell", "hrc/cell8/**")
    everything = t.record(t.cell_b, "everything", "hrc/**")
    # once the wide subscription is known to the routers (a message reached it) ...
    assert flows(t.site_b, f"hrc/{CELL}/plan/r2/event", everything)
    t.site_b.put("hrc/cell8/results/stored", b"{}")
    assert flows(t.site_b, f"hrc/{CELL}/plan/r3/event", at_cell)
    # ... another cell's key still reaches neither it nor the narrow one
    assert other_cell == []
    assert all(k.startswith(f"hrc/{CELL}/") for k in everything)
    at_site.clear()
    t.cell_a.put("hrc/cell8/results/stored", b"{}")
    t.cell_a.put("hrc/cell8/task/ur5/request", b"{}")
    t.cell_a.put(f"hrc/{CELL}/results/stored", b"{}")
    assert eventually(lambda: f"hrc/{CELL}/results/stored" in at_site)
    assert at_site == [f"hrc/{CELL}/results/stored"]


def test_site_router_acl(topology):
    t = topology
    # The site's planner answers; an impostor on the cell side (a cell service, or a LAN
    # client of the site router) cannot serve planner or statistics queries, nor claim to
    # be a site service.
    t.keep(t.site_b.declare_queryable(f"hrc/{CELL}/planner/solve", lambda q: q.reply(q.key_expr, b'"site planner"')))
    t.keep(t.cell_a.declare_queryable(f"hrc/{CELL}/planner/solve", lambda q: q.reply(q.key_expr, b'"impostor in the cell"')))
    t.keep(t.site_lan.declare_queryable(f"hrc/{CELL}/statistics/recompute", lambda q: q.reply(q.key_expr, b'"impostor on the LAN"')))
    t.keep(t.cell_a.liveliness().declare_token(f"hrc/{CELL}/alive/planner"))
    t.keep(t.cell_a.liveliness().declare_token(f"hrc/{CELL}/alive/task_manager"))
    t.keep(t.site_b.liveliness().declare_token(f"hrc/{CELL}/alive/statistics"))
    at_site = t.record(t.site_a, "site", "hrc/**")
    assert flows(t.cell_a, f"hrc/{CELL}/results/stored", at_site)
    assert eventually(lambda: len(alive(t.site_a, f"hrc/{CELL}/alive/*")) >= 2, timeout=5)
    assert replies(t.site_a, f"hrc/{CELL}/planner/solve") == ['"site planner"']
    assert replies(t.site_a, f"hrc/{CELL}/statistics/recompute") == []
    assert alive(t.site_a, f"hrc/{CELL}/alive/*") == [f"hrc/{CELL}/alive/statistics", f"hrc/{CELL}/alive/task_manager"]
    # Nor publish what the statistics service publishes.
    at_site.clear()
    t.cell_a.put(f"hrc/{CELL}/statistics/updated", b"{}")
    t.site_lan.put(f"hrc/{CELL}/statistics/updated", b"{}")
    t.site_lan.put(f"hrc/{CELL}/plan/r1/event", b"{}")
    t.cell_a.put(f"hrc/{CELL}/results/stored", b"{}")
    assert eventually(lambda: {f"hrc/{CELL}/plan/r1/event", f"hrc/{CELL}/results/stored"} <= set(at_site))
    assert sorted(at_site) == sorted([f"hrc/{CELL}/plan/r1/event", f"hrc/{CELL}/results/stored"])


@pytest.mark.parametrize("how", ["crash", "graceful"])
def test_site_link_loss_and_recovery(topology, how):
    t = topology
    at_site = t.record(t.site_a, "site", f"hrc/{CELL}/**")
    at_cell = t.record(t.cell_b, "cell", f"hrc/{CELL}/**")
    t.keep(t.cell_a.liveliness().declare_token(f"hrc/{CELL}/alive/task_manager"))
    assert flows(t.cell_a, f"hrc/{CELL}/results/stored", at_site)
    assert flows(t.site_b, f"hrc/{CELL}/dispatcher/probe", at_cell)

    t.site_router.kill() if how == "crash" else t.site_router.stop()
    # The cell runs on: its loop's messages go through its own router only.
    at_cell.clear()
    assert flows(t.cell_a, f"hrc/{CELL}/task/ur5/request", at_cell, timeout=5)
    assert flows(t.cell_b, f"hrc/{CELL}/task/ur5/feedback", at_cell, timeout=5)

    t.site_router.start()
    started = time.monotonic()
    # Nothing is touched but the restarted router: the cell router and the site's clients
    # reconnect by themselves, and their declarations are restored.
    at_site.clear()
    at_cell.clear()
    assert flows(t.cell_a, f"hrc/{CELL}/results/stored", at_site, timeout=15), "cell -> site did not resume"
    assert flows(t.site_b, f"hrc/{CELL}/dispatcher/probe", at_cell, timeout=15), "site -> cell did not resume"
    assert eventually(lambda: alive(t.site_a, f"hrc/{CELL}/alive/*"), timeout=10) == [f"hrc/{CELL}/alive/task_manager"]
    print(f"site router {how}: messages flowed again {time.monotonic() - started:.1f} s after its restart")
