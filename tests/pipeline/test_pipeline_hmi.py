"""The whole pipeline with the HMI as the human's executor: in simulation mode for the mosaic
plan, and with an operator clicking "Done" in a real headless Chromium."""
from __future__ import annotations

import sys

import pytest
from playwright.sync_api import expect

from harness import free_port, wait_port
from support.pipeline import (HMI, HUMAN, ROBOT, SCRIPTED, EventLog, check_results, import_properties, mosaic_plan,
                              submit, wait_alive)
from services.runtime.bus import Bus
from services.runtime.store import Store

PIN = "246810"


def start_cell(start, env, hmi_mode: str):
    hmi_port = free_port()
    start([sys.executable, "-m", "services.dispatcher"], env, "dispatcher")
    start([sys.executable, "-m", "services.task_manager"], env, "task_manager")
    hmi = start([sys.executable, "-m", "services.hmi"],
                {**env, "HRC_HMI_PORT": str(hmi_port), "HRC_HMI_PIN": PIN, "HRC_HMI_MODE": hmi_mode}, "hmi")
    start(SCRIPTED, {**env, "SCRIPTED_AGENTS": ROBOT, "SCRIPTED_DEFAULT": "0.03"}, "robot")
    if hmi_mode == "simulation":  # the simulated human: the same protocol under sim/<agent>
        start(SCRIPTED, {**env, "SCRIPTED_AGENTS": HUMAN, "SCRIPTED_PREFIX": "sim", "SCRIPTED_DEFAULT": "0.03"},
              "human")
    wait_port(hmi_port, hmi.p)
    return f"http://127.0.0.1:{hmi_port}"


@pytest.fixture
def cell(start, stack_env, cfg, tmp_path):
    env = {**stack_env, "HRC_DATA_DIR": str(tmp_path / "hrc")}
    import_properties(env)
    with Bus(cfg, "operator") as bus, Store(cfg) as store:
        yield env, bus, store, EventLog(bus)


def test_mosaic_plan_with_the_hmi_in_simulation_mode(cell, start):
    env, bus, store, events = cell
    start_cell(start, env, "simulation")
    wait_alive(bus, ["dispatcher", "task_manager", HMI, "executor"])
    plan = mosaic_plan("mosaic-hmi")
    submit(bus, plan)
    assert events.wait_for("mosaic-hmi", timeout=90)["event"] == "finished"
    docs = check_results(store, plan)
    assert sum(d["agent"] == HUMAN for d in docs) == sum(t["agent"] == HUMAN for t in plan["tasks"])


def test_operator_clicks_done_and_the_dispatcher_moves_on(cell, start, page):
    env, bus, store, events = cell
    url = start_cell(start, env, "operator")
    wait_alive(bus, ["dispatcher", "task_manager", HMI, "executor"])
    plan = {"recipe": "operator-run", "tasks": [
        {"id": "w1", "name": "pick_white_box", "agent": HUMAN},
        {"id": "o1", "name": "pick_orange_box", "agent": ROBOT, "precedence": ["w1"]},
        {"id": "w2", "name": "place_white_box", "agent": HUMAN, "precedence": ["w1"]}]}
    page.goto(url)
    page.fill("#pin", "000000")
    page.click("#login-submit")
    expect(page.locator("#login-error")).to_contain_text("Wrong PIN")
    page.fill("#pin", PIN)
    page.click("#login-submit")
    expect(page.locator("#app")).to_be_visible()
    submit(bus, plan)
    expect(page.locator("body")).to_contain_text("pick white box", ignore_case=True)
    assert store.count("task_results", {"recipe": "operator-run"}) == 0  # the robot waits for the human
    page.get_by_role("button", name="Done").click()
    events.wait_for("operator-run", kinds=("task_finished",), timeout=10)
    expect(page.locator("body")).to_contain_text("place white box", ignore_case=True)
    page.get_by_role("button", name="Done").click()
    assert events.wait_for("operator-run", timeout=20)["event"] == "finished"
    docs = {d["task_id"]: d for d in store.find("task_results", {"recipe": "operator-run"})}
    assert set(docs) == {"w1", "o1", "w2"}
    assert docs["o1"]["t_start"] >= docs["w1"]["t_end"]
