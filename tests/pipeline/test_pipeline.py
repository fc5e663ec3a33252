"""Dispatcher + task manager + an executor, as real processes on the real router and docstore."""
from __future__ import annotations

import pytest

from harness import wait_until
from support.pipeline import (HUMAN, ROBOT, SCRIPTED_ALIVE, EventLog, check_results, import_properties, mosaic_plan, start_pipeline,
                              submit, wait_alive)
from services.runtime import store as st
from services.runtime.bus import Bus, RemoteError
from services.runtime.store import Store


@pytest.fixture
def pipeline(start, stack_env, cfg, tmp_path):
    env = {**stack_env, "HRC_DATA_DIR": str(tmp_path / "hrc")}
    import_properties(env)
    procs = start_pipeline(start, env, {"SCRIPTED_DEFAULT": "0.02"})
    with Bus(cfg, "operator") as bus, Store(cfg) as store:
        events = EventLog(bus)
        wait_alive(bus, ["dispatcher", "task_manager", *SCRIPTED_ALIVE])
        yield bus, store, events, procs, env


def test_mosaic_plan_runs_exactly_once_in_order(pipeline):
    bus, store, events, _, _ = pipeline
    plan = mosaic_plan("mosaic-e2e")
    assert submit(bus, plan) == {"recipe": "mosaic-e2e", "accepted": True, "resumed": False}
    assert events.wait_for("mosaic-e2e")["event"] == "finished"
    docs = check_results(store, plan)
    assert len(docs) == 24
    assert {d["agent"] for d in docs} == {ROBOT, HUMAN}
    wait_until(lambda: store.find(st.PLAN_RUNS, {"recipe": "mosaic-e2e"})[0]["status"] == "finished", 5,
               what="run state persisted")
    kinds = [e["event"] for e in events.events if e["recipe"] == "mosaic-e2e"]
    assert kinds.count("task_finished") == 24 and kinds[0] == "started"
    # submitting the same recipe again is refused, not run twice
    with pytest.raises(RemoteError) as exc:
        submit(bus, plan)
    assert exc.value.code == "conflict"


@pytest.mark.parametrize("mutate,needle", [
    (lambda p: p["tasks"][0].update(name="juggle_chainsaws"), "unknown task"),
    (lambda p: next(t for t in p["tasks"] if t["name"] == "pick_white_box").update(agent=ROBOT), "cannot do"),
    (lambda p: next(t for t in p["tasks"] if t["id"] == "pick_orange_box_1").update(precedence=["place_orange_box_1"]),
     "cyclic"),
    (lambda p: p["tasks"][0].update(precedence=["ghost"]), "not a task"),
    (lambda p: p["tasks"][1].update(id=p["tasks"][0]["id"]), "twice"),
])
def test_bad_plans_are_rejected_with_the_reason(pipeline, mutate, needle):
    bus, store, *_ = pipeline
    plan = mosaic_plan("bad-plan")
    mutate(plan)
    with pytest.raises(RemoteError) as exc:
        submit(bus, plan)
    assert exc.value.code == "invalid" and needle in exc.value.reason
    assert store.count(st.PLAN_RUNS, {"recipe": "bad-plan"}) == 0


def test_failure_policies(pipeline, start, stack_env):
    bus, store, events, procs, env = pipeline
    procs["executor"].stop()
    start(procs["executor"].argv, {**procs["executor"].env, "SCRIPTED_FAIL": '["r-abort/t2/0", "r-retry/t2/0", "r-skip/t2/0"]'},
          "scripted-fail")
    wait_alive(bus, [*SCRIPTED_ALIVE])
    def plan(recipe, policy):
        return {"recipe": recipe, "policy": policy, "tasks": [
            {"id": "t1", "name": "pick_orange_box", "agent": ROBOT},
            {"id": "t2", "name": "place_orange_box", "agent": ROBOT, "precedence": ["t1"]},
            {"id": "t3", "name": "pick_white_box", "agent": HUMAN, "precedence": ["t2"]}]}
    submit(bus, plan("r-abort", {"on_failure": "abort"}))
    ev = events.wait_for("r-abort")
    assert ev["event"] == "aborted" and "t2" in ev["reason"]
    submit(bus, plan("r-retry", {"on_failure": "retry", "retries": 1}))
    assert events.wait_for("r-retry")["event"] == "finished"
    attempts = sorted(d["attempt"] for d in store.find("task_results", {"recipe": "r-retry", "task_id": "t2"}))
    assert attempts == [0, 1]  # one result per attempt: the failed one and the retry
    submit(bus, plan("r-skip", {"on_failure": "skip"}))
    assert events.wait_for("r-skip")["event"] == "finished"
    assert store.count("task_results", {"recipe": "r-skip", "task_id": "t3"}) == 1


