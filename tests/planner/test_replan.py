"""The re-planning library on its own: what stays fixed, what may move, when a re-plan is due."""
from __future__ import annotations

import pytest

from planner.planner_service_lib import HUMAN, MODEL, ROBOT, cube_goal, duration_docs
from harness import SAFETY_AREAS
from services.planner import CellModel, PlanningError, goal_from_dict, load_task_properties, solve_goal
from services.planner.replan import RunTracker, replan_run

T0 = 1000.0


@pytest.fixture(scope="module")
def setup():
    props = load_task_properties(SAFETY_AREAS / "task_properties.json")
    goal = goal_from_dict(cube_goal(2, 2, 6), props)
    model = CellModel.from_documents(duration_docs(MODEL))
    plan = solve_goal(goal, model, "baseline", time_limit=1)
    return props, goal, model, [t.to_dict() for t in plan.tasks]


def first_of(tasks, agent, k=0):
    return [t for t in tasks if t["agent"] == agent][k]


def state_after_first_tasks(tasks, robot_end: float):
    """Both agents' first task finished (the robot's at robot_end), their second running."""
    states = {t["id"]: {"status": "pending"} for t in tasks}
    states[first_of(tasks, HUMAN)["id"]] = {"status": "finished", "t_start": T0, "t_end": T0 + 0.5}
    states[first_of(tasks, ROBOT)["id"]] = {"status": "finished", "t_start": T0, "t_end": T0 + robot_end}
    for agent in (ROBOT, HUMAN):
        states[first_of(tasks, agent, 1)["id"]] = {"status": "running"}
    return states


def test_on_time_keeps_the_schedule(setup):
    props, goal, model, tasks = setup
    r = replan_run(goal, model, tasks, state_after_first_tasks(tasks, 0.5), t0=T0, now=T0 + 0.5, time_limit=0.2)
    assert not r.changed and r.moved == []
    assert r.makespan == pytest.approx(r.current_makespan)
    assert {t["id"] for t in r.tasks} == {t["id"] for t in tasks} - {first_of(tasks, a, k)["id"] for a in (ROBOT, HUMAN)
                                                                      for k in (0, 1)}


def test_a_slow_robot_hands_blue_cubes_to_the_human(setup):
    props, goal, model, tasks = setup
    states = state_after_first_tasks(tasks, 1.5)
    slow = {(ROBOT, "pick_blue_box"): 3.0}
    r = replan_run(goal, model, tasks, states, t0=T0, now=T0 + 1.5, corrections=slow, time_limit=0.3)
    kept = replan_run(goal, model, tasks, states, t0=T0, now=T0 + 1.5, corrections=slow, time_limit=0.3,
                      min_gain=1e9)
    assert r.changed and not kept.changed
    assert kept.makespan == pytest.approx(r.current_makespan)  # carrying on: the current schedule, corrected
    assert r.makespan < r.current_makespan - 1.0
    assert any(t["agent"] == HUMAN and t["name"] == "pick_blue_box" and t["id"] in r.moved for t in r.tasks)
    running = {tid for tid, s in states.items() if s["status"] == "running"}
    assert not running & {t["id"] for t in r.tasks}  # running tasks are not re-planned ...
    for tid in running:  # ... and their agent's next task starts after them
        agent = next(t["agent"] for t in tasks if t["id"] == tid)
        nxt = next(t for t in r.tasks if t["agent"] == agent)
        assert nxt["t_start_planned"] >= r.reference[tid][1] - 1e-6
    for t in r.tasks:  # chained places stay right after their pick, on the same agent
        if t["name"].startswith("place_blue_box") and t["precedence"][0] in {x["id"] for x in r.tasks}:
            pick = next(x for x in r.tasks if x["id"] == t["precedence"][0])
            assert pick["agent"] == t["agent"] and t["t_start_planned"] == pytest.approx(pick["t_end_planned"])


def test_a_place_whose_pick_finished_stays_with_that_agent_next(setup):
    props, goal, model, tasks = setup
    robot = [t for t in tasks if t["agent"] == ROBOT]
    pick = next(t for t in robot if t["name"] == "pick_blue_box")
    k = robot.index(pick)
    states = {t["id"]: {"status": "pending"} for t in tasks}
    t = T0
    for done in robot[: k + 1]:
        states[done["id"]] = {"status": "finished", "t_start": t, "t_end": t + 0.5}
        t += 0.5
    place = robot[k + 1]
    assert place["precedence"] == [pick["id"]]
    r = replan_run(goal, model, tasks, states, t0=T0, now=t, corrections={(ROBOT, "pick_blue_box"): 3.0},
                   time_limit=0.2, min_gain=-1.0)
    assert next(x for x in r.tasks if x["agent"] == ROBOT)["id"] == place["id"]
    assert next(x for x in r.tasks if x["id"] == place["id"])["agent"] == ROBOT


def test_bad_run_states_raise_with_a_reason(setup):
    props, goal, model, tasks = setup
    with pytest.raises(PlanningError, match="not in the plan"):
        replan_run(goal, model, tasks, {"ghost": {"status": "running"}}, t0=T0, now=T0)
    lean = CellModel.from_documents([d for d in duration_docs(MODEL) if d["name"] != "pick_white_box"])
    with pytest.raises(PlanningError, match="no allowed agent"):
        replan_run(goal, lean, tasks, {t["id"]: {"status": "pending"} for t in tasks}, t0=T0, now=T0)
    assert replan_run(goal, model, tasks, {t["id"]: {"status": "finished"} for t in tasks}, t0=T0, now=T0) is None


def test_tracker_threshold_cooldown_and_corrections(setup):
    props, goal, model, tasks = setup
    plan = {"recipe": "r", "tasks": tasks}
    tr = RunTracker("r", plan, goal, model, fraction=0.2, min_seconds=0.3, cooldown=2.0)
    first = first_of(tasks, ROBOT)
    assert tr.on_finished(first["id"], T0, T0 + 0.7) is None  # 0.2 s late: under the 0.3 s floor
    second = first_of(tasks, ROBOT, 1)
    s0, e0 = tr.reference[second["id"]]
    dev = tr.on_finished(second["id"], T0 + 0.7, T0 + 0.7 + 3 * (e0 - s0))
    assert dev is not None and dev.deviation > 0.3 and dev.task_id == second["id"]
    assert tr.due(dev.run_time)
    factors = tr.corrections.factors()
    assert factors[(ROBOT, second["name"])] == pytest.approx(3.0 if first["name"] != second["name"] else 2.2)
    states = {t["id"]: {"status": "finished" if t["id"] in (first["id"], second["id"]) else "pending"} for t in tasks}
    states[first["id"]].update(t_start=T0, t_end=T0 + 0.7)
    states[second["id"]].update(t_start=T0 + 0.7, t_end=T0 + 0.7 + 3 * (e0 - s0))
    r = replan_run(goal, model, tasks, states, t0=T0, now=states[second["id"]]["t_end"], corrections=factors,
                   time_limit=0.1)
    tr.apply(r)
    assert not tr.due(dev.run_time + 1.0) and tr.due(dev.run_time + 2.0)  # cooldown in run time
    assert all(tr.reference[k] == v for k, v in r.reference.items())  # the new prediction is what counts now
