"""Sequence search under the exact coupled model: finds the incumbent the CP-SAT synergy model starts from.

The coupled durations make every start depend on every overlap, a fixed point that CP-SAT's bound
propagation resolves poorly: from scratch it rarely finds good schedules in seconds. Once the agents'
orders, the assignment and the cross-agent waits are fixed, the event simulation gives the exact
schedule in well under a millisecond, so we search over those decisions (simulated annealing) and hand
CP-SAT the best schedule as a complete hint; CP-SAT then tries to improve it and bounds it.
(Measured on mosaic-24 with the authors' model, 2 workers: the CP-SAT synergy model alone reaches
87.8 s in 10 s; seeded by this search, 71.8 s in 0.1 s.)

A candidate: each agent's list of blocks (a head task, plus the place that must directly follow it),
the agent of each block, and optional waits "task k starts after task j of another agent ends"
(emitted as precedences, so ASAP dispatch reproduces the schedule).
"""
from __future__ import annotations

import math
import random
import time
from dataclasses import dataclass, field
from typing import Sequence

from .evaluator import Deadlock, model_coupling, simulate
from .model import CellModel
from .problem import ProblemTask, descendants, followers, interchangeable_groups, kept_apart


@dataclass
class Candidate:
    sequences: dict[str, list[str]]  # agent -> head task ids in order
    waits: dict[str, set[str]] = field(default_factory=dict)  # task id -> other agents' tasks it waits for

    def copy(self) -> "Candidate":
        return Candidate({a: list(s) for a, s in self.sequences.items()},
                         {k: set(v) for k, v in self.waits.items() if v})


@dataclass
class Decoded:
    makespan: float
    assignment: dict[str, str]
    t_start: dict[str, float]
    t_end: dict[str, float]
    precedence: dict[str, tuple[str, ...]]  # goal precedences plus waits


