"""Every task of the catalogue completes for each agent that can do it, with plausible durations,
the nearest free slot, and the cube bookkeeping right; bad requests get clear errors."""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np
import pytest

from sim import NoFreeSlotError, TaskNotAllowedError, UnknownAgentError, UnknownTaskError


def _placed_in(cell, agent):
    return sorted(c for c, v in cell.state()["cubes"].items()
                  if v["where"] == "placed" and v["slot"].startswith(agent))


def test_robot_task_cycle(cell, do_alone):
    r = cell.robot_name
    seq = ["pick_orange_box", "place_orange_box", "pick_blue_box", f"place_blue_box_{r}", "go_home", "end"]
    events = [do_alone(cell, r, t) for t in seq]
    assert [e.task for e in events] == seq
    assert all(e.outcome == 1 and e.agent == r for e in events)
    for e in events[:4]:
        assert 4.0 <= e.duration <= 8.0, e
        assert e.path_length > 0.1
        assert e.planning_time > 0
    pick_o, place_o, pick_b, place_b = events[:4]
    assert pick_o.cube.startswith("orange_") and place_o.cube == pick_o.cube
    assert place_o.slot.startswith(f"{r}_release_")
    assert pick_b.cube.startswith("blue_") and place_b.cube == pick_b.cube
    assert _placed_in(cell, r) == sorted([pick_o.cube, pick_b.cube])
    assert cell.holding(r) is None
    # go_home brings the robot back to the configured home joints.
    assert cell.state()["agents"][r]["joints"] == pytest.approx(list(cell.config.robot.home), abs=1e-6)


def test_human_task_cycle(cell, do_alone):
    h = cell.human_name
    seq = ["pick_white_box", "place_white_box", "pick_blue_box", f"place_blue_box_{h}", "go_home", "end"]
    events = [do_alone(cell, h, t) for t in seq]
    assert all(e.outcome == 1 and e.agent == h for e in events)
    for e in events[:4]:
        assert 3.0 <= e.duration <= 9.0, e  # one execution; the means are checked in test_experiment
        assert e.path_length > 0.1
    assert events[0].cube.startswith("white_") and events[2].cube.startswith("blue_")
    assert _placed_in(cell, h) == sorted([events[0].cube, events[2].cube])


def test_wait_task_lasts_its_duration(cell):
    for agent in cell.agents:
        cell.reset()
        other = cell.human_name if agent == cell.robot_name else cell.robot_name
        cell.set_idle(other)
        h = cell.start_task(agent, "wait", duration=1.5)
        (ev,) = cell.advance_until_event()
        assert ev.task_id == h.task_id and ev.type == "pause"
        assert ev.duration == pytest.approx(1.5)


def test_slot_is_nearest_free_and_moves_on(cell, do_alone):
    r = cell.robot_name
    first = do_alone(cell, r, "pick_blue_box").cube
    do_alone(cell, r, f"place_blue_box_{r}")
    second = do_alone(cell, r, "pick_blue_box").cube
    assert first != second
    # The human's nearest blue cube is on the human's side of the shared area.
    human_cube = do_alone(cell, cell.human_name, "pick_blue_box").cube
    pos = {c: v["position"] for c, v in cell.state()["cubes"].items()}
    assert human_cube not in (first, second)
    assert cell.state()["cubes"][human_cube]["holder"] == cell.human_name
    assert pos[first][0] > cell.config.cubes.blue.origin[0]


def test_both_agents_never_take_the_same_blue_cube(cell):
    r, h = cell.robot_name, cell.human_name
    rh = cell.start_task(r, "pick_blue_box")
    hh = cell.start_task(h, "pick_blue_box")
    assert rh.cube != hh.cube
    # As in a plan, the human's place follows its pick (a human idling with the cube in the
    # shared area would keep the robot stopped).
    while not rh.done:
        for ev in cell.advance_until_event():
            if ev.task_id == hh.task_id:
                assert cell.holding(h) == hh.cube
                cell.start_task(h, f"place_blue_box_{h}")
            elif ev.agent == h:
                cell.set_idle(h)
    assert rh.event.outcome == 1 and hh.event.outcome == 1
    assert cell.holding(r) == rh.cube


