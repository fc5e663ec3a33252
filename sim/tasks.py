"""The cell's task catalogue (named as in the authors' data), the records a task run produces, and
the rules for when an agent may start a task."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from .errors import TaskNotAllowedError, UnknownTaskError

STATUS_BUSY, STATUS_IDLE, STATUS_UNDETERMINED = "busy", "idle", "undetermined"


@dataclass(frozen=True)
class TaskSpec:
    """A task of the catalogue, in the shape of the authors' task properties."""

    name: str
    type: str  # pick | place | goto | pause
    agents: tuple[str, ...]
    goal: tuple[str, ...]
    color: str | None = None  # cube colour a pick takes / a place requires
    description: str = ""

    def to_properties(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": self.type,
            "description": self.description,
            "agent": list(self.agents),
            "goal": list(self.goal),
        }


@dataclass(frozen=True)
class TaskEvent:
    """End of a task. Times are simulated seconds plus the cell's epoch (so epoch=time.time()
    gives plausible epoch stamps); `duration` = t_end - t_start."""

    task_id: int
    agent: str
    task: str
    type: str
    t_start: float
    t_end: float
    duration: float
    outcome: int  # 1 success, 0 failure
    path_length: float  # metres travelled by the TCP (robot) or the hand centre (human)
    planning_time: float  # robot: motion planning; human: reaction time (no motion meanwhile)
    cube: str | None = None  # cube picked or placed
    slot: str | None = None  # cube id for a pick (its table slot), release-slot id for a place
    reason: str | None = None  # why outcome is 0: "timeout", "grasp failed", "cancelled"

    def to_result(self) -> dict[str, Any]:
        """Fields of an authors'-style task result (the caller adds recipe, date, planned times)."""
        return {
            "name": self.task,
            "type": self.type,
            "outcome": self.outcome,
            "agent": self.agent,
            "t_start": self.t_start,
            "t_end": self.t_end,
            "duration_real": self.duration,
            "planning_time": self.planning_time,
            "path_length": self.path_length,
        }

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class TaskHandle:
    """Returned by `Cell.start_task`; `event` is set once the task has ended."""

    __slots__ = ("task_id", "agent", "task", "t_start", "cube", "slot", "planning_time", "_event")

    def __init__(self, task_id: int, agent: str, task: str, t_start: float, cube: str | None, slot: str | None):
        self.planning_time = 0.0  # robot planning / human reaction: the first, motionless phase
        self.task_id = task_id
        self.agent = agent
        self.task = task
        self.t_start = t_start
        self.cube = cube
        self.slot = slot
        self._event: TaskEvent | None = None

    @property
    def done(self) -> bool:
        return self._event is not None

    @property
    def event(self) -> TaskEvent | None:
        return self._event

    def __repr__(self) -> str:
        state = f"done outcome={self._event.outcome}" if self._event else "running"
        return f"TaskHandle(#{self.task_id} {self.agent}:{self.task} {state})"


def build_catalogue(robot: str = "ur5_on_guide", human: str = "human_right_arm") -> dict[str, TaskSpec]:
    """The cell's tasks, named as in the authors' data; `end` is their alias of `go_home`."""
    r, h = robot, human
    specs = [
        TaskSpec("pick_orange_box", "pick", (r,), ("orange_box",), "orange"),
        TaskSpec("place_orange_box", "place", (r,), ("robot_group",), "orange"),
        TaskSpec("pick_white_box", "pick", (h,), ("white_box",), "white"),
        TaskSpec("place_white_box", "place", (h,), ("human_group",), "white"),
        TaskSpec("pick_blue_box", "pick", (r, h), ("blue_box",), "blue"),
        TaskSpec(f"place_blue_box_{r}", "place", (r,), ("robot_group",), "blue"),
        TaskSpec(f"place_blue_box_{h}", "place", (h,), ("human_group",), "blue"),
        TaskSpec("go_home", "goto", (r, h), ("ur5_away", "human_home")),
        TaskSpec("end", "goto", (r, h), ("ur5_away", "human_home"), description="same as go_home"),
        TaskSpec("wait", "pause", (r, h), (), description="stand still for `duration` seconds"),
    ]
    return {s.name: s for s in specs}


def tasks_of(catalogue: dict[str, TaskSpec], agent: str) -> tuple[str, ...]:
    return tuple(n for n, s in catalogue.items() if agent in s.agents)


def check_start(catalogue: dict[str, TaskSpec], agent: str, task_name: str, duration: float | None,
                running: TaskHandle | None, held: tuple[str, str] | None, timeout: float) -> TaskSpec:
    """The spec of `task_name` if `agent` may start it now: it exists, it is the agent's, the agent
    is not busy (`running`), a `wait` has a duration within the task timeout and no other task has
    one, a pick has an empty hand, a place holds a cube (`held`: id, colour) of the right colour.
    Raises UnknownTaskError or TaskNotAllowedError saying why."""
    spec = catalogue.get(task_name)
    if spec is None:
        raise UnknownTaskError(f"unknown task {task_name!r}; known tasks: {', '.join(catalogue)}")
    if agent not in spec.agents:
        raise TaskNotAllowedError(
            f"{agent} cannot perform {task_name} (it is a task of {', '.join(spec.agents)}); "
            f"{agent} can do: {', '.join(tasks_of(catalogue, agent))}"
        )
    if running is not None:
        raise TaskNotAllowedError(f"{agent} is already executing {running.task} (task #{running.task_id})")
    if spec.type == "pause":
        if duration is None or not (duration > 0 and math.isfinite(duration)):
            raise TaskNotAllowedError(f"task 'wait' needs a positive finite duration, got {duration!r}")
        if duration > timeout:
            raise TaskNotAllowedError(
                f"wait of {duration} s exceeds the task timeout ({timeout} s); use set_idle() to idle indefinitely"
            )
    elif duration is not None:
        raise TaskNotAllowedError(f"only the 'wait' task takes a duration, not {task_name}")
    if spec.type == "pick" and held is not None:
        raise TaskNotAllowedError(f"{agent} already holds {held[0]}; place it before picking again")
    if spec.type == "place":
        if held is None:
            raise TaskNotAllowedError(f"{agent} holds no cube: {task_name} has nothing to place")
        if held[1] != spec.color:
            raise TaskNotAllowedError(
                f"{task_name} places a {spec.color} cube but {agent} holds {held[0]} ({held[1]})"
            )
    return spec
