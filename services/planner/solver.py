"""CP-SAT planner: assign every goal task to an agent, order it, minimise the makespan.

Time is discretised in ``time_unit`` seconds (0.1 s by default). Per task: start/end/duration integer
variables shared by one optional interval per allowed agent (presence literal = assignment);
exactly one assignment per task; ``NoOverlap`` per agent; precedences ``start_i >= end_p``;
a place that must directly follow its pick starts exactly at the pick's end on the same agent, and
the agent's no-overlap sees the pair as one interval (nothing in between).

Modes
* ``baseline``: durations are the expected durations d̂ (no coupling).
* ``not-neighbouring``: baseline plus: listed task pairs (names or ids) on different agents never overlap.
* ``synergy``: coupled durations (the evaluator's rate law, see ``model.py``)
  d_i = d̂_i + Σ_j (1 - 1/s_ij) · o_ij with o_ij = max(0, min(e_i, e_j) - max(s_i, s_j)), written exactly
  with min/max equalities; the product with the other task's assignment literal uses enforcement
  literals. In integer time an exact fixed point need not exist, so the work a task does
  (d_i - Σ_j c_ij o_ij) must reach d̂_i within half a unit and may exceed it by a small slack (the
  task may take a few units longer than the law says, at most half a unit shorter). Redundant cuts
  (an agent's busy time <= makespan; a task overlaps one other agent for at most its own duration)
  tighten the bound.
  Search: CP-SAT alone finds poor schedules for this coupled model in seconds, so the baseline CP-SAT
  plan seeds a simulated-annealing search over orders/assignment/waits under the exact evaluator
  (``search.py``); its best schedule becomes a complete hint for the CP-SAT synergy model, which
  then improves and bounds it. The better of the two (under the evaluator) is returned. With the
  cell model's posterior the search scores a schedule by its mean makespan over the model's speeds
  and each agent in turn SEARCH_DRIFT slower (``SequenceSearch.cost``: a schedule at the edge of a
  modelled stall pays for it), and the final choice among the candidates is by Monte Carlo mean.

Dispatchability: the dispatcher starts each task as soon as its agent is free and its precedences
are done. With fixed durations (baseline, not-neighbouring) a left shift never lengthens a schedule,
so the plan is just the per-agent order plus precedences; not-neighbouring separations are emitted
as precedences (earlier task first) so they also hold when real durations differ. In the coupled
model a deliberate wait can pay off, so every start is tied to time 0 or to the end of some task (a
boolean per candidate); when a task waits for a task of another agent, that task is added to its
``precedence`` in the output plan, so ASAP execution reproduces the schedule. The emitted planned times and ``predicted_makespan`` are the evaluator's (continuous
time, full learned model) for the emitted plan; ``objective``/``bound``/``gap`` are CP-SAT's (in s).
"""
from __future__ import annotations

import math
import time
from typing import Iterable, Sequence

from ortools.sat.python import cp_model

from .errors import PlanningError
from .evaluator import evaluate_plan
from .goal import Goal
from .model import CellModel, not_neighbouring_pairs
from .plan import Plan, PlannedTask, new_recipe_id
from .prediction import DEFAULT_SAMPLES, predict
from .problem import ProblemTask, descendants, followers, interchangeable_groups, kept_apart, prepare_tasks
from .search import Decoded, SequenceSearch

MODES = ("baseline", "synergy", "not-neighbouring")
_SCALE = 1000  # fixed-point scale of the coupled-duration equation
SELECTION_SAMPLES = 300  # Monte Carlo runs per candidate plan when a posterior chooses between them
MIN_SOLVER_TIME = 0.05    # s: CP-SAT's least time, however little of the limit is left
ALTERNATIVES = 12        # the search's best distinct schedules kept as candidates for that choice
SEARCH_DRIFT = 0.1       # with a posterior the search scores a schedule also with each agent 10 % slower
TIMING_SAMPLES = (10, 40)  # Monte Carlo runs timed on a first plan: the cost of the predictions still to come
_STATUS = {cp_model.OPTIMAL: "OPTIMAL", cp_model.FEASIBLE: "FEASIBLE"}


