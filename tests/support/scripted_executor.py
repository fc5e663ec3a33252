"""A scripted executor for tests: speaks the executor protocol with configured durations.

Not used by any production path (the robot executor runs the simulation). Environment:
  SCRIPTED_AGENTS     comma-separated agents it serves (default ur5_on_guide)
  SCRIPTED_PREFIX     `executor` (as a robot executor) or `sim` (as the simulated human)
  SCRIPTED_DURATIONS  JSON {task name: seconds}; others take SCRIPTED_DEFAULT (default 0.05)
  SCRIPTED_SCALE      multiplies every duration (e.g. 0.01 to replay a plan fast)
  SCRIPTED_FAIL       JSON list of goal ids (or task names) that end with outcome 0
plus the HRC_* runtime variables.
"""
from __future__ import annotations

import json
import os
import threading

from services.runtime import clock
from services.runtime.config import RuntimeConfig
from services.runtime.service import run


def setup(cfg: RuntimeConfig, bus):
    agents = [a for a in os.environ.get("SCRIPTED_AGENTS", "ur5_on_guide").split(",") if a]
    prefix = os.environ.get("SCRIPTED_PREFIX", "executor")
    durations = json.loads(os.environ.get("SCRIPTED_DURATIONS", "{}"))
    default = float(os.environ.get("SCRIPTED_DEFAULT", "0.05"))
    scale = float(os.environ.get("SCRIPTED_SCALE", "1"))
    fail = set(json.loads(os.environ.get("SCRIPTED_FAIL", "[]")))
    lock = threading.Lock()
    running: dict[str, tuple[threading.Timer, float]] = {}
    finished: dict[str, dict] = {}

    def finish(agent: str, goal: dict, t_start: float, outcome: int = 1, reason: str = "") -> None:
        res = {"goal_id": goal["goal_id"], "outcome": outcome, "t_start": t_start, "t_end": clock.now(),
               "planning_time": 0.0, "path_length": 1.0}
        if goal["goal_id"] in fail or goal["name"] in fail:
            res.update(outcome=0, reason="scripted failure")
        if reason:
            res["reason"] = reason
        with lock:
            if goal["goal_id"] in finished or goal["goal_id"] not in running:
                return
            running.pop(goal["goal_id"])
            finished[goal["goal_id"]] = res
        bus.publish(bus.key(prefix, agent, "result"), res, "executor_result")

    def on_goal(agent: str, goal: dict) -> None:
        gid = goal["goal_id"]
        with lock:
            if gid in finished:
                bus.publish(bus.key(prefix, agent, "result"), finished[gid], "executor_result")
                return
            if gid in running:
                return
            seconds = float(durations.get(goal["name"], default)) * scale
            t_start = clock.now()
            # A zero-duration goal ends at once on this thread: no timer thread per goal.
            timer = threading.Timer(seconds, finish, (agent, goal, t_start)) if seconds > 0 else None
            running[gid] = (timer, t_start)
        if timer is None:
            finish(agent, goal, t_start)
        else:
            timer.start()

    def on_cancel(agent: str, msg: dict) -> None:
        with lock:
            entry = running.get(msg["goal_id"])
        if entry is not None:
            timer, t_start = entry
            if timer is not None:
                timer.cancel()
            finish(agent, {"goal_id": msg["goal_id"], "name": ""}, t_start, 0, msg.get("reason", "cancelled"))

    for agent in agents:
        bus.subscribe(bus.key(prefix, agent, "goal"), "executor_goal", lambda k, m, a=agent: on_goal(a, m))
        bus.subscribe(bus.key(prefix, agent, "cancel"), "executor_cancel", lambda k, m, a=agent: on_cancel(a, m))


if __name__ == "__main__":
    run(os.environ.get("SCRIPTED_NAME", "scripted_executor"), RuntimeConfig, setup)
