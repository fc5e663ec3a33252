"""A plan's makespan as a distribution: Monte Carlo over the evaluator.

Each sample draws, for every (agent, task) with a posterior in the cell model, its nominal duration
W and synergies s jointly from the Laplace posterior (they are correlated: a task seldom done alone
is known by W·s better than by either), then for every plan task one execution: work W plus a
residual drawn from what the learning executions added to their nominal work in the same context
(the cell model's residual quantiles beside each task by the offset between the two starts, and
alone): a context by the share of the execution's time it covers in the point run, then one of its
quantiles, each as likely. The evaluator runs the plan ASAP with those durations (the cell model's
phases included); the samples' mean is the predicted mean makespan and their 5 % and 95 % quantiles
the 90 % interval for one run.

Why the residuals by context. The fit's noise (a spread, and a contamination mixture that keeps it
robust to dropped parts and protective stops) is one distribution for every context, but a stop is a
cliff in the offset between the two starts (sim seed 3: the robot's pick_orange stopped in 3 of 4
executions whose human pick_blue began 2-4 s earlier, in none of 15 that began together). Drawn with
the fit's share of gross executions, or with that share by offset shrunk to the task's, the stops of
the learning plans' risky pairings went into plans that keep clear of them: on two stacks' mosaic-24
comparisons the 90 % intervals of three of the four plans held every one of 30 executed runs (seed 1:
synergy plan 68.50 [65.31, 78.93] s predicted, 67.54 ± 1.30 [65.32, 70.41] s executed). Drawn from the
rows of their own context, that interval is [65.37, 71.22] s and each of the four plans has one or
two runs outside (93-97 % coverage); on held-out learning plans (5 folds of 40/10 plans, two stacks)
96 % and 92 % of the runs fell inside (the old draws: 96 % and 94 %). A document without residuals
(a fit of before) draws W + N(0, spread²) plus N(0, loss_cv²) per second beside another agent's task.
Without a posterior (paper values) only the point prediction exists.

Deterministic for a given seed. About 0.3 ms per sample for mosaic-24.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .evaluator import model_coupling, prepare, run_prepared
from .model import CellModel, TaskPosterior
from .plan import Plan

DEFAULT_SAMPLES = 1000
LEVEL = 0.9
MIN_WORK = 0.05  # of the nominal: an execution cannot take no time


@dataclass
class Prediction:
    mean: float
    std: float
    low: float
    high: float
    level: float
    samples: int
    point: float

    def to_dict(self) -> dict[str, Any]:
        return {"mean": round(self.mean, 4), "std": round(self.std, 4),
                "interval": [round(self.low, 4), round(self.high, 4)], "level": self.level,
                "samples": self.samples, "point": round(self.point, 4)}


def _sqrt_cov(cov: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    return v * np.sqrt(np.maximum(w, 0.0))


def _contexts(plan: Plan, task_keys: list[tuple[str, str]], task_post: list[TaskPosterior | None],
              start: list[float], end: list[float]) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Per plan task, the residual quantiles of its contexts and their weights at the plan's own
    offsets and overlaps (the point run's); None for a task without them."""
    agents = [t.agent for t in plan.tasks]
    out: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(plan.tasks)
    for k, post in enumerate(task_post):
        if post is None or post.residuals is None:
            continue
        col_of = {c: i for i, c in enumerate(post.columns)}
        beside, unknown = [], 0.0
        length = max(end[k] - start[k], 1e-9)
        for m in range(len(plan.tasks)):
            overlap = min(end[k], end[m]) - max(start[k], start[m])
            if agents[m] == agents[k] or overlap <= 0:
                continue
            c = col_of.get(task_keys[m])
            if c is None:
                unknown += overlap / length
            else:
                beside.append((c, start[m] - start[k], overlap / length))
        out[k] = post.residual_quantiles(beside, unknown)
    return out


