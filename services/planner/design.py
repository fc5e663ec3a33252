"""Designed experiments: the next learning plan chosen to be most informative for the cell model.

The cell model (method robust) explains execution e of task t by its work W_e = idle + Σ_u T_eu / s_tu
(T_eu: seconds e ran beside the other agents' task u, 1/s_tu its progress rate then) around the task's
nominal W_t with variance v_e = σ_t² + ω_t² (Σ_u T_eu)². Linearised at the current posterior, e adds the
Fisher information g gᵀ / v_e on (log W_t, log s_t·) with g = (-W_t, -T_eu / s_tu). A candidate plan's
expected overlaps T_eu come from its timeline under the posterior means (rate law, no idle gaps), so
its information is a sum of such outer products, and the posterior after it is approximately

    Σ_t(plan) = (Σ_t⁻¹ + Σ_e∈t g_e g_eᵀ / v_e)⁻¹        per task t (the tasks' parameters are independent).

Criterion (A-optimal on the coefficients): the plan that minimises Σ_tu sd(s_tu)² after it, the
log-normal sd of the posterior of log s (as the cell model reports std_err); D-optimal (Σ_t log det)
is there for comparison. Column level: the model's four phases per pair share their level a priori
(Cauchy, scale 0.05), so the information goes to the pair's mean log s, which is what std_err is of.

Everything is vectorised over candidates (K plans x agents x positions): one numpy step per event of
the timeline, one batched inverse of the (1 + n) x (1 + n) posterior per task and candidate.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import permutations
from typing import Iterable, Mapping, Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from .model import CellModel

PRIOR_LOG_S_SD = 0.5        # the cell model's prior on log s (the authors' LogNormal(0, 0.5))
PRIOR_LOG_W_SD = 1.0        # and on log W, for a task never executed yet
DEFAULT_WORK = 5.0          # s, a task never executed: its nominal duration until it is
DEFAULT_CV = 0.1            # its spread over its nominal duration
DEFAULT_LOSS_CV = 0.2       # the model's prior median of ω
MIN_RATE = 0.05             # the planner's floor on a progress rate
CRITERIA = ("A", "D")
MIN_GAP = 1e-3             # s: a cell whose gaps are all shorter runs back to back
GAP_SAMPLES = 8             # timelines per candidate when the cell idles between tasks

TaskKey = tuple[str, str]


@dataclass
class DesignPrior:
    """The posterior the next plan is designed against, over n tasks (of all agents): per task t the
    mean and covariance of (log W_t, log s_t,u for every task u), u of the same agent fixed at s = 1."""

    keys: list[TaskKey]
    work: np.ndarray            # (n,) nominal W
    log_s: np.ndarray           # (n, n) posterior mean of log s_tu
    info: np.ndarray            # (n, 1 + n, 1 + n) inverse posterior covariance
    noise: np.ndarray           # (n,) σ_t
    loss_cv: np.ndarray         # (n,) ω_t
    pair: np.ndarray            # (n, n) bool: u is another agent's task (a coefficient s_tu exists)
    gaps: np.ndarray | None = None   # observed idle gaps (s) before executions: timelines sample them

    @property
    def n(self) -> int:
        return len(self.keys)

    def index(self, agent: str, name: str) -> int:
        return self.keys.index((agent, name))

    def std_err(self, info: np.ndarray | None = None) -> np.ndarray:
        """(…, n, n) posterior sd of s_tu (log-normal, as the cell model's std_err) under `info`
        (default: the prior's own); NaN where there is no coefficient."""
        info = self.info if info is None else info
        cov = np.linalg.inv(info)
        var = np.diagonal(cov, axis1=-2, axis2=-1)[..., 1:]
        sd = np.sqrt(np.expm1(var)) * np.exp(self.log_s + var / 2)
        return np.where(self.pair, sd, np.nan)


def design_prior(tasks: Mapping[str, Sequence[str]], model: CellModel | None = None,
                 gaps: np.ndarray | None = None) -> DesignPrior:
    """The prior for the agents' tasks ({agent: [task, …]}) from the cell model's posterior (its
    (log W, phase log s) covariance reduced to each pair's mean log s); a task or pair the model does
    not know yet gets the model's own prior. gaps: observed idle gaps (idle_gaps), if any."""
    keys = [(a, t) for a, names in tasks.items() for t in dict.fromkeys(names)]
    n = len(keys)
    agent_of = np.array([list(tasks).index(a) for a, _ in keys])
    pair = agent_of[:, None] != agent_of[None, :]
    work = np.full(n, np.nan)
    log_s = np.zeros((n, n))
    noise = np.full(n, np.nan)
    loss = np.full(n, DEFAULT_LOSS_CV)
    cov = np.zeros((n, 1 + n, 1 + n))
    cov[:, 0, 0] = PRIOR_LOG_W_SD ** 2
    idx = np.arange(1, 1 + n)
    cov[:, idx, idx] = PRIOR_LOG_S_SD ** 2
    posterior = model.posterior if model is not None else {}
    for t, key in enumerate(keys):
        if model is not None and model.expected_duration(*key):
            work[t] = model.expected_duration(*key)
        post = posterior.get(key)
        if post is None:
            continue
        p = len(post.columns)
        per = (post.mean.size - 1) // max(p, 1) if p else 1
        reduce = np.zeros((1 + p, post.mean.size))          # (log W, mean log s of each column)
        reduce[0, 0] = 1.0
        for c in range(p):
            reduce[1 + c, 1 + per * c:1 + per * (c + 1)] = 1.0 / per
        mean, c_cov = reduce @ post.mean, reduce @ post.cov @ reduce.T
        work[t] = math.exp(mean[0])
        noise[t], loss[t] = post.spread, post.loss_cv
        at = [0] + [1 + keys.index(col) if col in keys else -1 for col in post.columns]
        known = [k for k, a in enumerate(at) if a >= 0]
        sel = np.array([at[k] for k in known])
        cov[t][np.ix_(sel, sel)] = c_cov[np.ix_(known, known)]
        for k in known[1:]:
            log_s[t, at[k] - 1] = mean[k]
    fallback = float(np.nanmedian(work)) if np.isfinite(work).any() else DEFAULT_WORK
    work = np.where(np.isfinite(work), work, fallback)
    noise = np.where(np.isfinite(noise) & (noise > 0), noise, DEFAULT_CV * work)
    log_s = np.where(pair, log_s, 0.0)
    info = np.linalg.inv(cov)
    return DesignPrior(keys, work, log_s, info, noise, loss, pair,
                       None if gaps is None or not (np.asarray(gaps) > MIN_GAP).any() else np.asarray(gaps, dtype=float))


def timelines(prior: DesignPrior, plans: np.ndarray, gaps: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Start and end of every execution of K candidate plans, (K, A, L) task indices into prior.keys
    (-1: no task), each agent running its list from 0 under the posterior means (the rate law: 1/s_tu
    while the other agent runs u, rates of several others multiplied), idle for gaps[k, a, l] seconds
    before its l-th task (default none). Returns (start, end), NaN where there is no task. One numpy step
    per event for all candidates."""
    K, A, L = plans.shape
    rate = np.ones((prior.n + 1, prior.n + 1))           # index n: idle
    rate[:-1, :-1] = np.where(prior.pair, np.exp(-prior.log_s), 1.0)
    work = np.r_[prior.work, 0.0]
    task = np.where(plans >= 0, plans, prior.n)
    length = (plans >= 0).sum(axis=2)
    gaps = np.zeros((K, A, L)) if gaps is None else gaps
    start = np.full((K, A, L), np.nan)
    end = np.full((K, A, L), np.nan)
    pos = np.zeros((K, A), dtype=np.int64)
    kk, aa = np.arange(K)[:, None], np.arange(A)[None, :]
    live = length > 0
    working = np.zeros((K, A), dtype=bool)               # else idle before task pos
    remaining = np.where(live, gaps[:, :, 0], 0.0)
    now = np.zeros(K)
    for _ in range(2 * A * L + 1):                       # every step ends a gap or a task
        if not live.any():
            break
        current = np.where(working, task[kk, aa, np.minimum(pos, L - 1)], prior.n)
        speed = np.ones((K, A))
        for a in range(A):
            for b in range(A):
                if b != a:
                    speed[:, a] *= rate[current[:, a], current[:, b]]
        speed = np.where(working, np.maximum(speed, MIN_RATE), 1.0)
        tte = np.where(live, remaining / speed, np.inf)
        dt = tte.min(axis=1)
        dt = np.where(np.isfinite(dt), dt, 0.0)
        fire = live & (tte <= dt[:, None] * (1 + 1e-12) + 1e-12)
        remaining = np.where(live, remaining - dt[:, None] * speed, 0.0)
        now = now + dt
        k_idx, a_idx = np.nonzero(fire)
        begins = ~working[k_idx, a_idx]
        kb, ab = k_idx[begins], a_idx[begins]
        start[kb, ab, pos[kb, ab]] = now[kb]
        working[kb, ab] = True
        remaining[kb, ab] = work[task[kb, ab, pos[kb, ab]]]
        ke, ae = k_idx[~begins], a_idx[~begins]
        end[ke, ae, pos[ke, ae]] = now[ke]
        working[ke, ae] = False
        pos[ke, ae] += 1
        more = pos[ke, ae] < length[ke, ae]
        live[ke[~more], ae[~more]] = False
        kn, an = ke[more], ae[more]
        remaining[kn, an] = gaps[kn, an, pos[kn, an]]
    return start, end


def idle_gaps(results: Iterable[Mapping]) -> np.ndarray:
    """The idle time of each agent before each of its executions in task results (since the run's first
    start, or its own last end): the gaps designed plans' timelines are sampled with."""
    runs: dict[tuple[str, str], list[tuple[float, float]]] = {}
    first: dict[str, float] = {}
    for r in results:
        key = (str(r["recipe"]), str(r["agent"]))
        runs.setdefault(key, []).append((float(r["t_start"]), float(r["t_end"])))
        first[key[0]] = min(first.get(key[0], math.inf), float(r["t_start"]))
    out = []
    for (recipe, _), spans in runs.items():
        spans.sort()
        ends = np.r_[first[recipe], [e for _, e in spans[:-1]]]
        out.append(np.maximum(np.array([s for s, _ in spans]) - ends, 0.0))
    return np.concatenate(out) if out else np.zeros(0)


def plan_information(prior: DesignPrior, tasks: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """(K, n, 1 + n, 1 + n): the Fisher information K candidate executions add per task. tasks, start,
    end: (K, E) per execution (task index, -1 for none) of every agent, flattened."""
    K, E = tasks.shape
    n = prior.n
    valid = tasks >= 0
    t = np.where(valid, tasks, 0)
    lo = np.maximum(start[:, :, None], start[:, None, :])
    hi = np.minimum(end[:, :, None], end[:, None, :])
    overlap = np.nan_to_num(np.maximum(hi - lo, 0.0))                      # (K, E, E)
    other = prior.pair[t[:, :, None], t[:, None, :]] & valid[:, :, None] & valid[:, None, :]
    overlap = np.where(other, overlap, 0.0)
    onehot = (t[:, :, None] == np.arange(n)) & valid[:, :, None]          # (K, E, n)
    beside = np.einsum("kef,kfu->keu", overlap, onehot.astype(float))      # T_eu: s beside task u
    s = np.exp(prior.log_s)[t]                                              # (K, E, n) s_t(e),u
    g = np.concatenate([-prior.work[t][:, :, None], -beside / s], axis=2)  # d W_e / d (log W, log s)
    coupled = beside.sum(axis=2)
    v = prior.noise[t] ** 2 + (prior.loss_cv[t] * coupled) ** 2
    g = g * (valid / np.sqrt(v))[:, :, None]
    return np.einsum("ket,kei,kej->ktij", onehot.astype(float), g, g, optimize=True)


def check_criterion(criterion: str) -> None:
    """ValueError for a criterion that is not one of CRITERIA."""
    if criterion not in CRITERIA:
        raise ValueError(f"unknown criterion {criterion!r}; expected {' or '.join(CRITERIA)}")


def score(prior: DesignPrior, plans: np.ndarray, criterion: str = "A", samples: int = GAP_SAMPLES,
          seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Per candidate (K, A, L): the criterion after it (lower is better) and its predicted makespan (with
    observed gaps: the information averaged over `samples` timelines with gaps drawn from them)."""
    check_criterion(criterion)
    # many tiny matrices: BLAS threads only cost here (as in the cell model's fit), the more so on a loaded machine
    with threadpool_limits(limits=1, user_api="blas"):
        info, end = posterior_info(prior, plans, samples, seed)
        return criterion_value(prior, info, criterion), np.nanmax(end, axis=1)


def posterior_info(prior: DesignPrior, plans: np.ndarray, samples: int = GAP_SAMPLES,
                   seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(K, n, 1 + n, 1 + n) expected information after each candidate, and (K, E) its executions' mean
    predicted ends."""
    K, A, L = plans.shape
    S = samples if prior.gaps is not None and samples > 1 else 1
    reps = np.repeat(plans, S, axis=0)
    gaps = None
    if prior.gaps is not None:
        gaps = np.random.default_rng(seed).choice(prior.gaps, size=reps.shape)
    start, end = timelines(prior, reps, gaps)
    start, end = start.reshape(K * S, -1), end.reshape(K * S, -1)
    info = plan_information(prior, reps.reshape(K * S, -1), start, end).reshape(K, S, prior.n, prior.n + 1, prior.n + 1)
    return prior.info[None] + info.mean(axis=1), end.reshape(K, S, -1).mean(axis=1)


def criterion_value(prior: DesignPrior, info: np.ndarray, criterion: str = "A") -> np.ndarray:
    if criterion == "D":  # log det of the posterior covariance, summed over tasks
        return -np.linalg.slogdet(info)[1].sum(axis=-1)
    sd = prior.std_err(info)
    return np.nansum(sd * sd, axis=(-2, -1))


def information_gain(prior: DesignPrior, plans: np.ndarray) -> np.ndarray:
    """Per candidate: the expected information it brings on the coefficients, in nats (half the drop of
    log det of each task's posterior covariance, summed): 0 for a plan that teaches nothing."""
    with threadpool_limits(limits=1, user_api="blas"):
        info, _ = posterior_info(prior, plans)
    return 0.5 * (np.linalg.slogdet(info)[1] - np.linalg.slogdet(prior.info)[1][None]).sum(axis=-1)


# -- candidates ------------------------------------------------------------------------------------

def unit_orders(units: Sequence[tuple[str, ...]]) -> list[tuple[int, ...]]:
    """Every distinct order of a multiset of units (a unit: tasks an agent runs back to back, such as a
    pick and its place), as indices into `units` with equal units merged (4 orange + 2 blue pairs: 15)."""
    firsts = {u: i for i, u in reversed(list(enumerate(units)))}
    return sorted(set(permutations([firsts[u] for u in units])))


def order_candidates(prior: DesignPrior, units: Mapping[str, Sequence[tuple[str, ...]]],
                     limit: int = 4096, rng: np.random.Generator | None = None) -> np.ndarray:
    """(K, A, L) candidates: every combination of the agents' distinct unit orders (sampled down to
    `limit` when there are more)."""
    agents = list(units)
    per_agent = []
    for a in agents:
        us = list(units[a])
        rows = [[prior.index(a, name) for k in order for name in us[k]] for order in unit_orders(us)]
        per_agent.append(np.array(rows, dtype=np.int64))
    sizes = [len(p) for p in per_agent]
    total = math.prod(sizes)
    rng = rng or np.random.default_rng(0)
    if total <= limit:
        combos = np.array(np.unravel_index(np.arange(total), sizes)).T
    else:
        combos = np.stack([rng.integers(0, s, limit) for s in sizes], axis=1)
    L = max(p.shape[1] for p in per_agent)
    out = np.full((len(combos), len(agents), L), -1, dtype=np.int64)
    for a, p in enumerate(per_agent):
        out[:, a, :p.shape[1]] = p[combos[:, a]]
    return out


def free_candidates(prior: DesignPrior, tasks: Mapping[str, Sequence[str]], length: int, count: int,
                    rng: np.random.Generator) -> np.ndarray:
    """(count, A, length) sequences of any of each agent's tasks (repeats allowed)."""
    choices = [np.array([prior.index(a, t) for t in tasks[a]]) for a in tasks]
    return np.stack([c[rng.integers(0, c.size, (count, length))] for c in choices], axis=1)


def choose_free(prior: DesignPrior, tasks: Mapping[str, Sequence[str]], length: int, rng: np.random.Generator,
                criterion: str = "A", count: int = 512, rounds: int = 3, keep: int = 16) -> np.ndarray:
    """The best (A, length) free plan: `count` random candidates, then `rounds` of mutating the best
    `keep` (one position of one agent changed per mutant)."""
    cands = free_candidates(prior, tasks, length, count, rng)
    values, _ = score(prior, cands, criterion)
    choices = [np.array([prior.index(a, t) for t in tasks[a]]) for a in tasks]
    A = len(choices)
    for _ in range(rounds):
        best = cands[np.argsort(values)[:keep]]
        mutants = np.repeat(best, count // keep, axis=0)
        m = mutants.shape[0]
        agent = rng.integers(0, A, m)
        position = rng.integers(0, length, m)
        for a in range(A):
            sel = agent == a
            mutants[sel, a, position[sel]] = choices[a][rng.integers(0, choices[a].size, int(sel.sum()))]
        mv, _ = score(prior, mutants, criterion)
        cands, values = np.concatenate([best, mutants]), np.concatenate([np.sort(values)[:keep], mv])
    return cands[int(np.argmin(values))]


def choose(prior: DesignPrior, candidates: np.ndarray, criterion: str = "A") -> tuple[int, np.ndarray]:
    """Index of the best candidate and every candidate's criterion value."""
    values, _ = score(prior, candidates, criterion)
    return int(np.argmin(values)), values


def plan_sequences(prior: DesignPrior, plan: np.ndarray, agents: Iterable[str]) -> dict[str, list[str]]:
    """{agent: [task name, …]} of one (A, L) candidate."""
    return {a: [prior.keys[t][1] for t in row if t >= 0] for a, row in zip(agents, plan)}
