"""`hrc experiment learn`: the paper's experiment on the live stack.

Random plans that respect the agents' domains and pick-before-place (the robot moves four
orange and two blue cubes, the human four white and two blue, each place right after its
pick) go through the dispatcher to the simulated cell; then the statistics service
recomputes, and the learned durations and synergies are printed and written out.
"""
from __future__ import annotations

import base64
import logging
import queue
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

from services.runtime import plan_runs
from services.runtime import store as st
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


def random_plan(rng: random.Random, recipe: str) -> dict[str, Any]:
    tasks = []
    for agent, parts in GOAL.items():
        pairs = [(pick, place) for pick, place, n in parts for _ in range(n)]
        rng.shuffle(pairs)
        for i, (pick, place) in enumerate(pairs):
            short = "r" if agent == ROBOT else "h"
            pick_id, place_id = f"{short}{i}_{pick}", f"{short}{i}_{place}"
            tasks.append({"id": pick_id, "name": pick, "agent": agent})
            tasks.append({"id": place_id, "name": place, "agent": agent, "precedence": [pick_id]})
    return {"recipe": recipe, "tasks": tasks}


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


def submit_plan(bus: Bus, plan: dict[str, Any], stop=None) -> None:
    """Hand a plan to the dispatcher, again if no reply came: a dispatcher restarted meanwhile
    resumes it from the store and answers `resumed`, or, once it ran to its end, says it exists."""
    tries = 0

    def attempt():
        nonlocal tries
        tries += 1
        try:
            return bus.request(bus.key("dispatcher", "plan"), plan, timeout=30)
        except RemoteError as exc:
            if exc.code == "conflict" and tries > 1:  # ours, from an attempt whose reply was lost
                return {"recipe": plan["recipe"], "accepted": True, "resumed": True}
            raise

    reply = retrying(stop, f"submitting plan {plan['recipe']}", attempt)
    if not reply.get("accepted"):
        raise RuntimeError(f"the dispatcher did not accept {plan['recipe']}: {reply}")


def run_random_plans(bus: Bus, rng: random.Random, prefix: str, count: int, plan_timeout: float) -> None:
    """Run `count` random plans one after the other in the bus's cell (recipes prefix-000, …)."""
    events: queue.Queue = queue.Queue()
    bus.subscribe(bus.key("plan", "*", "event"), "plan_event", lambda k, m: events.put(m))
    for k in range(count):
        plan = random_plan(rng, f"{prefix}-{k:03d}")
        bus.request(bus.key("dispatcher", "plan"), plan, timeout=60)
        wait_for_end(bus, events, plan["recipe"], plan_timeout)


