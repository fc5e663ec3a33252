"""`hrc experiment learn`: the paper's experiment on the live stack.

Random plans that respect the agents' domains and pick-before-place (the robot moves four
orange and two blue cubes, the human four white and two blue, each place right after its
pick) go through the dispatcher to the simulated cell; then the statistics service
recomputes, and the learned durations and synergies are printed and written out.
"""
from __future__ import annotations

import base64
import logging
import math
import random
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import zenoh
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from services.clients import DispatcherClient, PlannerClient, RunFailed, StatisticsClient
from services.planner.design import check_criterion
from services.runtime import store as st
from services.runtime.collections import cell_model, plan_runs, task_durations, task_results, task_synergies
from services.runtime.bus import Bus, NoReply, RemoteError
from services.runtime.config import RuntimeConfig
from services.runtime.lifecycle import check
from services.runtime.synergy_matrix import synergy_matrix

log = logging.getLogger("experiment")

ROBOT, HUMAN = "ur5_on_guide", "human_right_arm"
# (pick, place, count) per agent: the ETFA goal
GOAL = {
    ROBOT: [("pick_orange_box", "place_orange_box", 4), ("pick_blue_box", "place_blue_box_ur5_on_guide", 2)],
    HUMAN: [("pick_white_box", "place_white_box", 4), ("pick_blue_box", "place_blue_box_human_right_arm", 2)],
}
TASKS_PER_PLAN = 2 * sum(n for parts in GOAL.values() for *_, n in parts)


def goal_units(agent: str) -> list[tuple[str, str]]:
    """The agent's (pick, place) pairs of the goal, one per cube."""
    return [(pick, place) for pick, place, n in GOAL[agent] for _ in range(n)]


def goal_plan(orders: dict[str, list[tuple[str, str]]], recipe: str) -> dict[str, Any]:
    """The plan of each agent's (pick, place) pairs in the given order (each place right after its pick)."""
    tasks = []
    for agent, pairs in orders.items():
        for i, (pick, place) in enumerate(pairs):
            short = "r" if agent == ROBOT else "h"
            pick_id, place_id = f"{short}{i}_{pick}", f"{short}{i}_{place}"
            tasks.append({"id": pick_id, "name": pick, "agent": agent})
            tasks.append({"id": place_id, "name": place, "agent": agent, "precedence": [pick_id]})
    return {"recipe": recipe, "tasks": tasks}


def random_plan(rng: random.Random, recipe: str) -> dict[str, Any]:
    orders = {}
    for agent in GOAL:
        pairs = goal_units(agent)
        rng.shuffle(pairs)
        orders[agent] = pairs
    return goal_plan(orders, recipe)


def designed_plan(model_docs: list[dict[str, Any]], recipe: str, criterion: str = "A",
                  timings: list[dict[str, Any]] = ()) -> tuple[dict[str, Any], float]:
    """The goal's most informative plan for the cell model (services.planner.design: every distinct
    order of each agent's pairs scored against the posterior of `model_docs`, the cell_model documents;
    none yet: the model's prior; timelines with the idle gaps of `timings`, the executions so far as
    (recipe, agent, t_start, t_end)). Returns the plan and the seconds its choice took."""
    from services.planner import design
    from services.planner.errors import PlanningError
    from services.planner.model import CellModel

    t0 = time.perf_counter()
    try:
        model = CellModel.from_cell_model(model_docs) if model_docs else None
    except PlanningError:  # no task with a nominal duration yet
        model = None
    units = {a: goal_units(a) for a in GOAL}
    prior = design.design_prior({a: [t for u in us for t in u] for a, us in units.items()}, model,
                                design.idle_gaps(timings))
    candidates = design.order_candidates(prior, units)
    best, _ = design.choose(prior, candidates, criterion)
    seqs = design.plan_sequences(prior, candidates[best], units)
    plan = goal_plan({a: list(zip(seq[::2], seq[1::2])) for a, seq in seqs.items()}, recipe)
    return plan, time.perf_counter() - t0