def predict(plan: Plan, model: CellModel, *, samples: int = DEFAULT_SAMPLES, level: float = LEVEL,
            seed: int = 0) -> Prediction | None:
    """The plan's makespan distribution under the model's posterior; None without a posterior."""
    if not model.posterior or not plan.tasks:
        return None
    prep = prepare(plan, model)
    keys = prep.keys
    agents = [a for a, _ in keys]
    coupling0, node_split = model_coupling(keys, model)
    base = np.array(coupling0)
    start0, end0 = run_prepared(plan, prep, prep.work, coupling0, node_split=node_split)
    point = max(end0)
    rng = np.random.default_rng(seed)
    n_nodes = len(keys)
    post = [model.posterior.get(k) for k in keys]
    # per node: the coupling entries its posterior's synergies fill (rows, columns) and from which draw
    slots = []
    for u, p in enumerate(post):
        rows, cols, draw = [], [], []
        if p is not None:
            col_of = {c: i for i, c in enumerate(p.columns)}
            for v in range(n_nodes):
                if agents[v] == agents[u] or keys[v] not in col_of:
                    continue
                c = col_of[keys[v]]
                if node_split is None:
                    rows.append(u), cols.append(v), draw.append(1 + c)
                else:  # (this phase, the other's) -> cell 4c + 2·this + other
                    for pu in (0, 1):
                        for pv in (0, 1):
                            rows.append(2 * u + pu), cols.append(2 * v + pv), draw.append(1 + 4 * c + 2 * pu + pv)
        slots.append((np.array(rows, dtype=int), np.array(cols, dtype=int), np.array(draw, dtype=int)))
    # the posterior draws of every task the model knows, in a fixed order (common to all plans)
    drawn = {k: p.mean + rng.standard_normal((samples, p.mean.size)) @ _sqrt_cov(p.cov).T
             for k, p in sorted(model.posterior.items())}
    draws = [drawn.get(k) for k in keys]
    n_tasks = len(plan.tasks)
    # One execution's draws go by task id, so two plans of a goal see the same executions (common random
    # numbers: their difference is far less noisy than either mean).
    by_id = np.argsort(np.argsort([t.id for t in plan.tasks], kind="stable"))
    task_post = [post[prep.node[k]] for k in range(n_tasks)]
    sigma = np.array([p.spread if p else 0.0 for p in task_post])
    omega = np.array([p.loss_cv if p else 0.0 for p in task_post])
    noise = rng.standard_normal((samples, n_tasks))[:, by_id] * sigma
    extra = rng.standard_normal((samples, n_tasks))[:, by_id] * omega
    which_drawn = rng.random((samples, n_tasks))[:, by_id]
    level_drawn = rng.random((samples, n_tasks))[:, by_id]
    for k, context in enumerate(_contexts(plan, [keys[u] for u in prep.node], task_post, start0, end0)):
        if context is None:
            continue
        quantiles, weights = context   # a context by its weight, then one of its quantiles, each as likely
        which = np.minimum(np.searchsorted(np.cumsum(weights), which_drawn[:, k], side="right"), weights.size - 1)
        rank = np.minimum((level_drawn[:, k] * quantiles.shape[1]).astype(int), quantiles.shape[1] - 1)
        noise[:, k] = quantiles[which, rank]
        extra[:, k] = 0.0   # the residual is the execution's whole excess
    fixed = np.empty(n_nodes)   # d̂ of the nodes without a posterior
    fixed[prep.node] = prep.work
    makespans = np.empty(samples)
    for i in range(samples):
        coupling = base.copy()
        w_node = fixed.copy()
        for u, d in enumerate(draws):
            if d is None:
                continue
            w_node[u] = np.exp(d[i, 0])
            rows, cols, draw = slots[u]
            if rows.size:
                coupling[rows, cols] = 1.0 - np.exp(-d[i, draw])
        w_task = w_node[prep.node]
        work = np.maximum(w_task + noise[i], MIN_WORK * w_task)
        makespans[i] = max(run_prepared(plan, prep, work.tolist(), coupling.tolist(), coupled_extra=extra[i].tolist(),
                                        node_split=node_split)[1])
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(makespans, [tail, 1.0 - tail])
    return Prediction(float(makespans.mean()), float(makespans.std(ddof=1)) if samples > 1 else 0.0, float(low),
                      float(high), level, samples, float(point))
