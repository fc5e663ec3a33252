"""Dispatch overhead per task with a zero-duration executor.

Starts a router, the docstore, the dispatcher, the task manager and the scripted executor
(duration 0), runs plans of chained robot tasks one after the other (by default 40 plans of
25 tasks, the size of the mosaic plan), and prints p50/p99 of the time between consecutive
events of a run from its start on (request -> task manager -> executor -> result journaled ->
feedback -> dispatcher -> next request; the store write follows behind), the executor's wait between tasks (from the stored
timestamps), tasks per second, and the plan submission time.

    .venv/bin/python bench/bench_dispatch.py [--plans 40] [--plan-size 25] [--preload 100000]

--preload first stores that many results (and their plan runs) in the cell, as months of work
leave them: the dispatch path must cost the same.
"""
from __future__ import annotations

import argparse
import queue
import time

import numpy as np

from benchlib import bench_stack, preload, scripted_executor, wait_alive
from services.clients import DispatcherClient
from services.runtime import contract
from services.runtime.bus import Bus
from services.runtime.collections import task_properties, task_results
from services.runtime.store import Store


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--plans", type=int, default=40)
    ap.add_argument("--plan-size", type=int, default=25)
    ap.add_argument("--preload", type=int, default=0, help="results stored before the run")
    args = ap.parse_args()
    with bench_stack(("dispatcher", "task_manager"), lambda cfg: [scripted_executor(cfg, SCRIPTED_AGENTS="ur5_on_guide")],
                     cell="bench") as cfg:
        with Store(cfg) as store, Bus(cfg, "operator") as bus:
            store.ensure_indexes()
            task_properties.put(store, {"name": "pick_orange_box", "type": "pick", "agent": ["ur5_on_guide"],
                                        "goal": ["orange_box"], "description": ""})
            if args.preload:
                t0 = time.monotonic()
                preload(store, args.preload, cfg.cell)
                print(f"preloaded {task_results.count(store):,} results in {time.monotonic() - t0:.0f} s")
            wait_alive(bus, ["dispatcher", "task_manager", "executor"])
            events: queue.Queue = queue.Queue()
            # stamped as they arrive (not through DispatcherClient.follow, whose queue has no times)
            bus.subscribe(contract.PLAN_EVENT, lambda k, m: events.put((time.perf_counter(), m)))
            dispatcher = DispatcherClient(bus)
            time.sleep(0.5)
            def run_plan(recipe: str, n: int) -> list[float]:
                plan = {"recipe": recipe, "tasks": [{"id": f"t{i}", "name": "pick_orange_box", "agent": "ur5_on_guide"}
                                                    for i in range(n)]}
                t0 = time.perf_counter()
                dispatcher.submit(plan)
                accepted.append((time.perf_counter() - t0) * 1000)
                stamps = []
                while True:
                    t, m = events.get(timeout=60)
                    if m["recipe"] != recipe:
                        continue
                    if m["event"] in ("started", "task_finished"):  # from the run's start on
                        stamps.append(t)
                    if m["event"] in ("finished", "aborted"):
                        assert m["event"] == "finished", m
                        return stamps

            accepted: list[float] = []
            run_plan("warm-up", 20)
            gaps, n_tasks = [], 0
            t_all = time.perf_counter()
            for p in range(args.plans):
                stamps = run_plan(f"bench-{p}", args.plan_size)
                gaps.extend(np.diff(stamps) * 1000)
                n_tasks += len(stamps) - 1
            total = time.perf_counter() - t_all
            gaps = np.array(gaps)
            recipes = [f"bench-{p}" for p in range(args.plans)]
            fields = ("recipe", "task_id", "t_start", "t_end")
            docs = [d for d in (task_results.get(store, task_results.attempt_key(r, f"t{i}", 0), fields=fields)
                                for r in recipes for i in range(args.plan_size)) if d is not None]
            stored = len({(d["recipe"], d["task_id"]) for d in docs})
            assert n_tasks == stored == len(docs) == args.plans * args.plan_size, (n_tasks, stored, len(docs))
            # The executor's view (its clock, stored with each result): from its result to its next
            # goal, i.e. the same overhead without the executor's own work and without this observer.
            runs: dict[str, list[dict]] = {}
            for d in sorted(docs, key=lambda d: int(d["task_id"][1:])):
                runs.setdefault(d["recipe"], []).append(d)
            idle = [(b["t_start"] - a["t_end"]) * 1000 for run in runs.values() for a, b in zip(run, run[1:])]
            print(f"plans: {args.plans} x {args.plan_size} tasks, results stored: {stored}")
            print(f"per-task dispatch overhead: p50 {np.percentile(gaps, 50):.2f} ms, p99 {np.percentile(gaps, 99):.2f} ms, "
                  f"max {gaps.max():.2f} ms")
            print(f"  the executor's wait between tasks (its result -> its next goal): "
                  f"p50 {np.percentile(idle, 50):.2f} ms, p99 {np.percentile(idle, 99):.2f} ms")
            print(f"throughput: {n_tasks / total:.0f} tasks/s ({total:.2f} s in all, plan submission included)")
            print(f"plan submission (checked against the task properties, stored): p50 "
                  f"{np.percentile(accepted[1:], 50):.1f} ms")


if __name__ == "__main__":
    main()
