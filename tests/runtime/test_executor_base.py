"""The executor base class (services/runtime/executor.py) on the in-process bus: one goal at a
time per agent in order of arrival, one result per goal, a repeat answered with the same result,
cancel of the current goal, of a waiting one and of one not received yet, goals for another agent
refused, state that survives a restart."""
from __future__ import annotations

import queue
import uuid

import pytest

from harness import wait_until
from services.runtime import contract
from services.runtime.config import RuntimeConfig
from services.runtime.executor import ExecutorState
from support.local_bus import LocalNetwork
from support.scripted_executor import ScriptedExecutor

ROBOT = "ur5_on_guide"


@pytest.fixture
def net():
    network = LocalNetwork()
    cfg = RuntimeConfig.from_env({"HRC_CELL": f"c{uuid.uuid4().hex[:8]}"})
    with network.bus(cfg, "task_manager") as tm:
        results: queue.Queue = queue.Queue()
        tm.subscribe(contract.EXECUTOR_RESULT, lambda k, m: results.put(m))
        yield network, cfg, tm, results


def goal(gid: str, name: str = "pick_orange_box", agent: str = ROBOT) -> dict:
    return {"goal_id": gid, "name": name, "agent": agent, "type": "pick", "goal": []}


def test_goals_in_order_once_each_and_repeats(net):
    network, cfg, tm, results = net
    ex = ScriptedExecutor([ROBOT], durations={"slow": 0.2}, default=0.0)
    ex.attach(network.bus(cfg, "executor"))
    tm.publish(contract.EXECUTOR_GOAL, goal("g1", "slow"), agent=ROBOT)
    tm.publish(contract.EXECUTOR_GOAL, goal("g2"), agent=ROBOT)   # waits behind g1
    tm.publish(contract.EXECUTOR_GOAL, goal("g1", "slow"), agent=ROBOT)  # repeated while current: not twice
    first, second = results.get(timeout=5), results.get(timeout=5)
    assert [first["goal_id"], second["goal_id"]] == ["g1", "g2"]
    assert second["t_start"] >= first["t_end"]
    tm.publish(contract.EXECUTOR_GOAL, goal("g1", "slow"), agent=ROBOT)  # finished: the same result again
    assert results.get(timeout=5) == first
    with pytest.raises(queue.Empty):
        results.get(timeout=0.3)


def test_cancel_current_and_waiting_and_foreign_goals(net):
    network, cfg, tm, results = net
    errors: queue.Queue = queue.Queue()
    tm.subscribe(contract.ERRORS, lambda k, m: errors.put(m))
    ex = ScriptedExecutor([ROBOT], default=30.0)
    ex.attach(network.bus(cfg, "executor"))
    tm.publish(contract.EXECUTOR_GOAL, goal("c1"), agent=ROBOT)
    tm.publish(contract.EXECUTOR_GOAL, goal("c2"), agent=ROBOT)
    # goals and cancels are separate subscriptions (as on Zenoh): cancel once c2 is known
    wait_until(lambda: [j.goal_id for j in ex.state.waiting.get(ROBOT, [])] == ["c2"], 5, what="c2 waiting")
    tm.publish(contract.EXECUTOR_CANCEL, {"goal_id": "c2", "reason": "plan changed"}, agent=ROBOT)
    waiting = results.get(timeout=5)
    assert waiting["goal_id"] == "c2" and waiting["outcome"] == 0 and "before it was started" in waiting["reason"]
    tm.publish(contract.EXECUTOR_CANCEL, {"goal_id": "c1", "reason": "timeout"}, agent=ROBOT)
    current = results.get(timeout=5)
    assert current["goal_id"] == "c1" and current["outcome"] == 0 and "timeout" in current["reason"]
    tm.publish(contract.EXECUTOR_GOAL, goal("x", agent="someone_else"), agent=ROBOT)
    assert "someone_else" in errors.get(timeout=5)["error"]["reason"]
    assert ex.current(ROBOT) is None


def test_a_cancel_that_overtakes_its_goal_cancels_it(net):
    network, cfg, tm, results = net
    ex = ScriptedExecutor([ROBOT], default=30.0)
    ex.attach(network.bus(cfg, "executor"))
    tm.publish(contract.EXECUTOR_CANCEL, {"goal_id": "late", "reason": "plan cancelled"}, agent=ROBOT)
    cancelled = results.get(timeout=5)
    assert cancelled["goal_id"] == "late" and cancelled["outcome"] == 0
    assert cancelled["reason"] == "cancelled before it was received: plan cancelled"
    tm.publish(contract.EXECUTOR_GOAL, goal("late"), agent=ROBOT)  # the goal, after its cancel
    assert results.get(timeout=5) == cancelled
    assert ex.current(ROBOT) is None


def test_state_survives_a_restart(net):
    network, cfg, tm, results = net
    ex = ScriptedExecutor([ROBOT], default=0.0)
    ex.attach(network.bus(cfg, "executor"))
    tm.publish(contract.EXECUTOR_GOAL, goal("s1"), agent=ROBOT)
    done = results.get(timeout=5)
    doc = ex.state.to_doc()
    again = ScriptedExecutor([ROBOT], default=0.0)
    again.state = ExecutorState.from_doc(doc)
    for sub in list(network.subscribers):  # the first executor's session is gone
        if "executor/" + ROBOT in sub.pattern:
            sub.undeclare()
    again.attach(network.bus(cfg, "executor"))
    tm.publish(contract.EXECUTOR_GOAL, goal("s1"), agent=ROBOT)
    assert results.get(timeout=5) == done
