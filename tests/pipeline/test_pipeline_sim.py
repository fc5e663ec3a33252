"""The pipeline on the simulated cell: the robot executor service runs the pybullet cell and
plays the simulated human for the HMI in simulation mode. Results carry sim-time stamps and no
messaging latency leaks into them."""
from __future__ import annotations

import sys
import time

import pytest

from harness import free_port, wait_port
from support.pipeline import HMI, EventLog, check_results, import_properties, mosaic_plan, submit, wait_alive
from services.clients import CellClient
from services.runtime.bus import Bus
from services.runtime.store import Store

EPOCH = 1.7e9


@pytest.fixture
def simcell(start, stack_env, cfg, tmp_path):
    env = {**stack_env, "HRC_DATA_DIR": str(tmp_path / "hrc")}
    import_properties(env)
    hmi_port = free_port()
    start([sys.executable, "-m", "services.dispatcher"], env, "dispatcher")
    start([sys.executable, "-m", "services.task_manager"], env, "task_manager")
    start([sys.executable, "-m", "services.executor"], {**env, "HRC_SIM_EPOCH": str(EPOCH), "HRC_SIM_SEED": "3"}, "executor")
    hmi = start([sys.executable, "-m", "services.hmi"],
                {**env, "HRC_HMI_PORT": str(hmi_port), "HRC_HMI_MODE": "simulation"}, "hmi")
    wait_port(hmi_port, hmi.p)
    with Bus(cfg, "operator") as bus, Store(cfg) as store:
        events = EventLog(bus)
        wait_alive(bus, ["dispatcher", "task_manager", "executor", HMI], timeout=40)
        yield bus, store, events


def test_mosaic_plan_in_the_simulated_cell_without_time_leaks(simcell):
    bus, store, events = simcell
    plan = mosaic_plan("sim-mosaic")
    t0 = time.monotonic()
    submit(bus, plan)
    assert events.wait_for("sim-mosaic", timeout=120)["event"] == "finished"
    wall = time.monotonic() - t0
    docs = sorted(check_results(store, plan), key=lambda d: d["t_start"])
    assert all(d["t_start"] >= EPOCH for d in docs)  # sim-time stamps, not wall clock
    makespan = max(d["t_end"] for d in docs) - min(d["t_start"] for d in docs)
    print(f"mosaic plan: simulated makespan {makespan:.1f} s in {wall:.1f} s wall")
    assert makespan > 3 * wall  # far faster than real time even with messaging
    # Same-agent successors whose only predecessor is their own agent's task start exactly
    # when the previous task ended: zero gap in sim time, whatever the messaging latency.
    by_id = {d["task_id"]: d for d in docs}
    for agent in {t["agent"] for t in plan["tasks"]}:
        mine = [t for t in plan["tasks"] if t["agent"] == agent]
        for prev, nxt in zip(mine, mine[1:]):
            gap = by_id[nxt["id"]]["t_start"] - by_id[prev["id"]]["t_end"]
            assert abs(gap) < 1e-6, (agent, prev["id"], nxt["id"], gap)
    durations = [d["t_end"] - d["t_start"] for d in docs]
    # Plausible task times: none instant, none anywhere near the 120 s task timeout (a robot task
    # the human's blue work holds in protective stops takes 20-30 s in this cell).
    assert 2.0 < min(durations) and max(durations) < 60.0


def test_the_cell_renders_on_demand(simcell):
    import base64
    bus, _, _ = simcell
    reply = CellClient(bus).render(320, 200)
    assert base64.b64decode(reply["data"]).startswith(b"\x89PNG")


def test_a_second_plan_resets_the_cell(simcell):
    bus, store, events = simcell
    for recipe in ("sim-a", "sim-b"):
        submit(bus, mosaic_plan(recipe))
        assert events.wait_for(recipe, timeout=120)["event"] == "finished"
    assert store.count("task_results", {"recipe": "sim-b", "outcome": 1}) == 24


def test_a_task_that_waits_for_the_other_agent_starts_when_that_task_ends(simcell):
    # The human waits for the robot twice: from the start, and after its first cube. Each task must
    # start in sim time exactly when the last of its predecessors (its own agent's previous task
    # and the task it waits for) ended: the goal the robot's end releases travels dispatcher ->
    # HMI -> simulated human while the robot's next goal goes straight to the cell, and the cell,
    # hundreds of times faster than real time, must not run on meanwhile (it did: 5.7 s late).
    bus, store, events = simcell
    robot, human = "ur5_on_guide", "human_right_arm"
    plan = {"recipe": "sim-waits", "tasks": [
        {"id": "r1", "name": "pick_orange_box", "agent": robot, "precedence": []},
        {"id": "r2", "name": "place_orange_box", "agent": robot, "precedence": ["r1"]},
        {"id": "r3", "name": "pick_orange_box", "agent": robot, "precedence": []},
        {"id": "r4", "name": "place_orange_box", "agent": robot, "precedence": ["r3"]},
        {"id": "h1", "name": "pick_white_box", "agent": human, "precedence": ["r1"]},
        {"id": "h2", "name": "place_white_box", "agent": human, "precedence": ["h1"]},
        {"id": "h3", "name": "pick_white_box", "agent": human, "precedence": ["r3"]},
        {"id": "h4", "name": "place_white_box", "agent": human, "precedence": ["h3"]},
    ]}
    submit(bus, plan)
    assert events.wait_for("sim-waits", timeout=120)["event"] == "finished"
    by_id = {d["task_id"]: d for d in check_results(store, plan)}
    t0 = min(d["t_start"] for d in by_id.values())
    for agent in (robot, human):
        mine = [t for t in plan["tasks"] if t["agent"] == agent]
        for k, t in enumerate(mine):
            ends = [by_id[p]["t_end"] for p in t["precedence"]] + ([by_id[mine[k - 1]["id"]]["t_end"]] if k else [t0])
            assert by_id[t["id"]]["t_start"] == pytest.approx(max(ends), abs=1e-6), t["id"]
    # the human did wait: its first task began when the robot's first ended, not at the start
    assert by_id["h1"]["t_start"] == pytest.approx(by_id["r1"]["t_end"], abs=1e-6) and by_id["h1"]["t_start"] > t0 + 2
