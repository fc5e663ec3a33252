"""One set of service processes serving several cells (HRC_CELLS): plans running in every cell
at once, each result stored once and in its own cell, statistics per cell."""
from __future__ import annotations

import random
import sys
import threading

from harness import wait_until
from services.hrc.experiment import goal_task_properties, run_random_plans
from services.runtime.bus import Bus
from services.runtime.config import RuntimeConfig
from services.runtime.store import Store
from support.pipeline import SCRIPTED, SCRIPTED_ALIVE

CELLS = ["cella", "cellb", "cellc"]
PLANS_PER_CELL = 2


def test_three_cells_one_stack(start, stack_env, tmp_path):
    env = {**stack_env, "HRC_CELLS": ",".join(CELLS), "HRC_DATA_DIR": str(tmp_path / "hrc")}
    for name in ("dispatcher", "task_manager", "statistics"):
        start([sys.executable, "-m", f"services.{name}"], env, name)
    start(SCRIPTED, {**env, "SCRIPTED_AGENTS": "ur5_on_guide,human_right_arm", "SCRIPTED_DEFAULT": "0.01"}, "exec")
    cfgs = {c: RuntimeConfig.from_env({**stack_env, "HRC_CELL": c}) for c in CELLS}
    for c, cfg in cfgs.items():
        with Store(cfg) as store:
            store.ensure_indexes()
            for p in goal_task_properties():
                store.upsert("task_properties", p)
    failures = []

    def run_cell(cell: str) -> None:
        try:
            with Bus(cfgs[cell], "operator") as bus:
                wait_until(lambda: {"dispatcher", "task_manager", "statistics", *SCRIPTED_ALIVE}
                           <= bus.alive_services(0.5), 30, what=f"{cell} alive")
                run_random_plans(bus, random.Random(cell), f"{cell}-plan", PLANS_PER_CELL, 120)
        except Exception as exc:  # reported below, with the cell
            failures.append((cell, exc))

    threads = [threading.Thread(target=run_cell, args=(c,)) for c in CELLS]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failures, failures
    for cell, cfg in cfgs.items():
        with Store(cfg) as store:
            results = store.find("task_results")
            assert len(results) == 24 * PLANS_PER_CELL
            assert {r["recipe"].split("-plan-")[0] for r in results} == {cell}  # none from another cell
            assert len({r["idempotency_key"] for r in results}) == len(results)
            wait_until(lambda: sum(d["counter"] for d in store.find("task_durations")) == 24 * PLANS_PER_CELL, 20,
                       what=f"statistics of {cell}")
