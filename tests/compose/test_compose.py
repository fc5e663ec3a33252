"""Static checks of the container deployment: compose.yaml, deploy/Dockerfile,
deploy/zenoh/router.json5 and deploy/mongo/initdb.

No Docker engine is needed. compose.yaml is loaded by deploy/compose-check (compose-go, the
loader of `docker compose` itself) with test values for the required variables; the router
configuration is parsed by the eclipse-zenoh 1.10 parser and its access control is run in a
real in-process Zenoh router; the MongoDB init script is run by node against a stub `db`.
The stack's service list is services.hrc.stack.SERVICES: compose must follow it.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import json
import re
import shutil
import socket
import subprocess
import time
import tomllib
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import pytest

from compose.compose_lib import assert_bus_healthcheck, command_text, published, run_checker, service_config_classes

from services.hrc.stack import SERVICES, service_argv
from services.runtime.config import RuntimeConfig

REPO = Path(__file__).resolve().parents[2]
COMPOSE_FILE = REPO / "compose.yaml"
DOCKERFILE = REPO / "deploy" / "Dockerfile"
DOCKERIGNORE = REPO / "deploy" / "Dockerfile.dockerignore"
ROUTER_CONFIG = REPO / "deploy" / "zenoh" / "router.json5"
MONGO_INITDB = REPO / "deploy" / "mongo" / "initdb"

INFRA = ("mongo", "router")
# Secrets compose.yaml must refuse to run without; it may require more (${VAR:?...}).
MUST_BE_REQUIRED = {"MONGO_INITDB_ROOT_USERNAME", "MONGO_INITDB_ROOT_PASSWORD",
                    "MONGO_APP_USERNAME", "MONGO_APP_PASSWORD", "HRC_API_TOKEN", "HRC_HMI_PIN"}
# Every ${VAR:?...} of compose.yaml, with a distinct URL-safe test value so each can be
# traced to where it ends up.
COMPOSE_CODE = re.sub(r"(?m)(^|\s)#.*$", "", COMPOSE_FILE.read_text())  # YAML without comments
REQUIRED_VARS = {name: f"test-{name.lower().replace('_', '-')}"
                 for name in sorted(set(re.findall(r"\$\{([A-Z0-9_]+):\?", COMPOSE_CODE)))}
# Host ports of the services that serve HTTP; every other service publishes none.
PUBLISHED_PORTS = {"api": 8000, "hmi": 8080}
EXPERIMENT_COMMAND = ["hrc", "experiment", "learn", "--plans", "50", "--exit", "--out", "/out"]


# -- loading compose.yaml ------------------------------------------------------------


def load_compose(env: dict[str, str] = REQUIRED_VARS, profiles: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    """compose.yaml as `docker compose` sees it with exactly `env` (no process env, no .env)."""
    args = ["--file", str(COMPOSE_FILE), "--project-dir", str(REPO), "--no-os-env", "--no-dotenv", "--strict"]
    for key, value in env.items():
        args += ["--env", f"{key}={value}"]
    for profile in profiles:
        args += ["--profile", profile]
    return run_checker(*args)


def loaded(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, f"compose.yaml does not load: {proc.stderr.strip()}"
    return json.loads(proc.stdout)


@pytest.fixture(scope="module")
def project() -> dict:
    return loaded(load_compose())


@pytest.fixture(scope="module")
def services(project) -> dict:
    return project["services"]


@pytest.fixture(scope="module")
def experiment_project() -> dict:
    return loaded(load_compose(profiles=("experiment",)))


def block(services: dict, name: str) -> dict:
    """The compose service for a SERVICES entry, failing clearly when it has none."""
    if name not in services:
        pytest.fail(f"compose.yaml has no `{name}` service although SERVICES lists it: "
                    "copy the commented service block in compose.yaml")
    return services[name]


# -- services follow services.hrc.stack.SERVICES ----------------------------------------

def test_containers_are_the_infrastructure_and_exactly_the_stack_services(services):
    assert set(services) == set(INFRA) | set(SERVICES), (
        f"compose services {sorted(services)} != mongo, router + SERVICES {sorted(SERVICES)}: "
        "add or remove a block like `statistics` in compose.yaml")


@pytest.mark.parametrize("name", SERVICES)
def test_service_runs_the_same_module_as_hrc_up(services, name):
    command = block(services, name)["command"]
    assert command == ["python", "-m", f"services.{name}"]
    # service_argv is what `hrc up` and the process tests run; the container runs the same
    # module with the image's interpreter.
    assert command[1:] == service_argv(name)[1:]


def test_no_container_runs_another_command(services):
    allowed = {("python", "-m", f"services.{name}") for name in SERVICES}
    for name, svc in services.items():
        if name in INFRA:
            continue
        assert svc.get("entrypoint") in (None, []), f"{name}: entrypoint overridden"
        assert tuple(svc["command"]) in allowed, f"{name} runs {svc['command']}, not a service of SERVICES"


@pytest.mark.parametrize("name", SERVICES)
def test_each_stack_service_has_a_main_module(name):
    assert importlib.util.find_spec(f"services.{name}.__main__") is not None, (
        f"services/{name}/__main__.py missing: `python -m services.{name}` cannot run")


# -- images ------------------------------------------------------------------------------

def test_infrastructure_images(services):
    assert services["mongo"]["image"] == "mongo:7"
    image = services["router"]["image"]
    match = re.fullmatch(r"eclipse/zenoh:(\d+)\.(\d+)\.(\d+)", image)
    assert match, f"router image {image!r} must be eclipse/zenoh pinned to a full 1.x.y tag"
    client = importlib.metadata.version("eclipse-zenoh").split(".")[:2]
    assert list(match.groups()[:2]) == client, f"router {image} does not match the Python client {'.'.join(client)}"
    for name in INFRA:
        assert "build" not in services[name], f"{name} must use its upstream image"


def test_services_share_one_image_built_from_deploy_dockerfile(experiment_project):
    built = {name: svc for name, svc in experiment_project["services"].items() if name not in INFRA}
    assert set(built) == set(SERVICES) | {"experiment"}
    for name, svc in built.items():
        assert Path(svc["build"]["context"]) == REPO, name
        assert svc["build"]["dockerfile"] == "deploy/Dockerfile", name
    assert len({svc["image"] for svc in built.values()}) == 1, "all services must run the same image"


# -- environment -----------------------------------------------------------------------

def test_environment_points_every_service_at_the_stack(services):
    listen = json.loads(router_config().get_json("listen/endpoints"))
    router_port = int(listen[0].rpartition(":")[2])
    shared = None
    for name in SERVICES:
        env = block(services, name)["environment"]
        for key in ("HRC_CELL", "HRC_ZENOH_MODE", "HRC_ZENOH_CONNECT", "HRC_MONGO_URL", "HRC_MONGO_DB", "HRC_LOG_LEVEL"):
            assert env.get(key), f"{name}: {key} missing"
        assert env["HRC_ZENOH_MODE"] == "client"
        assert env["HRC_ZENOH_CONNECT"] == f"tcp/router:{router_port}"
        url = urlsplit(env["HRC_MONGO_URL"])
        assert (url.scheme, url.hostname, url.port) == ("mongodb", "mongo", 27017)
        assert (url.username, url.password) == (REQUIRED_VARS["MONGO_APP_USERNAME"], REQUIRED_VARS["MONGO_APP_PASSWORD"])
        assert parse_qs(url.query) == {"authSource": ["admin"]}
        common = {k: v for k, v in env.items() if k in ("HRC_CELL", "HRC_ZENOH_CONNECT", "HRC_MONGO_URL", "HRC_MONGO_DB")}
        shared = shared or common
        assert common == shared, f"{name}: environment differs from the shared x-hrc-env"


@pytest.mark.parametrize("name", SERVICES)
def test_environment_is_valid_configuration(services, name):
    env = block(services, name)["environment"]
    for cls in service_config_classes(name):
        cfg = cls.from_env(env)  # ConfigError names the variable if a value is unusable
        assert cfg.cell == env["HRC_CELL"]


@pytest.mark.parametrize("name", SERVICES)
def test_service_state_is_on_a_volume(services, name):
    svc = block(services, name)
    data_dir = svc["environment"].get("HRC_DATA_DIR")
    assert data_dir, f"{name}: HRC_DATA_DIR missing"
    mounts = {v["target"]: v for v in svc.get("volumes", [])}
    assert mounts.get(data_dir, {}).get("type") == "volume", f"{name}: {data_dir} is not a named volume"
    image_env = [a for i, a in dockerfile_instructions() if i == "ENV"]
    assert any(f"HRC_DATA_DIR={data_dir}" in a for a in image_env), "image and compose disagree on HRC_DATA_DIR"


def test_api_listens_on_all_interfaces_with_a_write_token(services):
    from services.api.config import ApiConfig

    cfg = ApiConfig.from_env(services["api"]["environment"])
    assert cfg.api_host == "0.0.0.0"
    assert cfg.api_port == 8000
    assert cfg.api_token == REQUIRED_VARS["HRC_API_TOKEN"]


# -- health, start order, restart, ports --------------------------------------------------

def test_mongo_healthcheck_pings(services):
    health = services["mongo"]["healthcheck"]
    text = command_text(health["test"])
    assert "mongosh" in text and "ping" in text
    assert not health.get("disable")


def test_router_healthcheck_probes_the_listen_port(services):
    health = services["router"]["healthcheck"]
    listen = json.loads(router_config().get_json("listen/endpoints"))
    assert command_text(health["test"]).endswith(listen[0].rpartition(":")[2])
    assert not health.get("disable")


@pytest.mark.parametrize("name", SERVICES)
def test_service_healthcheck_asks_the_bus(services, name):
    assert_bus_healthcheck(block(services, name).get("healthcheck"), name)


def test_api_healthcheck_also_requires_health_endpoint(services):
    text = command_text(services["api"]["healthcheck"]["test"])
    assert "urllib.request" in text and "/health" in text, "api: no HTTP check of /health (slim has no curl)"
    assert "HRC_API_PORT" in text or ":8000/" in text


@pytest.mark.parametrize("name", SERVICES)
def test_service_waits_for_healthy_infrastructure(services, name):
    depends = block(services, name).get("depends_on", {})
    for infra in INFRA:
        assert depends.get(infra, {}).get("condition") == "service_healthy", f"{name} must wait for {infra} healthy"
        assert depends[infra].get("required", True)


def test_restart_policies(experiment_project):
    for name, svc in experiment_project["services"].items():
        expected = "no" if name == "experiment" else "unless-stopped"
        assert svc.get("restart") == expected, f"{name}: restart {svc.get('restart')!r}, expected {expected!r}"


def test_ports(services):
    for name in SERVICES:
        block(services, name)
        if name in PUBLISHED_PORTS:
            port = PUBLISHED_PORTS[name]
            assert published(services[name]) == [("", port, str(port))], f"{name} must publish {port}:{port}"
            env = services[name]["environment"]
            assert env.get(f"HRC_{name.upper()}_PORT") == str(port), f"{name}: HRC_{name.upper()}_PORT must be {port}"
            # Listening on the container's loopback only would publish nothing.
            assert env.get(f"HRC_{name.upper()}_HOST") == "0.0.0.0", f"{name}: HRC_{name.upper()}_HOST must be 0.0.0.0"
        else:
            assert not services[name].get("ports"), f"{name} publishes ports it does not serve"
    assert not services["mongo"].get("ports"), "mongo must not be reachable from outside the stack"
    # Zenoh clients outside compose: loopback only unless HRC_ZENOH_PUBLISH says otherwise.
    assert published(services["router"]) == [("127.0.0.1", 7447, "7447")]


# -- secrets ----------------------------------------------------------------------------

def test_secrets_are_required_variables():
    assert MUST_BE_REQUIRED <= set(REQUIRED_VARS), f"not ${{VAR:?...}}: {MUST_BE_REQUIRED - set(REQUIRED_VARS)}"


@pytest.mark.parametrize("variable", sorted(REQUIRED_VARS))
def test_loading_without_a_required_variable_fails(variable):
    env = {k: v for k, v in REQUIRED_VARS.items() if k != variable}
    proc = load_compose(env)
    assert proc.returncode == 1, f"compose.yaml loads without {variable}"
    assert variable in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr


def test_mongo_authentication_comes_from_the_environment(services):
    env = services["mongo"]["environment"]
    assert env["MONGO_INITDB_ROOT_USERNAME"] == REQUIRED_VARS["MONGO_INITDB_ROOT_USERNAME"]
    assert env["MONGO_INITDB_ROOT_PASSWORD"] == REQUIRED_VARS["MONGO_INITDB_ROOT_PASSWORD"]


def test_no_secret_value_is_written_in_compose_yaml():
    secret = re.compile(r"(PASSWORD|TOKEN|SECRET|PIN|USERNAME)\b")
    for number, line in enumerate(COMPOSE_FILE.read_text().splitlines(), 1):
        code = line.split("#", 1)[0]
        key, sep, value = code.partition(":")
        if sep and secret.search(key):
            value = value.strip()
            assert re.fullmatch(r"\$\{[A-Z0-9_]+:\?[^}]+\}", value), (
                f"compose.yaml:{number}: {key.strip()} must be ${{VAR:?message}}, not {value!r}")
    for value in REQUIRED_VARS.values():
        assert value not in COMPOSE_FILE.read_text()


# -- experiment profile -----------------------------------------------------------------

def test_experiment_only_under_its_profile(services, experiment_project):
    assert "experiment" not in services
    svc = experiment_project["services"]["experiment"]
    assert svc["profiles"] == ["experiment"]
    assert svc["command"] == EXPERIMENT_COMMAND
    assert [v["target"] for v in svc.get("volumes", [])] == ["/out"]
    for needed in (*INFRA, *SERVICES):
        assert svc["depends_on"].get(needed, {}).get("condition") == "service_healthy", (
            f"experiment must wait for {needed} healthy")


# -- networks and the router configuration -----------------------------------------------

def router_config():
    import zenoh

    # zenoh's own parser: JSON5, and unknown or misspelt keys are errors.
    return zenoh.Config.from_file(str(ROUTER_CONFIG))


def router_acl() -> dict:
    return json.loads(router_config().get_json("access_control"))


def test_router_config_parses_with_multicast_scouting_off():
    cfg = router_config()
    assert json.loads(cfg.get_json("mode")) == "router"
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/[::]:7447"]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    acl = router_acl()
    assert acl["enabled"] is True and acl["default_permission"] == "deny"


def test_router_runs_the_mounted_config(services):
    router = services["router"]
    flag, path = router["command"]
    assert flag == "-c"
    mounts = {v["target"]: v for v in router["volumes"]}
    assert Path(mounts[path]["source"]) == ROUTER_CONFIG and mounts[path].get("read_only")


def test_acl_interfaces_are_the_router_networks(services):
    subjects = {s["id"]: s for s in router_acl()["subjects"]}
    nets = services["router"]["networks"]
    assert subjects["cell-services"]["interfaces"] == [nets["stack"]["interface_name"]]
    assert subjects["edge-clients"]["interfaces"] == [nets["edge"]["interface_name"]]
    for name, svc in services.items():
        if name != "router":
            assert list(svc["networks"]) == ["stack"], f"{name} must be on the stack network only"


def test_published_router_port_lands_on_the_edge_network(project):
    nets = project["services"]["router"]["networks"]
    # Docker maps published ports into the container's gateway network: the highest
    # gw_priority, and on engines without gw_priority the first network name in lexical order.
    assert (nets["edge"] or {}).get("gw_priority", 0) > (nets["stack"] or {}).get("gw_priority", 0)
    assert project["networks"]["edge"]["name"] < project["networks"]["stack"]["name"]


def loopback_interface() -> str:
    names = [name for _, name in socket.if_nameindex() if name.startswith("lo")]
    if not names:
        pytest.skip("no loopback interface found by name")
    return names[0]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class AclRouter:
    """The router of router.json5, in process, on 127.0.0.1, with `as_loopback` (a subject
    id or None) matched on the loopback interface and every other subject on none."""

    def __init__(self, as_loopback: str | None):
        import zenoh

        from services.runtime.bus import zenoh_config

        self.port = free_port()
        cfg = router_config()
        cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{self.port}"]))
        acl = router_acl()
        for subject in acl["subjects"]:
            subject["interfaces"] = [loopback_interface() if subject["id"] == as_loopback else "hrc-absent0"]
        cfg.insert_json5("access_control", json.dumps(acl))
        self.router = zenoh.open(cfg)
        self.received: list[str] = []
        self.router.declare_subscriber("hrc/**", lambda s: self.received.append(str(s.key_expr)))
        client_cfg = RuntimeConfig(zenoh_mode="client", zenoh_connect=f"tcp/127.0.0.1:{self.port}")
        self.client = zenoh.open(zenoh_config(client_cfg))

    def close(self) -> None:
        self.client.close()
        self.router.close()

    def wait_for(self, key: str, timeout: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if key in self.received:
                return True
            time.sleep(0.02)
        return False

    def alive(self, key: str) -> list[str]:
        replies = self.router.liveliness().get(key, timeout=2.0)
        return [str(r.ok.key_expr) for r in replies if r.ok is not None]


@pytest.fixture
def acl_router(request):
    r = AclRouter(request.param)
    yield r
    r.close()


@pytest.mark.parametrize("acl_router", ["cell-services"], indirect=True)
def test_acl_lets_cell_services_publish_results(acl_router):
    token = acl_router.client.liveliness().declare_token("hrc/c1/alive/api")
    acl_router.client.put("hrc/c1/results/stored", b"{}")
    assert acl_router.wait_for("hrc/c1/results/stored")
    assert acl_router.alive("hrc/c1/alive/*") == ["hrc/c1/alive/api"]
    token.undeclare()


@pytest.mark.parametrize("acl_router", ["edge-clients"], indirect=True)
def test_acl_stops_edge_clients_publishing_results_only(acl_router):
    results: list[str] = []
    acl_router.client.declare_subscriber("hrc/*/results/**", lambda s: results.append(str(s.key_expr)))
    token = acl_router.client.liveliness().declare_token("hrc/c1/alive/tablet")
    acl_router.client.put("hrc/c1/results/forged", b"{}")
    acl_router.client.delete("hrc/c1/results/stored")
    acl_router.client.put("hrc/c1/hmi/event", b"{}")
    # One link, delivered in order: once the later put is here, the results would be too.
    assert acl_router.wait_for("hrc/c1/hmi/event")
    assert acl_router.received == ["hrc/c1/hmi/event"]
    assert acl_router.alive("hrc/c1/alive/*") == ["hrc/c1/alive/tablet"]
    # Edge clients may still watch results published inside the cell.
    acl_router.router.put("hrc/c1/results/stored", b"{}")
    deadline = time.monotonic() + 5
    while "hrc/c1/results/stored" not in results and time.monotonic() < deadline:
        time.sleep(0.02)
    assert "hrc/c1/results/stored" in results
    token.undeclare()


@pytest.mark.parametrize("acl_router", [None], indirect=True)
def test_acl_fails_closed_on_an_unknown_interface(acl_router):
    token = acl_router.client.liveliness().declare_token("hrc/c1/alive/api")
    acl_router.client.put("hrc/c1/hmi/event", b"{}")
    assert not acl_router.wait_for("hrc/c1/hmi/event", timeout=1.0)
    assert acl_router.alive("hrc/c1/alive/*") == []
    token.undeclare()


# -- MongoDB first-start script -------------------------------------------------------------

INIT_SCRIPT = MONGO_INITDB / "10-hrc-app-user.js"

# Runs the init script as mongosh would, with `db`, `print` and `process.env` stubbed.
NODE_HARNESS = r"""
const fs = require("fs"), vm = require("vm");
const [env, existing, script] = [JSON.parse(process.argv[2]), JSON.parse(process.argv[3]), process.argv[4]];
const calls = [];
const admin = {
  getUser: (u) => (existing.includes(u) ? { user: u } : null),
  createUser: (doc) => calls.push(["createUser", doc]),
  updateUser: (u, doc) => calls.push(["updateUser", u, doc]),
};
const db = { getSiblingDB: (name) => { if (name !== "admin") throw new Error("users belong in admin, not " + name); return admin; } };
try {
  vm.runInNewContext(fs.readFileSync(script, "utf8"), { process: { env }, db, print: () => {} });
  console.log(JSON.stringify({ calls }));
} catch (e) {
  console.log(JSON.stringify({ error: String(e.message) }));
}
"""


def run_init_script(tmp_path: Path, env: dict[str, str], existing: list[str] = ()) -> dict:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node not installed: cannot run deploy/mongo/initdb/*.js")
    harness = tmp_path / "harness.js"
    harness.write_text(NODE_HARNESS)
    proc = subprocess.run([node, str(harness), json.dumps(env), json.dumps(list(existing)), str(INIT_SCRIPT)],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_mongo_runs_the_init_script_with_its_variables(services):
    mounts = {v["target"]: v for v in services["mongo"]["volumes"]}
    assert Path(mounts["/docker-entrypoint-initdb.d"]["source"]) == MONGO_INITDB
    used = set(re.findall(r"\benv\.([A-Z_]+)", INIT_SCRIPT.read_text()))
    assert used and used <= set(services["mongo"]["environment"]), used - set(services["mongo"]["environment"])
    assert services["mongo"]["environment"]["HRC_MONGO_DB"] == services["api"]["environment"]["HRC_MONGO_DB"]


def test_init_script_creates_a_read_write_user_for_the_cell_database(tmp_path):
    env = {"MONGO_APP_USERNAME": "app", "MONGO_APP_PASSWORD": "pw", "HRC_MONGO_DB": "cellA"}
    assert run_init_script(tmp_path, env) == {"calls": [
        ["createUser", {"user": "app", "pwd": "pw", "roles": [{"role": "readWrite", "db": "cellA"}]}]]}
    assert run_init_script(tmp_path, env, existing=["app"]) == {"calls": [
        ["updateUser", "app", {"pwd": "pw", "roles": [{"role": "readWrite", "db": "cellA"}]}]]}


def test_init_script_refuses_missing_or_bad_values(tmp_path):
    out = run_init_script(tmp_path, {"MONGO_APP_USERNAME": "app"})
    assert "MONGO_APP_PASSWORD" in out["error"]
    out = run_init_script(tmp_path, {"MONGO_APP_USERNAME": "app", "MONGO_APP_PASSWORD": "pw", "HRC_MONGO_DB": "a/b"})
    assert "HRC_MONGO_DB" in out["error"]


# -- Dockerfile ---------------------------------------------------------------------------

def dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    out: list[tuple[str, str]] = []
    pending = ""
    for line in DOCKERFILE.read_text().splitlines():
        stripped = line.strip()
        if not pending and (not stripped or stripped.startswith("#")):
            continue
        if stripped.startswith("#"):
            continue
        pending += " " + stripped.removesuffix("\\") if pending else stripped.removesuffix("\\")
        if not stripped.endswith("\\"):
            word, _, rest = pending.strip().partition(" ")
            out.append((word.upper(), rest.strip()))
            pending = ""
    assert not pending, "Dockerfile ends inside a continued line"
    return out


def dockerfile_stages() -> list[list[tuple[str, str]]]:
    stages: list[list[tuple[str, str]]] = []
    for instr in dockerfile_instructions():
        if instr[0] == "FROM":
            stages.append([])
        if stages:
            stages[-1].append(instr)
    return stages


def test_dockerfile_base_user_and_command():
    args = dict(re.fullmatch(r"(\w+)=(\S+)", a).groups() for i, a in dockerfile_instructions() if i == "ARG" and "=" in a)
    stages = dockerfile_stages()
    assert len(stages) >= 1
    for stage in stages:
        base = stage[0][1].split()[0]
        base = re.sub(r"\$\{(\w+)\}", lambda m: args[m.group(1)], base)
        assert base == "python:3.11-slim", f"stage built FROM {base}"
    final = stages[-1]
    users = [a for i, a in final if i == "USER"]
    assert users, "the final stage must switch to a non-root user"
    assert users[-1].split(":")[0] not in ("root", "0"), users[-1]
    assert [a for i, a in final if i == "CMD"] == ['["hrc", "--help"]']
    assert any(re.search(r"\bpip install \.(\s|$)", a) for i, a in dockerfile_instructions() if i == "RUN")


def test_dockerfile_bakes_in_no_secret():
    secret = re.compile(r"PASSWORD|TOKEN|SECRET|PIN|MONGO_URL|USERNAME", re.I)
    for instr, args in dockerfile_instructions():
        if instr in ("ENV", "ARG", "LABEL"):
            assert not secret.search(args), f"{instr} {args}"
        if instr in ("COPY", "ADD"):
            assert ".env" not in args.split(), f"{instr} {args}"


def test_dockerfile_copies_only_what_the_context_allows():
    ignore = [line.strip() for line in DOCKERIGNORE.read_text().splitlines() if line.strip() and not line.startswith("#")]
    assert ignore[0] == "*", "the build context must be an allowlist (first pattern `*`), so .env never enters it"
    allowed = {p[1:].rstrip("/") for p in ignore if p.startswith("!")}
    packages = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]["include"]
    for instr, args in dockerfile_instructions():
        if instr != "COPY" or args.startswith("--from"):
            continue
        *sources, _dest = args.split()
        for src in sources:
            assert (REPO / src).exists(), f"COPY {src}: no such path in the repository"
            assert src.rstrip("/") in allowed, f"COPY {src}: excluded by {DOCKERIGNORE.name}"
            if (REPO / src / "__init__.py").exists():
                assert any(re.fullmatch(p.replace("*", ".*"), src) for p in packages), f"{src} is not installed by pip"


# -- the checker itself ---------------------------------------------------------------------

def test_checker_reports_spec_errors_in_one_line(tmp_path):
    (tmp_path / "compose.yaml").write_text("services:\n  a:\n    image: busybox\n    restartt: always\n")
    proc = run_checker("--file", str(tmp_path / "compose.yaml"), "--no-os-env")
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "services.a.restartt" in proc.stderr


def test_checker_reports_missing_bind_sources(tmp_path):
    (tmp_path / "compose.yaml").write_text("services:\n  a:\n    image: busybox\n    volumes: [./absent.json5:/x.json5:ro]\n")
    proc = run_checker("--file", str(tmp_path / "compose.yaml"), "--no-os-env")
    assert proc.returncode == 1 and "absent.json5" in proc.stderr


def test_checker_reads_dotenv_like_docker_compose(tmp_path):
    (tmp_path / "compose.yaml").write_text("services:\n  a:\n    image: busybox:${TAG:?set TAG}\n")
    (tmp_path / ".env").write_text("TAG=from-dotenv\n")
    base = ("--project-dir", str(tmp_path), "--no-os-env")
    assert json.loads(run_checker(*base).stdout)["services"]["a"]["image"] == "busybox:from-dotenv"
    assert json.loads(run_checker(*base, "--env", "TAG=explicit").stdout)["services"]["a"]["image"] == "busybox:explicit"
    proc = run_checker(*base, "--no-dotenv")
    assert proc.returncode == 1 and "TAG" in proc.stderr


def test_checker_usage_errors_exit_2():
    proc = run_checker("--no-such-flag")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    proc = run_checker("--env", "NOEQUALS")
    assert proc.returncode == 2 and "KEY=VALUE" in proc.stderr
