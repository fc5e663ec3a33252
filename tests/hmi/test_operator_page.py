"""The operator's page in a real headless Chromium against a real HMI process: PIN, live
task, Done, Problem, next tasks from the plan run in the store."""
from __future__ import annotations

import os
import time

import httpx
from playwright.sync_api import expect

from harness import REPO
from services.runtime import store as st

RECIPE = "run-hmi-1"


def plan_run(cell_tasks: dict[str, str]) -> dict:
    tasks = [
        {"id": "t1", "name": "pick_white_box", "agent": "human_right_arm", "duration_planned": 12.0},
        {"id": "r1", "name": "pick_orange_box", "agent": "ur5_on_guide", "duration_planned": 9.0},
        {"id": "t2", "name": "pick_blue_box", "agent": "human_right_arm", "duration_planned": 14.5},
        {"id": "t3", "name": "place_white_box", "agent": "human_right_arm", "duration_planned": 8.0},
        {"id": "t4", "name": "pick_green_box", "agent": "human_right_arm", "duration_planned": 11.0},
    ]
    return {"recipe": RECIPE, "status": "running", "t_start": time.time(), "updated": time.time(),
            "plan": {"recipe": RECIPE, "tasks": tasks},
            "tasks": {t["id"]: {"status": cell_tasks.get(t["id"], "pending")} for t in tasks}}


def seed_store(cfg) -> None:
    with st.Store(cfg) as store:
        store.upsert(st.PLAN_RUNS, plan_run({"t1": "running", "r1": "running", "t4": "skipped"}))
        store.upsert(st.TASK_PROPERTIES, {"name": "place_white_box", "type": "place", "agent": ["human_right_arm"],
                                          "goal": ["white_box"], "description": "Put the white box on the tray"})


def test_pin_live_task_done_next_and_problem(hmi, probe, page, cfg, make_goal, logdir):
    seed_store(cfg)
    h = hmi()
    result_key = h.goal_key("result")
    probe.listen(result_key, "executor_result")

    # -- a wrong PIN is refused, on the page and by the API
    page.goto(h.url)
    expect(page.locator("#login")).to_be_visible()
    page.fill("#pin", "000000")
    page.click("#login-submit")
    expect(page.locator("#login-error")).to_contain_text("Wrong PIN")
    expect(page.locator("#app")).to_be_hidden()
    with httpx.Client(base_url=h.url, timeout=10) as anon:
        assert anon.post("/api/login", json={"pin": "000000"}).status_code == 401
        assert anon.get("/api/state").status_code == 401
        assert anon.get("/events").status_code == 401
        assert anon.post("/api/done", json={"goal_id": "x"}).status_code == 401

    # -- the right PIN opens the page: a signed HttpOnly, SameSite=Strict session cookie
    page.fill("#pin", "482916")
    page.click("#login-submit")
    expect(page.locator("#app")).to_be_visible()
    expect(page.locator("#idle")).to_be_visible()
    cookie = next(c for c in page.context.cookies() if c["name"] == "hmi_session_human_right_arm")
    assert cookie["httpOnly"] and cookie["sameSite"] == "Strict"
    expect(page.locator("#conn")).to_have_attribute("data-state", "live")
    page.evaluate("window.__no_reload = true")

    # -- the task manager sends a goal: it appears live, with the agent's next tasks from the plan run
    t_sent = time.time()
    probe.publish(h.goal_key(), make_goal("g-1", "pick_white_box", "t1", RECIPE, duration_planned=12.0,
                                          description="Take a white box from the left bin"), "executor_goal")
    expect(page.locator("#task-name")).to_have_text("pick_white_box")
    expect(page.locator("#task-title")).to_have_text("Pick white box")
    expect(page.locator("#task-description")).to_have_text("Take a white box from the left bin")
    expect(page.locator("#planned")).to_have_text("0:12")
    names = page.locator("#next-list li")
    expect(names).to_have_count(2)  # t2, t3 pending after t1; t4 skipped; r1 is the robot's
    expect(names.nth(0)).to_have_attribute("data-name", "pick_blue_box")
    expect(names.nth(1)).to_have_attribute("data-name", "place_white_box")
    expect(names.nth(1)).to_contain_text("Put the white box on the tray")
    # the elapsed time counts live
    expect(page.locator("#elapsed")).not_to_have_text("0:00")

    # -- a second goal while one is active is queued and shown under next
    probe.publish(h.goal_key(), make_goal("g-2", "pick_blue_box", "t2", RECIPE, duration_planned=14.5),
                  "executor_goal")
    expect(names.nth(0)).to_contain_text("Assigned")
    expect(names).to_have_count(2)
    expect(page.locator("#task-name")).to_have_text("pick_white_box")

    page.mouse.move(5, 800)  # no hover highlight in the picture
    page.wait_for_timeout(400)
    shot = logdir / "hmi.png"
    page.screenshot(path=str(shot))
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    if os.environ.get("HRC_UPDATE_DOCS") == "1":
        (REPO / "docs").mkdir(exist_ok=True)
        page.screenshot(path=str(REPO / "docs" / "hmi.png"))

    # -- Done: one result with outcome 1, stamped by the server's clock
    page.click("#done")
    r1 = probe.wait(result_key, lambda m: m["goal_id"] == "g-1")
    t_after = time.time()
    assert r1["outcome"] == 1
    assert t_sent - 0.5 <= r1["t_start"] < r1["t_end"] <= t_after + 0.5
    assert r1["t_end"] - r1["t_start"] >= 1.0  # we waited for the clock to tick above
    assert r1["duration_planned"] == 12.0

    # -- the queued goal becomes current without a reload
    expect(page.locator("#task-name")).to_have_text("pick_blue_box")
    assert page.evaluate("window.__no_reload === true")
    expect(page.locator("#last")).to_contain_text("done")
    expect(names).to_have_count(1)
    expect(names.nth(0)).to_have_attribute("data-name", "place_white_box")

    # -- Problem: asks for a reason, ends the task with outcome 0 and that reason
    page.click("#problem")
    expect(page.locator("#problem-dialog")).to_be_visible()
    page.click("#problem-submit")  # no reason yet: refused on the page
    expect(page.locator("#problem-error")).to_be_visible()
    page.fill("#reason", "box fell off the table")
    page.click("#problem-submit")
    r2 = probe.wait(result_key, lambda m: m["goal_id"] == "g-2")
    assert r2["outcome"] == 0 and r2["reason"] == "box fell off the table"
    assert r2["t_start"] >= r1["t_end"] - 0.01  # a queued task's clock starts when it is shown
    expect(page.locator("#idle")).to_be_visible()
    expect(page.locator("#last")).to_contain_text("failed")
    assert page.evaluate("window.__no_reload === true")
    assert [m["goal_id"] for m in probe.seen(result_key)] == ["g-1", "g-2"]  # exactly one result each
