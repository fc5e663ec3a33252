"""Method `robust`: the cell model, a Bayesian rate model with the planner's semantics.

Law (the planner's). Task i of agent a needs work W_e (seconds of progress) per execution e: its
duration when nobody else works. While other agents run tasks j it progresses at

    ρ = max(MIN_RATE, Π_{(b, j) running} 1/s_ij)       (= 1/s_ij with one other agent)

and at rate 1 while they are idle, so W_e = T_idle,e + Σ_seg len_seg · ρ_seg (segments split e at
every concurrent start and end; rate.py builds them) and L_e = Σ_seg len_seg (1 - ρ_seg) is the time
the others cost e. Failed executions of i are no rows (their work was cut short); failed executions
of the others slowed i while they ran, so they count as concurrency. Idle gaps are the T_idle term.

Phases. Whether two agents hinder each other depends on where they are, and that depends on how far
each is into its task: a human reaching for a blue cube is far from the robot for the first seconds
and at the shared area after; the robot placing an orange cube starts at the far end of its axis
and ends beside the shared area (measured in the simulated cell: the robot's place_orange takes 5.7 s
when the human starts pick_blue 3 s before or after it, 14-20 s when they start together). So each
execution has two phases, before and after its split h_i, counted from its start (so a stop
stretches the phase it happens in), and s_ij has four values, one per phase pair (i before/after x
j before/after). Where a task comes near the others differs by task (the robot's place_orange
reaches the shared area late), so h_i is chosen per task by the posterior among fractions of the
first quartile of its durations (about its duration alone; `select_splits`) in a cold fit, and kept
by the warm refits after it. They are
pooled: log s = θ̄_ij + δ_ij,ph with θ̄ ~ N(0, 0.5²) and δ ~ Cauchy(0, 0.05), the phases share the
pair's level unless the data say otherwise, and then they may differ a lot (a protective stop in one
phase pair only). The planner's evaluator follows the same phases (events at the splits).

Noise: a contamination mixture (robust by itself, no threshold),

    W_e - W_i ~ (1 - ε_i) N(0, v_e) + ε_i N(0, c_i² v_e),    v_e = σ_i² + ω_i² T_e²,

σ_i the spread of one execution's work, T_e = Σ_seg len_seg the time e ran beside other agents' tasks
and ω_i the spread that adds per such second (how long a protective stop lasts depends on how long
the human stays near, a rate is an average), ε_i the share of gross outliers (a dropped part, a stop
that has nothing to do with the pair: 3-5x the usual time) and c_i how much wider they are. A gross
outlier is explained by the wide part at the price of log ε instead of pulling W_i and s. (The
variance grows with T_e, not with the loss L_e: as a function of s it would let s buy variance for a
task that is never seen alone; with the loss held at a first fit's, refits did not settle.)
The wide part keeps the fit robust (in the simulated cell it takes 2-26 % of the robot's executions,
among them protective stops that the two phases cannot place), but what the cell does to an
execution beyond the law is a matter of context: the rows' residuals W_e - W_i at the MAP are kept
as quantiles by the other task and the offset between the two starts, and alone
(`context_residuals`), and the planner's prediction draws a plan's executions from them at its own
offsets.

Likelihood of the observed end times (as in rate.py): the map from works to end times is
triangular in time with dW_e/dt_end = ρ at e's end, so
    log p = Σ_e log mix(W_e(θ) - W_i) + log ρ_end,e.

Priors: log s as above (the authors' LogNormal(0, 0.5) on each pair's level), log W_i ~ N(log of the
first quartile of its durations (the executions least slowed by the others), 1), log(σ_i / W_i) ~
N(log 0.1, 1.5²), log ω_i ~ N(log 0.2, 1), ε_i ~ Beta(1, 19), log(c_i - 1) ~ N(log 9, 1.5²). The
priors keep W_i and s determined for a task never seen alone (then W_i·s is, and the posterior says
so through their correlation).

Posterior: MAP of all tasks at once by one vectorised BFGS (each task its own line search and
curvature; two starts, s = 1 and least squares, the better kept per task: where the law fits a pair
badly the posterior can have a second mode that takes the pair's slowdowns as outliers), then the
Laplace approximation per task, for all tasks at once (their parameters are independent, so one
central difference of the stacked gradient moves the k-th parameter of every task). The stored
posterior is over (log W, log s of every phase pair); `synergy` is a pair's geometric mean over its
four phase pairs, `std_err` its posterior std, `phases` the four, `nominal` the median of W,
`nominal_sd` its std. No sampling; a warm start from the last fit (`warm`: its MAP and inverse
Hessians) makes a refit after a few new results take a few iterations. A cold fit of many rows finds
its MAP on a random subsample first and refines it on all rows (`_coarse_to_fine`).
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import sparse
from threadpoolctl import threadpool_limits

from services.runtime.collections.cell_model import pack_floats

from .rate import _Design, _designs
from .records import ResultTable
from .overlaps import OverlapPairs, overlap_pairs
from .synergy import CounterKey, outlier_mask

METHOD = "robust"
MIN_RATE = 0.05              # the planner's floor on a task's progress rate (evaluator min_rate)
PRIOR_LOG_S_SD = 0.5         # the authors' LogNormal(0, 0.5) on s
PRIOR_LOG_W_SD = 1.0         # around the first quartile of the observed durations (NOMINAL_QUANTILE)
NOMINAL_QUANTILE = 0.25      # the faster executions are the ones least slowed by the others
PRIOR_LOG_CV = (math.log(0.1), 1.5)
PRIOR_LOG_LOSS_CV = (math.log(0.2), 1.0)    # on log ω
PRIOR_OUTLIER_SHARE = (1.0, 19.0)           # Beta on ε (mean 5 %)
PRIOR_OUTLIER_SCALE = (math.log(9.0), 1.5)  # on κ = log(c - 1): the wide part ~10x the narrow one
MAX_STEP = 2.0                              # longest BFGS step in any (log) parameter
PHASES = 4                                  # per column: (this task, the other) each before or after its split
DEFAULT_SPLIT = 0.5                         # a task's split before one is chosen: half its durations' first quartile
SPLIT_GRID = (0.2, 0.35, 0.5, 0.65, 0.8, 0.95)  # the splits a task may have (fractions of that quartile)
SPLIT_PASSES = 2                            # rounds over the tasks at choosing their splits
SPLIT_MARGIN = 3.0                          # log posterior a new split must gain, else the current one stays (in a
#                                             process without phases a chance gain passed 2; the simulated cell's cliffs gain 15-160)
SPLIT_TOL = 1e-2                            # a choice's fits stop when a step gains less (log posterior)
SPLIT_MAXITER = 60                          # and after this many steps (from the current MAP: a few suffice)
SPLIT_SAMPLE = 1500                         # results (whole recipes) the choice is fitted on
PHASE_SCALE = 0.05                          # Cauchy scale of a phase pair's log s around its column's level
N_SCALARS = 5                               # per task besides θ: log W, log σ, log ω, logit ε, κ
COARSE_ROWS = 20_000                        # a fit of more rows finds its MAP on this many first
COARSE_MIN_TASK_ROWS = 200                  # a task's subsample has at least this many rows (else all)
CONTEXT_OFFSETS = np.arange(-12.0, 12.01, 0.5)  # s, the other task's start minus this one's: where residuals are kept
CONTEXT_BANDWIDTH = 0.5                     # s: the kernel that spreads a pair's weight over those offsets
CONTEXT_PRIOR_ROWS = 3.0                    # rows' worth of the task's whole residuals each context starts from
RESIDUAL_LEVELS = (np.arange(41) + 0.5) / 41    # the quantiles stored: each stands for 1/41 of the executions

TaskKey = tuple[str, str]


@dataclass
class TaskFit:
    """Posterior of one task: nominal duration, noise, and the rates of its columns, four per column
    (phase of this task x phase of the other: before or after their splits)."""

    columns: list[TaskKey]           # (agent, task) of the others
    x: np.ndarray                    # MAP (θ̄_1..p, δ_1..4p, log W, log σ, log ω, logit ε, κ): a warm start
    local_cov: np.ndarray            # inverse Hessian over x
    cov: np.ndarray                  # (1 + 4p, 1 + 4p) over (log W, log s of each column's four phases)
    rows: int
    outliers: int                    # rows more likely in the wide part than in the narrow one
    split: float                     # s from the start where this task's second phase begins
    split_fraction: float            # the same as a fraction of its durations' first quartile (select_splits)
    residuals: np.ndarray = field(default_factory=lambda: np.zeros(0))   # context_residuals: (RESIDUAL_LEVELS,)
    residuals_by_offset: np.ndarray = field(   # (columns, CONTEXT_OFFSETS, RESIDUAL_LEVELS)
        default_factory=lambda: np.zeros((0, CONTEXT_OFFSETS.size, RESIDUAL_LEVELS.size)))
    residuals_alone: np.ndarray = field(default_factory=lambda: np.zeros(0))   # while the others are idle

    @property
    def q(self) -> int:
        return (1 + PHASES) * len(self.columns)

    @property
    def log_w(self) -> float:
        return float(self.x[self.q])

    @property
    def log_s(self) -> np.ndarray:
        """log s of every column's phases, (p, 4): [before/before, before/after, after/before, after/after]."""
        p = len(self.columns)
        return -(self.x[:p, None] + self.x[p:self.q].reshape(p, PHASES))

    @property
    def synergy(self) -> np.ndarray:
        """One s per column: the geometric mean of its phases'."""
        return np.exp(self.log_s.mean(axis=1))

    @property
    def spread(self) -> float:
        return math.exp(self.x[self.q + 1])

    @property
    def loss_cv(self) -> float:
        return math.exp(self.x[self.q + 2])

    @property
    def outlier_share(self) -> float:
        return 1.0 / (1.0 + math.exp(-self.x[self.q + 3]))

    @property
    def outlier_scale(self) -> float:
        return 1.0 + math.exp(self.x[self.q + 4])

    def phase_log_sd(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.cov)[1:], 0.0)).reshape(-1, PHASES)

    def synergy_log_var(self) -> np.ndarray:
        """Posterior variance of each column's mean log s over its phases."""
        block = self.cov[1:, 1:]
        return np.array([block[k:k + PHASES, k:k + PHASES].sum() / PHASES ** 2
                         for k in range(0, PHASES * len(self.columns), PHASES)])

    def synergy_sd(self) -> list[float | None]:
        return [float(np.sqrt(np.expm1(v)) * np.exp(m + v / 2)) if np.isfinite(v) and v > 0 else None
                for m, v in zip(np.log(self.synergy), self.synergy_log_var())]

    def nominal_sd(self) -> float | None:
        v = self.cov[0, 0]
        return float(np.sqrt(np.expm1(v)) * np.exp(self.log_w + v / 2)) if np.isfinite(v) and v > 0 else None


