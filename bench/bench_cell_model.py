"""Cell-model benchmark: the batch fit of 100 000 results, and how soon one new result is in the
stored cell model when the store holds 10 000.

    .venv/bin/python bench/bench_cell_model.py [--results 100000] [--stored 10000] [--trials 10]

Targets (issue 13): fit of 100 000 results <= 10 s; one new result reflected in the stored cell model
<= 1 s after it is stored, with 10 000 results in the store. The second part runs a real stack (router,
docstore, statistics service with its default settings) on free ports: the results are stored, the
service rebuilds from them, then each trial stores one result and announces it as the task manager
does, and waits until the cell model documents in the store count it. Trials are spaced by more than
HRC_STATISTICS_CELL_MODEL_INTERVAL, so each is a result after a quiet spell.
"""
from __future__ import annotations

import argparse
import statistics
import time

from benchlib import bench_stack, wait_alive

from services.clients import StatisticsClient
from services.runtime import contract
from services.runtime.bus import Bus
from services.runtime.collections import cell_model, task_results
from services.runtime.store import Store
from services.statistics import fit, load_results, random_cell, simulate

PLAN_LENGTH = 12


def synthetic(n: int, seed: int):
    cell = random_cell(seed=0, n_agents=2, n_tasks=4, outlier_prob=0.01, fail_prob=0.02, gap_prob=0.25)
    return simulate(cell, -(-n // (2 * PLAN_LENGTH)), plan_length=PLAN_LENGTH, seed=seed)


def batch(n: int) -> None:
    docs = synthetic(n, 1).documents()[:n]
    t = time.perf_counter()
    table = load_results(docs)
    loaded = time.perf_counter() - t
    t = time.perf_counter()
    res = fit(table, "robust")
    fitted = time.perf_counter() - t
    print(f"batch robust fit, {len(docs):,} results (2 agents x 4 tasks, 1 % gross outliers, 2 % failures, "
          f"25 % idle gaps):")
    print(f"  validate+convert {loaded:.2f} s + fit {fitted:.2f} s = {loaded + fitted:.2f} s   (target <= 10 s); "
          f"{len(res.cell_model)} tasks, {len(res.task_synergies)} synergies")


def online(stored: int, trials: int) -> None:
    sim = synthetic(stored + 24 * (trials + 1), 2)
    docs = sim.documents(with_ids=False)
    with bench_stack(("statistics",), env={"HRC_LOG_LEVEL": "WARNING"}, cell="bench") as cfg:
        # The bench asks for the rebuild as an operator does, and stores and announces results as the task
        # manager does (only that identity may announce stored results).
        with Bus(cfg, "operator", wait=30) as bus, Bus(cfg, "task_manager") as results_bus, Store(cfg) as store:
            wait_alive(bus, ["statistics"])
            store.ensure_indexes()
            t = time.perf_counter()
            for k in range(0, stored, 1000):
                task_results.insert(store, docs[k:min(k + 1000, stored)])
            stored_s = time.perf_counter() - t
            t = time.perf_counter()
            reply = StatisticsClient(bus).recompute()
            print(f"statistics service on {reply['results']:,} stored results ({stored_s:.1f} s to store them): "
                  f"rebuilt and wrote the cell model in {time.perf_counter() - t:.2f} s")
            latencies = []
            for i in range(trials):
                time.sleep(2.5)  # a quiet spell longer than the refit interval (2 s by default)
                doc = {**docs[stored + i], "recipe": f"bench-new-{i}", "idempotency_key": f"bench-new-{i}/0"}
                want = stored + i + 1
                t0 = time.perf_counter()
                inserted, _ = task_results.insert(store, [doc])
                assert inserted
                results_bus.publish(contract.RESULTS_STORED, {"result": {**doc, "cell": cfg.cell}})
                while True:
                    one = cell_model.get(store, doc["agent"], doc["name"], fields=("results",))
                    if one and one.get("results") == want:
                        break
                    if time.perf_counter() - t0 > 30:
                        raise SystemExit(f"trial {i}: the cell model did not count result {want} within 30 s")
                    time.sleep(0.005)
                latencies.append(time.perf_counter() - t0)
            print(f"one new result in the stored cell model, {trials} trials with {stored:,} results stored: "
                  f"median {statistics.median(latencies):.3f} s, max {max(latencies):.3f} s   (target <= 1 s)")
            print("  per trial: " + ", ".join(f"{x:.3f}" for x in latencies))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=int, default=100_000)
    parser.add_argument("--stored", type=int, default=10_000)
    parser.add_argument("--trials", type=int, default=10)
    args = parser.parse_args()
    batch(args.results)
    online(args.stored, args.trials)


if __name__ == "__main__":
    main()
