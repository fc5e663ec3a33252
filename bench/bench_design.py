"""Designed experiments against random plans: how many executions the cell model needs.

generator: the rate-process generator (services.statistics.synthetic) with planted slowdowns
0.8-2.5, 2 agents x 4 tasks, 8 tasks per agent and plan, on the dirty data of the cell-model issue's
generator (2 % of executions 3-5x longer, 2 % failures, 25 % idle gaps; `--data plain`: the
generator's defaults, 5 % failures, 40 % gaps, no gross outliers); per seed 50 random plans against designed
plans (services.planner.design, A-optimal), the cell model refitted after every plan. Prints, per
seed, the mean absolute error of the coefficients against the planted ones after 50 random plans and
how many designed plans reach it (target: <= 25, half the executions).

sim: the pybullet cell (sim/, the ETFA goal: the robot 4 orange + 2 blue pick/place pairs, the human
4 white + 2 blue), in process (as `python -m sim experiment-check` runs it): per seed `--plans` random
plans, then designed plans until their max std_err reaches the random plans' (budget: as many). Every
plan's results stream to --results (JSON lines), so seeds and the reference can run in parallel.
sim-reference: random plans (seed 1000) for the reference fit. sim-report: per seed the plans needed
(target: median <= 25 for 50 random plans) and both fits' mean absolute error against the reference
(the sim-reference plans plus the other seeds' random plans: independent of the seed measured).

bound: the generator's cells with the model's Fisher information at the planted values (no fit, no noise):
how many greedy designed plans the design needs at best to reach the expected mean std_err of 50 random
plans (mean std_err, as the mean absolute error follows it: about 0.8 of it for normal errors).

explore: mosaic-24 planned with the cell model of the authors' results, then the exploration option
(planner/exploration.py) within +1, +3 and +5 %: predicted makespan increase and expected information
(nats) of the production and the explored plan.

Plan choice times: wall and CPU seconds (the wall time is the machine's load as much as ours).

Run (PYTHONPATH=. .venv/bin/python bench/bench_design.py …):
  generator [--seeds 5] [--first-seed 0] [--data dirty|plain] [--json gen.json] [--chart docs/convergence_generator.png]
  generator --inputs gen*.json [--chart …]                                   (seeds run in parallel, summed up)
  bound [--seeds 5] [--first-seed 0]
  sim-reference --reference 400 --results ref.jsonl
  sim [--plans 50] [--budget 25 --past-target] --first-seed S --seeds N --json simS.json --results simS.jsonl   (one per seed range)
  sim-report --inputs sim*.json --reference-file ref.jsonl --pool sim*.jsonl --chart docs/convergence.png
  explore [--seeds 3]
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from services.planner import design
from services.planner.model import CellModel
from services.statistics import fit, random_cell, simulate
from services.statistics.convergence import coefficients, curve_point, first_reaching as reaching

PLAN_LENGTH = 8
DATA = {"dirty": dict(fail_prob=0.02, gap_prob=0.25, outlier_prob=0.02, outlier_factor=(3.0, 5.0)),
        "plain": {}}   # generator options; dirty: as tests/statistics/test_stats_robust.py's held-out cell


def summary(model_docs, truth: dict, executions: int) -> dict:
    return curve_point(model_docs, truth, executions)


def first_reaching(curve: list[dict], key: str, target: float) -> int | None:
    """Plans until curve[key] <= target for the first time (every coefficient known)."""
    k = reaching(curve, key, target)
    return None if k is None else curve[k]["plans"]


# -- generator ---------------------------------------------------------------------------------------

def generator_seed(seed: int, plans: int, budget: int, criterion: str, data: str = "dirty") -> dict:
    """One seed: the random plans' curve (every 5 plans) and the designed plans' (every plan)."""
    cell = random_cell(seed, n_agents=2, n_tasks=4, **DATA[data])
    tasks = {a: cell.tasks(a) for a in cell.agents}
    truth = dict(cell.slowdown)
    rnd = simulate(cell, plans, PLAN_LENGTH, seed=seed + 100)
    rdocs = rnd.documents(with_ids=False)
    per_plan = len(rdocs) // plans
    random_curve = []
    for k in range(1, plans + 1):
        if k % 5 == 0 or k == plans:
            sub = rdocs[:k * per_plan]
            random_curve.append({**summary(fit(sub, "robust").cell_model, truth, len(sub)), "plans": k})
    target = random_curve[-1]["mae"]
    rng = np.random.default_rng(seed + 200)
    docs: list[dict] = []
    designed_curve, choose_times, choose_cpu = [], [], []
    model = None
    for k in range(budget):
        prior = design.design_prior(tasks, model, design.idle_gaps(docs))
        t0, c0 = time.perf_counter(), time.process_time()
        plan = design.choose_free(prior, tasks, PLAN_LENGTH, rng, criterion)
        choose_times.append(time.perf_counter() - t0)
        choose_cpu.append(time.process_time() - c0)
        within = np.array([[tasks[a].index(prior.keys[t][1]) for t in row] for a, row in zip(cell.agents, plan)])
        res = simulate(cell, 1, PLAN_LENGTH, seed=seed * 1000 + k, t0=1.8e9 + 1e4 * k, plans=within[None])
        res.recipe_prefix = f"designed{k:03d}"
        docs += res.documents(with_ids=False)
        fitted = fit(docs, "robust").cell_model
        model = CellModel.from_cell_model(fitted)
        designed_curve.append({**summary(fitted, truth, len(docs)), "plans": k + 1})
    needed = next((p["plans"] for p in designed_curve if p["mae"] <= target), None)
    return {"seed": seed, "data": data, "random": random_curve, "designed": designed_curve, "target_mae": target,
            "designed_plans_to_target": needed, "random_executions": random_curve[-1]["executions"],
            "designed_executions": designed_curve[needed - 1]["executions"] if needed else None,
            "choose_seconds_max": max(choose_times), "choose_seconds_median": float(np.median(choose_times)),
            "choose_cpu_seconds_max": max(choose_cpu), "choose_cpu_seconds_median": float(np.median(choose_cpu))}


def run_generator(args) -> dict:
    def say(r: dict, seconds: float | None = None) -> None:
        cpu = (f", {r['choose_cpu_seconds_max']:.2f} s CPU (median {r['choose_cpu_seconds_median']:.2f} s CPU)"
               if "choose_cpu_seconds_max" in r else "")
        print(f"seed {r['seed']} ({r.get('data', 'plain')} data): MAE of {args.plans} random plans "
              f"{r['target_mae']:.4f} ({r['random_executions']} executions); designed reach it with "
              f"{r['designed_plans_to_target']} plans ({r['designed_executions']} executions; MAE after "
              f"{r['designed'][-1]['plans']} designed plans {r['designed'][-1]['mae']:.4f}); plan choice max "
              f"{r['choose_seconds_max']:.2f} s wall{cpu}" + (f"; {seconds:.0f} s" if seconds else ""), flush=True)

    out = [r for f in args.inputs for r in json.loads(Path(f).read_text())["seeds"]]  # runs of other processes
    for r in out:
        say(r)
    for seed in range(args.first_seed, args.first_seed + args.seeds) if not out else ():
        t0 = time.perf_counter()
        r = generator_seed(seed, args.plans, args.budget, args.criterion, args.data)
        out.append(r)
        say(r, time.perf_counter() - t0)
    needed = [r["designed_plans_to_target"] or np.inf for r in out]
    share = [(r["designed_executions"] or np.inf) / r["random_executions"] for r in out]
    print(f"generator: designed plans to reach the MAE of {args.plans} random plans, per seed {needed}; "
          f"median {np.median(needed):g} plans, {100 * np.median(share):.0f} % of the executions (target <= 50 %)")
    if args.chart:
        from services.statistics.charts import convergence_chart

        conv = {"reference": "the planted slowdowns", "campaigns": {
            f"{strategy}-s{r['seed']}": {"strategy": strategy, "curve": r[strategy]} for r in out for strategy in ("random", "designed")}}
        args.chart.write_bytes(convergence_chart(conv, title=f"Rate-process generator, {len(out)} seeds: random against "
                                                 "designed (A-optimal) learning plans"))
        print(f"chart: {args.chart}")
    return {"kind": "generator", "seeds": out}


def bound_seed(seed: int, plans: int, budget: int, criterion: str, n_tasks: int = 4, samples: int = 16) -> dict:
    """The design at its best on one generator cell: the model's Fisher information at the planted values
    (W, s, σ = the work's cv·W, no loss term, the generator's idle gaps; no failures or gross outliers,
    which cost both strategies), so no fit noise and no posterior error steer the choice. The expected
    mean std_err of `plans` random plans against the designed plans (greedy, each chosen on the exact
    information so far) needed to reach it."""
    cell = random_cell(seed, n_agents=2, n_tasks=n_tasks, **DATA["dirty"])
    tasks = {a: cell.tasks(a) for a in cell.agents}
    prior = design.design_prior(tasks)   # the model's own prior on W and s, then the planted values
    keys = prior.keys
    work = np.array([cell.work[a][t] for a, t in keys])
    log_s = np.array([[np.log(cell.slowdown[(a, t, b, u)]) if a != b else 0.0 for b, u in keys] for a, t in keys])
    gaps = design.idle_gaps(simulate(cell, plans, PLAN_LENGTH, seed=seed + 100).documents(with_ids=False))
    prior = dataclasses.replace(prior, work=work, log_s=log_s, noise=cell.work_cv * work,
                                loss_cv=np.full(len(keys), 1e-3), gaps=gaps)   # the random plans' own gaps
    rng = np.random.default_rng(seed)

    def mean_sd(info: np.ndarray) -> float:
        return float(np.nanmean(prior.std_err(info)))

    randoms = design.free_candidates(prior, tasks, PLAN_LENGTH, plans, rng)
    info = design.posterior_info(prior, randoms, samples, seed)[0] - prior.info[None]
    target = mean_sd(prior.info + info.sum(axis=0))
    curve, needed = [], None
    for k in range(budget):
        plan = design.choose_free(prior, tasks, PLAN_LENGTH, rng, criterion)
        prior.info = design.posterior_info(prior, plan[None], samples, seed + k)[0][0]
        curve.append(mean_sd(prior.info))
        if needed is None and curve[-1] <= target:
            needed = k + 1
        if needed and k + 1 >= plans // 2:
            break
    return {"seed": seed, "random_mean_std_err": target, "designed_mean_std_err": curve, "designed_plans_to_target": needed}


def run_bound(args) -> dict:
    out = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        r = bound_seed(seed, args.plans, 2 * args.plans, args.criterion, args.tasks)
        half = r["designed_mean_std_err"][args.plans // 2 - 1]
        print(f"seed {seed}: expected mean std_err of {args.plans} random plans {r['random_mean_std_err']:.4f}; designed "
              f"plans {half:.4f} after {args.plans // 2}, reach it with {r['designed_plans_to_target']}", flush=True)
        out.append(r)
    needed = [r["designed_plans_to_target"] or np.inf for r in out]
    print(f"bound: designed plans to reach the mean std_err of {args.plans} random plans at the planted values, per "
          f"seed {needed}; median {np.median(needed):g} ({100 * np.median(needed) / args.plans:.0f} % of the executions)")
    return {"kind": "bound", "seeds": out}


# -- simulated cell ---------------------------------------------------------------------------------

def _sim_cell_goal(cell):
    from sim.experiment import HUMAN_PAIRS, HUMAN_SPLIT, ROBOT_PAIRS, ROBOT_SPLIT

    names = {"robot": cell.robot_name, "human": cell.human_name}
    units = {cell.robot_name: [tuple(t.format(**names) for t in ROBOT_PAIRS[c]) for c, n in ROBOT_SPLIT.items() for _ in range(n)],
             cell.human_name: [tuple(t.format(**names) for t in HUMAN_PAIRS[c]) for c, n in HUMAN_SPLIT.items() for _ in range(n)]}
    return units, {a: [t for u in us for t in u] for a, us in units.items()}


def _execute(cell, plan: dict, recipe: str, log) -> list[dict]:
    """One plan run from a reset cell; its results, also appended to `log` (JSON lines) as they come."""
    from sim.plan import run_plan

    cell.reset()
    docs = []
    for ev in run_plan(cell, plan):
        doc = ev.to_result()
        doc.update(recipe=recipe, date=ev.t_start)
        docs.append(doc)
    if log is not None:
        log.write("".join(json.dumps(d, default=str) + "\n" for d in docs))
        log.flush()
    return docs


def run_sim(args) -> dict:
    """Per seed: 50 random plans, then designed plans until their max std_err is the random plans'; the
    curves keep every point's coefficients (`sim-report` measures them against the reference). Every
    executed plan's results go to --results (JSON lines) as they come."""
    from sim.cell import Cell
    from sim.experiment import random_plan

    def point(model_docs, executions: int, plans: int) -> dict:
        coef = [[*k, s, se] for k, (s, se) in coefficients(model_docs).items()]
        return {**curve_point(model_docs, None, executions), "plans": plans, "coef": coef}

    out = []
    log = open(args.results, "a") if args.results else None
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        t1 = time.perf_counter()
        with Cell(seed=seed) as cell:
            units, tasks = _sim_cell_goal(cell)
            rng = np.random.default_rng(seed)
            rdocs, random_curve = [], []
            for k in range(args.plans):
                rdocs += _execute(cell, random_plan(cell, rng), f"random-s{seed}-{k:03d}", log)
                if (k + 1) % 10 == 0 or k + 1 == args.plans:
                    random_curve.append(point(fit(rdocs, "robust").cell_model, len(rdocs), k + 1))
            target = random_curve[-1]["max_std_err"]

            def reached(p: dict) -> bool:   # every coefficient the random plans have, none less known
                return p["max_std_err"] <= target and len(p["coef"]) >= len(random_curve[-1]["coef"])

            print(f"seed {seed}: {args.plans} random plans: max std_err {target:.4f} ({time.perf_counter() - t1:.0f} s)",
                  flush=True)
            ddocs, designed_curve, choose_times = [], [], []
            model = None
            for k in range(args.budget):
                prior = design.design_prior(tasks, model, design.idle_gaps(ddocs))
                t2 = time.perf_counter()
                cands = design.order_candidates(prior, units)
                best, _ = design.choose(prior, cands, args.criterion)
                choose_times.append(time.perf_counter() - t2)
                ddocs += _execute(cell, design.plan_sequences(prior, cands[best], units), f"designed-s{seed}-{k:03d}", log)
                fitted = fit(ddocs, "robust").cell_model
                model = CellModel.from_cell_model(fitted)
                designed_curve.append(point(fitted, len(ddocs), k + 1))
                if reached(designed_curve[-1]) and not args.past_target:
                    break
        needed = next((p["plans"] for p in designed_curve if reached(p)), None)
        out.append({"seed": seed, "random": random_curve, "designed": designed_curve, "target_max_std_err": target,
                    "designed_plans_to_target": needed, "choose_seconds_max": max(choose_times),
                    "choose_seconds_median": float(np.median(choose_times))})
        print(f"seed {seed}: max std_err of {args.plans} random plans {target:.4f}; designed reach it with {needed} "
              f"plans; plan choice max {max(choose_times):.2f} s; {time.perf_counter() - t1:.0f} s", flush=True)
        if args.json:  # after every seed: a run stopped early keeps its finished seeds
            args.json.write_text(json.dumps({"kind": "sim", "plans": args.plans, "seeds": out}) + "\n")
    return {"kind": "sim", "plans": args.plans, "seeds": out}


