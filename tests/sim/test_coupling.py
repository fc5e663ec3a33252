"""The slowdown emerges from geometry: the human picking or placing a blue cube (in the shared
area, next to the robot's mosaic) slows every robot task that works at the mosaic or in the shared
area, and pick_orange (which leaves the mosaic for the far end of the axis) at least while the
human places blue; the human at the white cubes slows none.
(Reduced repetitions; the full 20-run table is `python -m sim coupling`.)"""

from __future__ import annotations

import pytest

from sim.coupling import format_table, measure_coupling, ratios

BLUE = ("pick_blue_box", "place_blue_box_human_right_arm")
WHITE = ("pick_white_box", "place_white_box")
NEAR_SHARED = ("place_orange_box", "pick_blue_box", "place_blue_box_ur5_on_guide")  # end at the mosaic / in the shared area
ROBOT = ("pick_orange_box", *NEAR_SHARED)


@pytest.fixture(scope="module")
def coupling_rows():
    return measure_coupling(repetitions=3, seed=0)


def test_blue_human_tasks_slow_every_robot_task(coupling_rows):
    ratio = ratios(coupling_rows)
    table = format_table(coupling_rows)
    for ht in BLUE:
        for rt in NEAR_SHARED:
            assert ratio[(rt, ht)] > 1.05, table
    for rt in ROBOT:
        assert max(ratio[(rt, ht)] for ht in BLUE) >= 1.3, table
    # which task overlaps matters: fetching orange at the far end is hardly slowed by a blue pick,
    # putting it down at the mosaic is (the authors' data: 1.03 against 2.34)
    assert ratio[("place_orange_box", "pick_blue_box")] > ratio[("pick_orange_box", "pick_blue_box")] + 0.5, table


def test_white_human_tasks_do_not_slow_the_robot(coupling_rows):
    ratio = ratios(coupling_rows)
    for ht in WHITE:
        for rt in ROBOT:
            assert abs(ratio[(rt, ht)] - 1.0) <= 0.05, format_table(coupling_rows)


def test_the_human_task_overlaps_most_of_the_robot_task(coupling_rows):
    for row in coupling_rows:
        if row.human_task is None:
            assert row.overlap == (0.0,) * len(row.durations) and row.human_durations == ()
            continue
        assert len(row.human_durations) == len(row.durations)
        assert min(row.overlap) > 0.4, row
        if row.human_task != "pick_blue_box":  # that one stretches the robot task to twice its length
            assert sum(row.overlap) / len(row.overlap) > 0.6, row


def test_table_lists_every_condition(coupling_rows):
    table = format_table(coupling_rows)
    assert "human idle" in table and "x1." in table
    for ht in (*BLUE, *WHITE):
        assert ht.replace("_human_right_arm", "_human") in table


def test_bad_condition_is_rejected():
    with pytest.raises(ValueError, match="not a pick or place task"):
        measure_coupling(1, human_tasks=("pick_orange_box",))
    with pytest.raises(ValueError, match="repetitions"):
        measure_coupling(0)

