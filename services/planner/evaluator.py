"""Predict the makespan of any plan under the learned model (event simulation).

Execution model: as soon as possible. A task starts when (1) it is the next task in its agent's list,
(2) the agent's previous task has ended and (3) every task in its ``precedence`` has ended
(optionally also (4) not before its planned start, ``hold_to_planned=True``).

Coupling (see ``model.py``): while the other agents run tasks j, task i progresses at rate

    r_i = Π_{j running on another agent} 1/s_ij

i.e. 1/s_ij with one other agent busy on j, 1 when the others are idle; task i ends when its
progress reaches d̂_i. Rates only change when a task starts or ends (or, with the cell model's phases,
when a task enters its second phase: s depends on both tasks' phases), so the simulation jumps from
event to event and is exact (no time step). With more than two agents the factors multiply (as in
the statistics' rate and robust fits); the rate is kept at least ``min_rate`` so a task always
finishes. With two agents this is exactly the duration law the CP-SAT solver optimises
(d_i = d̂_i + Σ_j (1 - 1/s_ij) o_ij), so the two agree up to the solver's time unit; with three
agents running at once the solver's law adds the slowdowns (linear in the overlaps), a first-order
approximation, and the plan it returns is the one the evaluator scores best.

At most one task per agent runs at a time, so each event touches a handful of tasks: the loop is
plain Python over agents (numpy would only add call overhead at this size).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from .errors import PlanningError
from .model import CellModel
from .plan import Plan

_EPS = 1e-9


@dataclass
class Evaluation:
    makespan: float
    t_start: dict[str, float]
    t_end: dict[str, float]

    @property
    def durations(self) -> dict[str, float]:
        return {k: self.t_end[k] - self.t_start[k] for k in self.t_start}

    def agent_busy(self, plan: Plan) -> dict[str, float]:
        busy: dict[str, float] = {}
        for t in plan.tasks:
            busy[t.agent] = busy.get(t.agent, 0.0) + self.t_end[t.id] - self.t_start[t.id]
        return busy


class Deadlock(Exception):
    """The agents' orders and the precedences wait on each other."""

    def __init__(self, blocked: list[tuple[int, list[int]]]):
        super().__init__("deadlock")
        self.blocked = blocked


def simulate(sequences: Sequence[Sequence[int]], preds: Sequence[Sequence[int]], work: Sequence[float],
             coupling: Sequence[Sequence[float]], node: Sequence[int] | None = None,
             release: Sequence[float] | None = None, min_rate: float = 0.05,
             coupled_extra: Sequence[float] | None = None,
             split: Sequence[float] | None = None) -> tuple[list[float], list[float]]:
    """ASAP event simulation on task indices.

    ``sequences[a]``: agent a's tasks in order; ``preds[k]``: tasks that must end before k starts;
    ``work[k]``: d̂ of task k; ``coupling[u][v]`` = 1 - 1/s between coupling nodes u, v (0 for the same
    agent); ``node[k]``: task k's coupling node (default k); ``coupled_extra[k]``: work task k needs
    besides per second it runs beside another agent's task (one execution's draw in a Monte Carlo
    prediction; default 0). With ``split[k]`` (the cell model's phases) a task is in its second phase from
    ``split[k]`` s after its start on, and ``coupling`` is over (node, phase): row/column 2·node + phase.
    Returns (start, end) lists; raises Deadlock.
    """
    n = len(work)
    node = list(range(n)) if node is None else node
    waiting = [len(p) for p in preds]  # unfinished predecessors per task
    succ: list[list[int]] = [[] for _ in range(n)]
    for k, ps in enumerate(preds):
        for p in ps:
            succ[p].append(k)
    done = [False] * n
    start = [0.0] * n
    end = [0.0] * n
    remaining = list(work)
    tol = [_EPS * (w if w > 1.0 else 1.0) for w in work]
    n_agents = len(sequences)
    pos = [0] * n_agents
    current = [-1] * n_agents
    now = 0.0
    finished_count = 0
    while finished_count < n:
        next_release = None
        running = []
        for a in range(n_agents):
            k = current[a]
            if k < 0 and pos[a] < len(sequences[a]):
                cand = sequences[a][pos[a]]
                if waiting[cand] == 0:
                    if release is not None and release[cand] > now + _EPS:
                        if next_release is None or release[cand] < next_release:
                            next_release = release[cand]
                    else:
                        k = current[a] = cand
                        start[cand] = now
                        pos[a] += 1
            if k >= 0:
                running.append(k)
        if not running:
            if next_release is not None:
                now = next_release
                continue
            blocked = [(sequences[a][pos[a]], [p for p in preds[sequences[a][pos[a]]] if not done[p]])
                       for a in range(n_agents) if pos[a] < len(sequences[a])]
            raise Deadlock(blocked)
        rates = []
        step = float("inf")
        if split is None:
            at = [node[k] for k in running]
        else:  # (node, phase) of each running task; the next phase change is an event too
            at = []
            for k in running:
                change = start[k] + split[k] - now
                late = change <= _EPS
                at.append(2 * node[k] + late)
                if not late and change < step:
                    step = change
        for i, k in enumerate(running):
            row = coupling[at[i]]
            r = 1.0
            for m, j in enumerate(running):
                if j != k:
                    r *= 1.0 - row[at[m]]
            if coupled_extra is not None and len(running) > 1:
                r -= coupled_extra[k]
            if r < min_rate:
                r = min_rate
            rates.append(r)
            t = remaining[k] / r
            if t < step:
                step = t
        if next_release is not None and next_release - now < step:
            step = next_release - now
        now += step
        for k, r in zip(running, rates):
            remaining[k] -= r * step
            if remaining[k] <= tol[k]:
                remaining[k] = 0.0
                done[k] = True
                end[k] = now
                finished_count += 1
                for q in succ[k]:
                    waiting[q] -= 1
        for a in range(n_agents):
            if current[a] >= 0 and done[current[a]]:
                current[a] = -1
    return start, end


