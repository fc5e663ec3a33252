"""Synthetic task results from the rate process (ground truth for the `rate` method, load for
benchmarks).

Each agent executes a random plan (a sequence of its tasks with random idle gaps). Task i of
agent a needs work W_e ~ W_i·(1 + cv·N(0,1)); while other agents run tasks it progresses at rate
Π_b 1/s[a,i,b,j_b] (1 while all others are idle). A failed execution (outcome 0) stops after a
random 20–90 % of its work but still slows the others while it runs. A gross outlier (a dropped
part, a protective stop: `outlier_prob`) needs `outlier_factor` times its work. With more than two
agents the rates multiply (`compose="multiply"`) or the slowdowns add up as the planner's law has
it (`compose="add"`: rate = 1 - Σ (1 - 1/s), at least 0.05). The simulation is an event-driven loop
vectorised over all recipes at once (one numpy step per event).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

from .records import ResultTable

DEFAULT_TASKS = ("pick", "place", "inspect", "screw", "move", "wait", "hold", "press")


@dataclass
class SyntheticCell:
    """Agents, their tasks' work (seconds alone) and the planted slowdowns."""

    agents: list[str]
    work: dict[str, dict[str, float]]                       # agent -> task -> W
    slowdown: dict[tuple[str, str, str, str], float]        # (a, i, b, j) -> s_ij
    work_cv: float = 0.05
    gap_prob: float = 0.4
    gap_mean: float = 2.0
    fail_prob: float = 0.05
    outlier_prob: float = 0.0
    outlier_factor: tuple[float, float] = (3.0, 5.0)
    compose: str = "multiply"

    def tasks(self, agent: str) -> list[str]:
        return list(self.work[agent])


def random_cell(seed: int = 0, n_agents: int = 2, n_tasks: int | list[int] = 4,
                s_range: tuple[float, float] = (0.8, 2.5), work_range: tuple[float, float] = (3.0, 10.0),
                agents: list[str] | None = None, **options: Any) -> SyntheticCell:
    """A cell with random work per task and slowdowns uniform in s_range. Task names repeat
    across agents on purpose (tasks are identified by (agent, name))."""
    rng = np.random.default_rng(seed)
    names = agents or ["human", "robot", "agv", "cobot", "arm5", "arm6"][:n_agents]
    if len(names) < n_agents:
        names = names + [f"agent{k}" for k in range(len(names), n_agents)]
    counts = n_tasks if isinstance(n_tasks, list) else [n_tasks] * n_agents
    work = {}
    for a, k in zip(names, counts):
        tasks = [DEFAULT_TASKS[t] if t < len(DEFAULT_TASKS) else f"task{t}" for t in range(k)]
        work[a] = {t: float(rng.uniform(*work_range)) for t in tasks}
    slowdown = {}
    for a in names:
        for i in work[a]:
            for b in names:
                if b == a:
                    continue
                for j in work[b]:
                    slowdown[(a, i, b, j)] = float(rng.uniform(*s_range))
    return SyntheticCell(agents=names, work=work, slowdown=slowdown, **options)


@dataclass
class SyntheticResults:
    cell: SyntheticCell
    agent: np.ndarray      # agent code per result
    task: np.ndarray       # task index within the agent
    recipe: np.ndarray     # recipe number
    t_start: np.ndarray
    t_end: np.ndarray
    success: np.ndarray
    recipe_prefix: str = "synthetic"

    def __len__(self) -> int:
        return int(self.agent.shape[0])

    def _columns(self) -> tuple[list[str], list[str], list[str]]:
        agent_names = self.cell.agents
        task_names = [self.cell.tasks(a) for a in agent_names]
        agents = [agent_names[a] for a in self.agent.tolist()]
        names = [task_names[a][t] for a, t in zip(self.agent.tolist(), self.task.tolist())]
        recipe_names = {}
        recipes = [recipe_names.setdefault(r, f"{self.recipe_prefix}_{r}") for r in self.recipe.tolist()]
        return agents, names, recipes

    def table(self) -> ResultTable:
        agents, names, recipes = self._columns()
        return ResultTable.from_arrays(agents, names, recipes, self.t_start, self.t_end, self.success)

    def documents(self, with_ids: bool = True) -> list[dict[str, Any]]:
        """task_results documents (what the task manager stores)."""
        return list(self.iter_documents(with_ids))

    def iter_documents(self, with_ids: bool = True) -> Iterator[dict[str, Any]]:
        agents, names, recipes = self._columns()
        ts, te, ok = self.t_start.tolist(), self.t_end.tolist(), self.success.tolist()
        for k in range(len(agents)):
            doc = {"name": names[k], "type": names[k], "outcome": int(ok[k]), "agent": agents[k],
                   "recipe": recipes[k], "t_start": ts[k], "t_end": te[k],
                   "duration_real": te[k] - ts[k]}
            if with_ids:
                doc["_id"] = f"{k:024x}"
            yield doc


