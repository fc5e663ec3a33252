"""The planning problem shared by the CP-SAT model and the sequence search: goal tasks with the
agent options that have an expected duration, and their structure (chains, descendants, symmetry)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

from .errors import PlanningError
from .goal import Goal
from .model import CellModel


@dataclass
class ProblemTask:
    id: str
    options: dict[str, str]  # agent -> task name that agent executes
    seconds: dict[str, float]  # agent -> expected duration d̂ (s)
    precedence: tuple[str, ...]
    directly_after: str | None


def prepare_tasks(goal: Goal, model: CellModel) -> list[ProblemTask]:
    """Goal tasks restricted to agents with an expected duration; PlanningError if none is left."""
    tasks = []
    for gt in goal.tasks:
        opts = {a: n for a, n in gt.options.items() if model.expected_duration(a, n) is not None}
        if not opts:
            raise PlanningError(f"goal task {gt.id!r}: no expected duration for any allowed agent "
                                f"({', '.join(f'{a}:{n}' for a, n in gt.options.items())})")
        tasks.append(ProblemTask(gt.id, opts, {a: model.expected_duration(a, n) for a, n in opts.items()},
                                 tuple(gt.precedence), gt.directly_after))
    by_id = {t.id: t for t in tasks}
    for t in tasks:
        if t.directly_after:
            pick = by_id[t.directly_after]
            common = [a for a in t.options if a in pick.options]
            if not common:
                raise PlanningError(f"goal task {t.id!r}: no agent has expected durations for both it and "
                                    f"{pick.id!r}, which it must directly follow")
            for x in (t, pick):
                x.options = {a: x.options[a] for a in common}
                x.seconds = {a: x.seconds[a] for a in common}
    return tasks


def kept_apart(pairs: Iterable[tuple[str, str]], x: ProblemTask, a: str, y: ProblemTask, b: str) -> bool:
    """Whether not-neighbouring ``pairs`` (task ids or the names the agents execute) forbid x on agent a
    to overlap y on agent b (only tasks of different agents can overlap)."""
    if a == b:
        return False
    def is_(key: str, t: ProblemTask, agent: str) -> bool:
        return key == t.id or key == t.options[agent]
    return any((is_(u, x, a) and is_(v, y, b)) or (is_(v, x, a) and is_(u, y, b)) for u, v in pairs)


def followers(tasks: list[ProblemTask]) -> dict[str, str]:
    """id of a task -> id of the task that must directly follow it on the same agent."""
    return {t.directly_after: t.id for t in tasks if t.directly_after}


def descendants(tasks: list[ProblemTask]) -> dict[str, set[str]]:
    """Every task that (transitively) waits for each task."""
    succ: dict[str, list[str]] = {t.id: [] for t in tasks}
    for t in tasks:
        for p in t.precedence:
            succ[p].append(t.id)
    out: dict[str, set[str]] = {}
    order: list[str] = []
    seen: set[str] = set()

    def visit(x: str) -> None:  # iterative DFS post-order (goals can be long chains)
        stack = [(x, iter(succ[x]))]
        seen.add(x)
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                stack.pop()
                order.append(node)
            elif nxt not in seen:
                seen.add(nxt)
                stack.append((nxt, iter(succ[nxt])))

    for t in tasks:
        if t.id not in seen:
            visit(t.id)
    for x in order:  # successors come first in post-order
        acc: set[str] = set()
        for y in succ[x]:
            acc.add(y)
            acc |= out[y]
        out[x] = acc
    return out


def interchangeable_groups(tasks: list[ProblemTask], pinned_ids: Iterable[str] = ()) -> list[list[int]]:
    """Groups of head tasks (with their chained follower) that can swap places without changing anything:
    same options, same predecessors, and no other task depends on them."""
    pinned = set(pinned_ids)
    follow = followers(tasks)
    index = {t.id: k for k, t in enumerate(tasks)}
    referenced: dict[str, int] = {}
    for t in tasks:
        for p in t.precedence:
            referenced[p] = referenced.get(p, 0) + 1
    groups: dict[tuple, list[int]] = {}
    for k, t in enumerate(tasks):
        if t.directly_after:
            continue
        f = follow.get(t.id)
        if referenced.get(t.id, 0) != (1 if f is not None else 0) or t.id in pinned:
            continue
        sig: tuple = (tuple(sorted(t.options.items())), tuple(sorted(t.precedence)))
        if f is not None:
            ft = tasks[index[f]]
            if referenced.get(ft.id, 0) or ft.id in pinned:
                continue
            sig += (tuple(sorted(ft.options.items())), tuple(sorted(p for p in ft.precedence if p != t.id)))
        groups.setdefault(sig, []).append(k)
    return [g for g in groups.values() if len(g) > 1]