class _Builder:
    """The CP-SAT model of one mode; keeps every variable so a schedule can be given as a complete hint."""

    def __init__(self, tasks: list[ProblemTask], model: CellModel, mode: str, time_unit: float,
                 avoid_pairs: Sequence[tuple[str, str]] = ()):
        self.tasks = tasks
        self.cell_model = model
        self.mode = mode
        self.unit = time_unit
        self.coupled = mode == "synergy"
        self.m = cp_model.CpModel()
        self.n = len(tasks)
        self.index = {t.id: k for k, t in enumerate(tasks)}
        self.agents = sorted({a for t in tasks for a in t.options})
        self.units = [{a: d / time_unit for a, d in t.seconds.items()} for t in tasks]
        syn = list(model.synergies.values()) if self.coupled else []
        self.max_stretch = max([1.0] + syn)
        # Fastest progress: every other agent on a task with the strongest speedup (rates add up).
        self.max_rate = 1.0 + (len(self.agents) - 1) * (1.0 / min([1.0] + syn) - 1.0)
        # Durations may exceed the exact law by the work slack (see work_slack), at most this many units.
        self.max_slack_units = 2 * (1 + 2 * max([0.0] + [abs(1 - 1 / s) for s in syn])) if self.coupled else 0.0
        self.dur_bounds = []
        for u in self.units:
            lo, hi = min(u.values()), max(u.values())
            if self.coupled:
                self.dur_bounds.append((max(1, int(math.floor(lo / self.max_rate)) - 1),
                                        int(math.ceil((hi + self.max_slack_units) * self.max_stretch)) + 2))
            else:
                self.dur_bounds.append((max(1, round(lo)), max(1, round(hi))))
        self.horizon = sum(hi for _, hi in self.dur_bounds) + self.n + 2
        self.follower = {self.index[a]: self.index[b] for a, b in followers(tasks).items()}
        self.pairs = list(avoid_pairs)
        # variables kept for hints
        self.overlap: dict[tuple[int, int], tuple] = {}
        self.gated: dict[tuple[int, int, str], cp_model.IntVar] = {}
        self.tight: dict[tuple[int, int], cp_model.IntVar] = {}
        self.at_zero: dict[int, cp_model.IntVar] = {}
        self.block_size: dict[tuple[int, str], cp_model.IntVar] = {}
        self.busy_part: dict[tuple[int, str], cp_model.IntVar] = {}
        self.separations: list[tuple[int, str, int, str]] = []
        self._build()

    # ---- model ----
    def _build(self) -> None:
        m, H = self.m, self.horizon
        self.start, self.end, self.dur = [], [], []
        self.presence: list[dict[str, cp_model.IntVar | bool]] = []
        self.intervals: list[dict[str, cp_model.IntervalVar]] = []
        for k, t in enumerate(self.tasks):
            dlo, dhi = self.dur_bounds[k]
            s = m.new_int_var(0, H, f"s_{k}")
            e = m.new_int_var(0, H, f"e_{k}")
            d = m.new_int_var(dlo, max(dlo, dhi), f"d_{k}")
            pres: dict[str, cp_model.IntVar | bool] = {}
            ivs = {}
            if len(t.options) == 1:
                (a,) = t.options
                pres[a] = True
                ivs[a] = m.new_interval_var(s, d, e, f"iv_{k}_{a}")
            else:
                for a in t.options:
                    p = m.new_bool_var(f"p_{k}_{a}")
                    pres[a] = p
                    ivs[a] = m.new_optional_interval_var(s, d, e, p, f"iv_{k}_{a}")
                m.add_exactly_one(pres.values())
            if not self.coupled:
                for a, p in pres.items():
                    ct = m.add(d == max(1, round(self.units[k][a])))
                    if p is not True:
                        ct.only_enforce_if(p)
            self.start.append(s)
            self.end.append(e)
            self.dur.append(d)
            self.presence.append(pres)
            self.intervals.append(ivs)

        for k, t in enumerate(self.tasks):
            for p in t.precedence:
                m.add(self.start[k] >= self.end[self.index[p]])
            if t.directly_after:
                j = self.index[t.directly_after]
                m.add(self.start[k] == self.end[j])
                for a in t.options:
                    pa, pb = self.presence[k][a], self.presence[j][a]
                    if pa is True and pb is True:
                        continue
                    if pa is True or pb is True:
                        m.add((pb if pa is True else pa) == 1)
                    else:
                        m.add(pa == pb)
        for a in self.agents:
            blocks = []
            for k, t in enumerate(self.tasks):
                if a not in t.options or t.directly_after:
                    continue
                f = self.follower.get(k)
                if f is None:
                    blocks.append(self.intervals[k][a])
                    continue
                size = m.new_int_var(0, H, f"blk_{k}_{a}")
                self.block_size[(k, a)] = size
                pres = self.presence[k][a]
                if pres is True:
                    blocks.append(m.new_interval_var(self.start[k], size, self.end[f], f"blk_{k}_{a}"))
                else:
                    blocks.append(m.new_optional_interval_var(self.start[k], size, self.end[f], pres, f"blk_{k}_{a}"))
            if len(blocks) > 1:
                m.add_no_overlap(blocks)

        if self.mode == "not-neighbouring":
            self._add_not_neighbouring()
        self.makespan = m.new_int_var(0, H, "makespan")
        m.add_max_equality(self.makespan, self.end)
        if not self.coupled:
            # Redundant cut for the bound: each agent's total work fits in the makespan.
            for a in self.agents:
                m.add(sum(max(1, round(self.units[k][a])) * (1 if self.presence[k][a] is True else self.presence[k][a])
                          for k, t in enumerate(self.tasks) if a in t.options) <= self.makespan)
        if self.coupled:
            self._add_coupling()
            # With fixed durations a left shift never lengthens a schedule, so only the coupled model
            # needs starts tied to events (see the module docstring).
            self._add_dispatchable_starts()
        for members in interchangeable_groups(self.tasks, {x for pair in self.pairs for x in pair}):
            for x, y in zip(members, members[1:]):
                m.add(self.start[x] <= self.start[y])
        m.minimize(self.makespan)

    def _add_not_neighbouring(self) -> None:
        for i in range(self.n):
            for j in range(i + 1, self.n):
                for a in self.tasks[i].options:
                    for b in self.tasks[j].options:
                        if kept_apart(self.pairs, self.tasks[i], a, self.tasks[j], b):
                            self.m.add_no_overlap([self.intervals[i][a], self.intervals[j][b]])
                            self.separations.append((i, a, j, b))

    def _overlap_var(self, i: int, j: int) -> cp_model.IntVar:
        key = (min(i, j), max(i, j))
        if key not in self.overlap:
            m, H = self.m, self.horizon
            x, y = key
            lo_end = m.new_int_var(0, H, f"minend_{x}_{y}")
            m.add_min_equality(lo_end, [self.end[x], self.end[y]])
            hi_start = m.new_int_var(0, H, f"maxstart_{x}_{y}")
            m.add_max_equality(hi_start, [self.start[x], self.start[y]])
            diff = m.new_int_var(-H, H, f"diff_{x}_{y}")
            m.add(diff == lo_end - hi_start)
            o = m.new_int_var(0, H, f"ov_{x}_{y}")
            m.add_max_equality(o, [diff, 0])
            self.overlap[key] = (lo_end, hi_start, diff, o)
        return self.overlap[key][3]

    def _gated_overlap(self, i: int, j: int, b: str) -> cp_model.IntVar:
        """Overlap of tasks i and j if j is done by agent b, else 0."""
        o = self._overlap_var(i, j)
        pb = self.presence[j][b]
        if pb is True:
            return o
        key = (min(i, j), max(i, j), f"{j}:{b}")
        if key not in self.gated:
            m = self.m
            w = m.new_int_var(0, self.horizon, f"w_{i}_{j}_{b}")
            m.add(w == o).only_enforce_if(pb)
            m.add(w == 0).only_enforce_if(pb.Not())
            self.gated[key] = w
        return self.gated[key]

    def slowdown_int(self, i: int, a: str, j: int, b: str) -> int:
        return int(round(_SCALE * self.cell_model.slowdown(a, self.tasks[i].options[a], b, self.tasks[j].options[b])))

    def _coupling_terms(self, i: int, a: str) -> list[tuple[int, int, str]]:
        out = []
        for j, tj in enumerate(self.tasks):
            if j == i:
                continue
            for b in tj.options:
                if b != a:
                    c = self.slowdown_int(i, a, j, b)
                    if c != 0:
                        out.append((c, j, b))
        return out

    def _add_coupling(self) -> None:
        m, H = self.m, self.horizon
        self.terms: dict[tuple[int, str], list[tuple[int, int, str]]] = {}
        for i, ti in enumerate(self.tasks):
            for a in ti.options:
                terms = self._coupling_terms(i, a)
                self.terms[(i, a)] = terms
                base = int(round(_SCALE * self.units[i][a]))
                pa = self.presence[i][a]
                work = _SCALE * self.dur[i] - sum(c * self._gated_overlap(i, j, b) for c, j, b in terms)
                c1 = m.add(work >= base - _SCALE // 2)
                c2 = m.add(work <= base + self.work_slack(terms))
                if pa is not True:
                    c1.only_enforce_if(pa)
                    c2.only_enforce_if(pa)
        # Redundant cuts for the bound.
        for a in self.agents:
            parts = []
            for k, t in enumerate(self.tasks):
                if a not in t.options:
                    continue
                p = self.presence[k][a]
                if p is True:
                    parts.append(self.dur[k])
                else:
                    v = m.new_int_var(0, H, f"busy_{k}_{a}")
                    m.add(v == self.dur[k]).only_enforce_if(p)
                    m.add(v == 0).only_enforce_if(p.Not())
                    self.busy_part[(k, a)] = v
                    parts.append(v)
            m.add(sum(parts) <= self.makespan)
        for i in range(self.n):
            for b in self.agents:
                ov = [self._gated_overlap(i, j, b) for j, tj in enumerate(self.tasks)
                      if j != i and b in tj.options and (min(i, j), max(i, j)) in self.overlap]
                if len(ov) > 1:
                    m.add(sum(ov) <= self.dur[i])

    @staticmethod
    def work_slack(terms: list[tuple[int, int, str]]) -> int:
        """How much more work than d̂ (scaled) a task may do. In integer time an exact fixed point need
        not exist: rounding the event times of a continuous schedule moves a task's work by up to
        SCALE + Σ|c| over the tasks it overlaps. We allow twice that for the two strongest partners
        (a task mostly overlaps one or two), so most orders have an integer schedule while a task
        can be stretched only a few units beyond what it needs."""
        strongest = sorted((abs(c) for c, _, _ in terms), reverse=True)[:2]
        return 2 * (_SCALE + sum(strongest))

    def _add_dispatchable_starts(self) -> None:
        m = self.m
        desc = descendants(self.tasks)
        for i, t in enumerate(self.tasks):
            if t.directly_after:
                continue  # starts at its pick's end by construction
            z0 = m.new_bool_var(f"z0_{i}")
            m.add(self.start[i] == 0).only_enforce_if(z0)
            self.at_zero[i] = z0
            lits = [z0]
            for k, other in enumerate(self.tasks):
                if k == i or other.id in desc[t.id]:
                    continue
                z = m.new_bool_var(f"z_{i}_{k}")
                m.add(self.start[i] == self.end[k]).only_enforce_if(z)
                self.tight[(i, k)] = z
                lits.append(z)
            m.add_bool_or(lits)

    # ---- hints and solutions ----
    def complete_hint(self, assignment: dict[str, str], t_start: dict[str, float], t_end: dict[str, float]) -> bool:
        """Hint every variable from a continuous schedule (rounded, stretched if rounding breaks a
        coupled-duration constraint). Returns False if no consistent rounding was found."""
        for stretch in [1.0 + 0.002 * k for k in range(0, 101)]:
            S = [int(round(stretch * t_start[t.id] / self.unit)) for t in self.tasks]
            E = [int(round(stretch * t_end[t.id] / self.unit)) for t in self.tasks]
            if self._consistent(assignment, S, E):
                self._set_hint(assignment, S, E)
                return True
        return False

    def _ov(self, S: list[int], E: list[int], i: int, j: int) -> int:
        return max(0, min(E[i], E[j]) - max(S[i], S[j]))

    def _consistent(self, assignment: dict[str, str], S: list[int], E: list[int]) -> bool:
        if max(E) > self.horizon:
            return False
        for i, t in enumerate(self.tasks):
            a = assignment[t.id]
            d = E[i] - S[i]
            lb, ub = self.dur_bounds[i]
            if not lb <= d <= max(lb, ub):
                return False
            if not self.coupled:
                if d != max(1, round(self.units[i][a])):
                    return False
                continue
            terms = self.terms[(i, a)]
            work = _SCALE * d - sum(c * self._ov(S, E, i, j) for c, j, b in terms if assignment[self.tasks[j].id] == b)
            base = int(round(_SCALE * self.units[i][a]))
            if not (base - _SCALE // 2 <= work <= base + self.work_slack(terms)):
                return False
        return True

    def _set_hint(self, assignment: dict[str, str], S: list[int], E: list[int]) -> None:
        m = self.m
        m.clear_hints()
        for i, t in enumerate(self.tasks):
            m.add_hint(self.start[i], S[i])
            m.add_hint(self.end[i], E[i])
            m.add_hint(self.dur[i], E[i] - S[i])
            for a, p in self.presence[i].items():
                if p is not True:
                    m.add_hint(p, assignment[t.id] == a)
        for (k, a), v in self.block_size.items():
            m.add_hint(v, E[self.follower[k]] - S[k] if assignment[self.tasks[k].id] == a else 0)
        for (x, y), (lo_end, hi_start, diff, o) in self.overlap.items():
            m.add_hint(lo_end, min(E[x], E[y]))
            m.add_hint(hi_start, max(S[x], S[y]))
            m.add_hint(diff, min(E[x], E[y]) - max(S[x], S[y]))
            m.add_hint(o, self._ov(S, E, x, y))
        for (x, y, tag), w in self.gated.items():
            j_s, b = tag.split(":", 1)
            j = int(j_s)
            m.add_hint(w, self._ov(S, E, x, y) if assignment[self.tasks[j].id] == b else 0)
        for (k, a), v in self.busy_part.items():
            m.add_hint(v, E[k] - S[k] if assignment[self.tasks[k].id] == a else 0)
        for i, z in self.at_zero.items():
            m.add_hint(z, S[i] == 0)
        for (i, k), z in self.tight.items():
            m.add_hint(z, S[i] == E[k])
        m.add_hint(self.makespan, max(E))

    def extract(self, solver: cp_model.CpSolver) -> tuple[dict[str, str], dict[str, int], dict[str, int]]:
        assignment, starts, ends = {}, {}, {}
        for k, t in enumerate(self.tasks):
            for a, p in self.presence[k].items():
                if p is True or solver.boolean_value(p):
                    assignment[t.id] = a
            starts[t.id] = solver.value(self.start[k])
            ends[t.id] = solver.value(self.end[k])
        return assignment, starts, ends


def _run(builder: _Builder, time_limit: float, num_workers: int, seed: int, log: bool):
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = max(MIN_SOLVER_TIME, time_limit)
    solver.parameters.num_workers = num_workers
    solver.parameters.random_seed = seed
    solver.parameters.log_search_progress = log
    if builder.coupled:
        # Probing the coupled model costs seconds on larger goals; the hint already gives a solution.
        solver.parameters.cp_model_probing_level = 0
    status = solver.solve(builder.m)
    return solver, status


def _planned_tasks(tasks: list[ProblemTask], assignment: dict[str, str], starts: dict[str, float],
                   ends: dict[str, float], separations: Iterable[tuple[str, str]] = (),
                   keep_waits: bool = True) -> list[PlannedTask]:
    """Planned tasks in start order, with the precedences ASAP dispatch needs to reproduce the schedule:
    goal precedences, waits for another agent's task (the one ending at the start, or the latest before),
    and the order of task pairs that must not overlap."""
    order = sorted(tasks, key=lambda t: (starts[t.id], ends[t.id], t.id))
    extra: dict[str, list[str]] = {t.id: [] for t in tasks}
    for x, y in separations:
        first, second = (x, y) if starts[x] <= starts[y] else (y, x)
        extra[second].append(first)
    last_end: dict[str, float] = {}
    out = []
    for t in order:
        agent = assignment[t.id]
        prec = list(dict.fromkeys(list(t.precedence) + extra[t.id]))
        ready = max([last_end.get(agent, 0.0)] + [ends[p] for p in prec])
        if keep_waits and starts[t.id] > ready + 1e-9 and not t.directly_after:
            candidates = [o.id for o in tasks if assignment[o.id] != agent and ends[o.id] <= starts[t.id] + 1e-9]
            if candidates:
                k = max(candidates, key=lambda c: (ends[c], c))
                if k not in prec:
                    prec.append(k)
        last_end[agent] = ends[t.id]
        out.append(PlannedTask(id=t.id, name=t.options[agent], agent=agent, precedence=tuple(prec),
                               t_start_planned=float(starts[t.id]), t_end_planned=float(ends[t.id])))
    return out


def _canonical(search: SequenceSearch, decoded: Decoded, groups: list[list[int]]) -> Decoded:
    """Relabel interchangeable tasks so that within each group starts follow id order (the CP model's
    symmetry breaking); waits that name them are relabelled too."""
    tasks = search.tasks
    follow = followers(tasks)
    rename: dict[str, str] = {}
    for members in groups:
        ids = [tasks[k].id for k in members]
        by_start = sorted(ids, key=lambda h: (decoded.t_start[h], ids.index(h)))
        for old, new in zip(by_start, ids):
            rename[old] = new
            if old in follow:
                rename[follow[old]] = follow[new]
    if not rename:
        return decoded

    def r(x: str) -> str:
        return rename.get(x, x)

    return Decoded(
        makespan=decoded.makespan,
        assignment={r(k): v for k, v in decoded.assignment.items()},
        t_start={r(k): v for k, v in decoded.t_start.items()},
        t_end={r(k): v for k, v in decoded.t_end.items()},
        precedence={r(k): tuple(r(p) for p in v) for k, v in decoded.precedence.items()},
    )


def solve_goal(
    goal: Goal,
    model: CellModel,
    mode: str = "synergy",
    *,
    time_limit: float = 5.0,
    time_unit: float = 0.1,
    num_workers: int = 2,
    seed: int = 0,
    avoid_pairs: Iterable[tuple[str, str]] | None = None,
    avoid_threshold: float = 1.2,
    baseline_fraction: float = 0.15,
    search_fraction: float = 0.55,
    cell: str = "cell1",
    recipe: str | None = None,
    log: bool = False,
    samples: int = DEFAULT_SAMPLES,
) -> Plan:
    """Plan ``goal``; returns a Plan whose times are the evaluator's prediction under ``model``.
    With a posterior (the cell model) the report also has ``prediction``: the mean makespan and the
    90 % interval of one run from ``samples`` Monte Carlo runs of the evaluator (prediction.py).

    ``time_limit`` (s) bounds the whole call; in ``baseline`` and ``not-neighbouring`` mode, if CP-SAT finds
    no schedule within it, the plan is the greedy one (``source`` greedy; its pairs kept apart by waits).
    In ``synergy`` mode up to ``baseline_fraction`` of it goes to the baseline CP-SAT plan, the search runs
    until ``search_fraction`` of it, CP-SAT the rest but what the predictions after it will take (timed on
    a first plan; the candidates scored are as many as fit). In
    ``not-neighbouring`` mode the pairs are ``avoid_pairs``, else the goal's ``not_neighbouring`` list,
    else the task-name pairs whose synergy reaches ``avoid_threshold``.
    """
    if mode not in MODES:
        raise PlanningError(f"unknown planner mode {mode!r} (choose from {', '.join(MODES)})")
    if not (isinstance(time_limit, (int, float)) and math.isfinite(time_limit) and time_limit > 0):
        raise PlanningError("time limit must be a positive number of seconds")
    if not (0 < time_unit <= 10):
        raise PlanningError("time unit must be in (0, 10] seconds")
    if num_workers < 1:
        raise PlanningError("num_workers must be at least 1")
    t0 = time.monotonic()
    # Without coupling a task's best duration estimate is its mean over the contexts it ran in (the
    # authors' d̂), not its duration alone: baseline and not-neighbouring plans use d̂ where the model has it.
    planning = model if mode == "synergy" else model.coupling_blind()
    tasks = prepare_tasks(goal, planning)
    pairs: list[tuple[str, str]] = []
    if mode == "not-neighbouring":
        pairs = list(avoid_pairs) if avoid_pairs is not None else (
            list(goal.not_neighbouring) or not_neighbouring_pairs(model, avoid_threshold))
    index = {t.id: k for k, t in enumerate(tasks)}
    info: dict = {}
    baseline_plan: Plan | None = None
    recipe = recipe or new_recipe_id()

    def plan_of(d: Decoded) -> Plan:
        rows = [PlannedTask(id=t.id, name=t.options[d.assignment[t.id]], agent=d.assignment[t.id],
                            precedence=d.precedence[t.id], t_start_planned=d.t_start[t.id], t_end_planned=d.t_end[t.id])
                for t in sorted(tasks, key=lambda t: (d.t_start[t.id], index[t.id]))]
        return Plan(tasks=rows, recipe=recipe, cell=cell)

    # The predictions after the search and CP-SAT (the choice between candidates, the final one) come out of
    # the time limit too: timed on a first plan of this goal, CP-SAT's share is cut by what they will take.
    predicting = bool(model.posterior and samples)
    choosing = mode == "synergy" and predicting
    # The synergy mode's search. In the other modes a greedy plan: the prediction is timed on it, and it
    # is the plan returned if CP-SAT finds none in its time (a loaded machine, a short limit: a valid plan
    # beats a refusal), in not-neighbouring mode with its pairs kept apart by waits.
    search = SequenceSearch(tasks, model if mode == "synergy" else planning, seed=seed)
    greedy = search.greedy_candidate()
    first = search.decode(greedy)
    timed = predicting and first is not None
    prediction_cost = _PredictionCost.timed(plan_of(first), model, seed) if timed else _PredictionCost()

    if mode == "synergy":
        base = _Builder(tasks, model, "baseline", time_unit)
        solver, status = _run(base, time_limit * baseline_fraction, num_workers, seed, log)
        if choosing:
            search.elite_size = ALTERNATIVES  # alternatives for the choice under the posterior (below)
            search.drift = SEARCH_DRIFT       # and schedules with margins (search.cost)
        initial, seed_name = greedy, "greedy"
        if status in _STATUS:  # the baseline plan is the usual seed; the greedy one if it came too late
            assignment, starts, ends = base.extract(solver)
            baseline_plan = Plan(tasks=_planned_tasks(tasks, assignment, starts, ends, keep_waits=False), cell=cell)
            from_baseline = search.candidate_from(assignment, starts)
            if search.cost(from_baseline) <= search.cost(initial):
                initial, seed_name = from_baseline, "baseline"
        info["seed"] = seed_name
        budget = time_limit * search_fraction - (time.monotonic() - t0)
        best_cand, best_cost = search.run(initial, budget)
        decoded = search.decode(best_cand)
        if decoded is None:
            raise PlanningError(f"planner ({mode}): the goal's precedences cannot be scheduled")
        decoded = _canonical(search, decoded, interchangeable_groups(tasks))
        info["search_makespan"] = round(best_cost, 4)
        info["search_evaluations"] = search.evaluations
        # Building and presolving the coupled model takes roughly 1e-4 s per task pair: skip CP-SAT
        # when the time left could not even cover that (the search result is returned).
        if time_limit - prediction_cost.reserve(samples, choosing) - (time.monotonic() - t0) > 2e-4 * len(tasks) ** 2:
            builder = _Builder(tasks, model, mode, time_unit)
            info["hint_complete"] = builder.complete_hint(decoded.assignment, decoded.t_start, decoded.t_end)
        else:
            builder = None
    else:
        builder = _Builder(tasks, planning, mode, time_unit, pairs)
        decoded = None

    if builder is not None:
        remaining = time_limit - prediction_cost.reserve(samples, choosing) - (time.monotonic() - t0)
        solver, status = _run(builder, remaining, num_workers, seed, log)
        separations = [(tasks[i].id, tasks[j].id) for i, a, j, b in builder.separations]
    else:
        solver, status, separations = None, cp_model.UNKNOWN, []
    candidates: list[tuple[float, Plan, str]] = []
    if status in _STATUS:
        assignment, starts, ends = builder.extract(solver)
        planned = _planned_tasks(tasks, assignment, starts, ends, separations, keep_waits=builder.coupled)
        plan = Plan(tasks=planned, recipe=recipe, cell=cell)
        candidates.append((evaluate_plan(plan, model).makespan, plan, "cp-sat"))
    if decoded is not None:
        plan = plan_of(decoded)
        candidates.append((evaluate_plan(plan, model).makespan, plan, "search"))
    proven = status in (cp_model.INFEASIBLE, cp_model.MODEL_INVALID)
    if not candidates and mode != "synergy" and not proven:
        apart = search.decode_apart(greedy, pairs)  # baseline: no pairs, the greedy schedule as it is
        if apart is not None:
            d, separations = apart
            plan = Plan(tasks=_planned_tasks(tasks, d.assignment, d.t_start, d.t_end, separations, keep_waits=False),
                        recipe=recipe, cell=cell)
            candidates.append((evaluate_plan(plan, model).makespan, plan, "greedy"))
    if not candidates:
        raise PlanningError(_failure(status, mode, time_limit))
    if choosing:
        # With a posterior the mean over its Monte Carlo runs decides (the point model's best plan can be
        # fragile: a near miss of a stop in the point model is a stop in part of the runs), with the
        # baseline plan as one more candidate, so a synergy plan is never predicted slower than it.
        # The search's next-best distinct schedules are candidates too: a slightly longer plan with margins
        # can beat the point model's best on average.
        if baseline_plan is not None:
            baseline_plan.recipe = recipe
            candidates.append((evaluate_plan(baseline_plan, model).makespan, baseline_plan, "baseline"))
        for k, (cand, cost) in enumerate(search.alternatives()):
            alt = search.decode(cand)
            if alt is not None:
                candidates.append((cost, plan_of(alt), f"search-{k + 1}"))
        # as many as the time left allows, the final prediction's kept (in this order: CP-SAT's, the search's
        # best, the baseline, the search's next-best)
        deadline = t0 + time_limit - prediction_cost(samples)
        means = []
        for _, p, _ in candidates:
            if means and time.monotonic() + prediction_cost(SELECTION_SAMPLES) > deadline:
                break
            means.append(predict(p, model, samples=SELECTION_SAMPLES, seed=seed).mean)
        candidates = candidates[:len(means)]
        info["candidates"] = {src: round(m, 4) for (_, _, src), m in zip(candidates, means)}
        predicted, plan, source = candidates[min(range(len(candidates)), key=means.__getitem__)]
    else:
        predicted, plan, source = min(candidates, key=lambda c: c[0])
    ev = evaluate_plan(plan, model)
    plan = plan.with_times(ev.t_start, ev.t_end).sorted_by_start()
    if status in _STATUS:
        objective = solver.objective_value * time_unit
        bound = solver.best_objective_bound * time_unit
        status_name = _STATUS[status]
    else:  # CP-SAT had no time or found no solution: report the search result (bound 0, trivially valid)
        objective, bound, status_name = predicted, 0.0, "FEASIBLE"
    plan.planner = {
        "mode": mode,
        "predicted_makespan": round(ev.makespan, 4),
        "objective": round(objective, 4),
        "bound": round(bound, 4),
        "gap": round(max(0.0, objective - bound) / objective, 6) if objective > 0 else 0.0,
        "status": status_name,
        "time_unit": time_unit,
        "source": source,
        **info,
    }
    if pairs:
        plan.planner["not_neighbouring"] = [list(p) for p in pairs]
    if model.info:
        plan.planner["model"] = dict(model.info)
    prediction = predict(plan, model, samples=samples, seed=seed) if samples else None
    if prediction is not None:
        plan.planner["prediction"] = prediction.to_dict()
    plan.planner["solve_time"] = round(time.monotonic() - t0, 3)  # the whole call's
    return plan


class _PredictionCost:
    """s that predict() takes on plans of a goal: fixed + per_sample·samples (nothing before it is timed)."""

    def __init__(self, fixed: float = 0.0, per_sample: float = 0.0):
        self.fixed, self.per_sample = fixed, per_sample

    @classmethod
    def timed(cls, plan: Plan, model: CellModel, seed: int) -> "_PredictionCost":
        took = []
        for n in TIMING_SAMPLES:
            t = time.monotonic()
            predict(plan, model, samples=n, seed=seed)
            took.append(time.monotonic() - t)
        (n0, n1), (c0, c1) = TIMING_SAMPLES, took
        per_sample = max(c1 - c0, 0.0) / (n1 - n0)
        return cls(max(c0 - n0 * per_sample, 0.0), per_sample)

    def __call__(self, samples: int) -> float:
        return self.fixed + self.per_sample * samples

    def reserve(self, samples: int, choosing: bool) -> float:
        """s the predictions after CP-SAT take: the final one, and with a choice each candidate's."""
        return self(samples) + (ALTERNATIVES + 3) * self(SELECTION_SAMPLES) * choosing  # + CP-SAT's, search's, baseline


def _failure(status: int, mode: str, time_limit: float) -> str:
    if status == cp_model.INFEASIBLE:
        return f"planner ({mode}): infeasible (no schedule satisfies the goal's constraints)"
    if status == cp_model.MODEL_INVALID:
        return f"planner ({mode}): internal model error"
    return f"planner ({mode}): no plan found within {time_limit:g} s"
