"""Method `rate`: synergy as a progress rate, relative to working alone.

Model. Task i of agent a needs work W (its duration when nobody else works). While another
agent b runs task j, task i progresses at rate r_ij = 1/s_ij; with several other agents busy the
rates multiply; with all others idle the rate is 1. One execution e therefore satisfies exactly

    W_e = T_idle,e + Σ_seg len_seg · Π_{(b,j) active in seg} r_ij

where the segments split e at the start/end of every concurrent execution (two agents: one
segment per overlapping execution, W_e = T_idle + Σ_j r_ij · ov_j). The work varies per
execution, W_e ~ N(W_i, σ_i²), i.i.d.

Estimator. Regressing T_idle on the overlaps (ordinary least squares) is biased: a longer
execution overlaps more with what follows, so the regressors depend on the noise. We use the
exact likelihood instead. Given everything that ended before it, e's end time is a monotone
function of W_e with dW_e/dt_end = the rate at the moment e ends, so (the map from works to end
times being triangular in time) the log-likelihood of the observed end times is

    Σ_e log N(W_e(θ); W_i, σ_i²) + Σ_e log(rate of e at its end),  θ = log r.

Profiling out W_i (mean) and σ_i² (mean squared residual) leaves
    ℓ(θ) = -n/2 · log σ̂²(θ) + Σ_c m_c θ_c,
m_c = number of executions that ended while column c was active. We maximise it per main task
(all other agents' tasks jointly, as the rates compose), with a very weak N(0, 3²) penalty on θ
that only keeps columns finite that no execution ever ended in. Failed executions of task i are
not rows (their work was cut short) but failed executions of the others do slow i down, so they
count as concurrency. std_err is the delta-method std of s = exp(-θ) from the observed
information.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from scipy import optimize, sparse

from .records import ResultTable
from .overlaps import OverlapPairs
from .synergy import CounterKey, outlier_mask

PRIOR_SD_LOG = 3.0


class _Design:
    """Rows (successful executions of one task) with their idle time and active segments."""

    def __init__(self, idle: np.ndarray, seg_row: np.ndarray, seg_len: np.ndarray,
                 incidence: sparse.csr_matrix, end_seg: np.ndarray, rows: np.ndarray):
        self.idle = idle
        self.seg_row = seg_row
        self.seg_len = seg_len
        self.incidence = incidence
        self.incidence_t = incidence.T.tocsr()
        self.end_seg = end_seg  # per row: the segment it ends in, -1 if it ends while the others are idle
        self.rows = rows        # per row: its index in the result table
        ends = end_seg[end_seg >= 0]
        self.end_counts = np.asarray(incidence[ends].sum(axis=0)).ravel() if ends.size else np.zeros(incidence.shape[1])
        self.n = idle.shape[0]

    def subset(self, keep: np.ndarray) -> "_Design":
        """The design of the rows where `keep` is true (outlier removal)."""
        new_row = np.cumsum(keep) - 1
        seg_keep = keep[self.seg_row]
        seg_new = np.cumsum(seg_keep) - 1
        end_seg = np.where(self.end_seg >= 0, seg_new[np.maximum(self.end_seg, 0)], -1)[keep]
        return _Design(self.idle[keep], new_row[self.seg_row[seg_keep]], self.seg_len[seg_keep],
                       self.incidence[np.flatnonzero(seg_keep)], end_seg, self.rows[keep])

    def work(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x = self.seg_len * np.exp(self.incidence @ theta)
        return self.idle + np.bincount(self.seg_row, weights=x, minlength=self.n), x

    def objective(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        work, x = self.work(theta)
        resid = work - work.mean()
        var = max(float(resid @ resid) / self.n, 1e-300)
        val = 0.5 * self.n * np.log(var) - self.end_counts @ theta + theta @ theta / (2 * PRIOR_SD_LOG ** 2)
        grad = (self.incidence_t @ (resid[self.seg_row] * x)) / var - self.end_counts + theta / PRIOR_SD_LOG ** 2
        return float(val), grad

    def start(self) -> np.ndarray:
        """Least-squares rates (biased, but a good starting point)."""
        p = self.incidence.shape[1]
        ov = np.zeros((self.n, p))
        coo = self.incidence.tocoo()
        np.add.at(ov, (self.seg_row[coo.row], coo.col), self.seg_len[coo.row])
        design = np.column_stack([np.ones(self.n), -ov])
        sol = np.linalg.lstsq(design, self.idle, rcond=None)[0]
        return np.log(np.clip(np.nan_to_num(sol[1:], nan=1.0), 0.2, 5.0))


def _segments(e_start: float, e_end: float, items: list[tuple[float, float, int]],
              main_cut: float | None = None, item_cuts: list[float] | None = None
              ) -> tuple[float, list[tuple[float, list[int]]], list[int]]:
    """Split [e_start, e_end] at every concurrent start/end. Returns idle time, active segments
    (length, columns) and the columns active in the last segment. With phase cuts (the main
    execution's and each item's), segments are also split there and column c of an item becomes
    4c + 2u + v (u: the main execution past its cut, v: the item past its own)."""
    extra = [] if main_cut is None else [main_cut, *(item_cuts or [])]
    cuts = sorted({e_start, e_end, *(s for s, _, _ in items), *(t for _, t, _ in items),
                   *(x for x in extra if e_start < x < e_end)})
    idle = 0.0
    segs: list[tuple[float, list[int]]] = []
    last: list[int] = []
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        if hi <= lo:
            continue
        mid = 0.5 * (lo + hi)
        if main_cut is None:
            active = [c for s, t, c in items if s <= mid < t]
        else:
            u = int(mid >= main_cut)
            active = [4 * c + 2 * u + int(mid >= cut) for (s, t, c), cut in zip(items, item_cuts) if s <= mid < t]
        if active:
            segs.append((hi - lo, active))
        else:
            idle += hi - lo
        last = active
    return idle, segs, last


def _designs(table: ResultTable, pairs: OverlapPairs, split: np.ndarray | None = None,
             tasks: set[int] | None = None) -> dict[int, tuple[list[int], _Design]]:
    """Per main task code (of `tasks` only, if given): (column task codes, design). With `split`
    (seconds per task code: where an execution's second phase begins, counted from its start) every
    column c becomes four, 4c + 2u + v, u and v telling whether the main and the concurrent execution
    are past their split."""
    main, other, ov = pairs.ordered()
    task = table.task
    keep = table.success[main]
    main, other, ov = main[keep], other[keep], ov[keep]
    c_start = np.maximum(table.t_start[main], table.t_start[other])
    c_end = np.minimum(table.t_end[main], table.t_end[other])
    order = np.lexsort((c_start, main))
    main, other, ov, c_start, c_end = main[order], other[order], ov[order], c_start[order], c_end[order]
    same = np.r_[False, main[1:] == main[:-1]]
    clash = same & (c_start < np.r_[-np.inf, c_end[:-1]])
    tangled = set(main[clash].tolist())  # rows whose concurrent executions overlap each other

    success_idx = np.flatnonzero(table.success)
    by_task: dict[int, np.ndarray] = {}
    for t in np.unique(task[success_idx]).tolist():
        if tasks is None or t in tasks:
            by_task[t] = success_idx[task[success_idx] == t]
    pair_lo = np.searchsorted(main, np.arange(len(table)), side="left")
    pair_hi = np.searchsorted(main, np.arange(len(table)), side="right")

    out: dict[int, tuple[list[int], _Design]] = {}
    for t, rows in by_task.items():
        sel = np.flatnonzero(task[main] == t)
        col_codes = sorted(set(task[other[sel]].tolist()),
                           key=lambda c: (table.agents[int(table.task_agent[c])], table.task_name[c]))
        col_of = {c: k for k, c in enumerate(col_codes)}
        p = len(col_codes)
        dur = table.t_end[rows] - table.t_start[rows]
        simple = ~np.isin(rows, np.fromiter(tangled, np.int64, count=len(tangled)))
        seg_row: list[np.ndarray] = []
        seg_len: list[np.ndarray] = []
        inc_r: list[np.ndarray] = []
        inc_c: list[np.ndarray] = []
        inc_v: list[np.ndarray] = []
        end_seg = np.full(rows.size, -1, dtype=np.int64)
        idle = dur.copy()
        # vectorised path: concurrent executions disjoint, one segment per overlap (up to three
        # with phases: the overlap cut where either execution enters its second phase)
        s_sel = sel[simple[np.searchsorted(rows, main[sel])]] if sel.size else sel
        if s_sel.size:
            r = np.searchsorted(rows, main[s_sel])
            col_lut = np.full(len(table.task_name), -1, dtype=np.int64)
            col_lut[col_codes] = np.arange(p)
            cols = col_lut[task[other[s_sel]]]
            idle -= np.bincount(r, weights=ov[s_sel], minlength=rows.size)
            at_end = c_end[s_sel] >= table.t_end[main[s_sel]]
            if split is None:
                seg_row.append(r)
                seg_len.append(ov[s_sel])
                inc_r.append(np.arange(r.size))
                inc_c.append(cols)
                end_seg[r[at_end]] = np.flatnonzero(at_end)
            else:
                a, b = c_start[s_sel], c_end[s_sel]
                cut_main = table.t_start[main[s_sel]] + split[task[main[s_sel]]]
                cut_other = table.t_start[other[s_sel]] + split[task[other[s_sel]]]
                inner = np.sort(np.column_stack([np.clip(cut_main, a, b), np.clip(cut_other, a, b)]), axis=1)
                edges = np.column_stack([a, inner, b])                       # (pairs, 4)
                lengths = np.diff(edges, axis=1)                             # (pairs, 3)
                mids = 0.5 * (edges[:, :-1] + edges[:, 1:])
                phase = 2 * (mids >= cut_main[:, None]) + (mids >= cut_other[:, None])
                keep_piece = lengths > 0
                piece_pair = np.broadcast_to(np.arange(r.size)[:, None], lengths.shape)[keep_piece]
                seg_row.append(r[piece_pair])
                seg_len.append(lengths[keep_piece])
                inc_r.append(np.arange(piece_pair.size))
                inc_c.append(4 * cols[piece_pair] + phase[keep_piece])
                last_piece = np.r_[piece_pair[1:] != piece_pair[:-1], True]  # pieces of a pair are consecutive
                ending = last_piece & at_end[piece_pair]
                end_seg[r[piece_pair[ending]]] = np.flatnonzero(ending)
            inc_v.append(np.ones(inc_c[-1].size))
        n_seg = sum(x.size for x in seg_row)
        idle = np.maximum(idle, 0.0)
        # general path: split at every concurrent start/end (three or more agents)
        for k in np.flatnonzero(~simple):
            e = int(rows[k])
            qs = range(pair_lo[e], pair_hi[e])
            items = [(float(c_start[q]), float(c_end[q]), col_of[int(task[other[q]])]) for q in qs]
            cuts = None if split is None else (float(table.t_start[e] + split[t]),
                                               [float(table.t_start[other[q]] + split[task[other[q]]]) for q in qs])
            idle_k, segs, last = _segments(float(table.t_start[e]), float(table.t_end[e]), items,
                                           *(cuts or ()))
            idle[k] = idle_k
            for length, active in segs:
                seg_row.append(np.array([k]))
                seg_len.append(np.array([length]))
                inc_r.append(np.full(len(active), n_seg))
                inc_c.append(np.array(active))
                inc_v.append(np.ones(len(active)))
                n_seg += 1
            if last:
                end_seg[k] = n_seg - 1
        if p == 0 or n_seg == 0:
            continue
        sr, sl = np.concatenate(seg_row), np.concatenate(seg_len)
        inc = sparse.csr_matrix((np.concatenate(inc_v), (np.concatenate(inc_r), np.concatenate(inc_c))),
                                shape=(n_seg, p if split is None else 4 * p))
        out[t] = (col_codes, _Design(idle, sr, sl, inc, end_seg, rows))
    return out


def _fit_design(design: _Design) -> tuple[np.ndarray, list[float | None]]:
    theta0 = design.start()
    res = optimize.minimize(design.objective, theta0, jac=True, method="L-BFGS-B",
                            options={"maxiter": 2000, "gtol": 1e-9})
    theta = res.x
    p = theta.size
    if design.n <= p + 1:
        return theta, [None] * p
    step = 1e-5
    hess = np.empty((p, p))
    for c in range(p):
        dt = np.zeros(p)
        dt[c] = step
        hess[:, c] = (design.objective(theta + dt)[1] - design.objective(theta - dt)[1]) / (2 * step)
    hess = 0.5 * (hess + hess.T)
    try:
        cov = np.linalg.inv(hess)
    except np.linalg.LinAlgError:
        return theta, [None] * p
    diag = np.diag(cov)
    s = np.exp(-theta)
    return theta, [float(s[c] * np.sqrt(diag[c])) if diag[c] > 0 else None for c in range(p)]


def rate_documents(table: ResultTable, pairs: OverlapPairs, counters: dict[CounterKey, tuple[int, int]], *,
                   outliers: bool = False, seed: int = 0) -> list[dict[str, Any]]:
    """task_synergies documents of the rate method: s = how much agent_skill stretches
    (relative to working alone) while concurrent_agent runs concurrent_skill. outliers: the rows
    IsolationForest flags on their work W_e at the first fit are dropped, then it fits again."""
    docs = []
    for t, (col_codes, design) in _designs(table, pairs).items():
        theta, se = _fit_design(design)
        if outliers and design.n > 2:
            keep = outlier_mask(design.work(theta)[0], seed)
            if 0 < keep.sum() < design.n:
                theta, se = _fit_design(design.subset(keep))
        a, i = table.task_key(t)
        for k, c in enumerate(col_codes):
            b, j = table.task_key(c)
            count, both_ok = counters.get((a, i, b, j), (0, 0))
            docs.append({
                "agent": a,
                "agent_skill": i,
                "concurrent_agent": b,
                "concurrent_skill": j,
                "synergy": float(np.exp(-theta[k])),
                "std_err": se[k],
                "counter": count,
                "success_rate": both_ok / count if count else None,
            })
    docs.sort(key=lambda d: (d["agent"], d["concurrent_agent"], d["agent_skill"],
                             d["concurrent_skill"]))
    return docs