def sim_reference(args) -> dict:
    """Random plans (seed 1000) into --results (JSON lines), one plan at a time, until --reference plans."""
    from sim.cell import Cell
    from sim.experiment import random_plan

    t0 = time.perf_counter()
    rng = np.random.default_rng(1000)
    with Cell(seed=1000) as cell, open(args.results, "a") as log:
        for k in range(args.reference):
            _execute(cell, random_plan(cell, rng), f"reference-{k:03d}", log)
    print(f"reference: {args.reference} random plans in {time.perf_counter() - t0:.0f} s: {args.results}")
    return {"kind": "sim-reference", "plans": args.reference}


def _read_lines(paths) -> list[dict]:
    return [json.loads(line) for p in paths for line in Path(p).read_text().splitlines() if line.strip()]


def _at_target(seed_run: dict) -> dict:
    """The designed curve's point where it reached the random plans' max std_err (its last if never)."""
    k = seed_run["designed_plans_to_target"]
    return seed_run["designed"][k - 1] if k else seed_run["designed"][-1]


def sim_report(args) -> dict:
    """The sim figures of `sim` runs (--inputs) against the reference fit: the random plans of --reference-file
    (JSON lines of sim-reference) plus, for each seed, the other seeds' random plans in --pool files (JSON
    lines of sim --results): independent of the seed measured."""
    seeds = [s for f in args.inputs for s in json.loads(Path(f).read_text())["seeds"]]
    base = _read_lines([args.reference_file]) if args.reference_file else []
    pool = [d for d in _read_lines(args.pool) if d["recipe"].startswith("random-")]
    refs = {}
    for s in seeds:
        own = f"random-s{s['seed']}-"
        docs = base + [d for d in pool if not d["recipe"].startswith(own)]
        plans = len({d["recipe"] for d in docs})
        refs[s["seed"]] = (plans, {k: v[0] for k, v in coefficients(fit(docs, "robust").cell_model).items()})

    def mae(p: dict, reference: dict) -> float:
        coef = {tuple(c[:4]): c[4] for c in p["coef"]}
        return float(np.mean([abs(coef.get(k, 1.0) - v) for k, v in reference.items()]))

    for s in seeds:
        ref_plans, reference = refs[s["seed"]]
        for p in s["random"] + s["designed"]:
            p["mae"] = mae(p, reference)
        r, d, last = s["random"][-1], _at_target(s), s["designed"][-1]
        after = (f"; after {last['plans']} designed plans: max std_err {last['max_std_err']:.4f}, MAE vs reference "
                 f"{last['mae']:.4f}" if last is not d else "")
        print(f"seed {s['seed']}: {r['plans']} random plans: max std_err {r['max_std_err']:.4f}, MAE vs reference "
              f"{r['mae']:.4f}; designed: {s['designed_plans_to_target']} plans to reach that max std_err "
              f"(max {d['max_std_err']:.4f}), MAE vs reference {d['mae']:.4f}{after}; reference {ref_plans} random "
              f"plans; plan choice max {s['choose_seconds_max']:.2f} s")
    needed = [s["designed_plans_to_target"] or np.inf for s in seeds]
    ref_counts = sorted({refs[s["seed"]][0] for s in seeds})
    went_on = any(_at_target(s) is not s["designed"][-1] for s in seeds)   # sim --past-target
    after = (f"; after {seeds[0]['designed'][-1]['plans']} designed plans "
             f"{np.median([s['designed'][-1]['mae'] for s in seeds]):.4f}" if went_on else "")
    print(f"sim ({len(seeds)} seeds; references of {ref_counts} random plans): designed plans to reach the max std_err "
          f"of the random plans {needed}, median {np.median(needed):g} (target <= {seeds[0]['random'][-1]['plans'] // 2}: "
          f"half the random plans); MAE vs reference: random median "
          f"{np.median([s['random'][-1]['mae'] for s in seeds]):.4f}, designed median "
          f"{np.median([_at_target(s)['mae'] for s in seeds]):.4f}{after}")
    span = str(ref_counts[0]) if len(ref_counts) == 1 else f"{ref_counts[0]}-{ref_counts[-1]}"
    conv = {"reference": f"{span} independent random plans",
            "reference_plans": max(ref_counts), "campaigns": {}}
    for s in seeds:
        for strategy in ("random", "designed"):
            conv["campaigns"][f"{strategy}-s{s['seed']}"] = {"strategy": strategy, "curve": s[strategy]}
    if args.chart:
        from services.statistics.charts import convergence_chart

        args.chart.write_bytes(convergence_chart(conv, title=f"Simulated cell (ETFA goal), {len(seeds)} seeds: "
                                                 "random against designed (A-optimal) learning plans"))
        print(f"chart: {args.chart}")
    return conv


