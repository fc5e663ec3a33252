"""Scenarios that pin the simulated cell's behaviour: task events and sampled poses, through the
public `Cell` API only, so the same code records them from any version of `sim`.

`tests/sim/golden_cell.json` was recorded from the cell as it was before its split into modules
(commit 317425c), with that commit's `sim` first on the path:

    PYTHONPATH=<checkout of 317425c> python tests/support/cell_golden.py tests/sim/golden_cell.json

Re-record it the same way only when a change to the cell's behaviour is meant."""

from __future__ import annotations

import json
import random
import sys
from typing import Any

from sim import Cell
from sim.config import load_config
from sim.errors import SimError
from sim.plan import mosaic24_plan

SLICE = 2.0  # at most this many simulated seconds between pose samples


def _sample(c: Cell) -> list[Any]:
    st = c.state()
    return [c.sim_time, c.zone, c.speed_scale, c.min_distance(), list(c.tcp_position()), list(c.hand_position()),
            st["agents"][c.robot_name]["joints"], st["agents"][c.human_name]]


def mosaic(c: Cell, retries: int = 0) -> dict[str, Any]:
    """The mosaic-24 plan in SLICE steps (a failed pick is tried again, at most `retries` times per agent)."""
    queues = {a: list(t) for a, t in mosaic24_plan(c).items()}
    left = dict.fromkeys(c.agents, retries)
    out: dict[str, Any] = {"events": [], "samples": []}

    def next_for(agent: str) -> None:
        if queues[agent]:
            try:
                c.start_task(agent, queues[agent].pop(0))
                return
            except SimError as exc:  # a place after a failed pick that was not retried
                out["events"].append([type(exc).__name__, str(exc)])
        c.set_idle(agent)

    for agent in c.agents:
        next_for(agent)
    while any(c.status(a) == "busy" for a in c.agents):
        for ev in c.advance_until_event(max_sim_time=SLICE):
            out["events"].append(ev.as_dict())
            if ev.outcome == 0 and ev.type == "pick" and left[ev.agent] > 0:
                left[ev.agent] -= 1
                queues[ev.agent].insert(0, ev.task)
            next_for(ev.agent)
        out["samples"].append(_sample(c))
    out["cubes"] = c.state()["cubes"]
    return out


def random_tasks(c: Cell, seed: int, n_events: int = 40) -> list[Any]:
    """Tasks picked at random among those the agent may try (waits, go_home, idling, cancels mid-task,
    refused starts included)."""
    rnd = random.Random(seed)
    out: list[Any] = []

    def choose(agent: str) -> None:
        held = c.holding(agent)
        options: list[tuple[str, float | None]] = [("idle", None)]
        for name in c.tasks_of(agent):
            kind = c.tasks[name].type
            if kind == "pause":
                options.append((name, round(rnd.uniform(0.05, 3.0), 2)))
            elif kind == "goto":
                options.append((name, None))
            elif (kind == "pick") == (held is None):
                options += [(name, None)] * 3
        name, duration = rnd.choice(options)
        if name == "idle":
            c.set_idle(agent)
            return
        try:
            h = c.start_task(agent, name, duration)
            out.append(["start", agent, name, h.task_id, h.t_start, h.cube, h.slot, h.planning_time])
        except SimError as exc:
            out.append([type(exc).__name__, str(exc)])
            c.set_idle(agent)

    def record(events) -> None:
        for ev in events:
            out.append(ev.as_dict())
        for ev in events:
            choose(ev.agent)

    for agent in c.agents:
        choose(agent)
    while sum(isinstance(x, dict) for x in out) < n_events:
        busy = [a for a in c.agents if c.status(a) == "busy"]
        if not busy:
            c.advance_until_event(max_sim_time=0.5)
            for agent in c.agents:
                choose(agent)
        elif rnd.random() < 0.1:
            agent = rnd.choice(busy)
            record(c.advance_until_event(max_sim_time=rnd.uniform(0.1, 2.0)))
            if c.status(agent) == "busy":
                out.append(c.cancel(agent).as_dict())
                choose(agent)
        else:
            record(c.advance_until_event())
        out.append(_sample(c))
    out.append(c.state()["cubes"])
    return out


def failing_config():
    """Grasps fail 30% of the time and tasks time out after 10 s: the failure paths."""
    cfg = load_config(None)
    return cfg.model_copy(update={
        "sim": cfg.sim.model_copy(update={"task_timeout": 10.0}),
        "robot": cfg.robot.model_copy(update={"failure_probability": 0.3}),
        "human": cfg.human.model_copy(update={"failure_probability": 0.3}),
    })


def record() -> dict[str, Any]:
    out: dict[str, Any] = {}
    with Cell(seed=0) as c:
        for seed in (0, 7):
            c.reset(seed=seed, epoch=0.0)
            out[f"mosaic_seed{seed}"] = mosaic(c)
        c.reset()  # the random streams go on, the epoch continues
        out["mosaic_continued"] = mosaic(c)
        c.reset(seed=42, epoch=1000.0)
        out["random_seed42"] = random_tasks(c, 42)
    with Cell(config=failing_config(), seed=0) as c:
        out["mosaic_failing_seed0"] = mosaic(c, retries=3)
    return out


if __name__ == "__main__":
    json.dump(record(), open(sys.argv[1], "w"), indent=None)
