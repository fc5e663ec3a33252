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

With --stored, no planning and no cell: the comparisons that stacks ran (`hrc experiment compare`,
then `hrc export --out DIR`) are predicted again with the cell model fitted, as the stack fitted it,
on each export's learning results, and set beside the runs the cell executed. It prints each plan's
figures and, over all the plans, how many runs fell below and above their interval (5 % each
expected of a calibrated 90 % interval), how many plans' coverage is within issue 13's 80-98 %, and
the largest error: the measure of a change to the cell model or the prediction against runs already
made (a few seconds per export).

    .venv/bin/python bench/bench_plan_prediction.py [--plans 50] [--seed 0] [--runs 30]
        [--goal services/planner/goals/mosaic24.yaml] [--model cell_model|paper] [--results FILE]
    .venv/bin/python bench/bench_plan_prediction.py --stored EXPORT_DIR [EXPORT_DIR ...]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from benchlib import REPO

from services.hrc.experiment import COMPARE_PREFIX, Comparison, executed_makespan
from services.planner.goal import goal_from_dict, read_goal_file, task_properties_from_documents
from services.planner.model import CellModel
from services.planner.plan import plan_from_dict
from services.planner.prediction import predict
from services.planner.solver import solve_goal
from services.runtime.extjson import ExtJsonError, read_documents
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


def stored_comparisons(folder: Path) -> tuple[CellModel, dict[str, dict[str, tuple[dict, list[float]]]]]:
    """An export's cell model, fitted on its learning results, and its comparisons: per cmp-<stamp>
    and mode, the plan and the executed makespans of its finished runs."""
    try:
        results = read_documents(folder / "task_results.json")
        runs = read_documents(folder / "plan_runs.json")
    except ExtJsonError as exc:
        raise SystemExit(f"{exc} (give folders written by `hrc export --out`)") from None
    fitted = fit([d for d in results if not str(d.get("recipe", "")).startswith(COMPARE_PREFIX)], "robust")
    compared: dict[str, dict[str, tuple[dict, list[float]]]] = {}
    for run in runs:
        recipe = str(run.get("recipe", ""))
        if recipe.startswith(COMPARE_PREFIX) and run.get("status") == "finished":
            stamp, mode, _ = recipe.rsplit("-", 2)   # cmp-<stamp>-<mode>-<k>
            compared.setdefault(stamp, {}).setdefault(mode, (run["plan"], []))[1].append(executed_makespan(run))
    if not compared:
        raise SystemExit(f"{folder}: no finished comparison run in plan_runs.json")
    return CellModel.from_cell_model(fitted.cell_model, fitted.task_durations), compared


def stored(exports: list[Path]) -> int:
    """The stored comparisons of each export predicted again (see the module's text), with the
    comparison report's own error and coverage (services.hrc.experiment.Comparison)."""
    loaded = [(f.parent.name if f.name == "export" else f.name, *stored_comparisons(f)) for f in exports]
    rows = []  # per plan: runs below, runs above, runs, coverage within 80-98 %, |error|
    print(f"{'export':<14} {'plan':<9} {'predicted':>9} {'90 % interval':>18} {'executed':>15} {'error':>7} "
          f"{'coverage':>8} {'below':>5} {'above':>5}")
    for name, model, compared in loaded:
        for modes in (compared[stamp] for stamp in sorted(compared)):
            predicted = {m: predict(plan_from_dict(plan), model) for m, (plan, _) in modes.items()}
            cmp = Comparison(plans={m: {"planner": {"predicted_makespan": p.point, "prediction": p.to_dict()}}
                                    for m, p in predicted.items()},
                             recipes={}, executed={m: executed for m, (_, executed) in modes.items()}, wall=0.0)
            for mode in sorted(modes):
                (low, high), (mean, sd), x = cmp.interval(mode), cmp.stats(mode), np.array(cmp.executed[mode])
                rows.append((int((x < low).sum()), int((x > high).sum()), x.size,
                             0.8 <= cmp.coverage(mode) <= 0.98, abs(cmp.error(mode))))
                print(f"{name:<14.14} {mode:<9} {cmp.predicted(mode):9.2f} [{low:7.2f}, {high:7.2f}] {mean:8.2f} ± "
                      f"{sd:4.2f} {100 * cmp.error(mode):+6.1f} % {100 * cmp.coverage(mode):6.0f} % "
                      f"{rows[-1][0]:5d} {rows[-1][1]:5d}")
    below, above, runs, in_range = (sum(r[k] for r in rows) for k in range(4))
    worst = max(r[4] for r in rows)
    print(f"{len(rows)} plans, {runs} runs: {below} below their interval ({100 * below / runs:.1f} %), {above} above "
          f"({100 * above / runs:.1f} %); coverage within 80-98 % on {in_range} plans; largest error {100 * worst:.1f} %")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plans", type=int, default=50, help="random learning plans (without --results)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the learning plans and the planner")
    ap.add_argument("--runs", type=int, default=30, help="executions of each plan")
    ap.add_argument("--goal", type=Path, default=REPO / "services" / "planner" / "goals" / "mosaic24.yaml")
    ap.add_argument("--model", choices=("cell_model", "paper"), default="cell_model")
    ap.add_argument("--results", type=Path, help="learn from these task results (JSON array) instead")
    ap.add_argument("--time-limit", type=float, default=5.0, help="planner time limit per plan, s")
    ap.add_argument("--stored", type=Path, nargs="+", metavar="EXPORT_DIR",
                    help="predict the comparisons these `hrc export` folders hold again, instead of planning and running")
    args = ap.parse_args()
    if args.stored:
        return stored(args.stored)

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