def goal_task_properties() -> list[dict[str, Any]]:
    """Task properties of the goal's tasks, for a cell run without the simulated executor
    (which registers its own)."""
    agents: dict[str, list[str]] = {}
    for agent, parts in GOAL.items():
        for pick, place, _ in parts:
            for name in (pick, place):
                agents.setdefault(name, []).append(agent)
    return [{"name": n, "type": n.split("_")[0], "agent": a, "goal": []} for n, a in agents.items()]


# s a campaign keeps trying a step that fails for a passing reason (a service restarting, the
# store or the router away for a moment) before it gives up with that reason
RETRY_FOR = 120.0


def retrying(stop, what: str, fn, timeout: float = RETRY_FOR):
    """fn() again while it fails for a passing reason: nobody answered (the service is being
    restarted), the store is unreachable or paused, the router is away. A long campaign
    outlives such moments; RuntimeError naming `what` after `timeout`."""
    deadline = time.monotonic() + timeout
    while True:
        check(stop)
        try:
            return fn()
        except RemoteError as exc:
            if exc.code != "unavailable" or time.monotonic() > deadline:
                raise
            why = exc.reason
        except (NoReply, st.StoreUnavailable, zenoh.ZError) as exc:
            if time.monotonic() > deadline:
                raise RuntimeError(f"{what}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
            why = type(exc).__name__
        log.info("retrying", extra={"step": what, "cause": why})
        if stop is not None:
            stop.wait(0.5)
        else:
            time.sleep(0.5)


LOG_LINES = 20  # progress lines a campaign writes to a log that is not a terminal


def advance(progress: Progress, bar, **fields: Any) -> None:
    """One more step on the bar. A console that is not a terminal (`make run > log`, systemd)
    shows no live bar, so it gets a plain line every 1/LOG_LINES of the way instead."""
    progress.update(bar, advance=1, **fields)
    if progress.console.is_terminal:
        return
    task = next(t for t in progress.tasks if t.id == bar)
    step = max(1, math.ceil((task.total or 1) / LOG_LINES))
    if task.completed % step == 0 or task.completed == task.total:
        progress.console.print(f"{task.description} {task.completed:g}/{task.total:g}, {task.elapsed or 0:.0f} s: "
                               + ", ".join(str(v) for v in fields.values()))


def submit_plan(dispatcher: DispatcherClient, plan: dict[str, Any], stop=None) -> None:
    """Hand a plan to the dispatcher, again if no reply came: a dispatcher restarted meanwhile
    resumes it from the store and answers `resumed`, or, once it ran to its end, says it exists."""
    tries = 0

    def attempt():
        nonlocal tries
        tries += 1
        try:
            return dispatcher.submit(plan)
        except RemoteError as exc:
            if exc.code == "conflict" and tries > 1:  # ours, from an attempt whose reply was lost
                return {"recipe": plan["recipe"], "accepted": True, "resumed": True}
            raise

    reply = retrying(stop, f"submitting plan {plan['recipe']}", attempt)
    if not reply.get("accepted"):
        raise RuntimeError(f"the dispatcher did not accept {plan['recipe']}: {reply}")


def run_random_plans(bus: Bus, rng: random.Random, prefix: str, count: int, plan_timeout: float) -> None:
    """Run `count` random plans one after the other in the bus's cell (recipes prefix-000, …)."""
    dispatcher = DispatcherClient(bus, watch=True)
    for k in range(count):
        plan = random_plan(rng, f"{prefix}-{k:03d}")
        status, reason = run_plan(dispatcher, plan, plan_timeout)
        if status != "finished":
            raise RunFailed(f"plan {plan['recipe']} {status}: {reason}")


def run_plan(dispatcher: DispatcherClient, plan: dict[str, Any], timeout: float, stop=None) -> tuple[str, str]:
    """Submit a plan and follow it to its end: (status, reason), finished, aborted or cancelled;
    RuntimeError if it took longer than timeout."""
    submit_plan(dispatcher, plan, stop)
    try:
        end = dispatcher.follow(plan["recipe"], timeout, stop=stop)
    except TimeoutError as exc:
        raise RuntimeError(f"{exc}; is the HMI in simulation mode (HRC_HMI_MODE=simulation) and the executor "
                           f"running?") from None
    return end["status"], end["reason"]


STRATEGIES = ("random", "designed")
COEFFICIENTS = 2 * len({t for u in goal_units(ROBOT) for t in u}) * len({t for u in goal_units(HUMAN) for t in u})


@dataclass
class Campaign:
    recipes: list[str]
    wall: float
    results: int
    durations: list[dict[str, Any]]
    synergies: list[dict[str, Any]]
    recompute: dict[str, Any]
    strategy: str = "random"
    criterion: str | None = None            # a designed campaign's (services.planner.design.CRITERIA)
    # per plan (designed, or with a target std_err): executions, max and median std_err of the cell model
    curve: list[dict[str, Any]] | None = None
    choice_seconds: list[float] | None = None
    stopped: str = "plans"                  # "plans", "budget" or "target"
    ended: dict[str, tuple[str, str]] = field(default_factory=dict)   # recipe -> (status, reason)

    @property
    def not_finished(self) -> dict[str, tuple[str, str]]:
        return {r: e for r, e in self.ended.items() if e[0] != "finished"}


def check_campaign(strategy: str, criterion: str) -> None:
    """ValueError for a strategy or a designed plans' criterion that run_campaign does not know."""
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r}; expected {' or '.join(STRATEGIES)}")
    check_criterion(criterion)