def simulate(cell: SyntheticCell, n_recipes: int, plan_length: int = 8, seed: int = 0,
             t0: float = 1.7e9, recipe_spacing: float = 10000.0) -> SyntheticResults:
    """Run n_recipes random plans of plan_length tasks per agent through the rate process."""
    rng = np.random.default_rng(seed)
    A = len(cell.agents)
    R, L = n_recipes, plan_length
    n_tasks = np.array([len(cell.work[a]) for a in cell.agents])
    T = int(n_tasks.max())
    idle = T  # task index meaning "not working"
    # rate[a, i, b, j] = 1/s; j == idle (or b == a) -> 1
    rate = np.ones((A, T + 1, A, T + 1))
    base_work = np.zeros((A, T))
    for ai, a in enumerate(cell.agents):
        for ii, i in enumerate(cell.tasks(a)):
            base_work[ai, ii] = cell.work[a][i]
            for bi, b in enumerate(cell.agents):
                if bi == ai:
                    continue
                for jj, j in enumerate(cell.tasks(b)):
                    rate[ai, ii, bi, jj] = 1.0 / cell.slowdown[(a, i, b, j)]
    plan = np.floor(rng.random((R, A, L)) * n_tasks[None, :, None]).astype(np.int64)
    gaps = np.where(rng.random((R, A, L)) < cell.gap_prob, rng.exponential(cell.gap_mean, (R, A, L)), 0.0)
    noise = np.clip(1.0 + cell.work_cv * rng.standard_normal((R, A, L)), 0.3, None)
    work = base_work[np.arange(A)[None, :, None], plan] * noise
    failed = rng.random((R, A, L)) < cell.fail_prob
    work = np.where(failed, work * rng.uniform(0.2, 0.9, (R, A, L)), work)
    if cell.outlier_prob:
        gross = rng.random((R, A, L)) < cell.outlier_prob
        work = np.where(gross, work * rng.uniform(*cell.outlier_factor, (R, A, L)), work)

    start = np.full((R, A, L), np.nan)
    end = np.full((R, A, L), np.nan)
    pos = np.zeros((R, A), dtype=np.int64)
    phase = np.zeros((R, A), dtype=np.int8)  # 0 gap, 1 working, 2 done
    remaining = gaps[:, :, 0].copy()
    now = np.zeros(R)
    rr, aa = np.arange(R)[:, None], np.arange(A)[None, :]
    while True:
        live = phase < 2
        if not live.any():
            break
        current = np.where(phase == 1, plan[rr, aa, np.minimum(pos, L - 1)], idle)
        speed = np.ones((R, A))
        for a in range(A):
            for b in range(A):
                if b != a:
                    if cell.compose == "add":
                        speed[:, a] -= 1.0 - rate[a, current[:, a], b, current[:, b]]
                    else:
                        speed[:, a] *= rate[a, current[:, a], b, current[:, b]]
        speed = np.maximum(speed, 0.05)
        speed = np.where(phase == 1, speed, 1.0)
        tte = np.where(live, remaining / speed, np.inf)
        dt = tte.min(axis=1)
        done_recipe = ~np.isfinite(dt)
        dt = np.where(done_recipe, 0.0, dt)
        fire = live & (tte <= dt[:, None])
        remaining = np.where(live, remaining - dt[:, None] * speed, remaining)
        now = now + dt
        r_idx, a_idx = np.nonzero(fire)
        p_idx = pos[r_idx, a_idx]
        starting = phase[r_idx, a_idx] == 0
        # gap over -> task starts
        rs, as_, ps = r_idx[starting], a_idx[starting], p_idx[starting]
        start[rs, as_, ps] = now[rs]
        phase[rs, as_] = 1
        remaining[rs, as_] = work[rs, as_, ps]
        # task over -> next gap (or done)
        re, ae, pe = r_idx[~starting], a_idx[~starting], p_idx[~starting]
        end[re, ae, pe] = now[re]
        nxt = pe + 1
        more = nxt < L
        pos[re, ae] = nxt
        phase[re[~more], ae[~more]] = 2
        phase[re[more], ae[more]] = 0
        remaining[re[more], ae[more]] = gaps[re[more], ae[more], nxt[more]]
        remaining[re[~more], ae[~more]] = 0.0
    offset = t0 + recipe_spacing * np.arange(R)
    start += offset[:, None, None]
    end += offset[:, None, None]
    # results in order of completion within each recipe, as a task manager would store them
    agent_idx = np.broadcast_to(np.arange(A)[None, :, None], (R, A, L)).reshape(-1)
    recipe_idx = np.broadcast_to(np.arange(R)[:, None, None], (R, A, L)).reshape(-1)
    flat_end = end.reshape(-1)
    order = np.lexsort((flat_end, recipe_idx))
    return SyntheticResults(cell=cell, agent=agent_idx[order].copy(), task=plan.reshape(-1)[order],
                            recipe=recipe_idx[order].copy(), t_start=start.reshape(-1)[order],
                            t_end=flat_end[order], success=~failed.reshape(-1)[order])
