"""The authors' experiment in the simulated cell: random plans, executed, then synergies fitted.

Each plan gives the robot four orange and two blue pick/place pairs and the human four white and
two blue pairs, each in a random order (a place always right after its pick); both agents start
together and run their lists back to back (`sim.plan.run_plan`). Every task execution becomes a
task result (recipe = the plan run), and the project's statistics library fits durations and
synergies from all of them. The check is the paper's Fig. 5 claim as it holds in this layout
(`services.statistics.fig5`).

Run: `python -m sim experiment-check [--plans 20] [--seed 0] [--method paper]`. With 10 plans the
rarest pairs (a robot blue task overlapping a human blue task: 3-8 overlaps) are estimated too
loosely for the check to pass on every seed; with 20 plans it passes for seeds 0 and 2-5 and fails
for seed 1 (pick_orange_box while the human places white: s = 1.063, fit noise: measured directly,
that pair is x1.00)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .cell import Cell
from .config import load_config
from .plan import run_plan

ROBOT_PAIRS = {"orange": ("pick_orange_box", "place_orange_box"),
               "blue": ("pick_blue_box", "place_blue_box_{robot}")}
HUMAN_PAIRS = {"white": ("pick_white_box", "place_white_box"),
               "blue": ("pick_blue_box", "place_blue_box_{human}")}
ROBOT_SPLIT = {"orange": 4, "blue": 2}  # cubes per colour the robot moves in one plan
HUMAN_SPLIT = {"white": 4, "blue": 2}
# The human's columns of the claim (services.statistics.fig5): blue slows the robot, white not.
SLOWING = ("pick_blue_box", "place_blue_box_{human}")
NOT_SLOWING = ("pick_white_box", "place_white_box")


def _expand(pairs: dict[str, tuple[str, str]], split: dict[str, int], rng: np.random.Generator,
            names: dict[str, str]) -> list[str]:
    colours = [c for c, n in split.items() for _ in range(n)]
    order = rng.permutation(len(colours))
    return [t.format(**names) for i in order for t in pairs[colours[i]]]


def random_plan(cell: Cell, rng: np.random.Generator) -> dict[str, list[str]]:
    """{agent: task list} for one random plan respecting the agents' domains and pick-before-place."""
    names = {"robot": cell.robot_name, "human": cell.human_name}
    return {cell.robot_name: _expand(ROBOT_PAIRS, ROBOT_SPLIT, rng, names),
            cell.human_name: _expand(HUMAN_PAIRS, HUMAN_SPLIT, rng, names)}


def run_experiment(plans: int = 20, seed: int = 0, config_path: str | Path | None = None,
                   epoch: float = 1_700_000_000.0) -> list[dict[str, Any]]:
    """Execute `plans` random plans from a reset cell each; returns one task-result document per
    execution (TaskEvent.to_result() plus recipe, date, cube, slot and reason)."""
    if plans < 1:
        raise ValueError(f"plans must be >= 1, got {plans}")
    rng = np.random.default_rng(seed)
    results: list[dict[str, Any]] = []
    with Cell(config_path=config_path, seed=seed, epoch=epoch) as cell:
        for k in range(plans):
            cell.reset()  # random streams go on; the clock continues, so runs never overlap
            recipe = f"sim-random-{seed}-{k + 1:03d}"
            plan = random_plan(cell, rng)
            events = run_plan(cell, plan)
            expected = sum(len(v) for v in plan.values())
            if len(events) != expected:
                raise RuntimeError(f"plan {recipe} ended with {len(events)} of {expected} tasks")
            for ev in events:
                doc = ev.to_result()
                doc.update(recipe=recipe, date=ev.t_start, cube=ev.cube, slot=ev.slot, reason=ev.reason)
                results.append(doc)
    return results


@dataclass
class ExperimentReport:
    plans: int
    method: str
    robot: str
    human: str
    results: list[dict[str, Any]]
    task_durations: list[dict[str, Any]]
    task_synergies: list[dict[str, Any]]
    robot_matrix: dict[str, Any]  # synergy_matrix(robot tasks x human tasks)
    human_matrix: dict[str, Any]  # the mirror question
    failures: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.failures


def experiment_check(plans: int = 20, seed: int = 0, method: str = "paper",
                     config_path: str | Path | None = None) -> ExperimentReport:
    """Run the random-plan experiment, fit synergies and check the paper's Fig. 5 claim."""
    from services.statistics import fig5_violations, fit, synergy_matrix

    cfg = load_config(config_path)
    robot, human = cfg.robot.name, cfg.human.name
    results = run_experiment(plans, seed, config_path)
    res = fit(results, method, seed=seed)
    names = {"robot": robot, "human": human}
    robot_tasks = [t.format(**names) for pair in ROBOT_PAIRS.values() for t in pair]
    human_tasks = [t.format(**names) for t in (*SLOWING, *NOT_SLOWING)]
    rm = synergy_matrix(res.task_synergies, robot, human, rows=robot_tasks, cols=human_tasks)
    hm = synergy_matrix(res.task_synergies, human, robot, rows=human_tasks, cols=robot_tasks)
    failures = []
    failed = [d for d in results if d["outcome"] != 1]
    if failed:
        failures.append(f"{len(failed)} task executions failed, e.g. {failed[0]['agent']} {failed[0]['name']} "
                        f"in {failed[0]['recipe']} ({failed[0]['reason']})")
    failures += fig5_violations(rm)
    return ExperimentReport(plans, method, robot, human, results, res.task_durations, res.task_synergies,
                            rm, hm, failures)


def _short(task: str) -> str:
    return task.replace("_human_right_arm", "_human").replace("_ur5_on_guide", "_ur5")


def format_matrix(m: dict[str, Any]) -> str:
    w = 22
    head = f"{m['agent'] + ' task':<30}" + "".join(f"{_short(c):>{w}}" for c in m["cols"])
    lines = [f"synergy of {m['agent']} tasks (rows) while {m['concurrent_agent']} does (cols): "
             "s ± std_err [overlapping pairs]", head, "-" * len(head)]
    for i, r in enumerate(m["rows"]):
        line = f"{r:<30}"
        for j in range(len(m["cols"])):
            s, se, n = m["synergy"][i][j], m["std_err"][i][j], m["counter"][i][j]
            if s is None:
                cell = "-"
            else:
                cell = f"{s:.2f}" + (f" ± {se:.2f}" if se is not None else "") + f" [{n}]"
            line += f"{cell:>{w}}"
        lines.append(line)
    return "\n".join(lines)


def format_report(rep: ExperimentReport) -> str:
    from services.statistics import FIG5_FINDING

    durs = {(d["agent"], d["name"]): d for d in rep.task_durations}
    n_failed = sum(1 for d in rep.results if d["outcome"] != 1)
    lines = [f"{rep.plans} random plans, {len(rep.results)} task executions ({n_failed} failed), "
             f"synergy method {rep.method}", "",
             "mean durations (s):"]
    for (agent, name), d in sorted(durs.items()):
        lines.append(f"  {agent:<16} {name:<34} {d['expected_duration']:6.2f} ± {d['duration_stddev'] or 0:4.2f} "
                     f"(n={d['counter']})")
    lines += ["", format_matrix(rep.robot_matrix), "", format_matrix(rep.human_matrix), ""]
    if rep.passed:
        lines.append(f"check passed: {FIG5_FINDING}")
    else:
        lines.append("check FAILED:")
        lines += [f"  {f}" for f in rep.failures]
    return "\n".join(lines)
