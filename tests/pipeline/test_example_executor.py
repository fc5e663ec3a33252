"""docs/examples/robot_executor.py, the executor a robot integrator starts from, runs a plan's
robot tasks beside the dispatcher and the task manager, and stops its arm on cancel."""
from __future__ import annotations

import sys

from harness import REPO, wait_until
from support.pipeline import (HMI, HUMAN, ROBOT, SCRIPTED, EventLog, check_results, import_properties, mosaic_plan,
                              submit, wait_alive)
from services.clients import DispatcherClient
from services.runtime.bus import Bus
from services.runtime.store import Store

EXAMPLE = [sys.executable, str(REPO / "docs" / "examples" / "robot_executor.py")]


def test_the_example_executor_runs_a_plan_and_is_cancelled(start, stack_env, cfg, tmp_path):
    env = {**stack_env, "HRC_DATA_DIR": str(tmp_path / "hrc")}
    import_properties(env)
    start([sys.executable, "-m", "services.dispatcher"], env, "dispatcher")
    start([sys.executable, "-m", "services.task_manager"], env, "task_manager")
    start(SCRIPTED, {**env, "SCRIPTED_AGENTS": HUMAN, "SCRIPTED_DEFAULT": "0.02"}, "human")
    arm = start(EXAMPLE, {**env, "ROBOT_AGENT": ROBOT, "ARM_SECONDS": "0.02"}, "robot")
    with Bus(cfg, "operator") as bus, Store(cfg) as store:
        events = EventLog(bus)
        wait_alive(bus, ["dispatcher", "task_manager", "executor", HMI])
        plan = mosaic_plan("example-executor")
        submit(bus, plan)
        assert events.wait_for("example-executor")["event"] == "finished"
        assert {d["agent"] for d in check_results(store, plan)} == {ROBOT, HUMAN}

        arm.stop()
        wait_until(lambda: "executor" not in bus.alive_services(0.3), 10, what="the first arm gone")
        start(EXAMPLE, {**env, "ROBOT_AGENT": ROBOT, "ARM_SECONDS": "60"}, "slow robot")
        wait_alive(bus, ["executor"])
        submit(bus, {"recipe": "example-cancel", "tasks": [{"id": "t1", "name": "pick_orange_box", "agent": ROBOT}]})
        events.wait_for("example-cancel", kinds=("task_started",), timeout=10)
        DispatcherClient(bus).cancel("example-cancel")
        assert events.wait_for("example-cancel")["event"] == "cancelled"
        wait_until(lambda: store.count("task_results", {"recipe": "example-cancel", "outcome": 0}) == 1, 10,
                   what="the stopped arm's result")