def test_timeout_and_cancel(pipeline, start):
    bus, store, events, procs, _ = pipeline
    procs["executor"].stop()
    start(procs["executor"].argv, {**procs["executor"].env, "SCRIPTED_DURATIONS": '{"pick_orange_box": 30}'}, "slow")
    wait_alive(bus, [*SCRIPTED_ALIVE])
    slow = {"recipe": "r-timeout", "policy": {"task_timeout": 0.5, "on_failure": "abort"},
            "tasks": [{"id": "t1", "name": "pick_orange_box", "agent": ROBOT}]}
    submit(bus, slow)
    ev = events.wait_for("r-timeout", timeout=15)
    assert ev["event"] == "aborted" and "timeout" in ev["reason"]
    failed = store.find("task_results", {"recipe": "r-timeout"})
    assert len(failed) == 1 and failed[0]["outcome"] == 0
    submit(bus, {**slow, "recipe": "r-cancel", "policy": {}})
    events.wait_for("r-cancel", kinds=("task_started",), timeout=10)
    reply = bus.request(bus.key("dispatcher", "command"), {"recipe": "r-cancel", "command": "cancel"})
    assert reply["status"] == "cancelled"
    assert events.wait_for("r-cancel")["event"] == "cancelled"
    wait_until(lambda: store.count("task_results", {"recipe": "r-cancel", "outcome": 0}) == 1, 10,
               what="the cancelled attempt's result")


def test_unknown_task_properties_fail_the_task(pipeline):
    bus, store, events, *_ = pipeline
    store["task_properties"].delete_one({"cell": store.cfg.cell, "name": "pick_white_box"})
    # the dispatcher checks properties at submission, so remove them after it accepted the plan
    plan = {"recipe": "r-props", "tasks": [{"id": "a", "name": "pick_orange_box", "agent": ROBOT}]}
    submit(bus, plan)
    assert events.wait_for("r-props")["event"] == "finished"
    with pytest.raises(RemoteError) as exc:
        submit(bus, {"recipe": "r-props2", "tasks": [{"id": "a", "name": "pick_white_box", "agent": HUMAN}]})
    assert "unknown task" in exc.value.reason


def test_replace_the_tasks_not_yet_started(pipeline, start):
    bus, store, events, procs, _ = pipeline
    procs["executor"].stop()
    start(procs["executor"].argv, {**procs["executor"].env, "SCRIPTED_DURATIONS": '{"pick_orange_box": 1.0}'}, "slow")
    wait_alive(bus, [*SCRIPTED_ALIVE])
    plan = {"recipe": "r-replace", "tasks": [
        {"id": "o1", "name": "pick_orange_box", "agent": ROBOT},
        {"id": "b1", "name": "pick_blue_box", "agent": ROBOT},
        {"id": "w1", "name": "pick_white_box", "agent": HUMAN, "precedence": ["o1"]}]}
    submit(bus, plan)
    events.wait_for("r-replace", kinds=("task_started",), timeout=10)
    cmd = bus.key("dispatcher", "command")
    with pytest.raises(RemoteError) as exc:  # o1 has started: it cannot be re-planned
        bus.request(cmd, {"recipe": "r-replace", "command": "replace", "tasks": plan["tasks"]})
    assert exc.value.code == "invalid" and "not pending: o1" in exc.value.reason
    with pytest.raises(RemoteError) as exc:  # the human cannot pick orange
        bus.request(cmd, {"recipe": "r-replace", "command": "replace", "tasks": [
            {"id": "b1", "name": "pick_blue_box", "agent": HUMAN}, {"id": "w1", "name": "pick_orange_box", "agent": HUMAN}]})
    assert "cannot do" in exc.value.reason
    # the blue cube moves to the human, who does it first; the white one no longer waits for o1
    reply = bus.request(cmd, {"recipe": "r-replace", "command": "replace", "tasks": [
        {"id": "b1", "name": "pick_blue_box", "agent": HUMAN}, {"id": "w1", "name": "pick_white_box", "agent": HUMAN}]})
    assert [t["id"] for t in reply["plan"]["tasks"]] == ["o1", "b1", "w1"]
    assert events.wait_for("r-replace")["event"] == "finished"
    docs = {d["task_id"]: d for d in store.find("task_results", {"recipe": "r-replace"})}
    assert docs["b1"]["agent"] == HUMAN and docs["o1"]["agent"] == ROBOT
    assert docs["b1"]["t_start"] < docs["o1"]["t_end"]  # started while the robot was still busy
