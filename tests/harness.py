"""Test harness: a real Zenoh router and a real MongoDB-wire docstore (FerretDB), started
once per session on free ports, and helpers to run real service processes against them.

The router authenticates every client and enforces the access rules of
services.runtime.access, as in production: each process is on the bus as its own identity
(a service as its name) with the password the router made in the session's credentials folder."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("HRC_SHARED_DIR", REPO.parent / "shared"))
SAFETY_AREAS = SHARED / "data" / "safety_areas"
DOCSTORE_BIN = REPO / "deploy" / "docstore" / "bin" / "docstore"
CHROMIUM = Path(os.environ.get("HRC_CHROMIUM", "/usr/bin/chromium"))
# The humans of every test cell (services.runtime.access names their HMIs' keys): two, so that
# two HMIs can run in one plan.
HUMANS = ("human_right_arm", "human_left_arm")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-quic", "--no-first-run", "--disable-component-update", "--disable-sync"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, proc: subprocess.Popen | None = None, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode} before listening on {port}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listening on port {port} after {timeout} s")


class Proc:
    """A child process in its own group, logging to a file, always stopped at teardown."""

    def __init__(self, argv: list[str], env: dict[str, str], log: Path):
        self.argv, self.env, self.log = argv, env, log
        self.p: subprocess.Popen | None = None
        self.start()

    def start(self) -> "Proc":
        with open(self.log, "ab") as out:
            self.p = subprocess.Popen(self.argv, env={**os.environ, **self.env}, stdout=out, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True, cwd=REPO)
        return self

    @property
    def pid(self) -> int:
        return self.p.pid

    def kill9(self) -> None:
        os.killpg(self.p.pid, signal.SIGKILL)
        self.p.wait()

    def stop(self, timeout: float = 5.0) -> int | None:
        if self.p is None or self.p.poll() is not None:
            return self.p.returncode if self.p else None
        os.killpg(self.p.pid, signal.SIGTERM)
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.p.pid, signal.SIGKILL)
            self.p.wait()
            return None

    def output(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""


@pytest.fixture(scope="session")
def logdir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("logs")


@pytest.fixture(scope="session")
def bus_env(tmp_path_factory) -> dict[str, str]:
    """What every test process needs to be on the bus: the credentials folder (filled by the
    router at its start) and the cell's humans."""
    return {"HRC_CREDENTIALS_DIR": str(tmp_path_factory.mktemp("credentials")), "HRC_HUMANS": ",".join(HUMANS)}


@pytest.fixture(scope="session")
def router(logdir, bus_env):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = Proc([sys.executable, "-m", "services.hrc.main", "router"],
                {"HRC_ZENOH_LISTEN": endpoint, **bus_env}, logdir / "router.log")
    wait_port(port, proc.p)
    yield endpoint
    proc.stop()


@pytest.fixture(scope="session")
def docstore(logdir, tmp_path_factory):
    if not DOCSTORE_BIN.exists():
        pytest.fail(f"{DOCSTORE_BIN} missing: run `make docstore` first")
    port = free_port()
    data = tmp_path_factory.mktemp("docstore")
    proc = Proc([str(DOCSTORE_BIN), "--listen", f"127.0.0.1:{port}", "--data-dir", str(data)], {},
                logdir / "docstore.log")
    wait_port(port, proc.p)
    yield {"url": f"mongodb://127.0.0.1:{port}", "port": port, "proc": proc}
    proc.stop()


@pytest.fixture
def stack_env(router, docstore, bus_env) -> dict[str, str]:
    """Environment for one test: its own cell and database, so tests never see each other's data."""
    tag = uuid.uuid4().hex[:10]
    return {
        **bus_env,
        "HRC_ZENOH_CONNECT": router,
        "HRC_ZENOH_MODE": "client",
        "HRC_MONGO_URL": docstore["url"],
        "HRC_MONGO_DB": f"t{tag}",
        "HRC_CELL": f"c{tag}",
        "HRC_LOG_LEVEL": "INFO",
    }


@pytest.fixture
def cfg(stack_env):
    from services.runtime.config import RuntimeConfig

    return RuntimeConfig.from_env(stack_env)


@pytest.fixture
def start(logdir, request):
    """start(argv, env) -> Proc; every process is stopped when the test ends."""
    procs: list[Proc] = []

    def _start(argv: list[str], env: dict[str, str], name: str | None = None) -> Proc:
        name = name or Path(argv[-1]).name
        p = Proc(argv, env, logdir / f"{request.node.name}-{name}-{len(procs)}.log")
        procs.append(p)
        return p

    yield _start
    for p in procs:
        p.stop()
    rep = getattr(request.node, "rep_call", None)  # set by conftest's makereport hook
    if rep is not None and rep.failed:  # what CI shows of a failure is all there is to go on
        for p in procs:
            lines = p.output().splitlines()
            tail = lines[-12:]
            print(f"== {p.log.name}: last {len(tail)} of {len(lines)} lines\n" + "\n".join(line[:300] for line in tail))


@pytest.fixture
def api(start, stack_env):
    """The REST API as a real process on this test's cell, with a write token and a small body
    limit; an httpx client that sends the token (its `env` is the API's environment)."""
    import httpx

    port = free_port()
    env = {**stack_env, "HRC_API_PORT": str(port), "HRC_API_TOKEN": "s3cret", "HRC_API_MAX_BODY": "200000"}
    proc = start([sys.executable, "-m", "services.api"], env, "api")
    wait_port(port, proc.p)
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10,
                      headers={"Authorization": "Bearer s3cret"}) as client:
        client.env = env
        yield client


def wait_until(predicate, timeout: float = 10.0, interval: float = 0.05, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="session")
def browser():
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} missing: run `apt-get update && apt-get install -y chromium` (never `playwright install`)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 1194, "height": 834}, device_scale_factor=1)
    context.set_default_timeout(10_000)
    pg = context.new_page()
    yield pg
    context.close()
