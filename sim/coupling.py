"""Measure how much the human's concurrent tasks slow the robot's tasks in the simulated cell.

For every robot task, `repetitions` executions with the human idle (at rest) and as many with the
human starting a given task at the same instant as the robot: pick_blue_box,
place_blue_box_<human>, pick_white_box, place_white_box. Each execution starts from a freshly
reset cell. Preparation, untimed, so that every agent holds what its task needs: a robot place is
preceded by the matching robot pick (human at rest), then a human place by the matching human pick
(robot idle) — so the human's hand starts the place where that pick left it, holding the cube.
Then both timed tasks start together. While the robot task runs, the human goes on as in a plan:
after a pick it does the matching place, after a place it stands idle at rest.

The ratio mean(with human task) / mean(human idle) is the slowdown that synergy estimation should
recover (> 1 while the human works in the shared area, ~1 while it handles the white cubes).

Run: `python -m sim coupling [-n 20] [--seed 0]` (or `python -m sim.coupling`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cell import Cell

ROBOT_TASKS = ("pick_orange_box", "place_orange_box", "pick_blue_box", "place_blue_box_{robot}")
HUMAN_CONDITIONS = ("pick_blue_box", "place_blue_box_{human}", "pick_white_box", "place_white_box")
# Pick that must precede a place (for either agent), and the place that follows a pick.
PICK_FOR_PLACE = {
    "place_orange_box": "pick_orange_box",
    "place_white_box": "pick_white_box",
    "place_blue_box_{robot}": "pick_blue_box",
    "place_blue_box_{human}": "pick_blue_box",
}
# What the robot does before a timed pick, so that the pick starts where picks start in a plan.
PLAN_LEAD_IN = ("pick_orange_box", "place_orange_box")


@dataclass(frozen=True)
class CouplingRow:
    robot_task: str
    human_task: str | None  # None: human idle
    durations: tuple[float, ...]  # robot task durations (s)
    human_durations: tuple[float, ...] = ()  # the concurrent human task's durations (s)
    overlap: tuple[float, ...] = ()  # fraction of the robot task the human task ran alongside

    @property
    def mean(self) -> float:
        return float(np.mean(self.durations))

    @property
    def std(self) -> float:
        return float(np.std(self.durations, ddof=1)) if len(self.durations) > 1 else 0.0


def _names(cell: Cell) -> dict[str, str]:
    return {"robot": cell.robot_name, "human": cell.human_name}


def _pick_for(cell: Cell, task: str) -> str | None:
    names = _names(cell)
    return {k.format(**names): v for k, v in PICK_FOR_PLACE.items()}.get(task)


def _place_after(cell: Cell, agent: str, pick: str, held: str | None) -> str | None:
    """The place task that follows `pick` for `agent` holding cube `held` (None if no cube)."""
    if held is None:
        return None
    color = held.split("_")[0]
    for place, p in PICK_FOR_PLACE.items():
        name = place.format(**_names(cell))
        spec = cell.tasks.get(name)
        if p == pick and spec is not None and agent in spec.agents and spec.color == color:
            return name
    return None


def _alone(cell: Cell, agent: str, task: str) -> None:
    other = cell.human_name if agent == cell.robot_name else cell.robot_name
    cell.set_idle(other)
    handle = cell.start_task(agent, task)
    while not handle.done:
        cell.advance_until_event()
    if handle.event.outcome != 1:
        raise RuntimeError(f"{agent} {task} failed while preparing a coupling measurement: {handle.event.reason}")


def measure_one(cell: Cell, robot_task: str, human_task: str | None) -> tuple[float, float | None, float]:
    """One execution of `robot_task` from a reset cell, with the human idle or starting
    `human_task` at the same instant (see the module docstring for the preparation).

    Returns (robot duration, human task duration or None if idle, fraction of the robot task
    during which the human task ran)."""
    robot, human = cell.robot_name, cell.human_name
    cell.reset()
    # The robot starts where it would in a plan: a pick right after a place (above the release
    # area), a place right after its pick.
    pick = _pick_for(cell, robot_task)
    for task in ((pick,) if pick is not None else PLAN_LEAD_IN):
        _alone(cell, robot, task)
    pick = _pick_for(cell, human_task) if human_task is not None else None
    if pick is not None:
        _alone(cell, human, pick)
    handle = cell.start_task(robot, robot_task)
    human_handle = None
    if human_task is None:
        cell.set_idle(human)
    else:
        human_handle = cell.start_task(human, human_task)

    def human_goes_on(ev) -> None:
        follow = None
        if ev.type == "pick" and ev.outcome == 1:
            follow = _place_after(cell, human, ev.task, cell.holding(human))
        if follow is not None:
            cell.start_task(human, follow)
        else:
            cell.set_idle(human)

    def run_until_done(h) -> None:  # the human goes on meanwhile
        while not h.done:
            for e in cell.advance_until_event():
                if e.agent == human:
                    human_goes_on(e)

    run_until_done(handle)
    ev = handle.event
    if ev.outcome != 1:
        raise RuntimeError(f"{robot_task} failed during the coupling measurement: {ev.reason}")
    if human_handle is None:
        return ev.duration, None, 0.0
    # Let the human task finish too (the robot now idle), for its duration.
    cell.set_idle(robot)
    run_until_done(human_handle)
    h = human_handle.event
    overlap = max(0.0, min(ev.t_end, h.t_end) - max(ev.t_start, h.t_start))
    return ev.duration, h.duration, overlap / ev.duration if ev.duration > 0 else 0.0


def measure_coupling(
    repetitions: int = 20,
    seed: int = 0,
    config_path: str | Path | None = None,
    human_tasks: tuple[str, ...] = HUMAN_CONDITIONS,
) -> list[CouplingRow]:
    """Rows for every robot task x (human idle, each of `human_tasks`); `{human}` / `{robot}` in
    a task name stand for the agents' names."""
    if repetitions < 1:
        raise ValueError(f"repetitions must be >= 1, got {repetitions}")
    rows: list[CouplingRow] = []
    with Cell(config_path=config_path, seed=seed) as cell:
        names = _names(cell)
        tasks = [t.format(**names) for t in ROBOT_TASKS]
        conds = [t.format(**names) for t in human_tasks]
        for ht in conds:
            spec = cell.tasks.get(ht)
            if spec is None or cell.human_name not in spec.agents or spec.type not in ("pick", "place"):
                raise ValueError(f"{ht!r} is not a pick or place task of {cell.human_name}")
        for task in tasks:
            for ht in (None, *conds):
                runs = [measure_one(cell, task, ht) for _ in range(repetitions)]
                rows.append(CouplingRow(
                    task, ht, tuple(r[0] for r in runs),
                    tuple(r[1] for r in runs if r[1] is not None), tuple(r[2] for r in runs),
                ))
    return rows


