"""The dispatcher's and the task manager's state machines in one process on the in-process bus
(no router, no service processes): plans run once in order, failure policies, timeout, cancel,
replace, validation, and a restart of either component in the middle of a plan. The same
behaviours run end to end, with real processes, in tests/pipeline."""
from __future__ import annotations

import pytest

from harness import wait_until
from services.clients import DispatcherClient
from services.runtime.bus import RemoteError
from support.local_cell import local_cell  # noqa: F401  (fixture)
from support.pipeline import HUMAN, ROBOT, check_results, mosaic_plan


@pytest.fixture
def cell(local_cell):  # noqa: F811
    local_cell.import_properties()
    local_cell.start("task_manager")
    local_cell.start("dispatcher")
    return local_cell


def three_tasks(recipe: str, policy: dict | None = None) -> dict:
    return {"recipe": recipe, "policy": policy or {}, "tasks": [
        {"id": "t1", "name": "pick_orange_box", "agent": ROBOT},
        {"id": "t2", "name": "place_orange_box", "agent": ROBOT, "precedence": ["t1"]},
        {"id": "t3", "name": "pick_white_box", "agent": HUMAN, "precedence": ["t2"]}]}


def test_a_plan_runs_exactly_once_in_order(cell):
    cell.executor([ROBOT, HUMAN], default=0.0)
    dispatcher = DispatcherClient(cell.operator)
    plan = mosaic_plan("local-mosaic")
    assert dispatcher.submit(plan) == {"recipe": "local-mosaic", "accepted": True, "resumed": False}
    assert cell.events.wait_for("local-mosaic")["event"] == "finished"
    assert len(check_results(cell.store, plan)) == 24
    run = dispatcher.status("local-mosaic")
    assert run["status"] == "finished" and all(t["status"] == "finished" for t in run["tasks"].values())
    with pytest.raises(RemoteError) as exc:
        dispatcher.submit(plan)
    assert exc.value.code == "conflict"


@pytest.mark.parametrize("mutate,needle", [
    (lambda p: p["tasks"][0].update(name="juggle_chainsaws"), "unknown task"),
    (lambda p: p["tasks"][2].update(agent=ROBOT), "cannot do"),
    (lambda p: p["tasks"][0].update(precedence=["t2"]), "cyclic"),
    (lambda p: p["tasks"][0].update(precedence=["ghost"]), "not a task"),
    (lambda p: p["tasks"][1].update(id="t1"), "twice"),
])
def test_bad_plans_are_rejected_with_the_reason(cell, mutate, needle):
    plan = three_tasks("local-bad")
    mutate(plan)
    with pytest.raises(RemoteError) as exc:
        DispatcherClient(cell.operator).submit(plan)
    assert exc.value.code == "invalid" and needle in exc.value.reason


def test_failure_policies(cell):
    cell.executor([ROBOT, HUMAN], default=0.0, fail=["l-abort/t2/0", "l-retry/t2/0", "l-skip/t2/0"])
    dispatcher = DispatcherClient(cell.operator)
    dispatcher.submit(three_tasks("l-abort", {"on_failure": "abort"}))
    ev = cell.events.wait_for("l-abort")
    assert ev["event"] == "aborted" and "t2" in ev["reason"]
    dispatcher.submit(three_tasks("l-retry", {"on_failure": "retry", "retries": 1}))
    assert cell.events.wait_for("l-retry")["event"] == "finished"
    attempts = sorted(d["attempt"] for d in cell.store.find("task_results", {"recipe": "l-retry", "task_id": "t2"}))
    assert attempts == [0, 1]
    dispatcher.submit(three_tasks("l-skip", {"on_failure": "skip"}))
    assert cell.events.wait_for("l-skip")["event"] == "finished"
    assert cell.store.count("task_results", {"recipe": "l-skip", "task_id": "t3"}) == 1


def test_timeout_cancel_and_replace(cell):
    cell.executor([ROBOT, HUMAN], default=0.0, durations={"pick_orange_box": 30.0})
    dispatcher = DispatcherClient(cell.operator)
    one = {"recipe": "l-timeout", "policy": {"task_timeout": 0.3, "on_failure": "abort"},
           "tasks": [{"id": "t1", "name": "pick_orange_box", "agent": ROBOT}]}
    dispatcher.submit(one)
    ev = cell.events.wait_for("l-timeout", timeout=10)
    assert ev["event"] == "aborted" and "timeout" in ev["reason"]

    dispatcher.submit({**one, "recipe": "l-cancel", "policy": {}})
    cell.events.wait_for("l-cancel", kinds=("task_started",))
    assert dispatcher.cancel("l-cancel")["status"] == "cancelled"
    assert cell.events.wait_for("l-cancel")["event"] == "cancelled"
    wait_until(lambda: cell.store.count("task_results", {"recipe": "l-cancel", "outcome": 0}) == 1, 5,
               what="the cancelled attempt's result")

    plan = {"recipe": "l-replace", "tasks": [
        {"id": "o1", "name": "pick_orange_box", "agent": ROBOT}, {"id": "b1", "name": "pick_blue_box", "agent": ROBOT},
        {"id": "w1", "name": "pick_white_box", "agent": HUMAN, "precedence": ["o1"]}]}
    dispatcher.submit(plan)
    cell.events.wait_for("l-replace", kinds=("task_started",))
    with pytest.raises(RemoteError) as exc:
        dispatcher.replace("l-replace", plan["tasks"])
    assert "not pending: o1" in exc.value.reason
    reply = dispatcher.replace("l-replace", [{"id": "b1", "name": "pick_blue_box", "agent": HUMAN},
                                             {"id": "w1", "name": "pick_white_box", "agent": HUMAN}])
    assert [t["id"] for t in reply["plan"]["tasks"]] == ["o1", "b1", "w1"]
    wait_until(lambda: cell.store.count("task_results", {"recipe": "l-replace", "task_id": "w1"}) == 1, 5,
               what="the replaced human tasks done while o1 runs")
    dispatcher.cancel("l-replace")


@pytest.mark.parametrize("victim", ["dispatcher", "task_manager"])
def test_a_restart_mid_plan_completes_it_exactly_once(cell, victim):
    cell.executor([ROBOT, HUMAN], default=0.02)
    plan = mosaic_plan(f"local-restart-{victim}")
    DispatcherClient(cell.operator).submit(plan)
    wait_until(lambda: cell.store.count("task_results", {"recipe": plan["recipe"]}) >= 6, 10, what="under way")
    cell.start(victim)  # stopped and started again, as a restarted process
    assert cell.events.wait_for(plan["recipe"], timeout=30)["event"] == "finished"
    assert len(check_results(cell.store, plan)) == 24
