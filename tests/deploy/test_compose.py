"""Static checks of the container deployment: compose.yaml, deploy/Dockerfile, the
credentials container's command and deploy/mongo/initdb.

No Docker engine is needed. compose.yaml is loaded by deploy/compose-check (compose-go, the
loader of `docker compose` itself) with no variables set, as on a clean checkout; nothing in
it may need a Docker Engine newer than 24 or a Compose newer than 2.20. The `credentials`
container's command (`hrc credentials compose`) runs here as a process into a folder per
volume; the router configuration it writes is parsed by the eclipse-zenoh 1.10 parser and
run in a real Zenoh router whose access control is tried with the written passwords; the
MongoDB init script is run by node against a stub `db`. The stack's service list is
services.hrc.stack.SERVICES: compose must follow it.
"""
from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import json
import os
import re
import shutil
import socket
import stat
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import pytest

from deploy.compose_lib import (assert_bus_healthcheck, newer_features, bus_name, command_text, published, run_checker,
                                 service_config_classes)

from services.hrc import credentials as creds
from services.hrc.stack import SERVICES, service_argv
from services.runtime import access
from services.runtime.config import RuntimeConfig

REPO = Path(__file__).resolve().parents[2]
COMPOSE_FILE = REPO / "compose.yaml"
DOCKERFILE = REPO / "deploy" / "Dockerfile"
DOCKERIGNORE = REPO / "deploy" / "Dockerfile.dockerignore"
MONGO_INITDB = REPO / "deploy" / "mongo" / "initdb"

INFRA = ("mongo", "router")
INIT = "credentials"
# What a .env may set to replace a generated secret (the credentials container's variables).
OVERRIDES = ("MONGO_INITDB_ROOT_USERNAME", "MONGO_INITDB_ROOT_PASSWORD", "MONGO_APP_USERNAME", "MONGO_APP_PASSWORD",
             "HRC_API_TOKEN", "HRC_HMI_PIN")
# Host ports of the services that serve HTTP; every other service publishes none.
PUBLISHED_PORTS = {"api": 8000, "hmi": 8080}
EXPERIMENT_COMMAND = ["hrc", "experiment", "learn", "--plans", "50", "--exit", "--out", "/out"]


# -- loading compose.yaml ------------------------------------------------------------


def load_compose(env: dict[str, str] | None = None, profiles: tuple[str, ...] = (),
                 file: Path = COMPOSE_FILE, project_dir: Path = REPO) -> subprocess.CompletedProcess:
    """compose.yaml as `docker compose config` sees it with exactly `env` (no process env, no .env)."""
    args = ["--file", str(file), "--project-dir", str(project_dir), "--no-os-env", "--no-dotenv", "--strict"]
    for key, value in (env or {}).items():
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


def volume_at(svc: dict, target: str) -> str | None:
    return next((v["source"] for v in svc.get("volumes", []) if v["target"] == target and v["type"] == "volume"), None)


# -- the credentials container, run as a process ------------------------------------------