def run_explore(args) -> dict:
    """mosaic-24 planned with the cell model of the authors' results (shared/data/safety_areas), then
    explored within each bound: predicted makespan increase and expected information per plan."""
    from services.planner import load_goal, load_task_properties
    from services.planner.exploration import explore
    from services.planner.solver import solve_goal
    from services.runtime import extjson

    data = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "safety_areas"
    model = CellModel.from_cell_model(fit(extjson.read_documents(data / "task_results.json"), "robust").cell_model)
    goal = load_goal(Path(__file__).resolve().parents[1] / "services" / "planner" / "goals" / "mosaic24.yaml",
                     load_task_properties(data / "task_properties.json"))
    rows = []
    for seed in range(args.seeds):
        plan = solve_goal(goal, model, "synergy", time_limit=5.0, seed=seed, samples=0)
        for bound in (0.01, 0.03, 0.05):
            x = explore(goal, model, plan, bound, seed=seed).planner["exploration"]
            rows.append({"seed": seed, **x})
            print(f"mosaic-24 seed {seed}, at most +{100 * bound:g} %: predicted makespan {x['production_makespan']:.2f} s "
                  f"-> {x['production_makespan'] * (1 + x['makespan_increase']):.2f} s ({100 * x['makespan_increase']:+.2f} %), "
                  f"expected information {x['production_information']:.3f} -> {x['information']:.3f} nats "
                  f"({x['candidates']} candidates within the bound, {x['time']:.1f} s)", flush=True)
    return {"kind": "explore", "rows": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("where", choices=("generator", "bound", "sim", "sim-reference", "sim-report", "explore"))
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--inputs", nargs="*", default=[], help="sim-report: JSON files of sim runs; generator: of "
                    "generator runs, summed up instead of run")
    ap.add_argument("--chart", type=Path, default=None, help="generator, sim-report: write the convergence chart here")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--plans", type=int, default=50, help="random plans to compare with")
    ap.add_argument("--budget", type=int, default=None,
                    help="designed plans per seed (generator: all run, default --plans/2; sim: most, default --plans)")
    ap.add_argument("--reference", type=int, default=400, help="sim: random plans of the reference fit")
    ap.add_argument("--reference-file", default=None, help="sim-report: the results of sim-reference (JSON lines)")
    ap.add_argument("--results", default=None, help="sim, sim-reference: append every plan's results here (JSON lines)")
    ap.add_argument("--pool", nargs="*", default=[], help="sim-report: results of sim runs whose random plans join "
                    "the reference of the other seeds")
    ap.add_argument("--past-target", action="store_true", help="sim: run the designed plans to --budget even after "
                    "they reach the random plans' max std_err (sim-report then gives both points)")
    ap.add_argument("--criterion", choices=design.CRITERIA, default="A")
    ap.add_argument("--data", choices=tuple(DATA), default="dirty", help="generator: the cell-model issue's dirty data "
                    "(default) or the generator's plain defaults")
    ap.add_argument("--tasks", type=int, default=4, help="bound: tasks per agent of the generator's cells")
    ap.add_argument("--json", type=Path, default=None, help="write the curves here")
    args = ap.parse_args()
    if args.budget is None:
        args.budget = args.plans // 2 if args.where == "generator" else args.plans
    if min(args.seeds, args.plans, args.budget, args.reference) < 1:
        ap.error("--seeds, --plans, --budget and --reference must be >= 1")
    if args.where == "sim-report" and not (args.inputs and (args.reference_file or args.pool)):
        ap.error("sim-report needs --inputs and --reference-file or --pool")
    if args.where == "sim-reference" and not args.results:
        ap.error("sim-reference needs --results")
    result = {"generator": run_generator, "bound": run_bound, "sim": run_sim, "sim-reference": sim_reference,
              "sim-report": sim_report, "explore": run_explore}[args.where](args)
    if args.json and args.where != "sim":
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