def run_campaign(cfg: RuntimeConfig, bus: Bus, store: st.Store, plans: int, seed: int, console: Console,
                 method: str = "paper", plan_timeout: float = 300.0, strategy: str = "random",
                 target_stderr: float | None = None, criterion: str = "A", stop=None) -> Campaign:
    """Run up to `plans` learning plans: random (the authors') or designed (each the most informative for
    the cell model after the plans before it); with target_stderr, stop once every coefficient's std_err
    is at most that. A plan that aborts (a task failed) is recorded with its reason and the campaign
    goes on; steps that fail for a passing reason (a service restarting) are retried."""
    from services.statistics.convergence import curve_point

    check_campaign(strategy, criterion)
    rng = random.Random(seed)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
    dispatcher = DispatcherClient(bus, watch=True)
    statistics = StatisticsClient(bus)
    tag = "" if strategy == "random" else f"-{strategy}"
    recipes = [f"learn-{stamp}-s{seed}{tag}-{k:03d}" for k in range(plans)]
    follow = strategy == "designed" or target_stderr is not None  # the cell model after every plan
    curve: list[dict[str, Any]] = []
    choice: list[float] = []
    model_docs: list[dict[str, Any]] = []
    timings: list[dict[str, Any]] = []
    stopped = "budget" if strategy == "designed" else "plans"
    ended: dict[str, tuple[str, str]] = {}
    t0 = time.monotonic()
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[stored]}"),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    stored_before = retrying(stop, "counting results", lambda: task_results.count(store))
    with Progress(*columns, console=console, transient=False) as progress:
        bar = progress.add_task("plans", total=plans, stored="results stored: 0")
        stored = 0
        for k, recipe in enumerate(recipes):
            if strategy == "designed":
                plan, seconds = designed_plan(model_docs, recipe, criterion, timings)
                choice.append(seconds)
            else:
                plan = random_plan(rng, recipe)
            ended[recipe] = run_plan(dispatcher, plan, plan_timeout, stop)
            if ended[recipe][0] != "finished":
                progress.console.print(f"plan {recipe} {ended[recipe][0]}: {ended[recipe][1]}")
            # a run ends once its results are stored
            stored = retrying(stop, "counting results", lambda: task_results.count(store) - stored_before)
            status = f"results stored: {stored}"
            if strategy == "designed":  # the run's task times, for the idle gaps (the dispatcher's status)
                run = retrying(stop, "reading the run", lambda: dispatcher.status(recipe))
                agent_of = {t["id"]: t["agent"] for t in plan["tasks"]}
                timings += [{"recipe": recipe, "agent": agent_of[i], "t_start": ts["t_start"], "t_end": ts["t_end"]}
                            for i, ts in (run.get("tasks") or {}).items()
                            if i in agent_of and ts.get("t_start") is not None and ts.get("t_end") is not None]
            if follow:
                retrying(stop, "recomputing the statistics", lambda: statistics.recompute({"method": method}))
                model_docs = retrying(stop, "reading the cell model",  # one document per task
                                      lambda: cell_model.find(store, bare=True))
                point = curve_point(model_docs, None, stored)
                point["unknown"] += max(0, COEFFICIENTS - point["coefficients"])  # pairs not seen together yet
                curve.append({**point, "plans": k + 1})
                if point["max_std_err"] is not None:
                    status += f", max std_err {point['max_std_err']:.4f}"
            advance(progress, bar, stored=status)
            if target_stderr is not None and curve and curve[-1]["unknown"] == 0 \
                    and curve[-1]["max_std_err"] <= target_stderr:
                recipes, stopped = recipes[:k + 1], "target"
                break
    wall = time.monotonic() - t0
    results = stored
    reply = retrying(stop, "recomputing the statistics", lambda: statistics.recompute({"method": method}))
    durations, synergies = retrying(stop, "reading the statistics", lambda: (
        task_durations.find(store, bare=True), task_synergies.find(store, bare=True)))
    return Campaign(recipes, wall, results, durations, synergies, reply, strategy,
                    criterion if strategy == "designed" else None, curve if follow else None, choice or None,
                    stopped, ended)

