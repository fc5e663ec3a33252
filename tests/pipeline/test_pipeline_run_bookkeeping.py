"""The dispatcher's bookkeeping of a run's end, as hrc chaos found it wanting: what the tasks
still running answer to the cancel of an aborted run decides nothing, and a run accepted just
after another ended stays listed as running, so a restarted dispatcher resumes it. In a file of
their own: tests/pipeline/test_pipeline.py stays as issue 16 left it."""
from __future__ import annotations

import time

import pytest

from harness import wait_until
from support.pipeline import HUMAN, ROBOT, SCRIPTED_ALIVE, EventLog, import_properties, start_pipeline, submit, wait_alive
from services.clients import DispatcherClient
from services.runtime.bus import Bus
from services.runtime.collections import cell_state
from services.runtime.store import Store

PERSIST = 1.5  # s the dispatcher coalesces its writes over: long, so that a plan fits in the window


@pytest.fixture
def pipeline(start, stack_env, cfg, tmp_path):
    env = {**stack_env, "HRC_DATA_DIR": str(tmp_path / "hrc"), "HRC_DISPATCHER_PERSIST_INTERVAL": str(PERSIST)}
    import_properties(env)
    procs = start_pipeline(start, env, {"SCRIPTED_DEFAULT": "0.02"})
    with Bus(cfg, "operator") as bus:
        events = EventLog(bus)
        wait_alive(bus, ["dispatcher", "task_manager", *SCRIPTED_ALIVE])
        yield bus, events, procs


def test_an_aborted_run_keeps_the_reason_of_the_failure_that_ended_it(pipeline, start):
    """The tasks still running when a run aborts are cancelled, and their answer (failed: plan
    aborted) comes after the end: it must not end the run a second time with itself as the
    reason (chaos saw "task r2_pick_orange_box failed: plan aborted")."""
    bus, events, procs = pipeline
    procs["executor"].stop()
    start(procs["executor"].argv, {**procs["executor"].env, "SCRIPTED_FAIL": '["r-first/r1/0"]',
                                   "SCRIPTED_DURATIONS": '{"pick_orange_box": 0.3, "pick_white_box": 5}'}, "first")
    wait_alive(bus, SCRIPTED_ALIVE)
    submit(bus, {"recipe": "r-first", "tasks": [{"id": "r1", "name": "pick_orange_box", "agent": ROBOT},
                                                {"id": "h1", "name": "pick_white_box", "agent": HUMAN}]})
    ev = events.wait_for("r-first")
    assert ev["event"] == "aborted" and ev["reason"] == "task r1 failed: scripted failure", ev

    def status():
        return DispatcherClient(bus).status("r-first")

    run = wait_until(lambda: (r := status())["tasks"]["h1"]["status"] == "failed" and r, 10,
                     what="the cancelled task's answer heard")
    assert run["status"] == "aborted" and run["reason"] == "task r1 failed: scripted failure", run
    events.wait_for("r-first")  # takes in every event heard so far
    assert [e["event"] for e in events.events if e["recipe"] == "r-first"].count("aborted") == 1


def test_a_run_accepted_just_after_another_ended_is_resumed_by_a_restarted_dispatcher(pipeline, start, cfg):
    """The list of running runs written behind at the first run's end ([]) landed after the one
    the second run's acceptance wrote ([second]): the second run, unlisted, was never resumed after
    a kill -9 of the dispatcher and its campaign waited for it forever."""
    bus, events, procs = pipeline
    procs["executor"].stop()
    start(procs["executor"].argv, {**procs["executor"].env, "SCRIPTED_DURATIONS": '{"pick_white_box": 8}'}, "slow")
    wait_alive(bus, SCRIPTED_ALIVE)
    submit(bus, {"recipe": "r-short", "tasks": [{"id": "r1", "name": "pick_orange_box", "agent": ROBOT}]})
    assert events.wait_for("r-short")["event"] == "finished"
    submit(bus, {"recipe": "r-next", "tasks": [{"id": "h1", "name": "pick_white_box", "agent": HUMAN}]})
    time.sleep(2 * PERSIST + 0.5)  # every write behind done
    with Store(cfg) as store:
        assert cell_state.get(store)["running"] == ["r-next"]
    procs["dispatcher"].kill9()
    procs["dispatcher"].start()
    assert events.wait_for("r-next", timeout=60)["event"] == "finished"


def test_a_run_that_ended_is_unlisted_only_once_its_end_is_stored(pipeline, start, cfg):
    """A run aborted, the next one accepted and the dispatcher killed, all within the write-behind
    window: the next run's acceptance had unlisted the aborted run before its end was stored, so
    the store showed it running for ever, all its tasks pending. Now it stays listed until then,
    and the restarted dispatcher resumes it to its end again."""
    bus, events, procs = pipeline
    procs["executor"].stop()
    start(procs["executor"].argv, {**procs["executor"].env, "SCRIPTED_FAIL": '["r-aborts/r1/0"]',
                                   "SCRIPTED_DURATIONS": '{"pick_white_box": 8}'}, "failing")
    wait_alive(bus, SCRIPTED_ALIVE)
    submit(bus, {"recipe": "r-aborts", "tasks": [{"id": "r1", "name": "pick_orange_box", "agent": ROBOT}]})
    assert events.wait_for("r-aborts")["event"] == "aborted"
    submit(bus, {"recipe": "r-then", "tasks": [{"id": "h1", "name": "pick_white_box", "agent": HUMAN}]})
    procs["dispatcher"].kill9()  # within PERSIST of the abort: its end is not stored yet
    procs["dispatcher"].start()
    with Store(cfg) as store:
        wait_until(lambda: (store.get("plan_runs", "r-aborts") or {}).get("status") == "aborted", 30,
                   what="the aborted run's end stored")
        assert store.get("plan_runs", "r-aborts")["reason"] == "task r1 failed: scripted failure"
    assert events.wait_for("r-then", timeout=60)["event"] == "finished"
