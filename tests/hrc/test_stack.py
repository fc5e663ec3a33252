"""`hrc up` as a user runs it: its own router and docstore, every service alive within 20 s,
a service killed with SIGKILL back within 5 s, Ctrl-C leaves no process behind."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from services.hrc.stack import SERVICES
from services.runtime.access import hmi_identity
from harness import free_port, wait_until


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purpose
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.fixture
def stack(tmp_path):
    env = {**os.environ, "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}",
           "HRC_MONGO_URL": f"mongodb://127.0.0.1:{free_port()}", "HRC_DATA_DIR": str(tmp_path / "hrc"),
           "HRC_API_PORT": str(free_port()), "HRC_HMI_PORT": str(free_port()), "HRC_CELL": "stacktest"}
    t0 = time.monotonic()
    up = subprocess.Popen([sys.executable, "-m", "services.hrc.main", "up"], env=env, stdin=subprocess.DEVNULL,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    yield up, env, t0, tmp_path / "hrc" / "stack.json"
    if up.poll() is None:  # a failed test: stop it as Ctrl-C does, so its children go too, then for sure
        os.killpg(up.pid, signal.SIGINT)
        try:
            up.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait()


def status(env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.hrc.main", "status"], env=env, capture_output=True,
                          text=True, timeout=30)


def pids(state_file) -> dict[str, int]:
    return {k: v["pid"] for k, v in json.loads(state_file.read_text())["components"].items()}


# One HMI per human: named (on the bus and in the stack) after its human.
NAMES = [hmi_identity("human_right_arm") if s == "hmi" else s for s in SERVICES]


def test_up_status_restart_and_clean_stop(stack):
    up, env, t0, state_file = stack
    wait_until(lambda: status(env).returncode == 0, 20, 0.2, what="every service alive")
    print(f"all {len(NAMES)} services alive {time.monotonic() - t0:.1f} s after `hrc up`")
    out = status(env).stdout
    for name in NAMES:
        assert name in out
    before = pids(state_file)
    assert set(before) == {"router", "docstore", *NAMES}
    for name in NAMES:
        old = pids(state_file)[name]
        os.kill(old, signal.SIGKILL)
        t = time.monotonic()
        wait_until(lambda: pids(state_file)[name] != old and status(env).returncode == 0, 5, 0.1,
                   what=f"{name} alive again after kill -9")
        print(f"{name}: alive again {time.monotonic() - t:.2f} s after kill -9")
    every = list(pids(state_file).values())
    up.send_signal(signal.SIGINT)
    t = time.monotonic()
    assert up.wait(timeout=5) == 0
    print(f"stopped in {time.monotonic() - t:.2f} s")
    assert not [p for p in every if pid_alive(p)], "a child outlived `hrc up`"
    log = up.stdout.read().decode()
    assert "died; restarting" in log


def test_up_refuses_unknown_service(tmp_path):
    r = subprocess.run([sys.executable, "-m", "services.hrc.main", "up", "--services", "api,warpdrive"],
                       capture_output=True, text=True, timeout=30, env={**os.environ, "HRC_DATA_DIR": str(tmp_path)})
    assert r.returncode == 2 and "warpdrive" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_up_refuses_a_port_another_stack_holds(tmp_path):
    import socket
    with socket.socket() as taken:   # another stack's router
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "services.hrc.main", "up"], capture_output=True, text=True, timeout=60,
                           env={**os.environ, "HRC_DATA_DIR": str(tmp_path), "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{port}",
                                "HRC_MONGO_URL": f"mongodb://127.0.0.1:{free_port()}"})
    assert r.returncode == 1, r.stderr
    assert r.stderr.strip().splitlines()[-1].endswith(f"127.0.0.1:{port}, the router's port, is already in use "
                                                      "(another stack here?): choose a free one with HRC_ZENOH_CONNECT")
    assert not (tmp_path / "logs" / "router.log").exists()   # nothing was started


def test_status_without_router_fails_readably():
    r = subprocess.run([sys.executable, "-m", "services.hrc.main", "status"], capture_output=True, text=True,
                       timeout=30, env={**os.environ, "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}"})
    assert r.returncode == 1 and "no Zenoh router" in r.stderr


def test_bad_config_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "services.hrc.main", "status"], capture_output=True, text=True,
                       timeout=30, env={**os.environ, "HRC_CELL": "bad cell!"})
    assert r.returncode == 2 and "HRC_CELL" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_service_waiting_for_its_router_stops_at_once_on_sigterm(tmp_path):
    """A service started before its router waits for it (up to 30 s), but a SIGTERM meanwhile
    ends it at once and cleanly."""
    env = {**os.environ, "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}", "HRC_DATA_DIR": str(tmp_path)}
    p = subprocess.Popen([sys.executable, "-m", "services.dispatcher"], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.0)  # imported and waiting for the router
        assert p.poll() is None
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        code = p.wait(timeout=10)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
        p.communicate()
    assert code == 0 and took < 1.5, (code, took)


def test_stop_ends_the_services_before_their_router_and_docstore(tmp_path):
    """A service's last write at SIGTERM (the dispatcher's plan-run state) must still find its
    store: the supervisor stops the services first, the infrastructure after them."""
    from services.hrc.stack import Component
    from services.hrc.supervisor import Supervisor

    port, order = free_port(), tmp_path / "order.txt"
    infra = ("import signal, socket, sys, time\n"
             "s = socket.socket(); s.bind(('127.0.0.1', int(sys.argv[1]))); s.listen()\n"
             "def stop(*_):\n    open(sys.argv[2], 'a').write('infra stopping\\n'); sys.exit(0)\n"
             "signal.signal(signal.SIGTERM, stop)\nwhile True: time.sleep(1)\n")
    service = ("import signal, sys, time\n"
               "def stop(*_):\n    time.sleep(0.5); open(sys.argv[1], 'a').write('service stopped\\n'); sys.exit(0)\n"
               "signal.signal(signal.SIGTERM, stop)\nwhile True: time.sleep(1)\n")
    sup = Supervisor([Component("store", [sys.executable, "-c", infra, str(port), str(order)], infra=True,
                                port=("127.0.0.1", port)),
                      Component("service", [sys.executable, "-c", service, str(order)])], tmp_path / "logs")
    sup.start()
    time.sleep(1.0)  # the service has its SIGTERM handler
    t0 = time.monotonic()
    sup.stop()
    assert order.read_text().splitlines() == ["service stopped", "infra stopping"]
    assert time.monotonic() - t0 < 5


def test_every_service_started_before_its_router_waits_for_it(start, tmp_path):
    """A service (re)started while its router is down, as the supervisor does after a router
    restart, waits for the router instead of exiting (the HMI exited at once: found by hrc chaos)."""
    port, mongo = free_port(), free_port()
    env = {"HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{port}", "HRC_MONGO_URL": f"mongodb://127.0.0.1:{mongo}",
           "HRC_DATA_DIR": str(tmp_path / "hrc"), "HRC_API_PORT": str(free_port()), "HRC_HMI_PORT": str(free_port()),
           "HRC_HMI_PIN": "123456", "HRC_CELL": "late"}
    procs = [start([sys.executable, "-m", f"services.{name}"], env, name) for name in SERVICES]
    time.sleep(3.0)  # each has started and found no router
    start([sys.executable, "-m", "services.hrc.main", "router"], {**env, "HRC_ZENOH_LISTEN": env["HRC_ZENOH_CONNECT"]},
          "router")
    wait_until(lambda: status({**os.environ, **env}).returncode == 0, 60, 0.5, what="every service alive")
    assert all(p.p.poll() is None for p in procs)
