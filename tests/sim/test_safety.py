"""Speed and separation monitoring: the zone and speed scale come from the human-robot distance,
and the robot's progress is scaled by it."""

from __future__ import annotations

import numpy as np
import pytest

from sim import ZONE_GREEN, ZONE_ORANGE, ZONE_RED


def _robot_over_blue(cell):
    """Robot parked with its TCP 12 cm above cube blue_6; returns that TCP position."""
    blue = cell.state()["cubes"]["blue_6"]["position"]
    tcp = (blue[0], blue[1], blue[2] + 0.13)
    cell.pose_robot(cell.robot_ik(tcp))
    return np.array(cell.tcp_position())


def test_zone_red_orange_green_from_hand_position(cell):
    s = cell.config.safety
    tcp = _robot_over_blue(cell)
    # Hand about 0.7 m away along the table: orange area.
    assert cell.pose_human((tcp[0] - 0.7, tcp[1] - 0.2, tcp[2])) == ZONE_ORANGE
    assert s.red_distance <= cell.min_distance() < s.orange_distance
    assert cell.speed_scale == pytest.approx(s.orange_scale)
    # Hand 15 cm to the human's side of the TCP: inside the red area.
    assert cell.pose_human((tcp[0] - 0.15, tcp[1] - 0.1, tcp[2])) == ZONE_RED
    assert cell.min_distance() < s.red_distance
    assert cell.speed_scale == 0.0
    # Human back at the white cubes: far away; nominal speed once the restart delay has passed.
    assert cell.pose_human((0.3, -0.1, 0.85)) == ZONE_GREEN
    assert cell.min_distance() >= s.orange_distance
    assert s.resume_delay > 0 and cell.speed_scale == 0.0
    cell.set_idle(cell.robot_name)
    cell.set_idle(cell.human_name)
    cell.advance_until_event(max_sim_time=s.resume_delay - 0.05)
    assert cell.speed_scale == 0.0
    cell.advance_until_event(max_sim_time=0.1)
    assert cell.speed_scale == 1.0


def test_zone_boundaries_follow_config_thresholds(cell):
    """Sweep the hand toward the robot: every reading must match the configured thresholds."""
    s = cell.config.safety
    tcp = _robot_over_blue(cell)
    seen = set()
    for dx in np.linspace(1.2, 0.1, 23):
        zone = cell.pose_human((tcp[0] - dx, tcp[1] - 0.1, tcp[2]))
        d = cell.min_distance()
        expected = ZONE_RED if d < s.red_distance else ZONE_ORANGE if d < s.orange_distance else ZONE_GREEN
        assert zone == expected, (dx, d)
        seen.add(zone)
    assert seen == {ZONE_RED, ZONE_ORANGE, ZONE_GREEN}


def test_robot_stops_in_red_and_resumes(cell, finish):
    tcp = _robot_over_blue(cell)
    cell.pose_human((tcp[0] - 0.15, tcp[1] - 0.1, tcp[2]))
    assert cell.zone == ZONE_RED
    cell.set_idle(cell.human_name)
    handle = cell.start_task(cell.robot_name, "pick_blue_box")
    q0 = np.array(cell.state()["agents"][cell.robot_name]["joints"])
    assert cell.advance_until_event(max_sim_time=3.0) == []
    q1 = np.array(cell.state()["agents"][cell.robot_name]["joints"])
    assert np.allclose(q0, q1), "robot moved while the human was in the red area"
    cell.pose_human((0.3, -0.1, 0.85))  # the human withdraws
    ev = finish(cell, handle)
    assert ev.outcome == 1
    assert ev.duration >= 3.0 + cell.config.safety.resume_delay + 2.0


def test_orange_zone_scales_progress(cell):
    """In the orange area the robot advances along its trajectory at `orange_scale` of its speed:
    after planning plus T/scale seconds it is where it is after planning plus T seconds at nominal
    speed."""
    def joints_after(hand, moving_time):
        cell.reset(seed=0)
        _robot_over_blue(cell)
        cell.pose_human(hand)
        cell.set_idle(cell.human_name)
        handle = cell.start_task(cell.robot_name, "go_home")  # moves away from the shared area
        zones = set()
        steps = round((handle.planning_time + moving_time) / cell.dt)
        for _ in range(steps):
            assert cell.advance_until_event(max_sim_time=cell.dt) == []
            zones.add(cell.zone)
        return np.array(cell.state()["agents"][cell.robot_name]["joints"]), zones

    q_start = np.array(cell.robot_ik(np.array(cell.state()["cubes"]["blue_6"]["position"]) + [0, 0, 0.13]))
    q_green, z_green = joints_after((0.3, -0.1, 0.85), 0.5)
    q_orange, z_orange = joints_after((1.05, -0.2, 0.95), 0.5 / cell.config.safety.orange_scale)
    assert z_green == {ZONE_GREEN} and z_orange == {ZONE_ORANGE}
    moved = np.linalg.norm(q_green - q_start)
    assert moved > 0.02
    assert np.linalg.norm(q_orange - q_green) < 0.05 * moved


