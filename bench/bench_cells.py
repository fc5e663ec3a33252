"""Many cells on one stack: one dispatcher, task manager and statistics process serving N
cells (HRC_CELLS), a zero-duration scripted executor, plans running in every cell at once,
until the target number of results (in all cells together) is stored. Prints per-cell counts,
losses, duplicates and cross-cell attributions (all must be 0), the throughput, and the rate at
which the first and the last thousand results were stored (the cost must not grow with them).

    .venv/bin/python bench/bench_cells.py [--cells 10] [--results 10000]
"""
from __future__ import annotations

import argparse
import random
import threading
import time

from benchlib import bench_stack, scripted_executor, wait_alive
from services.hrc.experiment import TASKS_PER_PLAN, goal_task_properties, run_random_plans
from services.runtime.bus import Bus
from services.runtime.collections import task_durations, task_properties, task_results
from services.runtime.store import Store

def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cells", type=int, default=10)
    ap.add_argument("--results", type=int, default=10000)
    args = ap.parse_args()
    cells = [f"cell{i:02d}" for i in range(args.cells)]
    plans_per_cell = -(-args.results // (TASKS_PER_PLAN * args.cells))
    failures: list = []
    executor = lambda cfg: [scripted_executor(cfg, SCRIPTED_AGENTS="ur5_on_guide,human_right_arm")]  # noqa: E731
    with bench_stack(("dispatcher", "task_manager", "statistics"), executor, {"HRC_STATISTICS_WRITE_INTERVAL": "2"},
                     cell=cells[0], cells=",".join(cells), log_level="WARNING") as base:
        cfgs = {c: base.for_cell(c) for c in cells}
        with Store(base) as store:
            store.ensure_indexes()
            for c in cells:
                for p in goal_task_properties():
                    task_properties.put(store, p, c)

        def run_cell(cell: str) -> None:
            try:
                with Bus(cfgs[cell], "operator", wait=30) as bus:
                    wait_alive(bus, ["dispatcher", "task_manager", "executor", "hmi-human_right_arm"])
                    run_random_plans(bus, random.Random(cell), f"{cell}-p", plans_per_cell, 600)
            except (Exception, SystemExit) as exc:  # wait_alive exits with SystemExit
                failures.append((cell, repr(exc)))

        t0 = time.monotonic()
        threads = [threading.Thread(target=run_cell, args=(c,), daemon=True) for c in cells]  # a SIGTERM ends the bench
        for t in threads:
            t.start()
        samples = [(t0, 0)]  # (time, results stored in all cells), from the cells' counters
        with Store(base) as store:
            while any(t.is_alive() for t in threads):
                time.sleep(0.25)
                samples.append((time.monotonic(), sum(task_results.count(store, c) for c in cells)))
        for t in threads:
            t.join()
        wall = time.monotonic() - t0
        total = lost = dup = foreign = 0
        with Store(base) as store:
            for c in cells:
                docs = task_results.find_all(store, c, fields=("recipe", "idempotency_key"))
                keys = [d["idempotency_key"] for d in docs]
                n_expected = plans_per_cell * TASKS_PER_PLAN
                dup += len(keys) - len(set(keys))
                lost += max(0, n_expected - len(set(keys)))
                foreign += sum(not d["recipe"].startswith(c + "-") for d in docs)
                total += len(docs)
                deadline = time.monotonic() + 60  # the statistics service writes behind
                while (learned := sum(d["counter"] for d in task_durations.find(store, c))) != len(docs) \
                        and time.monotonic() < deadline:
                    time.sleep(0.5)
                print(f"{c}: {len(docs)} results, statistics over {learned} results")
        print(f"{args.cells} cells, {total} results in {wall:.1f} s ({total / wall:.0f} results/s); "
              f"lost {lost}, duplicated {dup}, in another cell {foreign}; failures: {failures or 'none'}")
        n = samples[-1][1]
        if n >= 2000:
            def reached(k: int) -> float:
                return next(t for t, m in samples if m >= k)
            first, last = 1000 / (reached(1000) - t0), 1000 / (reached(n) - reached(n - 1000))
            print(f"stored: first thousand at {first:.0f} results/s, last thousand at {last:.0f} results/s "
                  f"(ratio {last / first:.2f}, target >= 0.5)")


if __name__ == "__main__":
    main()
