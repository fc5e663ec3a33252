"""Helpers of the planner-service tests: the real pipeline: router and docstore (session fixtures), and per module
one cell with the planner, dispatcher, task manager, API and one scripted executor per agent, so that
each agent has its own task durations."""
from __future__ import annotations

import json
import os
import sys
import uuid

import httpx
import pytest

from harness import REPO, SAFETY_AREAS, Proc, free_port, wait_port
from services.clients import PlannerClient
from services.runtime import extjson
from services.runtime.bus import Bus
from services.runtime.config import RuntimeConfig
from services.runtime.store import Store
from support.pipeline import EventLog, wait_alive
from services.runtime.access import hmi_identity

ROBOT, HUMAN = "ur5_on_guide", "human_right_arm"
SCRIPTED = [sys.executable, str(REPO / "tests" / "support" / "scripted_executor.py")]
TOKEN = "plan-token"

# The model the store holds: the robot is quicker with blue cubes than the human.
MODEL = {(ROBOT, "pick_orange_box"): 0.5, (ROBOT, "place_orange_box"): 0.5, (ROBOT, "pick_blue_box"): 0.5,
         (ROBOT, "place_blue_box_ur5_on_guide"): 0.5, (HUMAN, "pick_white_box"): 0.5, (HUMAN, "place_white_box"): 0.5,
         (HUMAN, "pick_blue_box"): 0.75, (HUMAN, "place_blue_box_human_right_arm"): 0.75}
# What the scripted cell does: as modelled, except that the robot picks blue cubes 3x slower.
ACTUAL = {ROBOT: {**{n: d for (a, n), d in MODEL.items() if a == ROBOT}, "pick_blue_box": 1.5},
          HUMAN: {n: d for (a, n), d in MODEL.items() if a == HUMAN}}


def cube_goal(orange: int, white: int, blue: int) -> dict:
    """Our JSON goal: pick then place each cube; blue cubes by either agent (the place named by the agent)."""
    tasks = []
    for colour, n, place in (("orange", orange, "place_orange_box"), ("white", white, "place_white_box"),
                             ("blue", blue, ["place_blue_box_ur5_on_guide", "place_blue_box_human_right_arm"])):
        for k in range(1, n + 1):
            tasks.append({"id": f"pick_{colour}_box_{k}", "name": f"pick_{colour}_box"})
            tasks.append({"id": f"place_{colour}_box_{k}", "name": place, "precedence": [f"pick_{colour}_box_{k}"]})
    return {"tasks": tasks}


def duration_docs(model: dict) -> list[dict]:
    return [{"agent": a, "name": n, "expected_duration": d, "duration_stddev": 0.0, "counter": 10, "success_rate": 1.0,
             "min": d, "max": d, "median": d} for (a, n), d in model.items()]


class Stack:
    def __init__(self, env, bus, store, events, api, procs):
        self.env, self.bus, self.store, self.events, self.api, self.procs = env, bus, store, events, api, procs

    def solve(self, request: dict) -> dict:
        return PlannerClient(self.bus).solve(request)


@pytest.fixture(scope="module")
def stack(router, docstore, logdir, bus_env):
    tag = uuid.uuid4().hex[:10]
    env = {**bus_env, "HRC_ZENOH_CONNECT": router, "HRC_ZENOH_MODE": "client", "HRC_MONGO_URL": docstore["url"],
           "HRC_MONGO_DB": f"p{tag}", "HRC_CELL": f"p{tag}", "HRC_LOG_LEVEL": "INFO"}
    cfg = RuntimeConfig.from_env(env)
    with Store(cfg) as store:
        store.ensure_indexes()
        for p in extjson.read_documents(SAFETY_AREAS / "task_properties.json"):
            store.upsert("task_properties", extjson.to_plain(p))
        for d in duration_docs(MODEL):
            store.upsert("task_durations", d)
    api_port = free_port()
    planner_env = {"HRC_PLANNER_TIME_LIMIT": "1.5", "HRC_PLANNER_MAX_TIME_LIMIT": "20",
                   "HRC_PLANNER_REPLAN_MIN": "0.3", "HRC_PLANNER_REPLAN_COOLDOWN": "1.0",
                   "HRC_PLANNER_REPLAN_TIME_LIMIT": "0.2"}
    specs = {
        "planner": ([sys.executable, "-m", "services.planner"], planner_env),
        "dispatcher": ([sys.executable, "-m", "services.dispatcher"], {}),
        "task_manager": ([sys.executable, "-m", "services.task_manager"], {"HRC_DATA_DIR": str(logdir / f"tm-{tag}")}),
        "robot": (SCRIPTED, {"SCRIPTED_AGENTS": ROBOT,
                             "SCRIPTED_DURATIONS": json.dumps(ACTUAL[ROBOT])}),
        "human": (SCRIPTED, {"SCRIPTED_AGENTS": HUMAN,
                             "SCRIPTED_DURATIONS": json.dumps(ACTUAL[HUMAN])}),
        "api": ([sys.executable, "-m", "services.api"], {"HRC_API_PORT": str(api_port), "HRC_API_TOKEN": TOKEN}),
    }
    procs = {name: Proc(argv, {**env, **extra}, logdir / f"planner_service-{tag}-{name}.log")
             for name, (argv, extra) in specs.items()}
    try:
        wait_port(api_port, procs["api"].p, timeout=30)
        with Bus(cfg, "operator") as bus, Store(cfg) as store, \
                httpx.Client(base_url=f"http://127.0.0.1:{api_port}", timeout=60,
                             headers={"Authorization": f"Bearer {TOKEN}"}) as api:
            events = EventLog(bus)
            wait_alive(bus, ["planner", "dispatcher", "task_manager", "executor", hmi_identity(HUMAN), "api"],
                       timeout=40)
            yield Stack(env, bus, store, events, api, procs)
    finally:
        for p in procs.values():
            p.stop()


def goal_yaml() -> str:
    return (REPO / "services" / "planner" / "goals" / "mosaic24.yaml").read_text()


def authors_synergies() -> list[dict]:
    docs = []
    for d in extjson.read_documents(SAFETY_AREAS / "task_synergies.json"):
        d = extjson.to_plain(d)
        d.pop("_id", None)
        if "dynamic_risk" in d:
            d["synergy"] = d.pop("dynamic_risk")
        docs.append(d)
    return docs


def hrc(args: list[str], env: dict, timeout: float = 120.0):
    import subprocess

    return subprocess.run([sys.executable, "-m", "services.hrc.main", *args], env={**os.environ, **env},
                          capture_output=True, text=True, timeout=timeout, cwd=REPO)

