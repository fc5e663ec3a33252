"""HMI test fixtures: the HMI as a real process, a bus probe playing the task manager
(and the simulated human), and one real headless Chromium for the whole session."""
from __future__ import annotations

import collections
import sys
import threading
import time

import httpx
import pytest

from harness import free_port, wait_port, wait_until
from services.runtime.access import OPERATOR, PUBLISH, SUBSCRIBE, hmi_identity
from support.identities import Sessions

PIN = "482916"
AGENT = "human_right_arm"


class BusProbe:
    """Test-side sessions that record what arrives on the keys they listen to; each key is
    used as the identity the access table gives it (the task manager's goals, the simulated
    human's results)."""

    def __init__(self, sessions: Sessions):
        self.sessions = sessions
        self.bus = sessions.as_(OPERATOR)  # watches liveliness
        self.prefix = self.bus.prefix
        self._seen: dict[str, list] = collections.defaultdict(list)
        self._cond = threading.Condition()

    def key(self, *parts: str) -> str:
        return self.bus.key(*parts)

    def listen(self, key: str, schema: str, handler=None) -> None:
        def record(k, msg):
            with self._cond:
                self._seen[key].append(msg)
                self._cond.notify_all()
            if handler:
                handler(k, msg)
        self.sessions.for_(SUBSCRIBE, key).subscribe(key, schema, record)

    def seen(self, key: str) -> list:
        with self._cond:
            return list(self._seen[key])

    def wait(self, key: str, pred=lambda m: True, timeout: float = 10.0, count: int = 1):
        """The count-th message on key matching pred (AssertionError after timeout)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                hits = [m for m in self._seen[key] if pred(m)]
                if len(hits) >= count:
                    return hits[count - 1]
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no message #{count} on {key} within {timeout} s; seen: {self._seen[key]}")
                self._cond.wait(left)

    def publish(self, key: str, msg, schema: str | None = None) -> None:
        self.sessions.for_(PUBLISH, key).publish(key, msg, schema)

    def put_raw(self, key: str, payload: bytes) -> None:
        self.sessions.for_(PUBLISH, key)._session.put(key, payload)


@pytest.fixture
def probe(cfg):
    with Sessions(cfg) as sessions:
        yield BusProbe(sessions)


class HmiProcess:
    def __init__(self, start, env, probe):
        self.start_fn, self.env, self.probe = start, env, probe
        self.port = int(env["HRC_HMI_PORT"])
        self.identity = hmi_identity(env["HRC_HMI_AGENT"])
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc = None
        self.launch()

    def launch(self) -> "HmiProcess":
        self.proc = self.start_fn([sys.executable, "-m", "services.hmi"], self.env, "hmi")
        wait_port(self.port, self.proc.p)
        # the token is declared after the subscriptions: once the router has it, goals reach us
        wait_until(lambda: self.identity in self.probe.bus.alive_services(0.5), 10, what="hmi liveliness token")
        return self

    def kill9(self) -> None:
        self.proc.kill9()
        wait_until(lambda: self.identity not in self.probe.bus.alive_services(0.5), 10, what="hmi token gone")

    def client(self, token: str | None = PIN) -> httpx.Client:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.url, timeout=10, headers=headers)

    def state(self, token: str | None = PIN) -> dict:
        with self.client(token) as c:
            r = c.get("/api/state")
            r.raise_for_status()
            return r.json()

    def goal_key(self, what: str = "goal", agent: str = AGENT) -> str:
        return self.probe.key("executor", agent, what)


@pytest.fixture
def hmi(start, stack_env, tmp_path, probe):
    """hmi(**env) -> a running HMI process with this test's cell, store and data dir."""
    def _start(**extra: str) -> HmiProcess:
        env = {**stack_env, "HRC_HMI_PORT": str(free_port()), "HRC_HMI_PIN": PIN, "HRC_HMI_AGENT": AGENT,
               "HRC_DATA_DIR": str(tmp_path / "data"), "HRC_HMI_REFRESH_S": "0.5", **extra}
        return HmiProcess(start, env, probe)
    return _start


def goal(goal_id: str, name: str = "pick_white_box", task_id: str | None = None, recipe: str | None = None,
         agent: str = AGENT, **more) -> dict:
    g = {"goal_id": goal_id, "name": name, "agent": agent, "type": name.split("_", 1)[0],
         "goal": [name.split("_", 1)[-1]], **more}
    if task_id:
        g["task_id"] = task_id
    if recipe:
        g["recipe"] = recipe
    return g


@pytest.fixture
def make_goal():
    return goal
