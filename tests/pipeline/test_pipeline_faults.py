"""Faults in the middle of the mosaic plan: the task manager or the dispatcher killed with
SIGKILL and restarted (as the supervisor would), the store down for 30 s. The plan completes
and every result is stored exactly once."""
from __future__ import annotations

import os
import signal
import time

import pytest

from harness import wait_port, wait_until
from support.pipeline import (SCRIPTED_ALIVE, EventLog, check_results, import_properties, mosaic_plan, start_pipeline,
                              submit, wait_alive)
from services.runtime.bus import Bus
from services.runtime.store import Store

# Each task takes 0.15 s: the plan lasts about 2 s, long enough to hit it in the middle.
SLOW = {"SCRIPTED_DEFAULT": "0.15"}


@pytest.fixture
def pipeline(start, stack_env, cfg, tmp_path):
    env = {**stack_env, "HRC_DATA_DIR": str(tmp_path / "hrc"), "HRC_DISPATCHER_ACK_TIMEOUT": "1.0"}
    import_properties(env)
    procs = start_pipeline(start, env, SLOW)
    with Bus(cfg, "operator") as bus, Store(cfg) as store:
        events = EventLog(bus)
        wait_alive(bus, ["dispatcher", "task_manager", *SCRIPTED_ALIVE])
        yield bus, store, events, procs


def results_so_far(store, recipe):
    return store.count("task_results", {"recipe": recipe})


@pytest.mark.parametrize("victim", ["task_manager", "dispatcher"])
def test_kill9_mid_plan_then_restart_completes_exactly_once(pipeline, victim):
    bus, store, events, procs = pipeline
    plan = mosaic_plan(f"kill-{victim}")
    submit(bus, plan)
    wait_until(lambda: results_so_far(store, plan["recipe"]) >= 6, 20, what="plan under way")
    procs[victim].kill9()
    time.sleep(0.5)  # the supervisor's first backoff
    procs[victim].start()
    assert events.wait_for(plan["recipe"], timeout=60)["event"] == "finished"
    docs = check_results(store, plan)
    assert len(docs) == 24


def test_store_down_30s_mid_plan_loses_nothing(pipeline, docstore):
    bus, store, events, procs = pipeline
    plan = mosaic_plan("store-down")
    submit(bus, plan)
    wait_until(lambda: results_so_far(store, plan["recipe"]) >= 4, 20, what="plan under way")
    docstore["proc"].stop()
    t_down = time.monotonic()
    try:
        # The cell keeps working: results go to the task manager's outbox meanwhile.
        ev = events.wait_for(plan["recipe"], timeout=40)
        assert ev["event"] == "finished"
        time.sleep(max(0.0, 30 - (time.monotonic() - t_down)))
    finally:
        docstore["proc"].start()
        wait_port(docstore["port"], docstore["proc"].p)
    wait_until(lambda: results_so_far(store, plan["recipe"]) == 24, 30, 0.2, what="outbox flushed")
    time.sleep(1.5)  # a second flush must not store anything twice
    assert len(check_results(store, plan)) == 24
    wait_until(lambda: store.find("plan_runs", {"recipe": plan["recipe"]})[0]["status"] == "finished", 15,
               what="plan run state written after the store returned")


def test_dispatcher_killed_right_after_accepting_a_plan(pipeline):
    """An accepted plan is in the store before the reply: killed at once, it is still resumed."""
    bus, store, events, procs = pipeline
    plan = mosaic_plan("kill-at-once")
    submit(bus, plan)
    procs["dispatcher"].kill9()
    time.sleep(0.5)
    procs["dispatcher"].start()
    assert events.wait_for(plan["recipe"], timeout=60)["event"] == "finished"
    assert len(check_results(store, plan)) == 24


def test_task_manager_killed_between_journal_and_store_write(pipeline, docstore):
    """A result is durable in the task manager's journal before the store has it: with the store
    paused, finished tasks wait in the journal; killed -9 then and restarted, the task manager
    stores each of them once, and the plan completes."""
    bus, store, events, procs = pipeline
    plan = mosaic_plan("kill-before-store")
    submit(bus, plan)
    wait_until(lambda: results_so_far(store, plan["recipe"]) >= 4, 20, what="plan under way")

    def finished_tasks() -> int:
        events.wait_for(plan["recipe"], kinds=("task_finished",), timeout=5)  # takes in what came
        return sum(e["event"] == "task_finished" and e["recipe"] == plan["recipe"] for e in events.events)

    os.killpg(docstore["proc"].pid, signal.SIGSTOP)
    try:
        # tasks go on finishing meanwhile: their results reach the journal, not the store
        paused_at = finished_tasks()
        wait_until(lambda: finished_tasks() >= paused_at + 2, 20, what="tasks finished with the store paused")
        procs["task_manager"].kill9()
        procs["task_manager"].start()
    finally:
        os.killpg(docstore["proc"].pid, signal.SIGCONT)
    assert events.wait_for(plan["recipe"], timeout=90)["event"] == "finished"
    assert len(check_results(store, plan)) == 24