def ended_summary(camp: Campaign) -> str:
    """'48 finished, 2 aborted (task r3_pick_blue_box failed: …; …)'."""
    counts: dict[str, int] = {}
    for status, _ in camp.ended.values():
        counts[status] = counts.get(status, 0) + 1
    text = ", ".join(f"{n} {status}" for status, n in sorted(counts.items(), key=lambda kv: kv[0] != "finished"))
    reasons = sorted({reason for status, reason in camp.not_finished.values()})
    return text + (f" ({'; '.join(reasons)})" if reasons else "")


def matrix_table(synergies, agent: str, other: str) -> Table:
    m = synergy_matrix(synergies, agent, other)
    table = Table(title=f"synergy s: {agent} tasks (rows) while {other} does (columns)")
    table.add_column("")
    for c in m["cols"]:
        table.add_column(c, justify="right")
    for r, values, errors in zip(m["rows"], m["synergy"], m["std_err"]):
        table.add_row(r, *("–" if s is None else f"{s:.2f}" + (f" ±{e:.2f}" if e is not None else "")
                           for s, e in zip(values, errors)))
    return table


def durations_table(durations) -> Table:
    table = Table(title="task durations (s)")
    for col in ("agent", "task", "expected", "std", "median", "min", "max", "n"):
        table.add_column(col, justify="left" if col in ("agent", "task") else "right")
    for d in sorted(durations, key=lambda d: (d["agent"], d["name"])):
        table.add_row(d["agent"], d["name"], *(f"{d[k]:.2f}" if d.get(k) is not None else "–"
                                               for k in ("expected_duration", "duration_stddev", "median", "min", "max")),
                      str(d["counter"]))
    return table