class SequenceSearch:
    def __init__(self, tasks: list[ProblemTask], model: CellModel, seed: int = 0):
        self.tasks = tasks
        self.n = len(tasks)
        self.index = {t.id: k for k, t in enumerate(tasks)}
        self.agents = sorted({a for t in tasks for a in t.options})
        self.agent_index = {a: k for k, a in enumerate(self.agents)}
        self.follower = followers(tasks)
        self.heads = [t.id for t in tasks if not t.directly_after]
        self.rng = random.Random(seed)
        self.descendants = descendants(tasks)
        nodes: dict[tuple[str, str], int] = {}
        self.node_of = [{a: nodes.setdefault((a, n), len(nodes)) for a, n in t.options.items()} for t in tasks]
        keys = list(nodes)
        self.coupling, self.node_split = model_coupling(keys, model)
        self.goal_preds = [[self.index[p] for p in t.precedence] for t in tasks]
        kind: dict[str, int] = {}
        for g, members in enumerate(interchangeable_groups(tasks)):
            for k in members:
                kind[tasks[k].id] = g
        # Heads outside any group are their own kind.
        self.kind = {h: kind.get(h, -1 - i) for i, h in enumerate(self.heads)}
        self.movable = [h for h in self.heads if len(tasks[self.index[h]].options) > 1]
        self.evaluations = 0
        self.elite: dict[tuple, tuple[float, Candidate]] = {}  # the best distinct candidates seen (run)
        self.elite_size = 0
        self.drift = 0.0   # > 0: a schedule's cost is its mean makespan over agent-speed scenarios (cost)

    def candidate_from(self, assignment: dict[str, str], starts: dict[str, float]) -> Candidate:
        seqs: dict[str, list[str]] = {a: [] for a in self.agents}
        for h in sorted(self.heads, key=lambda h: (starts[h], h)):
            seqs[assignment[h]].append(h)
        return Candidate(seqs)

    def greedy_candidate(self) -> Candidate:
        """Blocks in a topological order, each to the allowed agent with the least work so far.
        Every agent's list follows one global topological order, so ASAP execution cannot deadlock."""
        import graphlib

        head_of = {t.id: (t.directly_after or t.id) for t in self.tasks}
        preds: dict[str, set[str]] = {h: set() for h in self.heads}
        for t in self.tasks:
            preds[head_of[t.id]] |= {head_of[p] for p in t.precedence} - {head_of[t.id]}
        order = list(graphlib.TopologicalSorter(preds).static_order())
        load = {a: 0.0 for a in self.agents}
        seqs: dict[str, list[str]] = {a: [] for a in self.agents}
        for h in order:
            t = self.tasks[self.index[h]]
            f = self.follower.get(h)
            work = {a: t.seconds[a] + (self.tasks[self.index[f]].seconds[a] if f else 0.0) for a in t.options}
            a = min(t.options, key=lambda x: (load[x] + work[x], x))
            load[a] += work[a]
            seqs[a].append(h)
        return Candidate(seqs)

    def decode(self, cand: Candidate, speed: Sequence[float] | None = None) -> Decoded | None:
        """Exact schedule of a candidate, None if its orders and precedences deadlock; `speed`: each
        agent's work as a multiple of the model's (a scenario of cost)."""
        self.evaluations += 1
        tasks, index = self.tasks, self.index
        assign = [""] * self.n
        sequences = []
        for a in self.agents:
            seq = []
            for h in cand.sequences[a]:
                seq.append(index[h])
                assign[index[h]] = a
                f = self.follower.get(h)
                if f is not None:
                    seq.append(index[f])
                    assign[index[f]] = a
            sequences.append(seq)
        preds = [list(p) for p in self.goal_preds]
        for k_id, ws in cand.waits.items():
            preds[index[k_id]].extend(index[w] for w in ws)
        work = [tasks[k].seconds[assign[k]] for k in range(self.n)]
        if speed is not None:
            work = [w * speed[self.agent_index[assign[k]]] for k, w in enumerate(work)]
        node = [self.node_of[k][assign[k]] for k in range(self.n)]
        try:
            split = None if self.node_split is None else [self.node_split[u] for u in node]
            start, end = simulate(sequences, preds, work, self.coupling, node, split=split)
        except Deadlock:
            return None
        ids = [t.id for t in tasks]
        prec = {t.id: tuple(dict.fromkeys(tuple(t.precedence) + tuple(sorted(cand.waits.get(t.id, ()))))) for t in tasks}
        return Decoded(max(end), dict(zip(ids, assign)), dict(zip(ids, start)), dict(zip(ids, end)), prec)

    def decode_apart(self, cand: Candidate, pairs: Sequence[tuple[str, str]]
                     ) -> tuple[Decoded, list[tuple[str, str]]] | None:
        """The schedule of ``cand`` with the not-neighbouring ``pairs`` kept apart, and the task pairs they
        separate under its assignment: while two such tasks overlap, the one that starts later waits for
        the other. Each wait agrees with the schedule it is added to, so it never deadlocks; None if
        ``cand`` itself does."""
        cand = cand.copy()
        d = self.decode(cand)
        if d is None:
            return None
        apart = [(x.id, y.id) for i, x in enumerate(self.tasks) for y in self.tasks[i + 1:]
                 if kept_apart(pairs, x, d.assignment[x.id], y, d.assignment[y.id])]  # waits keep the assignment
        while d is not None:
            s, e = d.t_start, d.t_end
            clashes = [(max(s[x], s[y]), *sorted((x, y), key=lambda k: (s[k], self.index[k]), reverse=True))
                       for x, y in apart if s[x] < e[y] and s[y] < e[x]]
            if not clashes:
                return d, apart
            _, later, earlier = min(clashes)
            cand.waits.setdefault(later, set()).add(earlier)
            d = self.decode(cand)
        return None

    def cost(self, cand: Candidate) -> float:
        """The makespan; with `drift`, its mean over the model's speeds and each agent in turn `drift`
        slower. The cell's timing wanders (one agent falls behind the other by seconds over a plan),
        and where the model has a cliff (a protective stop when two tasks meet in the wrong phases) the
        point model's best schedule sits right at its edge: a fragile plan. The scenarios make a
        schedule pay for that edge, so the search keeps a margin."""
        d = self.decode(cand)
        if d is None or not self.drift:
            return math.inf if d is None else d.makespan
        total = d.makespan
        for a in range(len(self.agents)):
            speed = [1.0 + self.drift * (b == a) for b in range(len(self.agents))]
            total += self.decode(cand, speed).makespan
        return total / (1 + len(self.agents))

    # ---- moves ----
    def _agent_of(self, cand: Candidate) -> dict[str, str]:
        return {h: a for a, s in cand.sequences.items() for h in s}

    def neighbour(self, cand: Candidate) -> Candidate | None:
        rng = self.rng
        new = cand.copy()
        r = rng.random()
        if r < 0.35:  # swap two different blocks of one agent
            a = rng.choice(self.agents)
            seq = new.sequences[a]
            if len(seq) < 2:
                return None
            i, j = rng.sample(range(len(seq)), 2)
            if self.kind[seq[i]] == self.kind[seq[j]]:
                return None
            seq[i], seq[j] = seq[j], seq[i]
        elif r < 0.65:  # move a block elsewhere in its agent's list
            a = rng.choice(self.agents)
            seq = new.sequences[a]
            if len(seq) < 2:
                return None
            i, j = rng.sample(range(len(seq)), 2)
            seq.insert(j, seq.pop(i))
        elif r < 0.8 and self.movable:  # give a block to another allowed agent
            h = rng.choice(self.movable)
            src = self._agent_of(new)[h]
            others = [a for a in self.tasks[self.index[h]].options if a != src]
            dst = rng.choice(others)
            new.sequences[src].remove(h)
            new.sequences[dst].insert(rng.randint(0, len(new.sequences[dst])), h)
            # Waits across the old/new agent boundary may now be same-agent: harmless, keep them.
        else:  # add or drop a cross-agent wait
            if new.waits and rng.random() < 0.4:
                k = rng.choice(sorted(new.waits))
                w = rng.choice(sorted(new.waits[k]))
                new.waits[k].discard(w)
                if not new.waits[k]:
                    del new.waits[k]
            else:
                agent_of = self._agent_of(new)
                k_task = self.tasks[rng.randrange(self.n)]
                if k_task.directly_after:
                    return None  # a chained place starts right at its pick's end
                ka = agent_of[k_task.id]
                pool = [t.id for t in self.tasks if agent_of[t.directly_after or t.id] != ka
                        and t.id not in self.descendants[k_task.id]]
                if not pool:
                    return None
                new.waits.setdefault(k_task.id, set()).add(rng.choice(pool))
        return new

    def run(self, initial: Candidate, time_limit: float, max_evaluations: int | None = None,
            round_length: int | None = None, patience_rounds: int = 2) -> tuple[Candidate, float]:
        """Simulated annealing from ``initial`` in rounds; returns the best candidate and its makespan.

        Each round cools from 1 % to 0.05 % of the initial makespan over ``round_length`` evaluations
        (default max(3000, 150 per task)) and the next round restarts, reheated, from the best so far.
        Stops at the time limit, after ``max_evaluations``, or after ``patience_rounds`` rounds in a
        row without a new best. The schedule depends on evaluation counts, not on the clock, so a run
        that is not cut by the time limit is reproducible for a given seed.
        """
        round_length = max(3000, 150 * self.n) if round_length is None else round_length
        t_end = time.monotonic() + max(0.0, time_limit)
        current, current_cost = initial, self.cost(initial)
        best, best_cost = current, current_cost
        if not math.isfinite(current_cost):
            return best, best_cost
        t_hot, t_cold = 0.01 * current_cost, 0.0005 * current_cost
        evaluations = 0
        in_round = 0
        rounds_without_gain = 0
        gained = False
        while time.monotonic() < t_end and (max_evaluations is None or evaluations < max_evaluations):
            if in_round >= round_length:
                rounds_without_gain = 0 if gained else rounds_without_gain + 1
                if rounds_without_gain >= patience_rounds:
                    break
                current, current_cost, in_round, gained = best, best_cost, 0, False
            temp = t_hot * (t_cold / t_hot) ** (in_round / round_length)
            in_round += 1
            cand = self.neighbour(current)
            if cand is None:
                continue
            evaluations += 1
            c = self.cost(cand)
            if self.elite_size and math.isfinite(c):
                self._remember(cand, c)
            if c <= current_cost or (math.isfinite(c) and self.rng.random() < math.exp((current_cost - c) / temp)):
                current, current_cost = cand, c
                if c < best_cost - 1e-9:
                    best, best_cost, gained = cand, c, True
        return self.prune_waits(best, best_cost)

    def _remember(self, cand: Candidate, cost: float) -> None:
        """Keep the elite_size cheapest distinct candidates (alternatives for a choice under uncertainty)."""
        key = (tuple((a, tuple(s)) for a, s in sorted(cand.sequences.items())),
               tuple((k, tuple(sorted(w))) for k, w in sorted(cand.waits.items())))
        if key in self.elite:
            return
        if len(self.elite) >= self.elite_size:
            worst = max(self.elite, key=lambda k: self.elite[k][0])
            if cost >= self.elite[worst][0]:
                return
            del self.elite[worst]
        self.elite[key] = (cost, cand.copy())

    def alternatives(self) -> list[tuple[Candidate, float]]:
        """The remembered candidates, cheapest first."""
        return sorted(((c, cost) for cost, c in self.elite.values()), key=lambda x: x[1])

    def prune_waits(self, cand: Candidate, cost: float) -> tuple[Candidate, float]:
        """Drop waits that do not help (fewer constraints for the dispatcher, same or better makespan)."""
        cand = cand.copy()
        for k in sorted(cand.waits):
            for w in sorted(cand.waits.get(k, ())):
                trial = cand.copy()
                trial.waits[k].discard(w)
                if not trial.waits[k]:
                    del trial.waits[k]
                c = self.cost(trial)
                if c <= cost + 1e-9:
                    cand, cost = trial, c
        return cand, cost
