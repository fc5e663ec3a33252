"""Exploration in production plans: trade a bounded predicted makespan increase for information.

A running cell keeps learning from the plans it executes. Among plans near the production plan (the
sequence search's moves from it: swap or move one agent's blocks, give a shared block to the other agent,
add or drop a wait; one to three moves), exactly evaluated under the model, the one whose predicted
overlaps bring the cell model the most expected information (design.py: half the drop of log det of the
coefficients' posterior covariance, nats) and whose predicted makespan is at most (1 + max_increase)
times the production plan's is returned; the production plan when none beats it. Its report says what
was paid and gained (`planner.exploration`).
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from . import design
from .evaluator import evaluate_plan
from .goal import Goal
from .model import CellModel
from .plan import Plan, PlannedTask
from .prediction import predict
from .problem import prepare_tasks
from .search import SequenceSearch

DEFAULT_CANDIDATES = 400


def _prior(goal_tasks, model: CellModel) -> design.DesignPrior:
    agents: dict[str, list[str]] = {}
    for t in goal_tasks:
        for a, name in t.options.items():
            agents.setdefault(a, [])
            if name not in agents[a]:
                agents[a].append(name)
    return design.design_prior(agents, model)


def _gain(prior: design.DesignPrior, schedules: list[tuple[list[tuple[str, str]], list[float], list[float]]]) -> np.ndarray:
    """Expected information (nats) of each schedule: [(agent, name) per task, starts, ends]."""
    E = max(len(s[0]) for s in schedules)
    K = len(schedules)
    tasks = np.full((K, E), -1, dtype=np.int64)
    start = np.full((K, E), np.nan)
    end = np.full((K, E), np.nan)
    for k, (keys, s, e) in enumerate(schedules):
        tasks[k, :len(keys)] = [prior.index(*key) for key in keys]
        start[k, :len(s)], end[k, :len(e)] = s, e
    info = prior.info[None] + design.plan_information(prior, tasks, start, end)
    return 0.5 * (np.linalg.slogdet(info)[1] - np.linalg.slogdet(prior.info)[1][None]).sum(axis=-1)


def explore(goal: Goal, model: CellModel, plan: Plan, max_increase: float = 0.03, *,
            candidates: int = DEFAULT_CANDIDATES, seed: int = 0, samples: int = 0) -> Plan:
    """The most informative plan near `plan` whose predicted makespan is within (1 + max_increase) of
    `plan`'s; its planner report gains `exploration` (bound, makespan increase, information of it and of
    the production plan). samples > 0: the Monte Carlo prediction of the chosen plan is redone."""
    if not 0 <= max_increase <= 1:
        raise ValueError("the exploration's makespan increase must be between 0 and 1 (a fraction)")
    t0 = time.monotonic()
    tasks = prepare_tasks(goal, model)
    search = SequenceSearch(tasks, model, seed=seed)
    produced = evaluate_plan(plan, model)
    bound = produced.makespan * (1 + max_increase)
    start_cand = search.candidate_from({t.id: t.agent for t in plan.tasks}, produced.t_start)
    by_id = {t.id: t for t in tasks}
    found: dict[tuple, Any] = {}
    for _ in range(candidates):
        cand = start_cand
        for _ in range(int(search.rng.randint(1, 3))):
            cand = search.neighbour(cand) or cand
        decoded = search.decode(cand)
        if decoded is None or decoded.makespan > bound:
            continue
        key = tuple(sorted((a, tuple(s)) for a, s in cand.sequences.items())) + \
            tuple(sorted((k, tuple(sorted(v))) for k, v in cand.waits.items()))
        found.setdefault(key, decoded)
    prior = _prior(tasks, model)
    ids = [t.id for t in plan.tasks]
    schedules = [([(t.agent, t.name) for t in plan.tasks], [produced.t_start[i] for i in ids],
                  [produced.t_end[i] for i in ids])]
    decoded_list = list(found.values())
    for d in decoded_list:
        order = list(d.assignment)
        schedules.append(([(d.assignment[i], by_id[i].options[d.assignment[i]]) for i in order],
                          [d.t_start[i] for i in order], [d.t_end[i] for i in order]))
    gains = _gain(prior, schedules)
    best = int(np.argmax(gains))
    if best == 0 or gains[best] <= gains[0]:
        chosen, best = plan, 0
    else:
        d = decoded_list[best - 1]
        index = {t.id: k for k, t in enumerate(tasks)}
        planned = [PlannedTask(id=t.id, name=t.options[d.assignment[t.id]], agent=d.assignment[t.id],
                               precedence=d.precedence[t.id], t_start_planned=d.t_start[t.id], t_end_planned=d.t_end[t.id])
                   for t in sorted(tasks, key=lambda t: (d.t_start[t.id], index[t.id]))]
        chosen = Plan(tasks=planned, recipe=plan.recipe, cell=plan.cell, planner=dict(plan.planner))
    ev = evaluate_plan(chosen, model)
    chosen = chosen.with_times(ev.t_start, ev.t_end).sorted_by_start()
    chosen.planner["predicted_makespan"] = round(ev.makespan, 4)
    if samples and model.posterior and best:
        chosen.planner["prediction"] = predict(chosen, model, samples=samples, seed=seed).to_dict()
    chosen.planner["exploration"] = {
        "max_increase": max_increase, "production_makespan": round(produced.makespan, 4),
        "makespan_increase": round(ev.makespan / produced.makespan - 1, 5),
        "information": round(float(gains[best]), 4), "production_information": round(float(gains[0]), 4),
        "candidates": len(decoded_list), "explored": bool(best), "time": round(time.monotonic() - t0, 3)}
    return chosen