def write_outputs(out: Path, cfg: RuntimeConfig, bus: Bus, store: st.Store, camp: Campaign, plans: int,
                  seed: int, stop=None) -> list[str]:
    """Collections, charts and report.md in `out`; returns the Fig. 5 violations it reports."""
    from services.statistics import FIG5_FINDING, fig5_violations

    from .exchange import export_cell

    out.mkdir(parents=True, exist_ok=True)
    retrying(stop, "exporting the statistics",
             lambda: export_cell(store, out, cfg.cell, [task_durations.NAME, task_synergies.NAME]))
    first = next((r for r in camp.recipes if camp.ended.get(r, ("finished",))[0] == "finished"), camp.recipes[0])
    charts = {"durations.png": {"kind": "durations"}, "synergy_bars.png": {"kind": "synergy_bars"},
              f"synergy_heatmap_{ROBOT}.png": {"kind": "synergy_heatmap", "agent": ROBOT, "concurrent_agent": HUMAN},
              f"synergy_heatmap_{HUMAN}.png": {"kind": "synergy_heatmap", "agent": HUMAN, "concurrent_agent": ROBOT},
              "timeline_first_plan.png": {"kind": "timeline", "recipe": first}}
    for name, req in charts.items():
        reply = retrying(stop, f"drawing {name}", lambda: StatisticsClient(bus).chart(req))
        (out / name).write_bytes(base64.b64decode(reply["data"]))
    convergence = None
    if len(camp.recipes) >= 2:  # every learning campaign of the cell against the longest, refitted plan by plan
        reply = retrying(stop, "drawing convergence.png",
                         lambda: StatisticsClient(bus).chart({"kind": "convergence"}, timeout=300), timeout=600)
        (out / "convergence.png").write_bytes(base64.b64decode(reply["data"]))
        convergence = "convergence.png"
    problems = fig5_violations(synergy_matrix(camp.synergies, ROBOT, HUMAN))
    chosen = f", {camp.criterion}-optimal" if camp.criterion else ""
    lines = [f"# Learning run: {len(camp.recipes)} {camp.strategy} plans (seed {seed}{chosen})", "",
             f"- cell `{cfg.cell}`, {len(camp.recipes)} plans ({ended_summary(camp)}), {camp.results} results "
             f"stored (expected {len(camp.recipes) * TASKS_PER_PLAN} if every plan finished), campaign "
             f"{camp.wall:.1f} s wall"
             + ("" if camp.strategy == "random" else f"; stopped at the {camp.stopped}")
             + (f"; plan choice {max(camp.choice_seconds):.2f} s at most" if camp.choice_seconds else ""),
             f"- statistics: method `{camp.recompute['method']}`, {camp.recompute['durations']} durations, "
             f"{camp.recompute['synergies']} synergies from {camp.recompute['results']} results", "",
             "## The paper's finding (Fig. 5) on the robot's matrix", "",
             FIG5_FINDING[0].upper() + FIG5_FINDING[1:] + ": "
             + ("**reproduced**." if not problems else "**not reproduced**: " + "; ".join(problems)),
             ""]
    for agent, other in ((ROBOT, HUMAN), (HUMAN, ROBOT)):
        m = synergy_matrix(camp.synergies, agent, other)
        lines += [f"## Synergies of {agent} while {other} works", "", "| | " + " | ".join(m["cols"]) + " |",
                  "|---|" + "---|" * len(m["cols"])]
        for r, values in zip(m["rows"], m["synergy"]):
            lines.append(f"| {r} | " + " | ".join("–" if s is None else f"{s:.3f}" for s in values) + " |")
        lines += ["", f"![heatmap](synergy_heatmap_{agent}.png)", ""]
    if camp.curve or convergence:
        lines += ["## Convergence of the cell model", ""]
    if camp.curve:
        lines += ["| plans | executions | max std_err | median std_err | coefficients not seen yet |", "|---|---|---|---|---|"]
        lines += [f"| {p['plans']} | {p['executions']} | {fmt_value(p['max_std_err'])} | {fmt_value(p['median_std_err'])} | "
                  f"{p['unknown']} |" for p in camp.curve]
        lines.append("")
    if convergence:
        lines += ["Every learning campaign of the cell, the cell model refitted on its first plans; the error is "
                  "against the campaign with the most plans.", "", f"![convergence]({convergence})", ""]
    lines += ["## Durations", "", "| agent | task | expected (s) | std | n |", "|---|---|---|---|---|"]
    for d in sorted(camp.durations, key=lambda d: (d["agent"], d["name"])):
        lines.append(f"| {d['agent']} | {d['name']} | {d['expected_duration']:.3f} | "
                     f"{(d.get('duration_stddev') or 0):.3f} | {d['counter']} |")
    lines += ["", "![durations](durations.png)", "", "![synergy bars](synergy_bars.png)", "",
              "![first plan](timeline_first_plan.png)", ""]
    (out / "report.md").write_text("\n".join(lines))
    return problems


def fmt_value(x: float | None) -> str:
    return "–" if x is None else f"{x:.4f}"


# -- `hrc experiment compare`: baseline against synergy plans, executed -------------------------------

COMPARE_MODES = ("baseline", "synergy")
COMPARE_PREFIX = "cmp-"  # recipes of the comparison's runs: cmp-<stamp>-<mode>-<k>
MOSAIC_GOAL = Path(__file__).resolve().parents[1] / "planner" / "goals" / "mosaic24.yaml"


