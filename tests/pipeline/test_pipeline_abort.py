"""The end of an aborted run: what the tasks still running answer to their cancel, which comes
after the end, decides nothing (found by hrc chaos). Its own file: tests/pipeline/test_pipeline.py
stays as issue 16 left it."""
from __future__ import annotations

import pytest

from harness import wait_until
from support.pipeline import HUMAN, ROBOT, SCRIPTED_ALIVE, EventLog, import_properties, start_pipeline, submit, wait_alive
from services.runtime.bus import Bus


@pytest.fixture
def pipeline(start, stack_env, cfg, tmp_path):
    env = {**stack_env, "HRC_DATA_DIR": str(tmp_path / "hrc")}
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
    wait_alive(bus, ["scripted_executor"])
    submit(bus, {"recipe": "r-first", "tasks": [{"id": "r1", "name": "pick_orange_box", "agent": ROBOT},
                                                {"id": "h1", "name": "pick_white_box", "agent": HUMAN}]})
    ev = events.wait_for("r-first")
    assert ev["event"] == "aborted" and ev["reason"] == "task r1 failed: scripted failure", ev

    def status():
        return bus.request(bus.key("dispatcher", "command"), {"recipe": "r-first", "command": "status"})

    run = wait_until(lambda: (r := status())["tasks"]["h1"]["status"] == "failed" and r, 10,
                     what="the cancelled task's answer heard")
    assert run["status"] == "aborted" and run["reason"] == "task r1 failed: scripted failure", run
    events.wait_for("r-first")  # takes in every event heard so far
    assert [e["event"] for e in events.events if e["recipe"] == "r-first"].count("aborted") == 1