def ratios(rows: list[CouplingRow]) -> dict[tuple[str, str], float]:
    """{(robot task, human task): mean with the human task / mean with the human idle}."""
    base = {r.robot_task: r.mean for r in rows if r.human_task is None}
    return {(r.robot_task, r.human_task): r.mean / base[r.robot_task] for r in rows if r.human_task is not None}


def _short(task: str) -> str:
    return task.replace("_human_right_arm", "_human").replace("_ur5_on_guide", "_ur5")


def format_table(rows: list[CouplingRow]) -> str:
    base = {r.robot_task: r for r in rows if r.human_task is None}
    conds = [c for c in dict.fromkeys(r.human_task for r in rows) if c is not None]
    by = {(r.robot_task, r.human_task): r for r in rows}
    w = 28
    head = f"{'robot task':<28} {'human idle':>13}" + "".join(f" {'human ' + _short(c):>{w}}" for c in conds)
    lines = [head, "-" * len(head)]
    for task, idle in base.items():
        line = f"{task:<28} {idle.mean:>6.2f} ± {idle.std:4.2f}"
        for c in conds:
            r = by[(task, c)]
            line += f" {r.mean:>{w - 13}.2f} ± {r.std:4.2f} x{r.mean / idle.mean:4.2f}"
        lines.append(line)
    n = len(rows[0].durations) if rows else 0
    lines.append(f"robot task durations (s), mean ± std of {n} executions; x = ratio to the human idle")
    if conds:
        lines.append("")
        lines.append(f"{'concurrent human task':<34} {'human duration (s)':>20} {'overlap of the robot task':>27}")
        for c in conds:
            hd = [d for t in base for d in by[(t, c)].human_durations]
            ov = [o for t in base for o in by[(t, c)].overlap]
            lines.append(f"{c:<34} {np.mean(hd):>13.2f} ± {np.std(hd):4.2f} {100 * np.mean(ov):>20.0f} % "
                         f"(min {100 * np.min(ov):.0f} %)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m sim.coupling", description=__doc__.split("\n\n")[0])
    ap.add_argument("--repetitions", "-n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", default=None, help="cell config YAML (default: sim/cell.yaml)")
    args = ap.parse_args(argv)
    from .errors import SimError

    try:
        rows = measure_coupling(args.repetitions, args.seed, args.config)
    except (SimError, ValueError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