def read_compare_goal(path: Path) -> str:
    """The goal file's text, checked as the planner service will check it against the simulated
    cell's tasks, so a bad goal is refused before any stack starts (PlanningError)."""
    from services.planner.errors import PlanningError
    from services.planner.goal import goal_from_dict, parse_goal_text, task_properties_from_documents
    from services.runtime.files import InputFileError, read_text
    from sim.cell import build_catalogue

    try:
        text = read_text(path)
    except InputFileError as exc:
        raise PlanningError(str(exc)) from None
    props = task_properties_from_documents(s.to_properties() for s in build_catalogue(ROBOT, HUMAN).values())
    try:
        goal_from_dict(parse_goal_text(text, str(path)), props)
    except PlanningError as exc:
        raise PlanningError(exc if str(exc).startswith(str(path)) else f"{path}: {exc}") from None
    return text


@dataclass
class Comparison:
    plans: dict[str, dict[str, Any]]        # mode -> the plan (from the planner service)
    recipes: dict[str, list[str]]
    executed: dict[str, list[float]]        # mode -> executed makespan of each run (s, simulated time)
    wall: float
    goal: str = "mosaic-24"                 # the goal's name, for the report and the chart

    def stats(self, mode: str) -> tuple[float, float]:
        import numpy as np

        x = np.asarray(self.executed[mode], dtype=float)
        return float(x.mean()), float(x.std(ddof=1)) if len(x) > 1 else 0.0

    def predicted(self, mode: str) -> float:
        """The predicted mean makespan: the Monte Carlo mean of the cell model, else the point prediction."""
        report = self.plans[mode]["planner"]
        return float((report.get("prediction") or {}).get("mean", report["predicted_makespan"]))

    def interval(self, mode: str) -> tuple[float, float] | None:
        """The 90 % interval predicted for one run (None without a cell model)."""
        prediction = self.plans[mode]["planner"].get("prediction")
        return tuple(prediction["interval"]) if prediction else None

    def coverage(self, mode: str) -> float | None:
        """The share of runs whose makespan fell inside the predicted interval."""
        iv = self.interval(mode)
        if iv is None or not self.executed[mode]:
            return None
        return sum(iv[0] <= x <= iv[1] for x in self.executed[mode]) / len(self.executed[mode])

    def error(self, mode: str) -> float:
        """Predicted mean over executed mean, minus 1."""
        return self.predicted(mode) / self.stats(mode)[0] - 1.0

    @property
    def executed_ratio(self) -> float:
        return self.stats("synergy")[0] / self.stats("baseline")[0]

    @property
    def predicted_ratio(self) -> float:
        return self.predicted("synergy") / self.predicted("baseline")


def executed_makespan(run: dict[str, Any]) -> float:
    makespan, finished = plan_runs.executed_makespan(run)
    if not finished:
        raise RuntimeError(f"plan run {run['recipe']} finished but the dispatcher reports no finished task")
    return makespan


def goal_name(path: Path) -> str:
    """How the report and the chart name a goal: the shipped mosaic-24 as the authors do, else the file."""
    return "mosaic-24" if path.resolve() == MOSAIC_GOAL else path.stem


