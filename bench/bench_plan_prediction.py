"""How well the planner's predictions match the simulated cell, in one process: the loop of
`hrc experiment compare` without a stack, for iterating on the cell model and the planner.

Learns from random plans in the pybullet cell (sim.experiment, as `python -m sim experiment-check`
runs them) or from task results given with --results (e.g. a stack's `hrc export`, whose compare
runs are left out), fits the cell model, plans the goal in baseline and synergy mode with the
planner's own `solve_goal`, then runs each plan --runs times alternately in the cell with the
dispatcher's rules (each agent's tasks in order, precedences across agents), from a reset cell.
Prints, per plan, the predicted mean and 90 % interval, the executed mean and std, the error and
the coverage, and the executed synergy/baseline ratio (issue 13, figures 1 and 3). Times are
simulated, so the figures do not depend on the machine's load. About 2 minutes for mosaic-24.

    .venv/bin/python bench/bench_plan_prediction.py [--plans 50] [--seed 0] [--runs 30]
        [--goal services/planner/goals/mosaic24.yaml] [--model cell_model|paper] [--results FILE]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from benchlib import REPO

from services.hrc.experiment import COMPARE_PREFIX
from services.planner.goal import goal_from_dict, read_goal_file, task_properties_from_documents
from services.planner.model import CellModel
from services.planner.solver import solve_goal
from services.statistics import fit
from sim.cell import Cell
from sim.experiment import run_experiment
from sim.plan import run_plan
from sim.tasks import build_catalogue

MODES = ("baseline", "synergy")


def learning_results(args) -> list[dict]:
    if args.results is None:
        return run_experiment(args.plans, args.seed)
    docs = json.loads(args.results.read_text())
    return [d for d in docs if not str(d.get("recipe", "")).startswith(COMPARE_PREFIX)]


def cell_plan(plan) -> tuple[dict[str, list[str]], dict[tuple[str, int], list[tuple[str, int]]]]:
    """The planner's plan as sim.plan.run_plan takes it: per agent its task names in order, and the
    precedences across agents by (agent, position)."""
    sequences = plan.sequences()
    where = {t.id: (agent, k) for agent, tasks in sequences.items() for k, t in enumerate(tasks)}
    orders = {agent: [t.name for t in tasks] for agent, tasks in sequences.items()}
    waits = {where[t.id]: [where[p] for p in t.precedence if where[p][0] != t.agent] for t in plan.tasks}
    return orders, {k: v for k, v in waits.items() if v}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plans", type=int, default=50, help="random learning plans (without --results)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the learning plans and the planner")
    ap.add_argument("--runs", type=int, default=30, help="executions of each plan")
    ap.add_argument("--goal", type=Path, default=REPO / "services" / "planner" / "goals" / "mosaic24.yaml")
    ap.add_argument("--model", choices=("cell_model", "paper"), default="cell_model")
    ap.add_argument("--results", type=Path, help="learn from these task results (JSON array) instead")
    ap.add_argument("--time-limit", type=float, default=5.0, help="planner time limit per plan, s")
    args = ap.parse_args()

    t0 = time.perf_counter()
    results = learning_results(args)
    t_learn = time.perf_counter() - t0
    if args.model == "cell_model":
        fitted = fit(results, "robust")
        model = CellModel.from_cell_model(fitted.cell_model, fitted.task_durations)
    else:
        fitted = fit(results, "paper")
        model = CellModel.from_documents(fitted.task_durations, fitted.task_synergies)
    props = task_properties_from_documents(s.to_properties() for s in build_catalogue().values())
    goal = goal_from_dict(read_goal_file(args.goal), props)
    plans = {m: solve_goal(goal, model, m, time_limit=args.time_limit, seed=args.seed) for m in MODES}
    executed: dict[str, list[float]] = {m: [] for m in MODES}
    with Cell(seed=args.seed + 100) as cell:
        for _ in range(args.runs):
            for m in MODES:  # alternately, as the comparison runs them
                cell.reset()
                orders, waits = cell_plan(plans[m])
                events = run_plan(cell, orders, waits=waits)
                if len(events) != len(plans[m].tasks) or any(ev.outcome != 1 for ev in events):
                    raise SystemExit(f"a {m} run ended with {len(events)} of {len(plans[m].tasks)} tasks or a failure")
                executed[m].append(max(ev.t_end for ev in events) - min(ev.t_start for ev in events))
    print(f"{len(results)} learning results ({t_learn:.0f} s), model {args.model}, goal {args.goal.name}, "
          f"{args.runs} runs of each plan ({time.perf_counter() - t0:.0f} s in all)")
    print(f"{'plan':<9} {'predicted':>9} {'90 % interval':>17} {'executed':>15} {'error':>7} {'coverage':>8}")
    for m in MODES:
        x = np.array(executed[m])
        pred = plans[m].planner.get("prediction")
        mean = pred["mean"] if pred else plans[m].planner["predicted_makespan"]
        interval, cover = "-", "-"   # the paper's values give a point prediction only
        if pred:
            lo, hi = pred["interval"]
            interval, cover = f"[{lo:7.2f}, {hi:7.2f}]", f"{100 * np.mean((x >= lo) & (x <= hi)):.0f} %"
        print(f"{m:<9} {mean:9.2f} {interval:>18} {x.mean():8.2f} ± {x.std(ddof=1):4.2f} "
              f"{100 * (mean / x.mean() - 1):+6.1f} % {cover:>8}")
    print(f"synergy / baseline executed {np.mean(executed['synergy']) / np.mean(executed['baseline']):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
