"""The full mosaic-24 plan runs to the end with both agents moving; the geometry stays sound."""

from __future__ import annotations

import numpy as np

from sim._pybullet import p
from sim.plan import mosaic24_plan, run_plan


def test_mosaic24_completes_and_fills_both_release_areas(cell):
    events = run_plan(cell, mosaic24_plan(cell))
    assert len(events) == 24 and all(e.outcome == 1 for e in events)
    st = cell.state()
    by_area = {}
    for cid, c in st["cubes"].items():
        if c["where"] == "placed":
            agent = c["slot"].rsplit("_release_", 1)[0]
            by_area.setdefault(agent, []).append(cid.split("_")[0])
    assert sorted(by_area[cell.robot_name]) == ["blue"] * 2 + ["orange"] * 4
    assert sorted(by_area[cell.human_name]) == ["blue"] * 2 + ["white"] * 4
    # Each agent runs its tasks back to back: the next starts when the previous ends.
    for agent in cell.agents:
        mine = [e for e in events if e.agent == agent]
        assert all(abs(b.t_start - a.t_end) < 1e-9 for a, b in zip(mine, mine[1:]))
    assert 50.0 < cell.sim_time < 110.0


def test_robot_and_human_stay_above_the_table(cell):
    """Sample the whole plan: no robot link and no human part goes into the table top."""
    worst = {"robot": np.inf, "human": np.inf}
    scene = cell._scene  # internal handles: the table body is not public API
    c = {"physicsClientId": scene.client}

    def check(_cell):
        for pt in p.getClosestPoints(scene.robot.body, scene.table, 0.05, **c):
            worst["robot"] = min(worst["robot"], pt[8])
        for body in scene.human.part_bodies:
            for pt in p.getClosestPoints(body, scene.table, 0.05, **c):
                worst["human"] = min(worst["human"], pt[8])
        return False

    run_plan(cell, mosaic24_plan(cell), stop=check, poll=0.05)
    assert worst["robot"] > -0.002, worst
    assert worst["human"] > -0.002, worst


def test_a_task_waits_for_its_precedence_on_the_other_agent(cell):
    # The dispatcher's rule: the human's second pick starts only once the robot's first place has ended,
    # the human idle until then (its first pair is far shorter than the robot's).
    robot, human = cell.robot_name, cell.human_name
    plan = {robot: ["pick_orange_box", "place_orange_box", "pick_orange_box", "place_orange_box"],
            human: ["pick_white_box", "place_white_box", "pick_white_box", "place_white_box"]}
    # the robot's first place ends after the human's first pair, so the wait is real
    events = run_plan(cell, plan, waits={(human, 2): [(robot, 1)]})
    assert len(events) == 8 and all(e.outcome == 1 for e in events)
    robot_place = [e for e in events if e.agent == robot][1]
    human_tasks = [e for e in events if e.agent == human]
    assert human_tasks[2].t_start >= robot_place.t_end - 1e-9
    assert human_tasks[2].t_start - human_tasks[1].t_end > 0.5  # the human did wait