def run_credentials(out: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    """What the `credentials` container runs, with its compose environment, into `out`."""
    return subprocess.run([sys.executable, "-m", "services.hrc.main", "credentials", "compose", "--out", str(out)],
                          env={"PATH": os.environ["PATH"], **env}, capture_output=True, text=True, timeout=60, cwd=REPO)


@pytest.fixture(scope="module")
def written(services, tmp_path_factory) -> dict[str, Path]:
    """volume name -> the folder the credentials command filled for it (first start)."""
    init = services[INIT]
    out = tmp_path_factory.mktemp("secrets")
    proc = run_credentials(out, init["environment"])
    assert proc.returncode == 0, proc.stderr
    assert "generated on first start" in proc.stdout
    return {v["source"]: out / Path(v["target"]).relative_to(init["command"][-1]) for v in init["volumes"]}


def in_container(svc: dict, path: str, written: dict[str, Path]) -> Path:
    """Where a path inside a container's credentials volume is among the written folders."""
    for v in svc.get("volumes", []):
        if v["type"] == "volume" and v["source"] in written and path.startswith(v["target"] + "/"):
            return written[v["source"]] / path[len(v["target"]) + 1:]
    raise AssertionError(f"{path} is on no credentials volume of the container")


def env_with_files(svc: dict, written: dict[str, Path]) -> dict[str, str]:
    """A container's environment with its *_FILE and credentials paths pointing at the written files."""
    env = dict(svc["environment"])
    for key, value in env.items():
        if key.endswith("_FILE") or key == "HRC_CREDENTIALS_DIR":
            env[key] = str(in_container(svc, value + ("/" if key == "HRC_CREDENTIALS_DIR" else ""), written))
    return env


# -- services follow services.hrc.stack.SERVICES ----------------------------------------

def test_containers_are_the_infrastructure_the_credentials_and_exactly_the_stack_services(services):
    assert set(services) == {*INFRA, INIT, *SERVICES}, (
        f"compose services {sorted(services)} != mongo, router, credentials + SERVICES {sorted(SERVICES)}: "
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
        if name in (*INFRA, INIT):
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
    assert set(built) == {*SERVICES, INIT, "experiment"}
    for name, svc in built.items():
        assert Path(svc["build"]["context"]) == REPO, name
        assert svc["build"]["dockerfile"] == "deploy/Dockerfile", name
    assert len({svc["image"] for svc in built.values()}) == 1, "all services must run the same image"


# -- no feature newer than Docker Engine 24 / Compose 2.20 -----------------------------------

def test_nothing_newer_than_engine_24_and_compose_2_20(experiment_project):
    assert newer_features(experiment_project, COMPOSE_FILE.read_text()) == []


def test_the_version_check_rejects_each_newer_feature(tmp_path):
    """Each feature newer_features knows, written in a file, is found: the check cannot pass by accident."""
    cases = {
        "healthcheck start_interval": "services:\n  a:\n    image: busybox\n    healthcheck:\n      test: [CMD, 'true']\n"
                                      "      start_interval: 1s\n",
        "interface_name": "services:\n  a:\n    image: busybox\n    networks:\n      n:\n        interface_name: n0\n"
                          "networks:\n  n: {}\n",
        "gw_priority": "services:\n  a:\n    image: busybox\n    networks:\n      n:\n        gw_priority: 1\nnetworks:\n  n: {}\n",
        "volume subpath": "services:\n  a:\n    image: busybox\n    volumes:\n      - type: volume\n        source: v\n"
                          "        target: /v\n        volume:\n          subpath: x\nvolumes:\n  v: {}\n",
        "develop": "services:\n  a:\n    image: busybox\n    develop:\n      watch:\n        - action: rebuild\n"
                   "          path: .\n",
        "post_start": "services:\n  a:\n    image: busybox\n    post_start:\n      - command: ['true']\n",
        "secret from environment": "services:\n  a:\n    image: busybox\n    secrets: [s]\nsecrets:\n  s:\n"
                                   "    environment: HOME\n",
        "!override": "services:\n  a:\n    image: busybox\n    ports: !override\n      - 80:80\n",
    }
    for what, text in cases.items():
        path = tmp_path / f"{what.replace(' ', '_').replace('!', '')}.yaml"
        path.write_text(text)
        proj = loaded(load_compose(file=path, project_dir=tmp_path))
        assert newer_features(proj, text), f"{what} not detected"


def test_a_clean_checkout_without_dotenv_loads(tmp_path):
    """`docker compose config` on a fresh clone: nothing to set, no .env, every bind source there."""
    files = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        if (REPO / rel).is_file() and rel != ".env":
            (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, tmp_path / rel)
    assert not (tmp_path / ".env").exists()
    proc = run_checker("--project-dir", str(tmp_path), "--no-os-env", "--strict")
    assert proc.returncode == 0, proc.stderr
    assert set(json.loads(proc.stdout)["services"]) == {*INFRA, INIT, *SERVICES}


# -- environment -----------------------------------------------------------------------

def test_environment_points_every_service_at_the_stack(services, written):
    listen = router_config(written).get_json("listen/endpoints")
    router_port = int(json.loads(listen)[0].rpartition(":")[2])
    shared = None
    for name in SERVICES:
        svc = block(services, name)
        env = svc["environment"]
        for key in ("HRC_CELL", "HRC_ZENOH_MODE", "HRC_ZENOH_CONNECT", "HRC_MONGO_URL_FILE", "HRC_MONGO_DB",
                    "HRC_LOG_LEVEL", "HRC_ZENOH_USER", "HRC_CREDENTIALS_DIR"):
            assert env.get(key), f"{name}: {key} missing"
        assert "HRC_MONGO_URL" not in env and "HRC_ZENOH_PASSWORD" not in env, f"{name}: a secret in the environment"
        assert env["HRC_ZENOH_MODE"] == "client"
        assert env["HRC_ZENOH_CONNECT"] == f"tcp/router:{router_port}"
        assert env["HRC_ZENOH_USER"] == bus_name(name, svc)
        url = urlsplit(in_container(svc, env["HRC_MONGO_URL_FILE"], written).read_text())
        assert (url.scheme, url.hostname, url.port) == ("mongodb", "mongo", 27017)
        mongo_dir = written[volume_at(services["mongo"], creds.SERVICE_DIR)]
        assert (url.username, url.password) == ((mongo_dir / "app_username").read_text(),
                                                (mongo_dir / "app_password").read_text())
        assert parse_qs(url.query) == {"authSource": ["admin"]}
        common = {k: v for k, v in env.items() if k in ("HRC_CELL", "HRC_ZENOH_CONNECT", "HRC_MONGO_DB", "HRC_HUMANS")}
        shared = shared or common
        assert common == shared, f"{name}: environment differs from the shared x-hrc-env"


@pytest.mark.parametrize("name", SERVICES)
def test_environment_is_valid_configuration(services, written, name):
    env = env_with_files(block(services, name), written)
    for cls in service_config_classes(name):
        cfg = cls.from_env(env)  # ConfigError names the variable if a value is unusable
        assert cfg.cell == env["HRC_CELL"]
        assert cfg.mongo_url.startswith("mongodb://")
        assert access.client_auth(cfg.credentials_path, env["HRC_ZENOH_USER"]), f"{name}: no Zenoh password"


@pytest.mark.parametrize("name", SERVICES)
def test_service_state_is_on_a_volume(services, name):
    svc = block(services, name)
    data_dir = svc["environment"].get("HRC_DATA_DIR")
    assert data_dir, f"{name}: HRC_DATA_DIR missing"
    mounts = {v["target"]: v for v in svc.get("volumes", [])}
    assert mounts.get(data_dir, {}).get("type") == "volume", f"{name}: {data_dir} is not a named volume"
    image_env = [a for i, a in dockerfile_instructions() if i == "ENV"]
    assert any(f"HRC_DATA_DIR={data_dir}" in a for a in image_env), "image and compose disagree on HRC_DATA_DIR"


def test_api_listens_on_all_interfaces_with_a_write_token(services, written):
    from services.api.config import ApiConfig

    cfg = ApiConfig.from_env(env_with_files(services["api"], written))
    assert cfg.api_host == "0.0.0.0"
    assert cfg.api_port == 8000
    assert len(cfg.api_token) >= 24


# -- credentials ---------------------------------------------------------------------------

def test_each_container_holds_only_its_own_secrets(services, experiment_project, written):
    """One volume per container, read-only where it is used; a service's volume has its own
    Zenoh password and no other identity's; every file is mode 0600."""
    containers = {**services, "experiment": experiment_project["services"]["experiment"]}
    users = {name: svc for name, svc in containers.items() if name not in (INIT,)}
    seen = {}
    for name, svc in users.items():
        vols = [v for v in svc.get("volumes", []) if v["type"] == "volume" and v["source"] in written]
        assert len(vols) == 1, f"{name}: {len(vols)} credentials volumes"
        assert vols[0].get("read_only"), f"{name}: credentials volume writable"
        assert vols[0]["source"] not in seen, f"{name} shares {vols[0]['source']} with {seen.get(vols[0]['source'])}"
        seen[vols[0]["source"]] = name
    assert set(seen) == set(written), "a credentials volume nobody mounts, or one the credentials container misses"
    roster = access.Roster.of(RuntimeConfig.from_env(services[INIT]["environment"]))
    for name, svc in users.items():
        if name in INFRA:
            continue
        identity = svc["environment"]["HRC_ZENOH_USER"]
        folder = in_container(svc, svc["environment"]["HRC_CREDENTIALS_DIR"] + "/", written)
        assert sorted(p.name for p in (folder / "zenoh").iterdir()) == [identity], name
    # every identity but the chaos audit's (it runs only beside a local stack, `hrc chaos`)
    assert {svc["environment"]["HRC_ZENOH_USER"] for n, svc in users.items() if n not in INFRA} == \
        set(access.identities(roster)) - {access.AUDITOR}
    for folder in written.values():
        for path in folder.rglob("*"):
            if path.is_file():
                assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
                if os.geteuid() == 0:
                    want = creds.MONGO_UID if folder == written["credentials-mongo"] else (
                        0 if folder == written["credentials-router"] else creds.SERVICE_UID)
                    assert path.stat().st_uid == want, path


def test_second_start_keeps_the_secrets_and_a_dotenv_value_wins(services, written, tmp_path):
    init = services[INIT]
    out = tmp_path / "secrets"
    assert run_credentials(out, init["environment"]).returncode == 0
    first = {p.relative_to(out): p.read_text() for p in out.rglob("*") if p.is_file()}
    again = run_credentials(out, init["environment"])
    assert again.returncode == 0 and "kept" in again.stdout
    assert {p.relative_to(out): p.read_text() for p in out.rglob("*") if p.is_file()} == first
    # .env values reach the credentials container and replace the stored ones
    override = loaded(load_compose({"HRC_API_TOKEN": "from-dotenv-token", "MONGO_APP_PASSWORD": "from-dotenv-pw",
                                    "HRC_HMI_PIN": "135790"}))["services"][INIT]["environment"]
    assert run_credentials(out, override).returncode == 0
    assert (out / "api" / creds.API_TOKEN).read_text() == "from-dotenv-token"
    assert (out / access.hmi_identity("human_right_arm") / creds.HMI_PIN).read_text() == "135790"
    assert urlsplit((out / "dispatcher" / creds.MONGO_URL).read_text()).password == "from-dotenv-pw"
    assert (out / "mongo" / "app_password").read_text() == "from-dotenv-pw"


def test_first_start_says_where_the_token_and_the_pin_are(services, tmp_path):
    proc = run_credentials(tmp_path, services[INIT]["environment"])
    assert "docker compose exec api cat /run/hrc/credentials/api-token" in proc.stdout
    assert "docker compose exec hmi cat /run/hrc/credentials/hmi-pin" in proc.stdout
    assert services["api"]["environment"]["HRC_API_TOKEN_FILE"] == f"{creds.SERVICE_DIR}/{creds.API_TOKEN}"
    assert services["hmi"]["environment"]["HRC_HMI_PIN_FILE"] == f"{creds.SERVICE_DIR}/{creds.HMI_PIN}"
    for value in (tmp_path / "api" / creds.API_TOKEN).read_text(), (tmp_path / "mongo" / "root_password").read_text():
        assert value not in proc.stdout  # where, never what


def test_credentials_container_runs_first_as_root_without_network(services, experiment_project):
    init = services[INIT]
    assert init["command"] == ["hrc", "credentials", "compose", "--out", "/secrets"]
    assert init.get("user") == "0:0" and init.get("network_mode") == "none" and init.get("restart") == "no"
    assert set(init["environment"]) >= set(OVERRIDES)
    for name, svc in {**services, "experiment": experiment_project["services"]["experiment"]}.items():
        if name != INIT:
            assert svc["depends_on"].get(INIT, {}).get("condition") == "service_completed_successfully" or \
                name == "experiment", f"{name} must wait for the credentials"


def test_no_secret_value_is_written_in_compose_yaml():
    secret = re.compile(r"(PASSWORD|TOKEN|SECRET|PIN|USERNAME)\b")
    for number, line in enumerate(COMPOSE_FILE.read_text().splitlines(), 1):
        code = line.split("#", 1)[0]
        key, sep, value = code.partition(":")
        if sep and secret.search(key):
            value = value.strip()
            assert re.fullmatch(r"\$\{[A-Z0-9_]+:-\}", value), (
                f"compose.yaml:{number}: {key.strip()} may only pass an optional .env value (${{VAR:-}}), not {value!r}")


# -- health, start order, restart, ports --------------------------------------------------

def test_mongo_healthcheck_pings(services):
    health = services["mongo"]["healthcheck"]
    text = command_text(health["test"])
    assert "mongosh" in text and "ping" in text
    assert not health.get("disable")


def test_router_healthcheck_probes_the_listen_port(services, written):
    health = services["router"]["healthcheck"]
    listen = json.loads(router_config(written).get_json("listen/endpoints"))
    assert command_text(health["test"]).endswith(listen[0].rpartition(":")[2])
    assert not health.get("disable")


@pytest.mark.parametrize("name", SERVICES)
def test_service_healthcheck_asks_the_bus(services, name):
    assert_bus_healthcheck(block(services, name).get("healthcheck"), bus_name(name, services[name]))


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
        expected = "no" if name in ("experiment", INIT) else "unless-stopped"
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


# -- experiment profile -----------------------------------------------------------------

def test_experiment_only_under_its_profile(services, experiment_project):
    assert "experiment" not in services
    svc = experiment_project["services"]["experiment"]
    assert svc["profiles"] == ["experiment"]
    assert svc["command"] == EXPERIMENT_COMMAND
    assert svc["environment"]["HRC_ZENOH_USER"] == access.OPERATOR
    assert [v["target"] for v in svc.get("volumes", []) if v["source"] == "experiment-out"] == ["/out"]
    for needed in (*INFRA, *SERVICES):
        assert svc["depends_on"].get(needed, {}).get("condition") == "service_healthy", (
            f"experiment must wait for {needed} healthy")


# -- the router and its access control ------------------------------------------------------

def router_config(written: dict[str, Path]):
    import zenoh

    # zenoh's own parser: JSON5, and unknown or misspelt keys are errors.
    return zenoh.Config.from_file(str(written["credentials-router"] / "router.json5"))


def test_router_runs_the_generated_config_with_authentication(services, written):
    router = services["router"]
    flag, path = router["command"]
    assert flag == "-c"
    mount = next(v for v in router["volumes"] if v["source"] == "credentials-router")
    assert mount.get("read_only") and path == f"{mount['target']}/router.json5" == f"{creds.ROUTER_DIR}/router.json5"
    cfg = router_config(written)
    assert json.loads(cfg.get_json("mode")) == "router"
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/[::]:7447"]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    dictionary = json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file"))
    assert dictionary == f"{mount['target']}/{access.DICTIONARY}"
    assert json.loads(cfg.get_json("access_control/default_permission")) == "deny"
    roster = access.Roster.of(RuntimeConfig.from_env(services[INIT]["environment"]))
    raw = json.loads((written["credentials-router"] / "router.json5").read_text())
    assert raw["access_control"] == access.acl_config(roster), "the compose router must run services.runtime.access"
    lines = (written["credentials-router"] / access.DICTIONARY).read_text().splitlines()
    assert sorted(line.split(":")[0] for line in lines) == sorted(access.identities(roster))
    assert "interface_name" not in COMPOSE_FILE.read_text()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def compose_router(written, tmp_path):
    """The generated router.json5, run by a router process on loopback (its dictionary path
    and listener moved to this machine); yields a client factory and a subscriber."""
    import zenoh

    port = free_port()
    cfg = json.loads((written["credentials-router"] / "router.json5").read_text())
    cfg["listen"]["endpoints"] = [f"tcp/127.0.0.1:{port}"]
    cfg["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(written["credentials-router"] / access.DICTIONARY)
    path = tmp_path / "router.json5"
    path.write_text(json.dumps(cfg))
    code = ("import sys, time, zenoh\ns = zenoh.open(zenoh.Config.from_file(sys.argv[1]))\n"
            "print('up', flush=True)\nwhile True: time.sleep(1)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "up"

    def client(identity: str | None):
        c = zenoh.Config()
        c.insert_json5("mode", '"client"')
        c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        c.insert_json5("scouting/multicast/enabled", "false")
        if identity:
            password = (written[f"credentials-{'hmi' if identity.startswith('hmi-') else identity}"]
                        / "zenoh" / identity).read_text()
            c.insert_json5("transport/auth/usrpwd", json.dumps({"user": identity, "password": password}))
        return zenoh.open(c)

    opened = []

    def opener(identity):
        opened.append(client(identity))
        return opened[-1]

    yield opener
    for s in opened:
        s.close()
    proc.terminate()
    proc.wait(5)


def test_compose_router_enforces_the_identities(compose_router):
    """The same rules as `hrc router` (tests/runtime/test_access.py), on the compose router's
    own configuration and passwords."""
    import zenoh

    with pytest.raises(zenoh.ZError):
        compose_router(None)
    got: list[tuple[str, bytes]] = []
    stats = compose_router("statistics")
    stats.declare_subscriber("hrc/*/results/stored", lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
    tm = compose_router("task_manager")
    tm.declare_subscriber("hrc/*/task/*/request", lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
    tm.declare_subscriber("hrc/*/executor/*/result", lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
    time.sleep(0.5)
    for intruder in ("dispatcher", "api", "executor", access.hmi_identity("human_right_arm"), "operator"):
        compose_router(intruder).put("hrc/cell1/results/stored", b"forged")
    for intruder in ("api", "executor", "operator", "planner"):
        compose_router(intruder).put("hrc/cell1/task/ur5_on_guide/request", b"forged")
    compose_router("executor").put("hrc/cell1/executor/human_right_arm/result", b"forged")
    time.sleep(0.5)
    compose_router("task_manager").put("hrc/cell1/results/stored", b"ok")
    compose_router("dispatcher").put("hrc/cell1/task/ur5_on_guide/request", b"ok")
    compose_router(access.hmi_identity("human_right_arm")).put("hrc/cell1/executor/human_right_arm/result", b"ok")
    deadline = time.monotonic() + 10
    while len(got) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    assert sorted(got) == sorted([("hrc/cell1/results/stored", b"ok"), ("hrc/cell1/task/ur5_on_guide/request", b"ok"),
                                  ("hrc/cell1/executor/human_right_arm/result", b"ok")])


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
  vm.runInNewContext(fs.readFileSync(script, "utf8"), { process: { env }, db, print: () => {}, require });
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


def test_mongo_reads_its_accounts_from_the_credentials_files(services, written, tmp_path):
    mongo = services["mongo"]
    mounts = {v["target"]: v for v in mongo["volumes"]}
    assert Path(mounts["/docker-entrypoint-initdb.d"]["source"]) == MONGO_INITDB
    text = INIT_SCRIPT.read_text()
    used = set(re.findall(r"\benv\.([A-Z_]+)", text)) | {f"{v}_FILE" for v in re.findall(r'fromFile\("([A-Z_]+)"\)', text)}
    env = mongo["environment"]
    assert used and used <= set(env), used - set(env)
    assert env["HRC_MONGO_DB"] == services["api"]["environment"]["HRC_MONGO_DB"]
    # the image's own *_FILE variables for the root account, ours for the services' account
    files = {k: in_container(mongo, v, written) for k, v in env.items() if k.endswith("_FILE")}
    assert set(files) == {"MONGO_INITDB_ROOT_USERNAME_FILE", "MONGO_INITDB_ROOT_PASSWORD_FILE",
                          "MONGO_APP_USERNAME_FILE", "MONGO_APP_PASSWORD_FILE"}
    assert all(f.is_file() for f in files.values())
    out = run_init_script(tmp_path, {**{k: str(f) for k, f in files.items()}, "HRC_MONGO_DB": "coworkcell"})
    user, pwd = files["MONGO_APP_USERNAME_FILE"].read_text(), files["MONGO_APP_PASSWORD_FILE"].read_text()
    assert out == {"calls": [["createUser", {"user": user, "pwd": pwd, "roles": [{"role": "readWrite",
                                                                                   "db": "coworkcell"}]}]]}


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
