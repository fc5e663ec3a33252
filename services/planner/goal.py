"""Planning goals: which tasks must be done, by whom, in which partial order.

Two input formats:

* the authors' goal YAML (``task_goal_mosaic24.yaml``)::

      goal:
        - pick_blue_box_1:
            task_name: pick_blue_box
            required_agents: ["human_right_arm"]     # [] = any agent the task properties allow
            precedence_constraints: []
            soft_precedence_constraints: []

  (a mapping ``{task_id: {...}}`` under ``goal`` is accepted too);

* our JSON goal::

      {"tasks": [{"id": "pick_blue_box_5", "name": "pick_blue_box", "agents": [], "precedence": []},
                 {"id": "place_blue_box_5",
                  "name": ["place_blue_box_ur5_on_guide", "place_blue_box_human_right_arm"],
                  "precedence": ["pick_blue_box_5"]}],
       "not_neighbouring": [["pick_blue_box", "pick_blue_box"]]}

  ``name`` may be a list of alternative task names (the agent that does the task decides which one
  applies, as for the authors' agent-specific ``place_blue_box_<agent>``); ``agents`` (optional)
  restricts who may do it; ``directly_after`` (optional) names the task it must directly follow.

Allowed agents of a task = agents of its task-properties entry intersected with the required agents.

Pick-and-place chaining. In the authors' goal a place task's only precedence is its pick, and in all
their runs the place is done by the same agent directly after the pick (the agent holds the cube in
between). We derive that rule from the task types in the task properties: a task of type ``place``
whose precedences contain exactly one task of type ``pick`` must be done by the same agent, directly
after that pick (no other task of that agent in between, no idle gap). This is what restricts a
blue place (``place_blue_box_human_right_arm``) to the agent that picked the cube. Switch it off
with ``chain_pick_place=False``.
"""
from __future__ import annotations

import graphlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from services.runtime.extjson import ExtJsonError, read_documents
from services.runtime.files import InputFileError, read_text, safe_yaml

from .errors import PlanningError

# Pseudo-tasks of the authors' properties collection that are not part of a process goal.
PSEUDO_TASKS = frozenset({"end", "go_home"})


@dataclass(frozen=True)
class TaskProperties:
    """One task-properties document: what the task is and who may do it."""

    name: str
    type: str
    agents: tuple[str, ...]
    goal: tuple[str, ...] = ()
    description: str = ""


def task_properties_from_documents(docs: Iterable[Mapping[str, Any]]) -> dict[str, TaskProperties]:
    """Task properties by name, from task-properties collection documents."""
    out: dict[str, TaskProperties] = {}
    for k, doc in enumerate(docs):
        name = doc.get("name")
        agents = doc.get("agent")
        if not isinstance(name, str) or not name:
            raise PlanningError(f"task properties document {k}: missing 'name'")
        if isinstance(agents, str):
            agents = [agents]
        if not isinstance(agents, list) or not all(isinstance(a, str) and a for a in agents):
            raise PlanningError(f"task properties {name!r}: 'agent' must be a list of agent names")
        if name in out:
            raise PlanningError(f"task properties {name!r}: defined twice")
        goal = doc.get("goal") or []
        out[name] = TaskProperties(
            name=name,
            type=str(doc.get("type") or ""),
            agents=tuple(agents),
            goal=tuple(str(g) for g in (goal if isinstance(goal, list) else [goal])),
            description=str(doc.get("description") or ""),
        )
    return out


def load_task_properties(path: str | Path) -> dict[str, TaskProperties]:
    """Task properties from a mongoexport file (JSON array or JSON lines)."""
    try:
        docs = read_documents(path)
    except ExtJsonError as exc:
        raise PlanningError(str(exc)) from None
    return task_properties_from_documents(docs)


@dataclass(frozen=True)
class GoalTask:
    """One task instance of a goal.

    ``options`` maps each allowed agent to the task name that agent would execute (one name per agent).
    ``directly_after``: id of the task this one must directly follow on the same agent (pick of a place).
    """

    id: str
    options: Mapping[str, str]
    precedence: tuple[str, ...] = ()
    soft_precedence: tuple[str, ...] = ()
    directly_after: str | None = None

    @property
    def agents(self) -> tuple[str, ...]:
        return tuple(self.options)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(self.options.values()))