def plan_end(bus: Bus, events: queue.Queue, recipe: str, timeout: float, stop=None) -> tuple[str, str]:
    """(status, reason) once the run ended: finished, aborted or cancelled; RuntimeError if it
    took too long. Events may be lost (a router restart), so the dispatcher is also asked for
    the run's status now and then."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        check(stop)
        try:
            ev = events.get(timeout=2.0)
            status, reason = (ev["event"], ev.get("reason", "")) if ev["recipe"] == recipe else (None, "")
        except queue.Empty:
            try:
                run = bus.request(bus.key("dispatcher", "command"), {"recipe": recipe, "command": "status"}, timeout=5)
                status, reason = run["status"], run.get("reason", "")
            except Exception:  # the dispatcher restarting: ask again later
                continue
        if status in ("finished", "aborted", "cancelled"):
            return status, reason
    raise RuntimeError(f"plan {recipe} did not finish within {timeout:g} s; is the HMI in simulation mode "
                       f"(HRC_HMI_MODE=simulation) and the executor running?")


def wait_for_end(bus: Bus, events: queue.Queue, recipe: str, timeout: float, stop=None) -> None:
    """Until the run finished (RuntimeError if it aborted or took too long)."""
    status, reason = plan_end(bus, events, recipe, timeout, stop)
    if status != "finished":
        raise RuntimeError(f"plan {recipe} {status}: {reason}")


@dataclass
class Campaign:
    recipes: list[str]
    wall: float
    results: int
    durations: list[dict[str, Any]]
    synergies: list[dict[str, Any]]
    recompute: dict[str, Any]
    ended: dict[str, tuple[str, str]] = field(default_factory=dict)   # recipe -> (status, reason)

    @property
    def not_finished(self) -> dict[str, tuple[str, str]]:
        return {r: e for r, e in self.ended.items() if e[0] != "finished"}


def run_campaign(cfg: RuntimeConfig, bus: Bus, store: st.Store, plans: int, seed: int, console: Console,
                 method: str = "paper", plan_timeout: float = 300.0, stop=None) -> Campaign:
    """The random plans one after the other; a plan that aborts (a task failed) is recorded with
    its reason and the campaign goes on; then the statistics recompute."""
    rng = random.Random(seed)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
    events: queue.Queue = queue.Queue()
    bus.subscribe(bus.key("plan", "*", "event"), "plan_event", lambda k, m: events.put(m))
    recipes = [f"learn-{stamp}-s{seed}-{k:03d}" for k in range(plans)]
    ended: dict[str, tuple[str, str]] = {}
    t0 = time.monotonic()
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[stored]}"),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    stored_before = retrying(stop, "counting results", store.result_count)
    with Progress(*columns, console=console, transient=False) as progress:
        bar = progress.add_task("plans", total=plans, stored="results stored: 0")
        stored = 0
        for recipe in recipes:
            submit_plan(bus, random_plan(rng, recipe), stop)
            ended[recipe] = plan_end(bus, events, recipe, plan_timeout, stop)
            if ended[recipe][0] != "finished":
                progress.console.print(f"plan {recipe} {ended[recipe][0]}: {ended[recipe][1]}")
            # a run ends once its results are stored
            stored = retrying(stop, "counting results", lambda: store.result_count() - stored_before)
            progress.update(bar, advance=1, stored=f"results stored: {stored}")
    wall = time.monotonic() - t0
    reply = retrying(stop, "recomputing the statistics",
                     lambda: bus.request(bus.key("statistics", "recompute"), {"method": method}, timeout=300))
    durations, synergies = retrying(stop, "reading the statistics", lambda: (
        store.find(st.TASK_DURATIONS, projection={"_id": 0, "cell": 0}),
        store.find(st.TASK_SYNERGIES, projection={"_id": 0, "cell": 0})))
    return Campaign(recipes, wall, stored, durations, synergies, reply, ended)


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
             lambda: export_cell(store, out, cfg.cell, [st.TASK_DURATIONS, st.TASK_SYNERGIES]))
    first = next((r for r in camp.recipes if camp.ended.get(r, ("finished",))[0] == "finished"), camp.recipes[0])
    charts = {"durations.png": {"kind": "durations"}, "synergy_bars.png": {"kind": "synergy_bars"},
              f"synergy_heatmap_{ROBOT}.png": {"kind": "synergy_heatmap", "agent": ROBOT, "concurrent_agent": HUMAN},
              f"synergy_heatmap_{HUMAN}.png": {"kind": "synergy_heatmap", "agent": HUMAN, "concurrent_agent": ROBOT},
              "timeline_first_plan.png": {"kind": "timeline", "recipe": first}}
    for name, req in charts.items():
        reply = retrying(stop, f"drawing {name}", lambda: bus.request(bus.key("statistics", "chart"), req, timeout=120))
        (out / name).write_bytes(base64.b64decode(reply["data"]))
    problems = fig5_violations(synergy_matrix(camp.synergies, ROBOT, HUMAN))
    lines = [f"# Learning run: {plans} random plans (seed {seed})", "",
             f"- cell `{cfg.cell}`, {len(camp.recipes)} plans ({ended_summary(camp)}), {camp.results} results "
             f"stored (expected {plans * TASKS_PER_PLAN} if every plan finished), campaign {camp.wall:.1f} s wall",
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
    lines += ["## Durations", "", "| agent | task | expected (s) | std | n |", "|---|---|---|---|---|"]
    for d in sorted(camp.durations, key=lambda d: (d["agent"], d["name"])):
        lines.append(f"| {d['agent']} | {d['name']} | {d['expected_duration']:.3f} | "
                     f"{(d.get('duration_stddev') or 0):.3f} | {d['counter']} |")
    lines += ["", "![durations](durations.png)", "", "![synergy bars](synergy_bars.png)", "",
              "![first plan](timeline_first_plan.png)", ""]
    (out / "report.md").write_text("\n".join(lines))
    return problems


# -- `hrc experiment compare`: baseline against synergy plans, executed -------------------------------

COMPARE_MODES = ("baseline", "synergy")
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

    def stats(self, mode: str) -> tuple[float, float]:
        import numpy as np

        x = np.asarray(self.executed[mode], dtype=float)
        return float(x.mean()), float(x.std(ddof=1)) if len(x) > 1 else 0.0

    def predicted(self, mode: str) -> float:
        return float(self.plans[mode]["planner"]["predicted_makespan"])

    @property
    def executed_ratio(self) -> float:
        return self.stats("synergy")[0] / self.stats("baseline")[0]

    @property
    def predicted_ratio(self) -> float:
        return self.predicted("synergy") / self.predicted("baseline")


def executed_makespan(bus: Bus, recipe: str) -> float:
    run = bus.request(bus.key("dispatcher", "command"), {"recipe": recipe, "command": "status"}, timeout=10)
    makespan, finished = plan_runs.executed_makespan(run)
    if not finished:
        raise RuntimeError(f"plan run {recipe} finished but the dispatcher reports no finished task")
    return makespan


def run_comparison(cfg: RuntimeConfig, bus: Bus, store: st.Store, runs: int, time_limit: float, console: Console,
                   goal_text: str, replan: bool = False, seed: int = 0, plan_timeout: float = 300.0,
                   stop=None) -> Comparison:
    """Plan the goal in both modes with the planner service, then run the two plans alternately."""
    plans = {}
    for mode in COMPARE_MODES:
        request = {"goal": goal_text, "mode": mode, "time_limit": time_limit, "seed": seed, "replan": replan}
        plans[mode] = retrying(stop, f"planning the {mode} plan",
                               lambda: bus.request(bus.key("planner", "solve"), request, timeout=time_limit + 120))
        p = plans[mode]["planner"]
        console.print(f"{mode} plan {plans[mode]['plan_id']}: predicted makespan {p['predicted_makespan']:.2f} s "
                      f"({p['status']}, {p['solve_time']:.1f} s)")
    events: queue.Queue = queue.Queue()
    bus.subscribe(bus.key("plan", "*", "event"), "plan_event", lambda k, m: events.put(m))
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
                recipe = f"cmp-{stamp}-{mode}-{k:03d}"
                submit_plan(bus, {**plans[mode], "recipe": recipe}, stop)
                wait_for_end(bus, events, recipe, plan_timeout, stop)
                recipes[mode].append(recipe)
                executed[mode].append(retrying(stop, "asking the dispatcher for the makespan",
                                               lambda: executed_makespan(bus, recipe)))
                progress.update(bar, advance=1, last=f"{mode} {executed[mode][-1]:.1f} s")
    return Comparison(plans, recipes, executed, time.monotonic() - t0)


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
        ax.scatter([i - 0.32], [cmp.predicted(mode)], marker="D", s=40, color="#e67e22", zorder=4,
                   label="predicted (learned model)" if i == 0 else None)
        ax.annotate(f"{mean:.1f} ± {std:.1f} s", (i, max(cmp.executed[mode])), textcoords="offset points",
                    xytext=(0, 6), ha="center", fontsize=8)
        ax2.plot(range(1, len(cmp.executed[mode]) + 1), cmp.executed[mode], "o-", ms=3, color=colours[mode], label=mode)
    ax.set_xticks(range(len(COMPARE_MODES)), COMPARE_MODES)
    ax.set_ylabel("executed makespan (s, simulated)")
    ax.set_title(f"synergy / baseline: executed {cmp.executed_ratio:.3f}, predicted {cmp.predicted_ratio:.3f}", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    values = [x for v in cmp.executed.values() for x in v] + [cmp.predicted(m) for m in COMPARE_MODES]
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
    title = f"mosaic-24 in the simulated cell, cell {cfg.cell}: {runs} runs of each plan"
    comparison_chart(cmp, out / "plan_comparison.png", title)
    if docs_chart is not None:
        try:
            docs_chart.parent.mkdir(parents=True, exist_ok=True)
            docs_chart.write_bytes((out / "plan_comparison.png").read_bytes())
        except OSError as exc:
            console.print(f"[yellow]could not write {docs_chart}: {exc.strerror or exc}[/yellow]")
    summary = {"cell": cfg.cell, "runs": runs, "wall": round(cmp.wall, 1),
               "executed_ratio": round(cmp.executed_ratio, 4), "predicted_ratio": round(cmp.predicted_ratio, 4),
               "modes": {m: {"plan_id": cmp.plans[m]["plan_id"], "predicted_makespan": cmp.predicted(m),
                             "executed_mean": round(cmp.stats(m)[0], 3), "executed_std": round(cmp.stats(m)[1], 3),
                             "executed": [round(x, 3) for x in cmp.executed[m]], "recipes": cmp.recipes[m]}
                         for m in COMPARE_MODES}}
    (out / "comparison.json").write_text(json.dumps(summary, indent=2) + "\n")
    for m in COMPARE_MODES:
        (out / f"plan_{m}.json").write_text(json.dumps(cmp.plans[m], indent=2, default=str) + "\n")
    lines = [f"# Plan comparison: mosaic-24, {runs} runs of each plan", "",
             "| plan | predicted (s) | executed mean (s) | std (s) | min | max |", "|---|---|---|---|---|---|"]
    for m in COMPARE_MODES:
        mean, std = cmp.stats(m)
        lines.append(f"| {m} | {cmp.predicted(m):.2f} | {mean:.2f} | {std:.2f} | {min(cmp.executed[m]):.2f} | "
                     f"{max(cmp.executed[m]):.2f} |")
    lines += ["", f"synergy / baseline: executed **{cmp.executed_ratio:.3f}**, predicted by the evaluator "
              f"{cmp.predicted_ratio:.3f}", "", "![comparison](plan_comparison.png)", ""]
    (out / "comparison.md").write_text("\n".join(lines))


def comparison_table(cmp: Comparison) -> Table:
    table = Table(title="executed makespan in the simulated cell (s)")
    for col in ("plan", "predicted", "executed mean", "std", "min", "max", "runs"):
        table.add_column(col, justify="left" if col == "plan" else "right")
    for m in COMPARE_MODES:
        mean, std = cmp.stats(m)
        table.add_row(m, f"{cmp.predicted(m):.2f}", f"{mean:.2f}", f"{std:.2f}", f"{min(cmp.executed[m]):.2f}",
                      f"{max(cmp.executed[m]):.2f}", str(len(cmp.executed[m])))
    return table
