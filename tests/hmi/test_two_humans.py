"""Two humans in one plan, one HMI each (its own identity and liveliness token, PIN, port and
session cookie), operated in one real headless Chromium: each page shows only its own human's
tasks, a PIN opens only its own page, and the plan finishes."""
from __future__ import annotations

import sys

import httpx
from playwright.sync_api import expect

from harness import HUMANS, free_port, wait_port
from services.runtime import store as st
from services.runtime.access import hmi_identity
from support.pipeline import ROBOT, SCRIPTED, EventLog, submit, wait_alive

A, B = HUMANS
PINS = {A: "271828", B: "314159"}
# Each human has tasks of its own names, so what a page shows tells whose task it is.
TASKS = {A: ("pick_white_box", "place_white_box"), B: ("pick_blue_box", "place_blue_box")}


def properties() -> list[dict]:
    docs = [{"name": name, "type": name.split("_")[0], "agent": [human], "goal": [name.split("_", 1)[1]],
             "description": f"{name.replace('_', ' ')} ({human})"} for human, names in TASKS.items() for name in names]
    return docs + [{"name": "pick_orange_box", "type": "pick", "agent": [ROBOT], "goal": ["orange_box"]}]


def test_two_humans_two_hmis_one_plan(start, stack_env, cfg, tmp_path, browser):
    env = {**stack_env, "HRC_DATA_DIR": str(tmp_path / "hrc"), "HRC_HMI_REFRESH_S": "0.5"}  # one data dir for both
    with st.Store(cfg) as store:
        store.ensure_indexes()
        for p in properties():
            store.upsert(st.TASK_PROPERTIES, p)
    start([sys.executable, "-m", "services.dispatcher"], env, "dispatcher")
    start([sys.executable, "-m", "services.task_manager"], env, "task_manager")
    start(SCRIPTED, {**env, "SCRIPTED_AGENTS": ROBOT, "SCRIPTED_DEFAULT": "0.05"}, "robot")
    urls = {}
    for human in HUMANS:
        port = free_port()
        proc = start([sys.executable, "-m", "services.hmi"],
                     {**env, "HRC_HMI_AGENT": human, "HRC_HMI_PORT": str(port), "HRC_HMI_PIN": PINS[human]}, f"hmi-{human}")
        wait_port(port, proc.p)
        urls[human] = f"http://127.0.0.1:{port}"

    from services.runtime.bus import Bus

    with Bus(cfg, "operator") as bus, st.Store(cfg) as store:
        events = EventLog(bus)
        wait_alive(bus, ["dispatcher", "task_manager", "executor", *map(hmi_identity, HUMANS)], 30)

        # One browser, one cookie jar, one page per human: each HMI its own session cookie.
        context = browser.new_context(viewport={"width": 1194, "height": 834})
        context.set_default_timeout(15_000)
        pages = {}
        for human in HUMANS:
            page = context.new_page()
            page.goto(urls[human])
            other = B if human == A else A
            page.fill("#pin", PINS[other])  # the other human's PIN does not open this page
            page.click("#login-submit")
            expect(page.locator("#login-error")).to_contain_text("Wrong PIN")
            page.fill("#pin", PINS[human])
            page.click("#login-submit")
            expect(page.locator("#app")).to_be_visible()
            expect(page.locator("#agent")).to_contain_text(human.replace("_", " "), ignore_case=True)
            pages[human] = page
        for human in HUMANS:  # logging into the second did not log out of the first
            expect(pages[human].locator("#conn")).to_have_attribute("data-state", "live")
        with httpx.Client(base_url=urls[A], timeout=10, headers={"Authorization": f"Bearer {PINS[B]}"}) as c:
            assert c.get("/api/state").status_code == 401

        plan = {"recipe": "two-humans", "tasks": [
            {"id": "a1", "name": TASKS[A][0], "agent": A},
            {"id": "b1", "name": TASKS[B][0], "agent": B},
            {"id": "r1", "name": "pick_orange_box", "agent": ROBOT, "precedence": ["a1", "b1"]},
            {"id": "a2", "name": TASKS[A][1], "agent": A, "precedence": ["r1"]},
            {"id": "b2", "name": TASKS[B][1], "agent": B, "precedence": ["r1"]}]}
        submit(bus, plan)
        for step in (0, 1):
            for human in (B, A):  # B finishes first in the first step
                page, other = pages[human], B if human == A else A
                expect(page.locator("#task-name")).to_have_text(TASKS[human][step])
                if step == 0:  # the next task listed is its own second task, never the other human's
                    expect(page.locator("#next-list li")).to_have_count(1)
                    expect(page.locator("#next-list li").first).to_have_attribute("data-name", TASKS[human][1])
                body = page.locator("body").inner_text()
                assert not any(name.replace("_", " ") in body.lower() or name in body for name in TASKS[other]), (
                    human, body)
                page.click("#done")
                expect(page.locator("#last")).to_contain_text("done")
            if step == 0:
                events.wait_for("two-humans", kinds=("task_finished",), timeout=10)
        end = events.wait_for("two-humans", timeout=30)
        assert end["event"] == "finished", end
        for human in HUMANS:
            expect(pages[human].locator("#idle")).to_be_visible()
        context.close()
        docs = {d["task_id"]: d for d in store.find(st.TASK_RESULTS, {"recipe": "two-humans"})}
        assert {t: d["agent"] for t, d in docs.items()} == {"a1": A, "b1": B, "r1": ROBOT, "a2": A, "b2": B}
        assert all(d["outcome"] == 1 for d in docs.values())
        assert docs["r1"]["t_start"] >= max(docs["a1"]["t_end"], docs["b1"]["t_end"])
