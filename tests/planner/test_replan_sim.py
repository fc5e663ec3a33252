"""Online re-planning in the simulated cell, with the loop closed. The cell's history says every task
takes half the time it takes now (the cell drifted: another operator, a slower robot program), so the
cell model the statistics service learns from it plans mosaic-24 far too short. The pybullet cell runs
the plan, the statistics service refits the cell model from the run's results while it runs, and the
planner re-plans the running plan with the model as it is then; the run completes with every task once."""
from __future__ import annotations

import sys

import pytest

from harness import free_port, wait_port, wait_until
from planner.planner_service_lib import goal_yaml
from support.pipeline import EventLog, import_properties, wait_alive
from services.clients import DispatcherClient, PlannerClient
from services.runtime import store as st
from services.runtime.access import OPERATOR, hmi_identity
from services.runtime.bus import Bus
from services.runtime.collections import task_results
from services.runtime.store import Store

ROBOT, HUMAN = "ur5_on_guide", "human_right_arm"
# half of what these tasks take alone in the simulated cell (~6, 6, 5.3, 4.7 s; human ~5.4, 4.6, 6, 6 s)
OPTIMISTIC = {(ROBOT, "pick_orange_box"): 3.0, (ROBOT, "place_orange_box"): 3.0, (ROBOT, "pick_blue_box"): 2.6,
              (ROBOT, "place_blue_box_ur5_on_guide"): 2.3, (HUMAN, "pick_white_box"): 2.7,
              (HUMAN, "place_white_box"): 2.3, (HUMAN, "pick_blue_box"): 3.0,
              (HUMAN, "place_blue_box_human_right_arm"): 3.0}


def history() -> list[dict]:
    """Six executions of every task alone, at the old (half) durations."""
    docs, t = [], 1.6e9
    for k in range(6):
        for (agent, name), w in OPTIMISTIC.items():
            d = w * (1.0 + 0.03 * ((k % 3) - 1))
            docs.append({"name": name, "type": name.split("_")[0], "agent": agent, "outcome": 1,
                         "recipe": f"history-{k}", "t_start": t, "t_end": t + d})
            t += d + 1.0
    return docs


@pytest.fixture
def simcell(start, stack_env, cfg, tmp_path):
    env = {**stack_env, "HRC_DATA_DIR": str(tmp_path / "hrc")}
    import_properties(env)
    with Store(cfg) as store:
        store.ensure_indexes()
        task_results.insert(store, history())
    hmi_port = free_port()
    start([sys.executable, "-m", "services.statistics"], {**env, "HRC_STATISTICS_WRITE_INTERVAL": "0.1"}, "statistics")
    start([sys.executable, "-m", "services.planner"],
          {**env, "HRC_PLANNER_REPLAN_COOLDOWN": "3", "HRC_PLANNER_REPLAN_TIME_LIMIT": "0.3"}, "planner")
    start([sys.executable, "-m", "services.dispatcher"], env, "dispatcher")
    start([sys.executable, "-m", "services.task_manager"], env, "task_manager")
    start([sys.executable, "-m", "services.executor"], {**env, "HRC_SIM_SEED": "5", "HRC_SIM_SPEED": "4"}, "executor")
    hmi = start([sys.executable, "-m", "services.hmi"],
                {**env, "HRC_HMI_PORT": str(hmi_port), "HRC_HMI_MODE": "simulation"}, "hmi")
    wait_port(hmi_port, hmi.p)
    with Bus(cfg, OPERATOR) as bus, Store(cfg) as store:
        events = EventLog(bus)
        wait_alive(bus, ["statistics", "planner", "dispatcher", "task_manager", "executor", hmi_identity(HUMAN)],
                   timeout=60)
        wait_until(lambda: store.count(st.CELL_MODEL) == 8, 30, what="cell model of the history")
        yield bus, store, events


def test_replanning_in_the_simulated_cell_uses_the_model_learned_meanwhile(simcell):
    bus, store, events = simcell
    plan = PlannerClient(bus).solve({"goal": goal_yaml(), "mode": "synergy", "time_limit": 2, "replan": True,
                                     "model": "cell_model"})
    assert plan["planner"]["model"] == {"source": "cell_model", "results": 48}
    planned_end = plan["planner"]["predicted_makespan"]
    before = {(d["agent"], d["name"]): d["nominal"] for d in store.find(st.CELL_MODEL)}
    recipe = "replan-sim"
    dispatcher = DispatcherClient(bus)
    reply = dispatcher.submit({**plan, "recipe": recipe})
    assert reply["accepted"]
    assert events.wait_for(recipe, timeout=300)["event"] == "finished"
    replans = [e for e in events.events if e["recipe"] == recipe and e["event"] == "replanned"]
    run = dispatcher.status(recipe)
    report = run["plan"]["planner"]
    assert replans and report["replans"] >= 1 and report["source"] == "replan"
    # the re-plan read the cell model the statistics service had refitted with this run's results
    assert report["model"]["source"] == "cell_model" and report["model"]["results"] > 48
    assert "prediction" not in report  # the first plan's prediction is not carried over
    docs = store.find(st.TASK_RESULTS, {"recipe": recipe})
    assert len(docs) == 24 and len({d["task_id"] for d in docs}) == 24 and all(d["outcome"] == 1 for d in docs)
    executed = max(d["t_end"] for d in docs) - min(d["t_start"] for d in docs)
    print(f"planned {planned_end:.1f} s from the optimistic model, executed {executed:.1f} s, "
          f"{report['replans']} re-plan(s), last with the model of {report['model']['results']} results")
    assert executed > 1.3 * planned_end  # the model really was wrong
    # and the loop goes on: the stored cell model now has the whole run, and every nominal duration grew
    model = wait_until(lambda: (lambda d: d if d and d[0]["results"] == 72 else None)(store.find(st.CELL_MODEL)), 20,
                       what="cell model with the run")
    assert all(d["nominal"] > before[(d["agent"], d["name"])] for d in model)
