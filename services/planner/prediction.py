"""A plan's makespan as a distribution: Monte Carlo over the evaluator.

Each sample draws, for every (agent, task) with a posterior in the cell model, its nominal duration
W and synergies s jointly from the Laplace posterior (they are correlated: a task seldom done alone
is known by W·s better than by either), then for every plan task one execution: work W + N(0, σ²)
plus N(0, ω²) per second it runs beside another agent's task (both c times wider with probability
ε, the contamination part). The evaluator runs the plan ASAP with those durations; the samples' mean is
the predicted mean makespan and their 5 % and 95 % quantiles the 90 % interval for one run.
Without a posterior (paper values) only the point prediction exists.

Deterministic for a given seed. About 0.3 ms per sample for mosaic-24.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .evaluator import coupling_matrix, prepare, run_prepared
from .model import CellModel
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


def predict(plan: Plan, model: CellModel, *, samples: int = DEFAULT_SAMPLES, level: float = LEVEL,
            seed: int = 0) -> Prediction | None:
    """The plan's makespan distribution under the model's posterior; None without a posterior."""
    if not model.posterior or not plan.tasks:
        return None
    prep = prepare(plan, model)
    keys = prep.keys
    agents, names = [a for a, _ in keys], [n for _, n in keys]
    base = coupling_matrix(agents, names, model)
    point = max(run_prepared(plan, prep, prep.work, base.tolist())[1])
    rng = np.random.default_rng(seed)
    n_nodes = len(keys)
    post = [model.posterior.get(k) for k in keys]
    # per node: which coupling columns its posterior's synergies fill
    slots = []
    for u, p in enumerate(post):
        if p is None:
            slots.append(([], []))
            continue
        col_of = {c: i for i, c in enumerate(p.columns)}
        vs = [v for v in range(n_nodes) if agents[v] != agents[u] and keys[v] in col_of]
        slots.append((vs, [col_of[keys[v]] for v in vs]))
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
    wide = np.array([[p.outlier_share if p else 0.0 for p in task_post]])
    scale = np.array([p.outlier_scale if p else 1.0 for p in task_post])
    widen = np.where(rng.random((samples, n_tasks))[:, by_id] < wide, scale, 1.0)
    noise = rng.standard_normal((samples, n_tasks))[:, by_id] * sigma * widen
    extra = rng.standard_normal((samples, n_tasks))[:, by_id] * omega * widen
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
            if slots[u][0]:
                coupling[u, slots[u][0]] = 1.0 - np.exp(-d[i, 1:][slots[u][1]])
        w_task = w_node[prep.node]
        work = np.maximum(w_task + noise[i], MIN_WORK * w_task)
        makespans[i] = max(run_prepared(plan, prep, work.tolist(), coupling.tolist(), coupled_extra=extra[i].tolist())[1])
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(makespans, [tail, 1.0 - tail])
    return Prediction(float(makespans.mean()), float(makespans.std(ddof=1)) if samples > 1 else 0.0, float(low),
                      float(high), level, samples, float(point))
