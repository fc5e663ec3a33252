"""The store's hot operations as the results grow: each operation's p50 and p99 with 1 000,
10 000 and 100 000 results stored (and a plan run per 24 results), on the embedded docstore.

The operations are the ones done per task, per result, per plan run, per request of the
operator's page and of the synergy matrix, and at a service's start, each as the service does it:

    .venv/bin/python bench/bench_store_growth.py [--sizes 1000,10000,100000] [--repeat 200]

Prints a table and, per operation, its cost at the largest size over its cost at the smallest;
exits 1 if one is more than 2x (the flat-cost target).
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import Callable

import numpy as np

from benchlib import bench_stack, preload
from services.hmi.nexttasks import pending_tasks
from services.runtime.collections import cell_state, plan_runs, task_durations, task_properties, task_results, task_synergies
from services.runtime.store import Store

CELL = "growth"
ROBOT, HUMAN = "ur5_on_guide", "human_right_arm"


def seed_small_collections(store: Store) -> None:
    """What a learned cell has besides results: task properties, durations, synergies."""
    names = {ROBOT: ["pick_orange_box", "place_orange_box", "pick_blue_box", "place_blue_box_ur5_on_guide"],
             HUMAN: ["pick_white_box", "place_white_box", "pick_blue_box", "place_blue_box_human_right_arm"]}
    durations, synergies = [], []
    for agent, tasks in names.items():
        other = HUMAN if agent == ROBOT else ROBOT
        for name in tasks:
            task_properties.put(store, {"name": name, "type": name.split("_")[0], "agent": [agent], "goal": [],
                                        "description": f"{name} by {agent}"}, CELL)
            durations.append({"agent": agent, "name": name, "expected_duration": 5.0, "counter": 10})
            synergies += [{"agent": agent, "agent_skill": name, "concurrent_agent": other, "concurrent_skill": j,
                           "synergy": 1.1, "std_err": 0.1, "counter": 5} for j in names[other]]
    task_durations.replace_all(store, durations, cell=CELL)  # as the statistics service writes them
    task_synergies.replace_all(store, synergies, cell=CELL)


def operations(store: Store, size: int) -> dict[str, Callable[[int], object]]:
    """name -> op(i): the i-th repetition of each hot operation."""
    tag = f"g{size}"
    stored_runs = max(1, size // 24)
    live = f"{tag}-live"  # a running plan run, as the HMI and the dispatcher see it
    tasks = {f"t{k}": {"status": "pending", "attempt": 0} for k in range(24)}
    plan = {"recipe": live, "tasks": [{"id": t, "name": "pick_white_box", "agent": HUMAN} for t in tasks]}
    run_doc = {"recipe": live, "status": "running", "plan": plan, "tasks": tasks, "reason": "", "t_start": time.time(),
               "t_end": None, "updated": time.time()}
    run_id = plan_runs.insert_new(store, run_doc, CELL)
    cell_state.set_running(store, [live], CELL)

    def result(i: int) -> dict:
        return {"name": "pick_orange_box", "type": "pick", "agent": ROBOT, "outcome": 1, "recipe": f"{tag}-new",
                "task_id": f"t{i}", "attempt": 0, "idempotency_key": task_results.attempt_key(f"{tag}-new", f"t{i}", 0),
                "t_start": 1.0 + i, "t_end": 1.5 + i}

    return {
        "task manager: store a result": lambda i: task_results.insert(store, [result(i)], CELL),
        "task manager: result by key (re-sent request)": lambda i: task_results.get(
            store, task_results.attempt_key(f"preload-{i % stored_runs:06d}", "t3", 0), CELL),
        "task manager: task properties": lambda i: task_properties.by_name(store, CELL),
        "statistics: results counter (check)": lambda i: task_results.count(store, CELL),
        "dispatcher: accept a plan run": lambda i: (
            cell_state.set_running(store, [live, f"{tag}-run{i}"], CELL),
            plan_runs.insert_new(store, {**run_doc, "recipe": f"{tag}-run{i}",
                                         "plan": {**plan, "recipe": f"{tag}-run{i}"}}, CELL)),
        "dispatcher: write run state": lambda i: plan_runs.write(store, run_id, {**run_doc, "updated": time.time()}, CELL),
        "dispatcher: run status (ended run)": lambda i: plan_runs.get(store, f"preload-{i % stored_runs:06d}", CELL),
        "dispatcher: resume (running list, run, its results)": lambda i: [
            task_results.get(store, task_results.attempt_key(r, f"t{k}", 0), CELL)
            for r in cell_state.running(store, CELL) if plan_runs.get(store, r, CELL)
            for k in range(24)],
        "HMI: next tasks of the operator": lambda i: pending_tasks(store, CELL, HUMAN, None, "t0"),
        "API: synergy matrix (its store read)": lambda i: task_synergies.find(store, CELL),
        "API: a plan run by recipe": lambda i: plan_runs.get(store, live, CELL),
    }


def measure(op: Callable[[int], object], repeat: int) -> tuple[float, float]:
    times = []
    for i in range(repeat):
        t0 = time.perf_counter()
        op(i)
        times.append((time.perf_counter() - t0) * 1000)
    return float(np.percentile(times, 50)), float(np.percentile(times, 99))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1000,10000,100000")
    ap.add_argument("--repeat", type=int, default=200)
    args = ap.parse_args()
    sizes = [int(x) for x in args.sizes.split(",")]
    table: dict[str, dict[int, tuple[float, float]]] = {}
    with bench_stack((), cell=CELL) as cfg, Store(cfg) as store:
        store.ensure_indexes()
        seed_small_collections(store)
        for size in sizes:
            t0 = time.monotonic()
            preload(store, size, CELL)
            have = task_results.count(store, CELL)
            print(f"{have} results stored ({time.monotonic() - t0:.0f} s to load); measuring", file=sys.stderr, flush=True)
            for name, op in operations(store, size).items():
                table.setdefault(name, {})[size] = measure(op, args.repeat)
    width = max(map(len, table))
    head = "".join(f" | {f'{s:,} p50/p99 (ms)':>22}" for s in sizes)
    print(f"{'operation':<{width}}{head} | {'p50 ratio':>9}")
    print("-" * (width + 25 * len(sizes) + 12))
    worst = 0.0
    for name, row in table.items():
        ratio = row[sizes[-1]][0] / row[sizes[0]][0]
        worst = max(worst, ratio)
        cells = "".join(f" | {row[s][0]:>10.2f} / {row[s][1]:>9.2f}" for s in sizes)
        print(f"{name:<{width}}{cells} | {ratio:>8.2f}x")
    print(f"largest p50 ratio {sizes[-1]:,} vs {sizes[0]:,} results: {worst:.2f}x (target <= 2x)")
    return 0 if worst <= 2.0 else 1


if __name__ == "__main__":
    sys.exit(main())
