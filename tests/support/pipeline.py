"""Helpers for pipeline tests: the mosaic-24 plan, the service processes, plan submission."""
from __future__ import annotations

import os
import queue
import subprocess
import sys

import yaml

from harness import REPO, SAFETY_AREAS, wait_until
from services.runtime.access import hmi_identity
from services.runtime.bus import Bus

SCRIPTED = [sys.executable, str(REPO / "tests" / "support" / "scripted_executor.py")]
ROBOT, HUMAN = "ur5_on_guide", "human_right_arm"
HMI = hmi_identity(HUMAN)
# The liveliness tokens of a scripted executor serving both agents: the robot's executor and,
# playing the human's HMI, that HMI's identity.
SCRIPTED_ALIVE = ["executor", HMI]


def mosaic_plan(recipe: str, solution: str = "synergistic_ha_complete.yaml") -> dict:
    """The authors' mosaic-24 goal with one of their solutions: task names and precedence from
    the goal, agent and order from the solution."""
    goal = {k: v for entry in yaml.safe_load((SAFETY_AREAS / "task_goal_mosaic24.yaml").read_text())["goal"]
            for k, v in entry.items()}
    sol = yaml.safe_load((SAFETY_AREAS / "solutions" / solution).read_text())
    tasks = []
    for tid, s in sorted(sol.items(), key=lambda kv: (kv[1]["t_start"], kv[0])):
        tasks.append({"id": tid, "name": goal[tid]["task_name"], "agent": s["agent"],
                      "precedence": list(goal[tid]["precedence_constraints"]),
                      "t_start_planned": s["t_start"], "t_end_planned": s["t_end"]})
    return {"recipe": recipe, "tasks": tasks}


def import_properties(env: dict) -> None:
    r = subprocess.run([sys.executable, "-m", "services.hrc.main", "import", str(SAFETY_AREAS / "task_properties.json")],
                       env={**os.environ, **env}, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def start_pipeline(start, env: dict, scripted_env: dict | None = None, agents: str = f"{ROBOT},{HUMAN}") -> dict:
    procs = {
        "dispatcher": start([sys.executable, "-m", "services.dispatcher"], env, "dispatcher"),
        "task_manager": start([sys.executable, "-m", "services.task_manager"], env, "task_manager"),
        "executor": start(SCRIPTED, {**env, "SCRIPTED_AGENTS": agents, **(scripted_env or {})}, "scripted"),
    }
    return procs


def wait_alive(bus: Bus, names, timeout: float = 20.0) -> None:
    wait_until(lambda: set(names) <= bus.alive_services(0.3), timeout, 0.1, what=f"{names} alive")


def submit(bus: Bus, plan: dict, timeout: float = 30.0) -> dict:
    return bus.request(bus.key("dispatcher", "plan"), plan, timeout=timeout)


class EventLog:
    """Collects plan events of one cell."""

    def __init__(self, bus: Bus):
        self.q: queue.Queue = queue.Queue()
        self.events: list[dict] = []
        bus.subscribe(bus.key("plan", "*", "event"), "plan_event", lambda k, m: self.q.put(m))

    def wait_for(self, recipe: str, kinds=("finished", "aborted", "cancelled"), timeout: float = 60.0) -> dict:
        def found():
            while not self.q.empty():
                self.events.append(self.q.get())
            return next((e for e in self.events if e["recipe"] == recipe and e["event"] in kinds), None)
        return wait_until(found, timeout, 0.05, what=f"{recipe} {kinds}")


def check_results(store, plan: dict) -> list[dict]:
    """24 results, each once, agents as planned, none started before its predecessors ended."""
    docs = store.find("task_results", {"recipe": plan["recipe"]})
    by_task = {}
    for d in docs:
        assert d["task_id"] not in by_task, f"{d['task_id']} stored twice"
        by_task[d["task_id"]] = d
    assert set(by_task) == {t["id"] for t in plan["tasks"]}
    last_end: dict[str, float] = {}
    for t in plan["tasks"]:
        d = by_task[t["id"]]
        assert d["agent"] == t["agent"] and d["name"] == t["name"] and d["outcome"] == 1
        for p in t.get("precedence", []):
            assert d["t_start"] >= by_task[p]["t_end"], f"{t['id']} started before {p} ended"
        if t["agent"] in last_end:
            assert d["t_start"] >= last_end[t["agent"]], f"{t['id']} overlaps the previous task of {t['agent']}"
        last_end[t["agent"]] = d["t_end"]
    return docs