def model_coupling(keys: Sequence[tuple[str, str]], model: CellModel) -> tuple[list[list[float]], list[float] | None]:
    """The simulator's coupling for nodes (agent, name) and, with the cell model's phases, each node's split:
    then the matrix is over (node, phase) pairs, 2·node + phase (1 - 1/s of that phase pair; a pair
    without phases has its s in all four)."""
    agents, names = [a for a, _ in keys], [n for _, n in keys]
    base = coupling_matrix(agents, names, model)
    if not model.phase_split:
        return base.tolist(), None
    n = len(keys)
    out = np.repeat(np.repeat(base, 2, axis=0), 2, axis=1)
    for u in range(n):
        for v in range(n):
            cells = model.phases.get((agents[u], names[u], agents[v], names[v])) if agents[u] != agents[v] else None
            if cells is not None:
                out[2 * u:2 * u + 2, 2 * v:2 * v + 2] = (1.0 - 1.0 / np.asarray(cells)).reshape(2, 2)
    return out.tolist(), [model.phase_split.get(k, float("inf")) for k in keys]


def coupling_matrix(agents: Sequence[str], names: Sequence[str], model: CellModel) -> np.ndarray:
    """C[u, v] = 1 - 1/s(u | v) for nodes (agent, name) on different agents, 0 on the same agent."""
    n = len(agents)
    s = np.ones((n, n))
    for u in range(n):
        for v in range(n):
            if agents[u] != agents[v]:
                s[u, v] = model.synergy(agents[u], names[u], agents[v], names[v])
    return 1.0 - 1.0 / s


@dataclass
class Prepared:
    """A plan in the simulator's terms: task indices, one coupling node per distinct (agent, name)."""

    work: list[float]                 # d̂ per task
    node: list[int]                   # coupling node per task
    keys: list[tuple[str, str]]       # (agent, name) per node
    sequences: list[list[int]]
    preds: list[list[int]]


def prepare(plan: Plan, model: CellModel) -> Prepared:
    tasks = plan.tasks
    index = {t.id: k for k, t in enumerate(tasks)}
    work = []
    for t in tasks:
        d = model.expected_duration(t.agent, t.name)
        if d is None:
            raise PlanningError(f"no expected duration for task {t.name!r} on agent {t.agent!r} (plan task {t.id!r})")
        work.append(d)
    # Coupling nodes: one per distinct (agent, name), so the matrix stays small.
    nodes: dict[tuple[str, str], int] = {}
    node = [nodes.setdefault((t.agent, t.name), len(nodes)) for t in tasks]
    agents = sorted({t.agent for t in tasks})
    sequences = [[k for k, t in enumerate(tasks) if t.agent == a] for a in agents]
    preds = [[index[p] for p in t.precedence] for t in tasks]
    return Prepared(work, node, list(nodes), sequences, preds)


def run_prepared(plan: Plan, prep: Prepared, work: Sequence[float], coupling: Sequence[Sequence[float]],
                 release: Sequence[float] | None = None, min_rate: float = 0.05,
                 coupled_extra: Sequence[float] | None = None,
                 node_split: Sequence[float] | None = None) -> tuple[list[float], list[float]]:
    """simulate() for a prepared plan; a deadlock becomes a PlanningError naming the tasks."""
    split = None if node_split is None else [node_split[u] for u in prep.node]
    try:
        return simulate(prep.sequences, prep.preds, work, coupling, prep.node, release, min_rate, coupled_extra,
                        split)
    except Deadlock as exc:
        tasks = plan.tasks
        raise PlanningError("plan deadlocks: " + "; ".join(
            f"{tasks[b].id} waits for {', '.join(tasks[p].id for p in w) or 'its agent'}"
            for b, w in exc.blocked)) from None


def evaluate_plan(plan: Plan, model: CellModel, *, hold_to_planned: bool = False,
                  min_rate: float = 0.05) -> Evaluation:
    """Simulate ``plan`` under ``model``; raises PlanningError on a missing duration or a deadlock."""
    tasks = plan.tasks
    if not tasks:
        return Evaluation(0.0, {}, {})
    prep = prepare(plan, model)
    coupling, node_split = model_coupling(prep.keys, model)
    release = [t.t_start_planned for t in tasks] if hold_to_planned else None
    start, end = run_prepared(plan, prep, prep.work, coupling, release, min_rate, node_split=node_split)
    ids = [t.id for t in tasks]
    return Evaluation(makespan=max(end), t_start=dict(zip(ids, start)), t_end=dict(zip(ids, end)))


def timed_plan(plan: Plan, model: CellModel, **kwargs) -> tuple[Plan, Evaluation]:
    """``plan`` with planned times replaced by the evaluator's prediction, sorted by start."""
    ev = evaluate_plan(plan, model, **kwargs)
    return plan.with_times(ev.t_start, ev.t_end).sorted_by_start(), ev


def evaluate_many(plans: Mapping[str, Plan], model: CellModel, **kwargs) -> dict[str, float]:
    return {k: evaluate_plan(p, model, **kwargs).makespan for k, p in plans.items()}
