"""kill -9 while a goal is current: the restarted HMI shows it again (the open page
reconnects by itself) and still re-answers finished goal_ids with the same result."""
from __future__ import annotations

import json
import time

from playwright.sync_api import expect
from support.pipeline import HUMAN as AGENT
from services.runtime import contract

PIN = "482916"


def test_kill9_keeps_current_goal_queue_and_finished_results(hmi, probe, page, make_goal):
    h = hmi()
    result_key = h.goal_key("result")
    probe.listen(contract.EXECUTOR_RESULT, agent=AGENT)
    api = h.client(PIN)

    page.goto(h.url)
    page.fill("#pin", PIN)
    page.click("#login-submit")
    expect(page.locator("#app")).to_be_visible()

    probe.publish(h.goal_key(), make_goal("k-1"), "executor_goal")
    expect(page.locator("#task-name")).to_have_text("pick_white_box")
    assert api.post("/api/done", json={"goal_id": "k-1"}).status_code == 200
    r1 = probe.wait(result_key, lambda m: m["goal_id"] == "k-1")
    probe.publish(h.goal_key(), make_goal("k-2", "pick_blue_box", duration_planned=20.0), "executor_goal")
    probe.publish(h.goal_key(), make_goal("k-3", "pick_green_box"), "executor_goal")
    expect(page.locator("#task-name")).to_have_text("pick_blue_box")
    expect(page.locator("#next-list li")).to_have_count(1)
    before = h.state()["current"]
    api.close()

    h.kill9()
    expect(page.locator("#conn")).to_have_attribute("data-state", "connecting")
    time.sleep(0.5)
    h.launch()

    # the same page, without reload or PIN, shows the same goal with its original start time
    expect(page.locator("#conn")).to_have_attribute("data-state", "live", timeout=15_000)
    expect(page.locator("#login")).to_be_hidden()
    expect(page.locator("#task-name")).to_have_text("pick_blue_box")
    expect(page.locator("#next-list li")).to_have_count(1)
    after = h.state()["current"]
    assert after["goal_id"] == "k-2" and after["t_start"] == before["t_start"]
    assert [n["goal_id"] for n in h.state()["next"]] == ["k-3"]

    # the task manager re-sends after its own restart: the finished goal gets the same result,
    # the current one stays current (no result), and Done still measures from the first receipt
    probe.publish(h.goal_key(), make_goal("k-1"), "executor_goal")
    assert probe.wait(result_key, lambda m: m["goal_id"] == "k-1", count=2) == r1
    probe.publish(h.goal_key(), make_goal("k-2", "pick_blue_box", duration_planned=20.0), "executor_goal")
    page.click("#done")
    r2 = probe.wait(result_key, lambda m: m["goal_id"] == "k-2")
    assert r2["outcome"] == 1 and r2["t_start"] == before["t_start"] < r2["t_end"]
    expect(page.locator("#task-name")).to_have_text("pick_green_box")
    assert [m["goal_id"] for m in probe.seen(result_key)] == ["k-1", "k-1", "k-2"]


def test_state_file_is_replaced_atomically_and_a_corrupt_one_is_set_aside(tmp_path):
    from services.hmi.durable import State, StateFile
    from services.runtime.executor import Job

    f = StateFile(tmp_path / "hmi" / "c-a.json")
    assert f.load().current == {}  # no file yet: empty state
    s = State(current={"a": Job("a", {"goal_id": "g", "name": "n", "agent": "a", "type": "t"}, 12.5)})
    s.remember({"goal_id": "old", "outcome": 1, "t_start": 1.0, "t_end": 2.0})
    f.save(s)
    back = f.load()
    assert back.current["a"].goal["goal_id"] == "g" and back.current["a"].t_start == 12.5
    assert back.finished["old"]["t_end"] == 2.0
    assert sorted(p.name for p in f.path.parent.iterdir()) == ["c-a.json"]  # no temp file left behind
    f.path.write_text('{"format": 2, "current": {"a": {"goal": 5}}')
    assert f.load().current == {}
    assert (f.path.parent / "c-a.corrupt").exists() and not f.path.exists()


def test_a_state_file_of_the_earlier_format_is_read(tmp_path):
    from services.hmi.durable import StateFile

    f = StateFile(tmp_path / "c-a.json")
    goal = {"goal_id": "g", "name": "n", "agent": "a", "type": "t"}
    f.path.write_text(json.dumps({"format": 1, "current": {"goal": goal, "t_start": 3.0, "progress": 0.5},
                                  "queue": [{"goal": {**goal, "goal_id": "q"}, "t_start": 4.0}],
                                  "finished": [["old", {"goal_id": "old", "outcome": 1, "t_start": 1, "t_end": 2}]],
                                  "last": {"goal_id": "old"}}))
    back = f.load()
    assert back.current["a"].goal_id == "g" and back.current["a"].data["progress"] == 0.5
    assert [j.goal_id for j in back.waiting["a"]] == ["q"] and "old" in back.finished and back.last == {"goal_id": "old"}
