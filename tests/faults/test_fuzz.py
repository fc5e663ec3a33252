"""Fuzzing every key a service subscribes to or answers: random bytes, JSON of the wrong
shape, mutated valid messages, huge and deeply nested payloads. No service crashes or hangs,
every query gets an error reply, and the cell still runs a plan afterwards. Each key is sent to
as the identity the access table lets use it (anything else the router drops)."""
from __future__ import annotations

import json
import random
import sys

import pytest

from harness import REPO, free_port, wait_port
from support.fuzzing import GARBAGE, WEIRD, mutate
from support.pipeline import HMI, EventLog, import_properties, submit, wait_alive
from services.runtime import schemas
from services.runtime.access import OPERATOR, PUBLISH, QUERY
from services.runtime.bus import MAX_PAYLOAD
from support.identities import Sessions

ROBOT, HUMAN = "ur5_on_guide", "human_right_arm"
PER_KEY = 40
EXAMPLES = {p.name.split(".")[0]: json.loads(p.read_text()) for p in sorted((REPO / "tests" / "examples").glob("*.json"))}

# key suffix -> (schema of a valid message, query?)
KEYS = {
    f"task/{ROBOT}/request": ("task_request", False), f"task/{HUMAN}/feedback": ("task_feedback", False),
    f"executor/{ROBOT}/goal": ("executor_goal", False), f"executor/{ROBOT}/cancel": ("executor_cancel", False),
    f"executor/{ROBOT}/result": ("executor_result", False), f"executor/{HUMAN}/goal": ("executor_goal", False),
    f"executor/{HUMAN}/cancel": ("executor_cancel", False), f"sim/{HUMAN}/goal": ("executor_goal", False),
    f"sim/{HUMAN}/result": ("executor_result", False), f"agent/{ROBOT}/idle": ("agent_idle", False),
    "results/stored": ("result_stored", False), f"hmi/{HUMAN}/event": ("hmi_event", False),
    "plan/fuzz-run/event": ("plan_event", False),
    "dispatcher/plan": ("plan", True), "dispatcher/command": ("plan_command", True),
    "statistics/recompute": ("statistics_request", True), "statistics/chart": ("statistics_chart_request", True),
    "executor/render": ("cell_render_request", True),
    "planner/solve": ("planner_solve_request", True),
}


def payloads(rng: random.Random, schema: str, n: int):
    yield from GARBAGE
    yield b'{"a": "' + b"x" * (2 << 20) + b'"}'
    while n > 0:
        n -= 1
        kind = rng.randrange(3)
        if kind == 0:
            yield bytes(rng.randrange(256) for _ in range(rng.randrange(1, 64)))
        elif kind == 1:
            yield json.dumps(rng.choice(WEIRD)).encode()
        else:
            yield json.dumps(mutate(rng, EXAMPLES[schema])).encode()


def is_valid(schema: str, payload: bytes) -> bool:
    try:
        schemas.parse(schema, payload, MAX_PAYLOAD)
        return True
    except schemas.SchemaError:
        return False


@pytest.fixture
def cell(start, stack_env, cfg, tmp_path):
    env = {**stack_env, "HRC_DATA_DIR": str(tmp_path / "hrc")}
    import_properties(env)
    hmi_port, api_port = free_port(), free_port()
    for name in ("dispatcher", "task_manager", "executor", "statistics", "planner"):
        start([sys.executable, "-m", f"services.{name}"], env, name)
    hmi = start([sys.executable, "-m", "services.hmi"], {**env, "HRC_HMI_PORT": str(hmi_port), "HRC_HMI_MODE": "simulation"}, "hmi")
    api = start([sys.executable, "-m", "services.api"], {**env, "HRC_API_PORT": str(api_port)}, "api")
    wait_port(hmi_port, hmi.p)
    wait_port(api_port, api.p)
    with Sessions(cfg) as sessions:
        wait_alive(sessions.as_(OPERATOR), ["dispatcher", "task_manager", "executor", "statistics", "planner", HMI,
                                            "api"], 40)
        yield sessions


def test_fuzz_every_key(cell, capsys):
    sessions = cell
    bus = sessions.as_(OPERATOR)
    rng = random.Random(1234)
    counts = {}
    for suffix, (schema, query) in KEYS.items():
        key = bus.key(*suffix.split("/"))
        sender = sessions.for_(QUERY if query else PUBLISH, key)._session
        sent = errors = 0
        for payload in payloads(rng, schema, PER_KEY):
            sent += 1
            if query:
                replies = list(sender.get(key, payload=payload, timeout=30))
                assert replies, f"no reply from {key} to {payload[:60]!r}"
                errors += replies[0].err is not None
                if not is_valid(schema, payload):  # a mutation may happen to be valid; others must fail
                    assert replies[0].err is not None, (key, payload[:200])
                    err = json.loads(replies[0].err.payload.to_bytes())["error"]
                    assert err["code"] == "invalid" and err["reason"], err
            else:
                sender.put(key, payload)
        counts[suffix] = (sent, errors)
    # every service is still there and the cell still works
    wait_alive(bus, ["dispatcher", "task_manager", "executor", "statistics", "planner", HMI, "api"], 20)
    events = EventLog(bus)
    plan = {"recipe": "after-fuzz", "tasks": [{"id": "a", "name": "pick_orange_box", "agent": ROBOT},
                                              {"id": "b", "name": "place_orange_box", "agent": ROBOT, "precedence": ["a"]},
                                              {"id": "c", "name": "pick_white_box", "agent": HUMAN}]}
    submit(bus, plan)
    # The run ends either way: a fuzzed goal that happened to be valid may have left the robot
    # holding a cube, which fails a pick with a stated reason rather than hanging.
    end = events.wait_for("after-fuzz", timeout=60)
    assert end["event"] == "finished" or (end["event"] == "aborted" and end.get("reason")), end
    with capsys.disabled():
        print("\nfuzz: key | payloads sent | error replies (queries)")
        for suffix, (sent, errors) in counts.items():
            print(f"  {suffix:32s} {sent:4d} {errors if KEYS[suffix][1] else '-':>4}")
