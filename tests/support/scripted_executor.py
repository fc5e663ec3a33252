"""A scripted executor for tests: speaks the executor protocol with configured durations.

Not used by any production path (the robot executor runs the simulation). It is on the bus as
the identity that owns each agent's keys (services.runtime.access): `executor` for robots and
simulated humans, the human's HMI (`hmi-<human>`) for a human served on executor/<human>/…,
one session (and liveliness token) per identity. Environment:
  SCRIPTED_AGENTS     comma-separated agents it serves (default ur5_on_guide)
  SCRIPTED_PREFIX     `executor` (as a robot executor or a human's HMI) or `sim` (as the simulated human)
  SCRIPTED_DURATIONS  JSON {task name: seconds}; others take SCRIPTED_DEFAULT (default 0.05)
  SCRIPTED_SCALE      multiplies every duration (e.g. 0.01 to replay a plan fast)
  SCRIPTED_FAIL       JSON list of goal ids (or task names) that end with outcome 0
plus the HRC_* runtime variables.
"""
from __future__ import annotations

import json
import os
import sys
import threading
from contextlib import ExitStack

import zenoh

from services.runtime import clock
from services.runtime.access import hmi_identity
from services.runtime.bus import Bus
from services.runtime.config import RuntimeConfig
from services.runtime.log import setup_logging
from services.runtime.service import load_config, stop_event


def identities(cfg: RuntimeConfig, agents: list[str], prefix: str) -> dict[str, list[str]]:
    """identity -> the agents it serves here."""
    out: dict[str, list[str]] = {}
    for agent in agents:
        human = prefix == "executor" and agent in cfg.human_list()
        out.setdefault(hmi_identity(agent) if human else "executor", []).append(agent)
    return out


def setup(bus, agents: list[str], prefix: str) -> None:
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


def main() -> None:
    cfg = load_config(RuntimeConfig)
    setup_logging("scripted_executor", cfg.log_level)
    stop = stop_event()
    agents = [a for a in os.environ.get("SCRIPTED_AGENTS", "ur5_on_guide").split(",") if a]
    prefix = os.environ.get("SCRIPTED_PREFIX", "executor")
    with ExitStack() as sessions:
        for cell in cfg.cell_list():
            for identity, served in identities(cfg, agents, prefix).items():
                try:
                    bus = sessions.enter_context(Bus(cfg.for_cell(cell), identity, wait=30.0, stop=stop))
                except zenoh.ZError as exc:
                    sys.exit(f"scripted executor: {exc}")
                setup(bus, served, prefix)
                bus.declare_alive()
        stop.wait()


if __name__ == "__main__":
    main()