def test_errors_are_clear(cell, do_alone):
    r, h = cell.robot_name, cell.human_name
    with pytest.raises(UnknownTaskError, match="unknown task 'fly'"):
        cell.start_task(r, "fly")
    with pytest.raises(UnknownAgentError, match="unknown agent 'kuka'"):
        cell.start_task("kuka", "pick_orange_box")
    with pytest.raises(TaskNotAllowedError, match="cannot perform pick_white_box"):
        cell.start_task(r, "pick_white_box")
    with pytest.raises(TaskNotAllowedError, match="cannot perform pick_orange_box"):
        cell.start_task(h, "pick_orange_box")
    with pytest.raises(TaskNotAllowedError, match="holds no cube"):
        cell.start_task(r, "place_orange_box")
    with pytest.raises(TaskNotAllowedError, match="needs a positive finite duration"):
        cell.start_task(r, "wait")
    with pytest.raises(TaskNotAllowedError, match="only the 'wait' task takes a duration"):
        cell.start_task(r, "go_home", duration=2.0)
    do_alone(cell, r, "pick_orange_box")
    with pytest.raises(TaskNotAllowedError, match="already holds orange_"):
        cell.start_task(r, "pick_blue_box")
    with pytest.raises(TaskNotAllowedError, match="places a blue cube but .* holds orange_"):
        cell.start_task(r, f"place_blue_box_{r}")
    cell.start_task(r, "place_orange_box")
    with pytest.raises(TaskNotAllowedError, match="already executing place_orange_box"):
        cell.start_task(r, "go_home")
    with pytest.raises(TaskNotAllowedError, match="cancel it"):
        cell.set_idle(r)


def test_no_free_cube_left(cell, do_alone):
    r = cell.robot_name
    for _ in range(6):
        do_alone(cell, r, "pick_orange_box")
        do_alone(cell, r, "place_orange_box")
    with pytest.raises(NoFreeSlotError, match="no free orange cube"):
        cell.start_task(r, "pick_orange_box")
    assert cell.state()["free_cubes"]["orange"] == 0
    assert cell.state()["free_release_slots"][r] == cell.config.release_areas[r].count - 6


def test_cancel_keeps_grasped_cube_and_frees_reservation(cell):
    r = cell.robot_name
    cell.set_idle(cell.human_name)
    h = cell.start_task(r, "pick_orange_box")
    cell.advance_until_event(max_sim_time=1.0)
    ev = cell.cancel(r)
    assert ev.outcome == 0 and ev.reason == "cancelled" and h.done
    assert cell.status(r) == "undetermined"
    assert cell.holding(r) is None
    assert cell.state()["cubes"][h.cube]["reserved_by"] is None
    assert cell.state()["free_cubes"]["orange"] == 6


def test_timeout_ends_task_with_outcome_0():
    from sim import Cell, load_config

    cfg = load_config()
    cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"task_timeout": 4.0})})
    with Cell(config=cfg, seed=0) as cell:
        blue = cell.state()["cubes"]["blue_6"]["position"]
        cell.pose_robot(cell.robot_ik((blue[0], blue[1], blue[2] + 0.13)))
        cell.pose_human((blue[0] - 0.15, blue[1] - 0.1, blue[2] + 0.13))  # red: the robot cannot move
        cell.set_idle(cell.human_name)
        h = cell.start_task(cell.robot_name, "pick_blue_box")
        (ev,) = cell.advance_until_event()
        assert ev.task_id == h.task_id
        assert ev.outcome == 0 and ev.reason == "timeout"
        assert ev.duration == pytest.approx(4.0, abs=0.02)
        assert cell.state()["free_cubes"]["blue"] == 6


@contextmanager
def _failed_grasp(part: str, task: str):
    """A cell whose `part` ("robot" or "human") always fails to grasp, after it tried `task`
    with the other agent idle: (cell, handle, config)."""
    from sim import Cell, load_config

    cfg = load_config()
    cfg = cfg.model_copy(update={part: getattr(cfg, part).model_copy(update={"failure_probability": 1.0})})
    with Cell(config=cfg, seed=0) as cell:
        agent = cell.robot_name if part == "robot" else cell.human_name
        cell.set_idle(cell.human_name if part == "robot" else cell.robot_name)
        h = cell.start_task(agent, task)
        while not h.done:
            cell.advance_until_event()
        yield cell, h, cfg


def test_grasp_failure_probability():
    with _failed_grasp("robot", "pick_orange_box") as (cell, h, _):
        assert h.event.outcome == 0 and h.event.reason == "grasp failed"
        assert cell.holding(cell.robot_name) is None
        assert cell.state()["cubes"][h.cube]["where"] == "table"


def _hand(cell):
    return np.array(cell.hand_position())