def test_white_cubes_do_not_slow_robot_blue_pick(cell, finish):
    """The human working at the white cubes stays out of the orange area while the robot picks blue."""
    cell.set_idle(cell.human_name)
    alone = finish(cell, cell.start_task(cell.robot_name, "pick_blue_box")).duration
    cell.reset(seed=0)
    rh = cell.start_task(cell.robot_name, "pick_blue_box")
    cell.start_task(cell.human_name, "pick_white_box")
    zones = set()
    while not rh.done:
        for ev in cell.advance_until_event(max_sim_time=0.05):
            if ev.agent == cell.human_name:
                cell.set_idle(cell.human_name)
        zones.add(cell.zone)
    assert zones == {ZONE_GREEN}
    assert rh.event.duration == pytest.approx(alone, abs=0.02)


def test_optional_human_caution_slows_the_human_near_the_robot():
    from sim import Cell, load_config

    def human_pick_blue(caution):
        cfg = load_config()
        cfg = cfg.model_copy(update={"human": cfg.human.model_copy(
            update={"caution": cfg.human.caution.model_copy(update=caution)})})
        with Cell(config=cfg, seed=0) as cell:
            cell.start_task(cell.robot_name, "pick_blue_box")
            hh = cell.start_task(cell.human_name, "pick_blue_box")
            while not hh.done:
                for ev in cell.advance_until_event():
                    if ev.agent == cell.robot_name:
                        cell.set_idle(cell.robot_name)
            return hh.event.duration

    ignoring = human_pick_blue({"red": 1.0, "orange": 1.0})
    assert human_pick_blue({"red": 0.5, "orange": 0.7}) > ignoring + 0.3
    assert human_pick_blue({}) > human_pick_blue({"red": 0.5, "orange": 0.7})  # the packaged 0.15 / 0.5


def test_culled_distance_equals_exhaustive_query(cell):
    """The bounding-sphere culling never changes the measured distance: sample a concurrent run."""
    from sim.plan import mosaic24_plan, run_plan

    diffs = []

    def check(c):
        for cutoff in (c.config.safety.orange_distance, 5.0):
            diffs.append(abs(c._safety.distance(cutoff) - c._safety.distance_exhaustive(cutoff)))
        return False

    plan = {a: seq[:6] for a, seq in mosaic24_plan(cell).items()}
    run_plan(cell, plan, stop=check, poll=0.1)
    assert len(diffs) > 200
    assert max(diffs) < 1e-9


def test_human_place_of_blue_starts_next_to_the_robot_and_passes_through_the_zones(cell, do_alone):
    """A human place of a blue cube starts where the pick left the hand, in the shared area next
    to the robot (red), and carries the cube out through orange to green."""
    r, h = cell.robot_name, cell.human_name
    do_alone(cell, r, "pick_blue_box")  # the robot waits above the blue cubes holding one
    do_alone(cell, h, "pick_blue_box")
    assert cell.zone == ZONE_RED
    cell.set_idle(r)
    handle = cell.start_task(h, f"place_blue_box_{h}")
    zones = []
    while not handle.done:
        cell.advance_until_event(max_sim_time=0.02)
        if not zones or zones[-1] != cell.zone:
            zones.append(cell.zone)
    assert zones == [ZONE_RED, ZONE_ORANGE, ZONE_GREEN]


def test_human_holding_a_blue_cube_in_the_shared_area_blocks_the_robot(cell, do_alone):
    """After its pick the human stays where it grasped: a robot task next to it cannot progress
    until the human carries the cube away."""
    r, h = cell.robot_name, cell.human_name
    do_alone(cell, r, "pick_blue_box")
    do_alone(cell, h, "pick_blue_box")
    cell.set_idle(h)
    handle = cell.start_task(r, f"place_blue_box_{r}")
    q0 = np.array(cell.state()["agents"][r]["joints"])
    assert cell.advance_until_event(max_sim_time=3.0) == []
    assert np.array(cell.state()["agents"][r]["joints"]) == pytest.approx(q0, abs=1e-12)
    cell.cancel(r)
    assert handle.event.reason == "cancelled"
