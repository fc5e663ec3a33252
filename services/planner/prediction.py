"""A plan's makespan as a distribution: Monte Carlo over the evaluator.

Each sample draws, for every (agent, task) with a posterior in the cell model, its nominal duration
W and synergies s jointly from the Laplace posterior (they are correlated: a task seldom done alone
is known by W·s better than by either), then for every plan task one execution: work W + N(0, σ²)
plus N(0, ω²) per second it runs beside another agent's task. The evaluator runs the plan ASAP with
those durations (the cell model's phases included); the samples' mean is the predicted mean makespan
and their 5 % and 95 % quantiles the 90 % interval for one run.

The contamination part of the cell model (a share ε of executions c times wider) is what made the fit
robust to gross outliers: dropped parts, protective stops the model's phases cannot place. They are
part of what the cell does, so each execution is a gross one with some probability, its work then W
plus a residual drawn from the wide part's own (`outlier_residuals`: quantiles of the rows' residuals,
each weighted by its probability of being there, so a draw with probability ε is that part itself).
Leaving them out predicted the simulated cell's synergy plan 14 % short (bench/bench_plan_prediction.py
on a stack's learning results: 69.2 s predicted, 80.6 s executed; with them 75.5 s). The probability
is the plan's own: the fit's share of gross executions beside each task by the offset between the
two starts, and alone (`outlier_share_by_offset`, `outlier_share_alone`), read at the point run's
offsets and weighted by its overlaps. One ε for every context drew the stops of the learning plans'
risky pairings into plans without them (on a stack's learning results, seed 1, a baseline plan's
predicted std was 7.45 s against 2.60 s executed, 2.7 s without gross draws), and so did shares by
phase pair: a stop is a cliff in the offset (sim seed 3: the synergy plan predicted 73.9 s against
68.5 s executed). The shares are kept per size class (a quarter of the residuals' levels each), so a
context draws the sizes it met: on a stack's learning plans (seed 0) the robot's pick_orange was slowed
2-3 s beside the human's place_blue and stopped 13-15 s beside its pick_blue, one distribution for
both. A context's mix of sizes is shrunk to its task's (statistics' GROSS_SIZE_PRIOR_ROWS): its own
alone, often one or two gross executions, let the planner pick a mosaic36 plan whose stops it hid
(103.31 s predicted, 107.95 ± 8.33 s executed; with the shrinkage the plan chosen ran 102.18 ± 1.41 s).
`gross_share` says how likely a run has at least one: 1 - Π_k (1 - p_k), p_k the sum of task k's classes.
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
    gross_share: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"mean": round(self.mean, 4), "std": round(self.std, 4),
                "interval": [round(self.low, 4), round(self.high, 4)], "level": self.level,
                "samples": self.samples, "point": round(self.point, 4), "gross_share": round(self.gross_share, 4)}


def _sqrt_cov(cov: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(0.5 * (cov + cov.T))
    return v * np.sqrt(np.maximum(w, 0.0))


def _gross_probabilities(plan: Plan, task_keys: list[tuple[str, str]], task_post: list[TaskPosterior | None],
                         start: list[float], end: list[float]) -> list[np.ndarray]:
    """Per plan task and size class: the probability its execution is a gross one of that class, from
    the model's gross shares beside each task by the offset between their starts, at the plan's own
    offsets and overlaps (the point run's); none for a task the fit saw no gross execution of (there
    is nothing to draw its residual from)."""
    agents = [t.agent for t in plan.tasks]
    out = [np.zeros(0)] * len(plan.tasks)
    for k, post in enumerate(task_post):
        if post is None or post.outlier_residuals is None:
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
        out[k] = post.gross_probability(beside, unknown)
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
    share = _gross_probabilities(plan, [keys[u] for u in prep.node], task_post, start0, end0)
    gross = 1.0 - float(np.prod([1.0 - p.sum() for p in share]))
    gross_drawn = rng.random((samples, n_tasks))[:, by_id]
    level_drawn = rng.random((samples, n_tasks))[:, by_id]
    is_gross = np.zeros((samples, n_tasks), dtype=bool)
    for k, p in enumerate(share):
        if p.sum() <= 0:
            continue
        size = np.searchsorted(np.cumsum(p), gross_drawn[:, k], side="right")   # = p.size: not a gross one
        is_gross[:, k] = size < p.size
        q = task_post[k].outlier_residuals
        residual = np.interp((size + level_drawn[:, k]) / p.size, np.linspace(0.0, 1.0, q.size), q)
        noise[:, k] = np.where(is_gross[:, k], residual, noise[:, k])
    extra = np.where(is_gross, 0.0, extra)   # a gross execution's residual is its whole excess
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
                      float(high), level, samples, float(point), gross)