def test_human_pick_ends_holding_the_cube_lifted_where_it_was_grasped(cell, do_alone):
    h, hc, s = cell.human_name, cell.config.human, cell.config.cube_size
    ev = do_alone(cell, h, "pick_blue_box")
    cube = cell.state()["cubes"][ev.cube]
    home = np.array(cell._scene.stock.cubes[ev.cube].home)  # the cube's table slot
    grasp = home + [0.0, 0.0, s / 2 + hc.hand_radius]
    assert _hand(cell) == pytest.approx(grasp + [0.0, 0.0, hc.pick_lift], abs=1e-6)
    assert cell.holding(h) == ev.cube and cube["where"] == "held"
    # The cube hangs under the hand, lifted off its slot; the human is not back at rest.
    assert np.array(cube["position"]) == pytest.approx(home + [0.0, 0.0, hc.pick_lift], abs=1e-6)
    st = cell.state()["agents"][h]
    assert st["hip_x"] > hc.home_x + 0.3 and st["lean"] > 0.0


def test_human_place_starts_where_the_pick_left_the_hand_and_ends_at_rest(cell, do_alone):
    h, hc = cell.human_name, cell.config.human
    do_alone(cell, h, "pick_blue_box")
    start = _hand(cell)
    cell.set_idle(cell.robot_name)
    handle = cell.start_task(h, f"place_blue_box_{h}")
    slot = np.array(next(sl.pos for sl in cell._scene.stock.slots[h] if sl.id == handle.slot))
    path = [start]
    while not handle.done:
        cell.advance_until_event(max_sim_time=0.05)
        path.append(_hand(cell))
    path = np.array(path)
    # No jump to rest: the motion is continuous from the pick's end (10 ms steps, hand < 3 m/s).
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).max() < 0.15
    assert path[1] == pytest.approx(start, abs=1e-9)  # reaction time: the hand still holds there
    # It reached down to the release slot, then withdrew to rest.
    top = slot + [0.0, 0.0, cell.config.cube_size / 2 + hc.hand_radius]
    assert np.linalg.norm(path - top, axis=1).min() < 0.01
    assert path[-1] == pytest.approx(np.array(hc.rest_hand), abs=1e-6)
    assert cell.holding(h) is None
    assert cell.state()["cubes"][handle.cube]["slot"] == handle.slot
    # Path length: pick end -> slot -> rest, at least the straight distances.
    ev = handle.event
    assert ev.path_length >= np.linalg.norm(top - start) + np.linalg.norm(np.array(hc.rest_hand) - top) - 1e-6


def test_human_go_home_carries_a_held_cube_to_rest(cell, do_alone):
    h, hc = cell.human_name, cell.config.human
    ev = do_alone(cell, h, "pick_white_box")
    do_alone(cell, h, "go_home")
    assert _hand(cell) == pytest.approx(np.array(hc.rest_hand), abs=1e-6)
    assert cell.holding(h) == ev.cube
    pos = np.array(cell.state()["cubes"][ev.cube]["position"])
    assert pos[:2] == pytest.approx(np.array(hc.rest_hand[:2]), abs=1e-6)


def test_failed_human_grasp_withdraws_the_empty_hand():
    with _failed_grasp("human", "pick_blue_box") as (cell, h, cfg):
        assert h.event.outcome == 0 and h.event.reason == "grasp failed"
        assert cell.holding(cell.human_name) is None
        assert _hand(cell) == pytest.approx(np.array(cfg.human.rest_hand), abs=1e-6)


def test_robot_place_starts_where_its_pick_ended(cell, do_alone):
    r, rc = cell.robot_name, cell.config.robot
    ev = do_alone(cell, r, "pick_blue_box")
    home = np.array(cell._scene.stock.cubes[ev.cube].home)
    tcp = np.array(cell.tcp_position())
    assert tcp == pytest.approx(home + [0.0, 0.0, rc.grasp_offset + rc.approach_height], abs=3e-3)
    q_end = np.array(cell.state()["agents"][r]["joints"])
    cell.set_idle(cell.human_name)
    handle = cell.start_task(r, f"place_blue_box_{r}")
    cell.advance_until_event(max_sim_time=0.05)  # still planning: nothing moved
    assert np.array(cell.state()["agents"][r]["joints"]) == pytest.approx(q_end, abs=1e-12)
    prev, biggest = q_end, 0.0
    while not handle.done:
        cell.advance_until_event(max_sim_time=0.01)
        q = np.array(cell.state()["agents"][r]["joints"])
        biggest, prev = max(biggest, float(np.abs(q - prev).max())), q
    assert biggest < 0.05  # continuous joint motion, no jump at the start
