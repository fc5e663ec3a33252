"""Execute a two-agent plan (one ordered task list per agent) in a Cell: each agent starts its next
task as soon as its previous one ends and is declared idle when its list is done. Used by the
benchmark, the docs render and the tests; the dispatcher service does the same over the bus."""

from __future__ import annotations

from typing import Callable

from .cell import Cell
from .tasks import TaskEvent

# The mosaic-24 goal with the human/robot split of the authors' runs: the robot picks and places
# four orange and two blue cubes, the human four white and two blue, each place right after its pick.
MOSAIC24_ROBOT = (
    "pick_orange_box", "place_orange_box",
    "pick_blue_box", "place_blue_box_ur5_on_guide",
    "pick_orange_box", "place_orange_box",
    "pick_orange_box", "place_orange_box",
    "pick_blue_box", "place_blue_box_ur5_on_guide",
    "pick_orange_box", "place_orange_box",
)
MOSAIC24_HUMAN = (
    "pick_white_box", "place_white_box",
    "pick_blue_box", "place_blue_box_human_right_arm",
    "pick_white_box", "place_white_box",
    "pick_white_box", "place_white_box",
    "pick_blue_box", "place_blue_box_human_right_arm",
    "pick_white_box", "place_white_box",
)


def run_plan(
    cell: Cell,
    plan: dict[str, list[str] | tuple[str, ...]],
    stop: Callable[[Cell], bool] | None = None,
    poll: float = 0.1,
    waits: dict[tuple[str, int], list[tuple[str, int]]] | None = None,
) -> list[TaskEvent]:
    """Run `plan` ({agent: [task, ...]}) from the cell's current state; returns the task events in
    order of their end. With `stop`, the world advances in slices of `poll` simulated seconds and
    the run returns early (tasks left running) as soon as `stop(cell)` is true. `waits` adds the
    dispatcher's precedence across agents: (agent, position) starts only once every (agent,
    position) listed for it has ended; until then its agent is idle."""
    for agent in plan:
        cell.tasks_of(agent)  # validates the agent name
    waits = waits or {}
    started = {agent: 0 for agent in plan}
    ended: set[tuple[str, int]] = set()
    running: dict[str, int] = {}
    events: list[TaskEvent] = []

    def next_for(agent: str) -> None:
        k = started.get(agent, 0)
        if k < len(plan.get(agent, ())) and all(w in ended for w in waits.get((agent, k), ())):
            cell.start_task(agent, plan[agent][k])
            started[agent], running[agent] = k + 1, k
        else:
            cell.set_idle(agent)

    for agent in cell.agents:
        next_for(agent)
    while any(cell.status(a) == "busy" for a in cell.agents):
        if stop is None:
            new = cell.advance_until_event()
        else:
            new = cell.advance_until_event(max_sim_time=poll)
        for ev in new:
            events.append(ev)
            ended.add((ev.agent, running.pop(ev.agent)))
        if new:
            for agent in cell.agents:
                if agent not in running:
                    next_for(agent)
        if stop is not None and stop(cell):
            break
    return events


def mosaic24_plan(cell: Cell) -> dict[str, tuple[str, ...]]:
    robot = tuple(t.replace("ur5_on_guide", cell.robot_name) for t in MOSAIC24_ROBOT)
    human = tuple(t.replace("human_right_arm", cell.human_name) for t in MOSAIC24_HUMAN)
    return {cell.robot_name: robot, cell.human_name: human}


def drive_to_conflict(cell: Cell, settle: float = 0.5) -> None:
    """Bring a freshly reset cell to a mid-plan moment where both agents work in the shared area:
    each agent first does one pick/place pair alone (robot orange, human white), then both start
    pick_blue_box together; returns `settle` seconds after the monitor first stops the robot
    (or when the robot's pick ends, if the zone never turns red). Both tasks are left running."""
    robot, human = cell.robot_name, cell.human_name

    def alone(agent: str, other: str, task: str) -> None:
        cell.set_idle(other)
        handle = cell.start_task(agent, task)
        while not handle.done:
            cell.advance_until_event()

    alone(robot, human, "pick_orange_box")
    alone(robot, human, "place_orange_box")
    alone(human, robot, "pick_white_box")
    alone(human, robot, "place_white_box")
    rh = cell.start_task(robot, "pick_blue_box")
    hh = cell.start_task(human, "pick_blue_box")
    while cell.zone != "red" and not (rh.done or hh.done):
        cell.advance_until_event(max_sim_time=0.05)
    if not (rh.done or hh.done):
        cell.advance_until_event(max_sim_time=settle)