class _Stack:
    """The negative log posterior of every task at once. x = (θ-part of task 0, of task 1, …, then per
    task log W, log σ, log ω, logit ε, κ as five vectors of length T). A task's θ-part is (θ̄_c for its p
    columns, then δ_c,ph for their four phases): the log rate (log 1/s) of column c in phase pair ph is
    θ̄_c + δ_c,ph, with θ̄ ~ N(0, 0.5²) (the authors' prior on s) and δ ~ Cauchy(0, PHASE_SCALE): the
    phases of a pair share its level unless the data say they differ, and then they may differ a lot
    (a protective stop in one phase pair, nothing in the others)."""

    def __init__(self, designs: list[_Design], medians: np.ndarray):
        self.T = len(designs)
        cols = np.array([d.incidence.shape[1] // PHASES for d in designs], dtype=np.int64)
        self.ps = (1 + PHASES) * cols
        self.offsets = np.r_[0, np.cumsum(self.ps)[:-1]].astype(np.int64)
        self.P = int(self.ps.sum())
        # cells (the incidence's columns) from the θ-parts; the prior variance of each θ-part entry
        blocks, is_delta = [], []
        for p in cols.tolist():
            blocks.append(sparse.hstack([sparse.kron(sparse.eye(p), np.ones((PHASES, 1))), sparse.eye(PHASES * p)])
                          if p else sparse.csr_matrix((0, 0)))
            is_delta += [False] * p + [True] * (PHASES * p)
        self.expand = sparse.block_diag(blocks, format="csr") if self.P else sparse.csr_matrix((0, 0))
        self.expand_t = self.expand.T.tocsr()
        self.is_delta = np.array(is_delta, dtype=bool)
        rows = np.array([d.n for d in designs], dtype=np.int64)
        row0 = np.r_[0, np.cumsum(rows)[:-1]]
        segs = np.array([d.seg_row.size for d in designs], dtype=np.int64)
        seg0 = np.r_[0, np.cumsum(segs)[:-1]]
        self.n = int(rows.sum())
        self.row_task = np.repeat(np.arange(self.T), rows)
        self.rows_per_task = rows.astype(np.float64)
        self.idle = np.concatenate([d.idle for d in designs]) if designs else np.zeros(0)
        self.seg_row = np.concatenate([d.seg_row + r0 for d, r0 in zip(designs, row0)]).astype(np.int64)
        self.seg_len = np.concatenate([d.seg_len for d in designs])
        self.incidence = sparse.block_diag([d.incidence for d in designs], format="csr") if self.P else \
            sparse.csr_matrix((self.seg_row.size, 0))
        self.incidence_t = self.incidence.T.tocsr()
        end_seg = np.concatenate([np.where(d.end_seg >= 0, d.end_seg + s0, -1) for d, s0 in zip(designs, seg0)])
        self.end_seg = end_seg[end_seg >= 0].astype(np.int64)
        self.end_task = self.row_task[self.seg_row[self.end_seg]]
        self.theta_task = np.repeat(np.arange(self.T), self.ps)
        self.coupled = np.bincount(self.seg_row, weights=self.seg_len, minlength=self.n)
        self.coupled2 = self.coupled * self.coupled
        self.m0 = np.log(np.maximum(medians, 1e-6))
        self._designs, self._medians = designs, medians
        self.local = [np.r_[np.arange(o, o + p), self.P + t + self.T * np.arange(N_SCALARS)]
                      for t, (o, p) in enumerate(zip(self.offsets, self.ps))]
        self.row_slices = [slice(int(r0), int(r0 + r)) for r0, r in zip(row0, rows)]

    def rates(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        raw = np.exp(self.incidence @ (self.expand @ theta))
        free = raw > MIN_RATE
        return np.where(free, raw, MIN_RATE), free

    def work_and_loss(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """W_e and L_e of every row."""
        if not self.P:
            return self.idle, np.zeros(self.n)
        rate, _ = self.rates(theta)
        loss = np.bincount(self.seg_row, weights=self.seg_len * (1.0 - rate), minlength=self.n)
        return self.idle + self.coupled - loss, loss

    def _scalars(self, x: np.ndarray) -> np.ndarray:
        return x[self.P:].reshape(N_SCALARS, self.T)

    def _rows(self, x: np.ndarray, rate: np.ndarray | None = None):
        """Per row: residual W_e - W, narrow variance, the posterior probability that it belongs to the narrow
        part, log likelihood; per task: 1/c²."""
        mu, lam, log_om, a, kappa = self._scalars(x)
        rt = self.row_task
        log_c = np.logaddexp(0.0, kappa)                       # the mixture's constants, per task
        base1 = (-np.logaddexp(0.0, a))[rt]                    # log(1 - ε)
        base2 = (-np.logaddexp(0.0, -a) - log_c)[rt]           # log ε - log c
        ic2 = np.exp(-2 * log_c)
        if self.P:
            if rate is None:
                rate = self.rates(x[:self.P])[0]
            work = self.idle + np.bincount(self.seg_row, weights=self.seg_len * rate, minlength=self.n)
        else:
            work = self.idle
        res = work - np.exp(mu)[rt]
        v = np.exp(2 * lam)[rt] + np.exp(2 * log_om)[rt] * self.coupled2
        res2v = res * res / v
        half_log_v = 0.5 * np.log(v)
        l1 = base1 - half_log_v - 0.5 * res2v
        l2 = base2 - half_log_v - 0.5 * res2v * ic2[rt]
        ll = np.logaddexp(l1, l2)
        return res, v, np.exp(l1 - ll), ll, ic2

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        values, grad = self.evaluate(x)
        return float(values.sum()), grad

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per task: the negative log posterior; and the gradient of their sum (blocks per task)."""
        P, T = self.P, self.T
        theta = x[:P]
        mu, lam, log_om, a, kappa = self._scalars(x)
        rate, free = self.rates(theta) if P else (None, None)
        res, v, gam, ll_rows, ic2_task = self._rows(x, rate)
        rt = self.row_task
        eps = 1.0 / (1.0 + np.exp(-a))
        ic2 = ic2_task[rt]
        wide = 1.0 - gam
        mix = gam + wide * ic2
        res2v = res * res / v
        d_res = -res / v * mix                       # d ll / d r_e
        d_v = 0.5 / v * (res2v * mix - 1.0)          # d ll / d v_e
        grad = np.zeros_like(x)
        log_jac = np.zeros(T)
        if P:
            log_jac = np.bincount(self.end_task, weights=np.log(rate[self.end_seg]), minlength=T)
            seg_w = d_res[self.seg_row] * self.seg_len * rate * free
            ends = np.bincount(self.end_seg, weights=free[self.end_seg], minlength=seg_w.size)
            grad[:P] = -(self.expand_t @ (self.incidence_t @ (seg_w + ends)))

        def per_task(values: np.ndarray) -> np.ndarray:
            return np.bincount(rt, weights=values, minlength=T)

        g = grad[P:].reshape(N_SCALARS, T)  # a view: filling it fills grad
        g[0] = np.exp(mu) * per_task(d_res)
        g[1] = -per_task(d_v * 2.0 * np.exp(2 * lam[rt]))
        g[2] = -per_task(d_v * 2.0 * np.exp(2 * log_om[rt]) * self.coupled2)
        g[3] = -(per_task(wide) - self.rows_per_task * eps)
        g[4] = -per_task(wide * (res2v * ic2 - 1.0)) / (1.0 + np.exp(-kappa))
        # priors
        c0, sc = PRIOR_LOG_CV
        o0, so = PRIOR_LOG_LOSS_CV
        b1, b2 = PRIOR_OUTLIER_SHARE
        k0, sk = PRIOR_OUTLIER_SCALE
        dev_cv = lam - mu - c0
        g2 = PHASE_SCALE ** 2
        prior_theta = np.where(self.is_delta, np.log1p(theta * theta / g2), theta * theta / (2 * PRIOR_LOG_S_SD ** 2))
        lp = -np.bincount(self.theta_task, weights=prior_theta, minlength=T) \
            - (mu - self.m0) ** 2 / (2 * PRIOR_LOG_W_SD ** 2) - dev_cv ** 2 / (2 * sc ** 2) \
            - (log_om - o0) ** 2 / (2 * so ** 2) - (b1 * np.logaddexp(0.0, -a) + b2 * np.logaddexp(0.0, a)) \
            - (kappa - k0) ** 2 / (2 * sk ** 2)
        grad[:P] += np.where(self.is_delta, 2 * theta / (g2 + theta * theta), theta / PRIOR_LOG_S_SD ** 2)
        g[0] += (mu - self.m0) / PRIOR_LOG_W_SD ** 2 - dev_cv / sc ** 2
        g[1] += dev_cv / sc ** 2
        g[2] += (log_om - o0) / so ** 2
        g[3] += -(b1 * (1.0 - eps) - b2 * eps)
        g[4] += (kappa - k0) / sk ** 2
        return -(per_task(ll_rows) + log_jac + lp), grad

    def start(self, designs: list[_Design], warm: list[np.ndarray | None]) -> np.ndarray:
        x = np.zeros(self.P + N_SCALARS * self.T)
        for t, d in enumerate(designs):
            if warm[t] is not None:
                x[self.local[t]] = warm[t]
                continue
            # s = 1 (the prior's centre): least squares starts (rate.py) land in a degenerate mode
            # (W -> 0, every s large) when three agents overlap
            theta = np.zeros(int(self.ps[t]))
            work = d.idle + np.bincount(d.seg_row, weights=d.seg_len, minlength=d.n)
            med = float(np.median(work))
            if not med > 0:
                med = math.exp(self.m0[t])
            mad = 1.4826 * float(np.median(np.abs(work - med)))
            spread = mad if mad > 1e-3 * med else 0.1 * med
            x[self.local[t]] = np.r_[theta, math.log(med), math.log(spread), PRIOR_LOG_LOSS_CV[0],
                                     math.log(0.05 / 0.95), PRIOR_OUTLIER_SCALE[0]]
        return x

    def map(self, x0: np.ndarray, starts: int = 2) -> np.ndarray:
        """MAP of every task. The posterior can have two modes where the law fits a pair badly (its strong
        slowdowns as the rate, or as outliers of a weak one), so with starts=2 it also starts from the
        least-squares rates and keeps, per task, the better."""
        x, f = self.bfgs(x0)
        if starts > 1 and self.P:
            other = x0.copy()
            for t, d in enumerate(self._designs):
                if self.ps[t]:
                    cells = np.clip(d.start(), math.log(1 / 20), math.log(5)).reshape(-1, PHASES)
                    level = cells.mean(axis=1)
                    other[self.local[t][:self.ps[t]]] = np.r_[level, (cells - level[:, None]).ravel()]
            x2, f2 = self.bfgs(other)
            for t, idx in enumerate(self.local):
                if f2[t] < f[t]:
                    x[idx] = x2[idx]
        return x

    def refine(self, x0: np.ndarray, hinv: list[np.ndarray]) -> np.ndarray:
        """MAP from a warm start and the last fit's inverse Hessians (after a few new results the
        posterior barely moves, so its curvature still holds: a few iterations)."""
        return self.bfgs(x0, hinv)[0]

    def bfgs(self, x0: np.ndarray, hinv: list[np.ndarray] | None = None, maxiter: int = 300,
             tol: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """BFGS on every task at once: one stacked evaluation moves all of them, each with its own
        backtracking line search and inverse-Hessian estimate (started from the Hessian at x0, or from
        `hinv`, the last fit's). Returns the minimiser and the per-task values there."""
        x = x0.copy()
        f, g = self.evaluate(x)
        if hinv is None:
            hinv = self.laplace(x, floor=1e-3)
        hinv = [0.5 * (h + h.T) for h in hinv]
        active = np.ones(self.T, dtype=bool)
        for _ in range(maxiter):
            d = np.zeros_like(x)
            slope = np.zeros(self.T)
            for t in np.flatnonzero(active):
                idx = self.local[t]
                step = -hinv[t] @ g[idx]
                if not g[idx] @ step < 0:  # lost its curvature: steepest descent, scaled
                    hinv[t] = np.eye(idx.size) / max(1.0, float(np.abs(g[idx]).max()))
                    step = -hinv[t] @ g[idx]
                longest = float(np.abs(step).max())
                if longest > MAX_STEP:  # a trust region: parameters are logs, e^2 is a long way
                    step *= MAX_STEP / longest
                d[idx], slope[t] = step, g[idx] @ step
            alpha = np.ones(self.T)
            accepted = ~active
            x_new, f_new, g_new = x.copy(), f.copy(), g.copy()
            for _ in range(40):
                trial = x_new.copy()
                for t in np.flatnonzero(~accepted):
                    trial[self.local[t]] = x[self.local[t]] + alpha[t] * d[self.local[t]]
                f_try, g_try = self.evaluate(trial)
                ok = ~accepted & (f_try <= f + 1e-4 * alpha * slope)
                for t in np.flatnonzero(ok):
                    idx = self.local[t]
                    x_new[idx], f_new[t], g_new[idx] = trial[idx], f_try[t], g_try[idx]
                accepted |= ok
                if accepted.all():
                    break
                alpha[~accepted] *= 0.5
            for t in np.flatnonzero(active):
                idx = self.local[t]
                if not accepted[t] or f[t] - f_new[t] <= max(tol, 1e-12 * max(1.0, abs(f[t]))) \
                        or np.abs(g_new[idx]).max() < 1e-7 * max(1.0, abs(f_new[t])):
                    active[t] = False
                    continue
                s_, y_ = x_new[idx] - x[idx], g_new[idx] - g[idx]
                sy = float(s_ @ y_)
                if sy > 1e-12:
                    v = np.eye(idx.size) - np.outer(s_, y_) / sy
                    hinv[t] = v @ hinv[t] @ v.T + np.outer(s_, s_) / sy
            x, f, g = x_new, f_new, g_new
            if not active.any():
                break
        return x, f

    def single(self, t: int) -> "_Stack":
        """Task t alone (its parameters in local order)."""
        return _Stack([self._designs[t]], self._medians[t:t + 1])

    def laplace(self, x: np.ndarray, floor: float = 1e-9) -> list[np.ndarray]:
        """Per task: the covariance of its local parameters (inverse Hessian). The tasks are independent,
        so one central difference moves the k-th parameter of every task at once."""
        width = int(self.ps.max(initial=0)) + N_SCALARS
        hess = [np.empty((idx.size, idx.size)) for idx in self.local]
        for k in range(width):
            dx = np.zeros_like(x)
            steps = np.zeros(self.T)
            for t, idx in enumerate(self.local):
                if k < idx.size:
                    steps[t] = 1e-5 * max(1.0, abs(x[idx[k]]))
                    dx[idx[k]] = steps[t]
            g_plus, g_minus = self(x + dx)[1], self(x - dx)[1]
            for t, idx in enumerate(self.local):
                if k < idx.size:
                    hess[t][:, k] = (g_plus[idx] - g_minus[idx]) / (2 * steps[t])
        out = []
        for h in hess:
            w, v = np.linalg.eigh(0.5 * (h + h.T))
            # A flat direction (a column seen once, a task never alone) still has its prior's curvature;
            # the guard only keeps rounding from making the covariance indefinite.
            out.append((v / np.maximum(np.abs(w), floor * max(1.0, float(np.abs(w).max(initial=1.0))))) @ v.T)
        return out


def _task_designs(table: ResultTable, pairs: OverlapPairs, split: np.ndarray, codes: list[int]
                  ) -> list[tuple[list[int], _Design]]:
    """Per task code of `codes` (each with a successful execution), in that order: its column task
    codes and its design at these splits; a task never beside another agent's has its durations."""
    by_task = _designs(table, pairs, split, tasks=set(codes))
    out = []
    for t in codes:
        if t not in by_task:
            rows = np.flatnonzero(table.success & (table.task == t))
            by_task[t] = ([], _alone_design(table.duration[rows], rows))
        out.append(by_task[t])
    return out


def _alone_design(durations: np.ndarray, rows: np.ndarray) -> _Design:
    """A task no execution of which overlapped another agent's: its work is its duration."""
    empty = np.zeros(0, dtype=np.int64)
    return _Design(durations.astype(np.float64), empty, np.zeros(0), sparse.csr_matrix((0, 0)),
                   np.full(durations.size, -1, dtype=np.int64), rows)


def fit_tasks(table: ResultTable, pairs: OverlapPairs, *, outliers: bool = False, seed: int = 0,
              warm: dict[TaskKey, TaskFit] | None = None) -> dict[int, TaskFit]:
    """The posterior of every task with at least one successful execution, by task code.
    outliers: drop the rows IsolationForest flags on the work at the first fit, then fit again (as the
    paper does on its target; the mixture needs no such step, it is there for comparison).
    warm: the last fit's tasks, to start from (same columns only)."""
    # L-BFGS works on small vectors: BLAS threads only cost here (measured: 8x slower on a loaded
    # 2-core machine with OpenBLAS's default threads).
    with threadpool_limits(limits=1, user_api="blas"):
        return _fit_tasks(table, pairs, outliers, seed, warm or {})


def task_quartiles(table: ResultTable) -> np.ndarray:
    """Per task code: the first quartile of its successful durations (of all its durations if none
    succeeded; inf without any), about its duration alone: the unit of its phase split."""
    dur = table.duration
    out = np.full(len(table.task_name), np.inf)
    for code in range(len(table.task_name)):
        mine = table.task == code
        ok = mine & table.success
        pick = dur[ok] if ok.any() else dur[mine]
        if pick.size:
            out[code] = float(np.quantile(pick, NOMINAL_QUANTILE))
    return out


def _recipe_sample(table: ResultTable, limit: int, seed: int) -> ResultTable:
    """Whole recipes drawn at random up to `limit` results (all if the table is no larger): a sample
    that keeps every execution's concurrency."""
    if len(table) <= limit:
        return table
    order = np.random.default_rng(seed).permutation(len(table.recipes))
    size = np.bincount(table.recipe, minlength=len(table.recipes))[order]
    chosen = order[:max(1, int(np.searchsorted(np.cumsum(size), limit, side="right")))]
    keep = np.isin(table.recipe, chosen)
    return dataclasses.replace(table, task=table.task[keep], recipe=table.recipe[keep], t_start=table.t_start[keep],
                               t_end=table.t_end[keep], success=table.success[keep], ids=None, skipped=[])


_last_splits: tuple[bytes, np.ndarray] | None = None   # select_splits' last answer, by its inputs


def chosen_splits(table: ResultTable, codes: list[int], quartile: np.ndarray, seed: int = 0) -> np.ndarray:
    """select_splits, answered again without the work when its inputs are the last call's: a
    recompute of unchanged results (the service's from-scratch fit, POST /statistics/recompute)
    takes most of a fit of the authors' 1 224 results there (about 2.4 s of 2.7 s)."""
    global _last_splits
    digest = hashlib.sha256()
    for part in (table.task, table.recipe, table.t_start, table.t_end, table.success, table.task_agent,
                 np.asarray(codes), quartile):
        digest.update(np.ascontiguousarray(part).tobytes())
    digest.update(repr((table.agents, table.task_name, seed)).encode())
    key = digest.digest()
    if _last_splits is None or _last_splits[0] != key:
        _last_splits = (key, select_splits(table, codes, quartile, seed))
    return _last_splits[1].copy()


def select_splits(table: ResultTable, codes: list[int], quartile: np.ndarray, seed: int = 0) -> np.ndarray:
    """Per task code: where its second phase begins, as a fraction of its first quartile, chosen from
    SPLIT_GRID by the posterior. The split is where a task comes near the others or leaves them (in
    the simulated cell the robot's place_orange reaches the shared area late in the task), so it
    differs by task; half of every task put those cliffs in the wrong place (issue 13). A split
    shapes its own task's rows and those of the tasks beside it (their phase pairs), so each choice
    goes by the whole posterior: task by task (SPLIT_PASSES over them) each candidate is refitted
    from the current MAP and kept if it gains more than SPLIT_MARGIN (a flat choice stays put).
    Fitted on a sample of whole recipes (SPLIT_SAMPLE results)."""
    sample = _recipe_sample(table, SPLIT_SAMPLE, seed)
    pairs = overlap_pairs(sample.recipe, sample.t_start, sample.t_end, sample.agent)
    present = [t for t in codes if (sample.success & (sample.task == t)).any()]
    fraction = np.full(len(table.task_name), DEFAULT_SPLIT)
    if not present:
        return fraction

    def stack_at(frac: np.ndarray, tasks: list[int]) -> tuple[_Stack, list[_Design]]:
        codes_of = [present[i] for i in tasks]
        designs = [design for _, design in _task_designs(sample, pairs, frac * quartile, codes_of)]
        return _Stack(designs, quartile[codes_of]), designs

    everything = list(range(len(present)))
    stack, designs = stack_at(fraction, everything)
    x = stack.map(stack.start(designs, [None] * len(present)))
    values = stack.evaluate(x)[0]
    agent_of = table.task_agent[present]
    for n_pass in range(SPLIT_PASSES):
        if n_pass:   # the splits the last pass chose
            stack = stack_at(fraction, everything)[0]
        hinv = stack.laplace(x, floor=1e-3)
        for i, t in enumerate(present):
            # a split changes its task's rows and those of the other agents' tasks (their phase pairs)
            moved = [i] + [j for j in everything if agent_of[j] != agent_of[i]]
            idx = [stack.local[j] for j in moved]
            best_gain, best_f, best_x = SPLIT_MARGIN, None, None
            for f in SPLIT_GRID:
                if f == fraction[t]:
                    continue
                trial = fraction.copy()
                trial[t] = f
                sub = stack_at(trial, moved)[0]
                x0 = np.empty(sub.P + N_SCALARS * sub.T)
                for k, j in enumerate(idx):
                    x0[sub.local[k]] = x[j]
                x_f, v_f = sub.bfgs(x0, [hinv[j] for j in moved], maxiter=SPLIT_MAXITER, tol=SPLIT_TOL)
                gain = float(values[moved].sum() - v_f.sum())
                if gain > best_gain:
                    best_gain, best_f, best_x = gain, f, (sub, x_f, v_f)
            if best_f is not None:
                sub, x_f, v_f = best_x
                fraction[t] = best_f
                x = x.copy()
                for k, j in enumerate(idx):
                    x[j] = x_f[sub.local[k]]
                values[moved] = v_f
    return fraction


def _coarse_to_fine(stack: _Stack, designs: list[_Design], medians: np.ndarray,
                    starts: list[np.ndarray | None], seed: int) -> np.ndarray:
    """The MAP of a large fit: found on a random COARSE_ROWS of the rows first (both starts, hundreds of
    cheap evaluations), then refined on all of them from there. The subsample's curvature, scaled by
    its share of the rows (the log likelihood is a sum over rows), is the refinement's first inverse
    Hessian, so the full data take a few BFGS iterations; the posterior is the full data's."""
    rng = np.random.default_rng(seed)
    share = COARSE_ROWS / stack.n
    sub = [d.subset(rng.random(d.n) < share) if d.n * share >= COARSE_MIN_TASK_ROWS else d for d in designs]
    coarse = _Stack(sub, medians)
    xc = coarse.map(coarse.start(sub, starts))
    scale = [s.n / d.n for s, d in zip(sub, designs)]
    return stack.refine(xc, [h * f for h, f in zip(coarse.laplace(xc, floor=1e-3), scale)])


def _fit_tasks(table: ResultTable, pairs: OverlapPairs, outliers: bool, seed: int,
               warm: dict[TaskKey, TaskFit]) -> dict[int, TaskFit]:
    ok = table.success
    codes = np.unique(table.task[ok]).tolist()
    if not codes:
        return {}
    quartile = task_quartiles(table)
    known = [warm.get(table.task_key(t)) for t in range(len(table.task_name))]
    if all(known[t] is not None for t in codes):   # a warm refit keeps the last fit's phases
        fraction = np.array([k.split_fraction if k is not None else DEFAULT_SPLIT for k in known])
    else:
        fraction = chosen_splits(table, codes, quartile, seed)
    split = fraction * quartile
    columns, column_codes, designs, starts = [], [], [], []
    for t, (col_codes, design) in zip(codes, _task_designs(table, pairs, split, codes)):
        cols = [table.task_key(c) for c in col_codes]
        prev = warm.get(table.task_key(t))
        columns.append(cols)
        column_codes.append(col_codes)
        designs.append(design)
        starts.append(prev.x if prev is not None and prev.columns == cols else None)
    medians = quartile[codes]   # each task's first quartile: where its log W starts and its prior is centred
    stack = _Stack(designs, medians)
    if not outliers and all(st is not None for st in starts):
        x = stack.refine(stack.start(designs, starts), [warm[table.task_key(t)].local_cov for t in codes])
    elif stack.n > COARSE_ROWS:  # its start is the subsample's
        x = _coarse_to_fine(stack, designs, medians, starts, seed)
    else:
        x = stack.map(stack.start(designs, starts))
    if outliers:
        work = stack.work_and_loss(x[:stack.P])[0]
        for t, d in enumerate(designs):
            if d.n > 2:
                keep = outlier_mask(work[stack.row_slices[t]], seed)
                if 0 < keep.sum() < d.n:
                    designs[t] = d.subset(keep)
        previous = [x[idx] for idx in stack.local]
        stack = _Stack(designs, medians)
        x = stack.map(stack.start(designs, previous))
    covs = stack.laplace(x)
    residual, _, narrow, _, _ = stack._rows(x)
    out: dict[int, TaskFit] = {}
    for t, code in enumerate(codes):
        rows = stack.row_slices[t]
        q = int(stack.ps[t])
        p = q // (1 + PHASES)
        trans = np.zeros((1 + PHASES * p, q + N_SCALARS))   # (log W, log s of the cells) from the local parameters
        trans[0, q] = 1.0
        if p:
            trans[1:, :q] = -np.hstack([np.kron(np.eye(p), np.ones((PHASES, 1))), np.eye(PHASES * p)])
        fit = TaskFit(columns=columns[t], x=x[stack.local[t]].copy(), local_cov=covs[t],
                      cov=trans @ covs[t] @ trans.T, rows=designs[t].n,
                      outliers=int((narrow[rows] < 0.5).sum()), split=float(split[code]),
                      split_fraction=float(fraction[code]))
        fit.residuals, fit.residuals_by_offset, fit.residuals_alone = context_residuals(
            table, pairs, designs[t], column_codes[t], residual[rows])
        out[code] = fit
    return out


def weighted_quantiles(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per row of weights (k, n): the RESIDUAL_LEVELS quantiles of values under those weights (the
    smallest value whose cumulative weight reaches the level)."""
    order = np.argsort(values, kind="stable")
    cum = np.cumsum(weights[:, order], axis=1)
    out = np.empty((weights.shape[0], RESIDUAL_LEVELS.size))
    for k in range(weights.shape[0]):
        idx = np.searchsorted(cum[k], RESIDUAL_LEVELS * cum[k, -1], side="left")
        out[k] = values[order[np.minimum(idx, values.size - 1)]]
    return out


def context_residuals(table: ResultTable, pairs: OverlapPairs, design: _Design, col_codes: list[int],
                      residual: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What one execution adds to its task's nominal work in each context: quantiles (RESIDUAL_LEVELS)
    of the rows' residuals W_e - W, all rows alike; per column and offset (p, CONTEXT_OFFSETS,
    levels) those of the rows beside an execution of that task which started that long after
    theirs (each pair weighted by the fraction of the row's time it overlaps, spread over the offsets
    by a Gaussian kernel of CONTEXT_BANDWIDTH); and those of the rows' time while the others were
    idle. Every context starts from CONTEXT_PRIOR_ROWS rows' worth of the task's whole residuals.

    Why by context: what the cell does to an execution beyond the law is a matter of where the
    others are, and that follows the offset between the two starts. A protective stop is a cliff in
    it (the robot's pick_orange stopped in 3 of 4 executions whose human pick_blue began 2-4 s
    earlier, in none of 15 that began together: 50 random plans, seed 3), so is a slower approach.
    One spread and one share of gross executions for all contexts (the contamination mixture that
    keeps the fit robust) drew the learning plans' risky pairings into plans that keep clear of them:
    the synergy plans' 90 % intervals held every executed run. The planner's prediction draws a
    plan's executions from these at its own offsets."""
    n, p, grid = design.n, len(col_codes), CONTEXT_OFFSETS   # n >= 1: a fitted task has a successful execution
    dur = np.maximum(table.duration[design.rows], 1e-9)
    position = np.full(len(table), -1)
    position[design.rows] = np.arange(n)
    column = np.full(len(table.task_name), -1)
    column[np.asarray(col_codes, dtype=int)] = np.arange(p)
    main, other, overlap = pairs.ordered()
    sel = (position[main] >= 0) & (column[table.task[other]] >= 0)
    row, col = position[main[sel]], column[table.task[other[sel]]]
    offset = table.t_start[other[sel]] - table.t_start[main[sel]]
    kernel = np.exp(-0.5 * ((offset[:, None] - grid) / CONTEXT_BANDWIDTH) ** 2) * (overlap[sel] / dur[row])[:, None]
    cell = (col[:, None] * grid.size + np.arange(grid.size)[None, :]) * n + row[:, None]   # (p, offsets, rows) flat
    weight = np.bincount(cell.ravel(), weights=kernel.ravel(), minlength=p * grid.size * n).reshape(p, grid.size, n)
    prior = CONTEXT_PRIOR_ROWS / n
    alone = design.idle / dur
    q = weighted_quantiles(residual, np.vstack([np.ones((1, n)), alone[None, :] + prior,
                                                weight.reshape(p * grid.size, n) + prior]))
    return q[0], q[2:].reshape(p, grid.size, RESIDUAL_LEVELS.size), q[1]


def _rounded(values: np.ndarray) -> list[float]:
    """Residual quantiles to 0.1 ms (the short lists; the long ones are pack_floats' strings)."""
    return [round(float(v), 4) for v in values]


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def cell_model_documents(table: ResultTable, pairs: OverlapPairs, counters: dict[CounterKey, tuple[int, int]],
                         durations: dict[str, np.ndarray], *, outliers: bool = False, seed: int = 0,
                         fits: dict[int, TaskFit] | None = None) -> list[dict[str, Any]]:
    """One `cell_model` document per (agent, task): schemas/cell_model.schema.json (fits: fit_tasks'
    answer, if already computed)."""
    if fits is None:
        fits = fit_tasks(table, pairs, outliers=outliers, seed=seed)
    docs = []
    for t in range(len(table.task_name)):
        a, i = table.task_key(t)
        doc: dict[str, Any] = {"agent": a, "name": i, "method": METHOD, "counter": int(durations["counter"][t]),
                               "successes": int(durations["successes"][t])}
        tf = fits.get(t)
        if tf is None:
            doc.update(nominal=None, nominal_sd=None, spread=None, loss_cv=None, outlier_share=None,
                       outlier_scale=None, residuals=[], residuals_alone=[], residual_offsets=[], rows=0, outliers=0,
                       phase_split=None, synergies=[], posterior=None)
            docs.append(doc)
            continue
        sd, log_var, cells, cell_sd = tf.synergy_sd(), tf.synergy_log_var(), tf.log_s, tf.phase_log_sd()
        syn = []
        for k, (b, j) in enumerate(tf.columns):
            count, both_ok = counters.get((a, i, b, j), (0, 0))
            syn.append({"concurrent_agent": b, "concurrent_skill": j, "synergy": float(tf.synergy[k]),
                        "std_err": _num(sd[k]), "log_sd": _num(math.sqrt(max(log_var[k], 0.0))),
                        "phases": [float(v) for v in np.exp(cells[k])],
                        "phases_log_sd": [float(v) for v in cell_sd[k]],
                        "residuals_by_offset": pack_floats(tf.residuals_by_offset[k].ravel()),
                        "counter": count, "success_rate": both_ok / count if count else None})
        doc.update(nominal=math.exp(tf.log_w), nominal_sd=_num(tf.nominal_sd()), spread=tf.spread,
                   loss_cv=tf.loss_cv, outlier_share=tf.outlier_share, outlier_scale=tf.outlier_scale,
                   residuals=_rounded(tf.residuals), residuals_alone=_rounded(tf.residuals_alone),
                   residual_offsets=[float(v) for v in CONTEXT_OFFSETS], rows=tf.rows, outliers=tf.outliers,
                   phase_split=tf.split, synergies=syn,
                   # cov row-major and flat: FerretDB stores no nested arrays
                   posterior={"mean": [tf.log_w, *map(float, cells.ravel())], "cov": [float(v) for v in tf.cov.ravel()]})
        docs.append(doc)
    docs.sort(key=lambda d: (d["agent"], d["name"]))
    return docs