@dataclass
class Goal:
    """A validated goal: tasks with allowed agents, acyclic precedences, pick-place chains."""

    tasks: list[GoalTask]
    not_neighbouring: list[tuple[str, str]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.by_id = {t.id: t for t in self.tasks}

    @property
    def agents(self) -> list[str]:
        return sorted({a for t in self.tasks for a in t.options})

    def task(self, task_id: str) -> GoalTask:
        return self.by_id[task_id]

    def followers(self) -> dict[str, str]:
        """pick id -> id of the task that must directly follow it."""
        return {t.directly_after: t.id for t in self.tasks if t.directly_after}

    def to_dict(self) -> dict[str, Any]:
        """Our JSON goal format (explicit agents, explicit ``directly_after``)."""
        tasks = []
        for t in self.tasks:
            names = t.names
            entry: dict[str, Any] = {
                "id": t.id,
                "name": names[0] if len(names) == 1 else list(names),
                "agents": list(t.agents),
                "precedence": list(t.precedence),
            }
            if t.soft_precedence:
                entry["soft_precedence"] = list(t.soft_precedence)
            if t.directly_after:
                entry["directly_after"] = t.directly_after
            tasks.append(entry)
        out: dict[str, Any] = {"tasks": tasks}
        if self.not_neighbouring:
            out["not_neighbouring"] = [list(p) for p in self.not_neighbouring]
        return out


@dataclass
class _RawTask:
    id: str
    names: list[str]
    required_agents: list[str]
    precedence: list[str]
    soft_precedence: list[str]
    directly_after: str | None | bool  # True = infer from task types


def _str_list(value: Any, what: str) -> list[str]:
    if value is None:
        return []
    if isinstance(value, str):
        return [value]
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise PlanningError(f"{what} must be a list of strings")
    return list(value)


def _raw_from_authors(entries: Any) -> list[_RawTask]:
    if isinstance(entries, Mapping):
        items = list(entries.items())
    elif isinstance(entries, list):
        items = []
        for k, entry in enumerate(entries):
            if not isinstance(entry, Mapping) or len(entry) != 1:
                raise PlanningError(f"goal entry {k}: expected one '<task_id>: {{...}}' mapping")
            items.extend(entry.items())
    else:
        raise PlanningError("'goal' must be a list of '<task_id>: {...}' entries")
    raw = []
    for task_id, body in items:
        if not isinstance(task_id, str) or not task_id:
            raise PlanningError(f"goal: task id {task_id!r} is not a string")
        if not isinstance(body, Mapping):
            raise PlanningError(f"goal task {task_id!r}: expected a mapping with task_name")
        name = body.get("task_name")
        if not isinstance(name, str) or not name:
            raise PlanningError(f"goal task {task_id!r}: missing task_name")
        raw.append(_RawTask(
            id=task_id,
            names=[name],
            required_agents=_str_list(body.get("required_agents"), f"goal task {task_id!r}: required_agents"),
            precedence=_str_list(body.get("precedence_constraints"), f"goal task {task_id!r}: precedence_constraints"),
            soft_precedence=_str_list(body.get("soft_precedence_constraints"),
                                      f"goal task {task_id!r}: soft_precedence_constraints"),
            directly_after=True,
        ))
    return raw


def _raw_from_ours(tasks: Any) -> list[_RawTask]:
    if not isinstance(tasks, list):
        raise PlanningError("'tasks' must be a list")
    raw = []
    for k, t in enumerate(tasks):
        if not isinstance(t, Mapping):
            raise PlanningError(f"tasks[{k}]: expected an object")
        task_id = t.get("id")
        if not isinstance(task_id, str) or not task_id:
            raise PlanningError(f"tasks[{k}]: missing 'id'")
        names = _str_list(t.get("name"), f"task {task_id!r}: name")
        if not names:
            raise PlanningError(f"task {task_id!r}: missing 'name'")
        after = t.get("directly_after", True)
        if after is not None and after is not True and not (isinstance(after, str) and after):
            raise PlanningError(f"task {task_id!r}: directly_after must be a task id or null")
        raw.append(_RawTask(
            id=task_id,
            names=names,
            required_agents=_str_list(t.get("agents"), f"task {task_id!r}: agents"),
            precedence=_str_list(t.get("precedence"), f"task {task_id!r}: precedence"),
            soft_precedence=_str_list(t.get("soft_precedence"), f"task {task_id!r}: soft_precedence"),
            directly_after=after,
        ))
    return raw


def goal_from_dict(
    data: Any,
    properties: Mapping[str, TaskProperties],
    *,
    chain_pick_place: bool = True,
) -> Goal:
    """A Goal from a parsed goal document (authors' ``{"goal": [...]}`` or our ``{"tasks": [...]}``)."""
    if not isinstance(data, Mapping):
        raise PlanningError("goal: expected a mapping with 'goal' (authors' YAML) or 'tasks' (JSON goal)")
    if "tasks" in data:
        raw = _raw_from_ours(data["tasks"])
    elif "goal" in data:
        raw = _raw_from_authors(data["goal"])
    else:
        raise PlanningError("goal: expected a 'goal' list (authors' YAML) or a 'tasks' list (JSON goal)")
    if not raw:
        raise PlanningError("goal: no tasks")
    pairs = []
    for k, p in enumerate(data.get("not_neighbouring") or []):
        if not (isinstance(p, list) and len(p) == 2 and all(isinstance(x, str) and x for x in p)):
            raise PlanningError(f"not_neighbouring[{k}]: expected a pair of task names or ids")
        pairs.append((p[0], p[1]))
    return _build_goal(raw, properties, chain_pick_place, pairs)


def _build_goal(raw: list[_RawTask], properties: Mapping[str, TaskProperties],
                chain_pick_place: bool, pairs: list[tuple[str, str]]) -> Goal:
    ids = [r.id for r in raw]
    seen: set[str] = set()
    for i in ids:
        if i in seen:
            raise PlanningError(f"goal: task id {i!r} appears twice")
        seen.add(i)
    by_id = {r.id: r for r in raw}

    options: dict[str, dict[str, str]] = {}
    for r in raw:
        opts: dict[str, str] = {}
        for name in r.names:
            props = properties.get(name)
            if props is None:
                raise PlanningError(f"goal task {r.id!r}: unknown task name {name!r} (not in task properties)")
            for agent in props.agents:
                if r.required_agents and agent not in r.required_agents:
                    continue
                if agent in opts and opts[agent] != name:
                    raise PlanningError(f"goal task {r.id!r}: agent {agent!r} could do both {opts[agent]!r} "
                                        f"and {name!r}; give one name per agent")
                opts[agent] = name
        if not opts:
            allowed = sorted({a for n in r.names for a in properties[n].agents})
            raise PlanningError(f"goal task {r.id!r}: no agent can do it (required {r.required_agents}, "
                                f"task properties allow {allowed})")
        options[r.id] = opts

    for r in raw:
        for p in r.precedence + r.soft_precedence:
            if p not in by_id:
                raise PlanningError(f"goal task {r.id!r}: precedence on unknown task id {p!r}")
            if p == r.id:
                raise PlanningError(f"goal task {r.id!r}: precedence on itself")
    sorter = graphlib.TopologicalSorter({r.id: r.precedence for r in raw})
    try:
        sorter.prepare()
    except graphlib.CycleError as exc:
        cycle = exc.args[1]
        raise PlanningError("goal: cyclic precedence " + " -> ".join(reversed(cycle))) from None

    def task_types(task_id: str) -> set[str]:
        return {properties[n].type for n in options[task_id].values()}

    after: dict[str, str | None] = {}
    for r in raw:
        if isinstance(r.directly_after, str):
            if r.directly_after not in by_id or r.directly_after == r.id:
                raise PlanningError(f"goal task {r.id!r}: directly_after names unknown task {r.directly_after!r}")
            after[r.id] = r.directly_after
        elif r.directly_after is True and chain_pick_place and task_types(r.id) == {"place"}:
            picks = [p for p in r.precedence if task_types(p) == {"pick"}]
            after[r.id] = picks[0] if len(picks) == 1 else None
        else:
            after[r.id] = None

    followed: dict[str, str] = {}
    for tid, pred in after.items():
        if pred is None:
            continue
        if pred in followed:
            raise PlanningError(f"goal: tasks {followed[pred]!r} and {tid!r} both must directly follow {pred!r}")
        followed[pred] = tid
    for tid, pred in after.items():
        if pred is not None and after.get(pred) is not None:
            raise PlanningError(f"goal: chains longer than two tasks are not supported "
                                f"({after[pred]!r} -> {pred!r} -> {tid!r})")
        if pred is None:
            continue
        common = [a for a in options[tid] if a in options[pred]]
        if not common:
            raise PlanningError(f"goal task {tid!r}: must be done by the agent that does {pred!r}, but they "
                                f"share no agent ({sorted(options[pred])} vs {sorted(options[tid])})")
        options[tid] = {a: options[tid][a] for a in common}
        options[pred] = {a: options[pred][a] for a in common}

    # The directly-after relation is a precedence too (explicit ones may not have listed it).
    tasks = []
    for r in raw:
        prec = list(dict.fromkeys(r.precedence + ([after[r.id]] if after[r.id] else [])))
        tasks.append(GoalTask(id=r.id, options=options[r.id], precedence=tuple(prec),
                              soft_precedence=tuple(r.soft_precedence), directly_after=after[r.id]))
    # A directly_after added to the precedence graph can close a cycle.
    try:
        graphlib.TopologicalSorter({t.id: t.precedence for t in tasks}).prepare()
    except graphlib.CycleError as exc:
        raise PlanningError("goal: cyclic precedence " + " -> ".join(reversed(exc.args[1]))) from None

    # A task that must directly follow another behaves as one block with it: nothing else can run in
    # between, so a task that waits for the first and is awaited by the second can never be scheduled.
    head_of = {t.id: (t.directly_after or t.id) for t in tasks}
    block_preds: dict[str, set[str]] = {t.id: set() for t in tasks if not t.directly_after}
    for t in tasks:
        block_preds[head_of[t.id]] |= {head_of[p] for p in t.precedence} - {head_of[t.id]}
    try:
        graphlib.TopologicalSorter(block_preds).prepare()
    except graphlib.CycleError as exc:
        raise PlanningError("goal: precedences need a task between a pick and the place that must directly "
                            "follow it (" + " -> ".join(exc.args[1]) + ")") from None

    known = set(ids) | {n for t in tasks for n in t.names}
    for a, b in pairs:
        for x in (a, b):
            if x not in known:
                raise PlanningError(f"not_neighbouring: {x!r} is neither a task id nor a task name of the goal")
    return Goal(tasks=tasks, not_neighbouring=pairs)


def parse_goal_text(text: str, source: str = "<goal>") -> Any:
    stripped = text.lstrip()
    try:
        if stripped.startswith("{") or stripped.startswith("["):
            return json.loads(text)
        return safe_yaml(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        line = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise PlanningError(f"{source}: not valid JSON/YAML: {line}") from None
    except RecursionError:
        raise PlanningError(f"{source}: nested too deeply to be a goal or plan") from None


def read_goal_file(path: Path) -> Any:
    """A goal or plan file's content, JSON or YAML; PlanningError naming the file otherwise."""
    try:
        text = read_text(path)
    except InputFileError as exc:
        raise PlanningError(str(exc)) from None
    return parse_goal_text(text, str(path))


def load_goal(path: str | Path, properties: Mapping[str, TaskProperties], *,
              chain_pick_place: bool = True) -> Goal:
    """A Goal from a goal file: the authors' YAML or our JSON (detected from the content)."""
    path = Path(path)
    data = read_goal_file(path)
    try:
        return goal_from_dict(data, properties, chain_pick_place=chain_pick_place)
    except PlanningError as exc:
        raise PlanningError(f"{path}: {exc}") from None
