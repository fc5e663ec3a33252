"""An executor for your robot (docs/executor.md).

The executor protocol (goals one at a time per agent, one result per goal, a repeated goal
answered with the same result, cancel) is done by services.runtime.executor.Executor; this file
says only how a goal becomes motion. Replace `Arm` with your robot's driver.

    ROBOT_AGENT=ur5_on_guide HRC_DATA_DIR=... python docs/examples/robot_executor.py
"""
from __future__ import annotations

import os
import threading

from services.runtime.bus import Bus
from services.runtime.config import RuntimeConfig
from services.runtime.executor import Executor, Job
from services.runtime.log import setup_logging
from services.runtime.service import load_config, stop_event


class Arm:
    """Stands in for a driver: reaches a named goal in `seconds` unless stopped."""

    def __init__(self, seconds: float):
        self.seconds = seconds

    def move(self, goal_name: str, stop: threading.Event) -> bool:
        return not stop.wait(self.seconds)  # True: arrived; False: stopped on the way


class RobotExecutor(Executor):
    def __init__(self, agent: str, arm: Arm):
        super().__init__([agent])
        self.arm = arm

    def begin(self, job: Job) -> None:
        # The hooks must not block: the motion runs on a thread of its own.
        job.data["stop"] = stop = threading.Event()
        threading.Thread(target=self._move, args=(job, stop), daemon=True).start()

    def _move(self, job: Job, stop: threading.Event) -> None:
        arrived = self.arm.move(job.goal["name"], stop)
        self.finish(job, 1 if arrived else 0, reason=None if arrived else "stopped")

    def cancel(self, job: Job, reason: str) -> bool:
        job.data["stop"].set()
        return True  # the result follows from _move once the arm has stopped


def main() -> None:
    cfg = load_config(RuntimeConfig)
    setup_logging("robot_executor", cfg.log_level)
    stop = stop_event()
    arm = Arm(float(os.environ.get("ARM_SECONDS", "0.05")))
    with Bus(cfg, "executor", wait=30.0, stop=stop) as bus:  # the identity robots' executors have
        RobotExecutor(os.environ.get("ROBOT_AGENT", "ur5_on_guide"), arm).attach(bus)
        bus.declare_alive()
        stop.wait()


if __name__ == "__main__":
    main()