def run_comparison(cfg: RuntimeConfig, bus: Bus, store: st.Store, runs: int, time_limit: float, console: Console,
                   goal_text: str, replan: bool = False, seed: int = 0, plan_timeout: float = 300.0,
                   goal: str = "mosaic-24", model: str = "cell_model", stop=None) -> Comparison:
    """Plan the goal in both modes with the planner service, then run the two plans alternately."""
    plans = {}
    for mode in COMPARE_MODES:
        request = {"goal": goal_text, "mode": mode, "time_limit": time_limit, "seed": seed, "replan": replan,
                   "model": model}
        plans[mode] = retrying(stop, f"planning the {mode} plan", lambda: PlannerClient(bus).solve(request))
        p = plans[mode]["planner"]
        pred = p.get("prediction")
        console.print(f"{mode} plan {plans[mode]['plan_id']}: predicted makespan "
                      + (f"mean {pred['mean']:.2f} s, 90 % interval [{pred['interval'][0]:.2f}, {pred['interval'][1]:.2f}] s"
                         if pred else f"{p['predicted_makespan']:.2f} s")
                      + f" ({(p.get('model') or {}).get('source', 'paper')} model, {p['status']}, {p['solve_time']:.1f} s)")
    dispatcher = DispatcherClient(bus, watch=True)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
    recipes: dict[str, list[str]] = {m: [] for m in COMPARE_MODES}
    executed: dict[str, list[float]] = {m: [] for m in COMPARE_MODES}
    t0 = time.monotonic()
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[last]}"),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    with Progress(*columns, console=console, transient=False) as progress:
        bar = progress.add_task("runs", total=runs * len(COMPARE_MODES), last="")
        for k in range(runs):
            for mode in COMPARE_MODES:  # alternately, so slow drifts of the cell hit both alike
                recipe = f"{COMPARE_PREFIX}{stamp}-{mode}-{k:03d}"
                status, reason = run_plan(dispatcher, {**plans[mode], "recipe": recipe}, plan_timeout, stop)
                if status != "finished":
                    raise RunFailed(f"plan {recipe} {status}: {reason}")
                recipes[mode].append(recipe)
                run = retrying(stop, "asking the dispatcher for the makespan", lambda: dispatcher.status(recipe))
                executed[mode].append(executed_makespan(run))
                advance(progress, bar, last=f"{mode} {executed[mode][-1]:.1f} s")
    return Comparison(plans, recipes, executed, time.monotonic() - t0, goal)


