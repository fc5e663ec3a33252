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
from typing import Iterable

import zenoh

from services.runtime import contract
from services.runtime.access import hmi_identity
from services.runtime.bus import Bus
from services.runtime.config import RuntimeConfig
from services.runtime.executor import Executor, Job
from services.runtime.log import setup_logging
from services.runtime.service import load_config, stop_event


def identities(cfg: RuntimeConfig, agents: list[str], prefix: str) -> dict[str, list[str]]:
    """identity -> the agents it serves here."""
    out: dict[str, list[str]] = {}
    for agent in agents:
        human = prefix == "executor" and agent in cfg.human_list()
        out.setdefault(hmi_identity(agent) if human else "executor", []).append(agent)
    return out


class ScriptedExecutor(Executor):
    """Each goal takes its configured duration (a timer), then succeeds or fails as scripted."""

    def __init__(self, agents: list[str], prefix: str = "executor", durations: dict[str, float] | None = None,
                 default: float = 0.05, scale: float = 1.0, fail: Iterable[str] = ()):
        super().__init__(agents, contract.SIMULATED_HUMAN if prefix == "sim" else contract.EXECUTOR)
        self.durations = durations or {}
        self.default, self.scale, self.fail = default, scale, set(fail)

    @classmethod
    def from_env(cls, agents: list[str], prefix: str) -> "ScriptedExecutor":
        return cls(agents, prefix, json.loads(os.environ.get("SCRIPTED_DURATIONS", "{}")),
                   float(os.environ.get("SCRIPTED_DEFAULT", "0.05")), float(os.environ.get("SCRIPTED_SCALE", "1")),
                   json.loads(os.environ.get("SCRIPTED_FAIL", "[]")))

    def begin(self, job: Job) -> None:
        seconds = float(self.durations.get(job.goal["name"], self.default)) * self.scale
        if seconds <= 0:  # a zero-duration goal ends at once on this thread: no timer thread per goal
            self.done(job)
            return
        job.data["timer"] = timer = threading.Timer(seconds, self.done, (job,))
        timer.start()

    def done(self, job: Job) -> None:
        failed = job.goal_id in self.fail or job.goal["name"] in self.fail
        self.finish(job, 0 if failed else 1, reason="scripted failure" if failed else None,
                    planning_time=0.0, path_length=1.0)

    def cancel(self, job: Job, reason: str) -> bool:
        timer = job.data.get("timer")
        if timer is not None:
            timer.cancel()
        return False  # ended now, outcome 0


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
                ScriptedExecutor.from_env(served, prefix).attach(bus)
                bus.declare_alive()
        stop.wait()


if __name__ == "__main__":
    main()
