"""The pipeline on the simulated cell: the robot executor service runs the pybullet cell and
plays the simulated human for the HMI in simulation mode. Results carry sim-time stamps and no
messaging latency leaks into them."""
from __future__ import annotations

import sys
import time

import pytest

from harness import free_port, wait_port
from support.pipeline import HMI, EventLog, check_results, import_properties, mosaic_plan, submit, wait_alive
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
    reply = bus.request(bus.key("executor", "render"), {"width": 320, "height": 200}, timeout=30)
    assert base64.b64decode(reply["data"]).startswith(b"\x89PNG")


def test_a_second_plan_resets_the_cell(simcell):
    bus, store, events = simcell
    for recipe in ("sim-a", "sim-b"):
        submit(bus, mosaic_plan(recipe))
        assert events.wait_for(recipe, timeout=120)["event"] == "finished"
    assert store.count("task_results", {"recipe": "sim-b", "outcome": 1}) == 24