def comparison_chart(cmp: Comparison, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    colours = {"baseline": "#7f8c8d", "synergy": "#2e86c1"}
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.2), gridspec_kw={"width_ratios": [1, 1.6]})
    rng = np.random.default_rng(0)
    data = [cmp.executed[m] for m in COMPARE_MODES]
    box = ax.boxplot(data, positions=range(len(COMPARE_MODES)), widths=0.5, patch_artist=True, showfliers=False)
    for patch, mode in zip(box["boxes"], COMPARE_MODES):
        patch.set_facecolor(colours[mode])
        patch.set_alpha(0.35)
    for i, mode in enumerate(COMPARE_MODES):
        mean, std = cmp.stats(mode)
        xs = i + rng.uniform(-0.15, 0.15, len(cmp.executed[mode]))
        ax.scatter(xs, cmp.executed[mode], s=10, color=colours[mode], alpha=0.8, zorder=3)
        ax.errorbar([i + 0.32], [mean], yerr=[std], fmt="o", color="black", capsize=4, ms=4, zorder=4,
                    label="executed mean ± std" if i == 0 else None)
        iv = cmp.interval(mode)
        if iv is not None:
            ax.vlines(i - 0.32, iv[0], iv[1], color="#e67e22", lw=2, zorder=3,
                      label="predicted 90 % interval, one run" if i == 0 else None)
        ax.scatter([i - 0.32], [cmp.predicted(mode)], marker="D", s=40, color="#e67e22", zorder=4,
                   label="predicted mean (learned model)" if i == 0 else None)
        ax.annotate(f"{mean:.1f} ± {std:.1f} s", (i, max(cmp.executed[mode])), textcoords="offset points",
                    xytext=(0, 6), ha="center", fontsize=8)
        ax2.plot(range(1, len(cmp.executed[mode]) + 1), cmp.executed[mode], "o-", ms=3, color=colours[mode], label=mode)
    ax.set_xticks(range(len(COMPARE_MODES)), COMPARE_MODES)
    ax.set_ylabel("executed makespan (s, simulated)")
    ax.set_title(f"synergy / baseline: executed {cmp.executed_ratio:.3f}, predicted {cmp.predicted_ratio:.3f}", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    values = [x for v in cmp.executed.values() for x in v] + [cmp.predicted(m) for m in COMPARE_MODES] \
        + [x for m in COMPARE_MODES for x in (cmp.interval(m) or ())]
    span = max(values) - min(values)
    ax.set_ylim(min(values) - 0.1 * span - 0.5, max(values) + 0.15 * span + 0.5)
    ax.set_xlim(-0.6, len(COMPARE_MODES) - 0.4)
    ax2.set_xlabel("run (baseline and synergy alternate)")
    ax2.set_ylabel("executed makespan (s)")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_comparison(out: Path, cfg: RuntimeConfig, cmp: Comparison, runs: int, docs_chart: Path | None,
                     console: Console) -> None:
    import json

    out.mkdir(parents=True, exist_ok=True)
    title = f"{cmp.goal} in the simulated cell, cell {cfg.cell}: {runs} runs of each plan"
    comparison_chart(cmp, out / "plan_comparison.png", title)
    if docs_chart is not None:
        try:
            docs_chart.parent.mkdir(parents=True, exist_ok=True)
            docs_chart.write_bytes((out / "plan_comparison.png").read_bytes())
        except OSError as exc:
            console.print(f"[yellow]could not write {docs_chart}: {exc.strerror or exc}[/yellow]")
    summary = {"cell": cfg.cell, "goal": cmp.goal, "runs": runs, "wall": round(cmp.wall, 1),
               "executed_ratio": round(cmp.executed_ratio, 4), "predicted_ratio": round(cmp.predicted_ratio, 4),
               "modes": {m: {"plan_id": cmp.plans[m]["plan_id"], "predicted_mean": round(cmp.predicted(m), 3),
                             "predicted_point": cmp.plans[m]["planner"]["predicted_makespan"],
                             "predicted_interval": cmp.interval(m), "coverage": cmp.coverage(m),
                             "prediction_error": round(cmp.error(m), 4),
                             "model": cmp.plans[m]["planner"].get("model"),
                             "executed_mean": round(cmp.stats(m)[0], 3), "executed_std": round(cmp.stats(m)[1], 3),
                             "executed": [round(x, 3) for x in cmp.executed[m]], "recipes": cmp.recipes[m]}
                         for m in COMPARE_MODES}}
    (out / "comparison.json").write_text(json.dumps(summary, indent=2) + "\n")
    for m in COMPARE_MODES:
        (out / f"plan_{m}.json").write_text(json.dumps(cmp.plans[m], indent=2, default=str) + "\n")
    lines = [f"# Plan comparison: {cmp.goal}, {runs} runs of each plan", "",
             "| plan | predicted mean (s) | predicted 90 % interval (s) | executed mean (s) | std (s) | error | "
             "coverage | min | max |", "|---|---|---|---|---|---|---|---|---|"]
    for m in COMPARE_MODES:
        mean, std = cmp.stats(m)
        iv, cov = cmp.interval(m), cmp.coverage(m)
        lines.append(f"| {m} | {cmp.predicted(m):.2f} | " + (f"[{iv[0]:.2f}, {iv[1]:.2f}]" if iv else "–")
                     + f" | {mean:.2f} | {std:.2f} | {100 * cmp.error(m):+.1f} % | "
                     + (f"{100 * cov:.0f} %" if cov is not None else "–")
                     + f" | {min(cmp.executed[m]):.2f} | {max(cmp.executed[m]):.2f} |")
    source = (cmp.plans[COMPARE_MODES[0]]["planner"].get("model") or {}).get("source", "paper")
    lines += ["", f"Model: `{source}`; coverage is the share of runs inside the predicted interval.", "",
              f"synergy / baseline: executed **{cmp.executed_ratio:.3f}**, predicted {cmp.predicted_ratio:.3f}", "",
              "![comparison](plan_comparison.png)", ""]
    (out / "comparison.md").write_text("\n".join(lines))


def comparison_table(cmp: Comparison) -> Table:
    table = Table(title=f"{cmp.goal}: executed makespan in the simulated cell (s)")
    for col in ("plan", "predicted mean", "90 % interval", "executed mean", "std", "error", "coverage", "min", "max",
                "runs"):
        table.add_column(col, justify="left" if col == "plan" else "right")
    for m in COMPARE_MODES:
        mean, std = cmp.stats(m)
        iv, cov = cmp.interval(m), cmp.coverage(m)
        table.add_row(m, f"{cmp.predicted(m):.2f}", f"[{iv[0]:.2f}, {iv[1]:.2f}]" if iv else "–", f"{mean:.2f}",
                      f"{std:.2f}", f"{100 * cmp.error(m):+.1f} %", f"{100 * cov:.0f} %" if cov is not None else "–",
                      f"{min(cmp.executed[m]):.2f}", f"{max(cmp.executed[m]):.2f}", str(len(cmp.executed[m])))
    return table
