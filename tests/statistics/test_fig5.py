"""The Fig. 5 rule that `python -m sim experiment-check` and `hrc experiment learn` both apply."""
from __future__ import annotations

from services.statistics import fig5_violations, synergy_matrix

COLS = ["pick_blue_box", "place_blue_box_human_right_arm", "pick_white_box", "place_white_box"]


def matrix(rows: dict[str, list[float | None]]) -> dict:
    docs = [{"agent": "ur5_on_guide", "concurrent_agent": "human_right_arm", "agent_skill": r,
             "concurrent_skill": c, "synergy": s} for r, values in rows.items() for c, s in zip(COLS, values)
            if s is not None]
    return synergy_matrix(docs, "ur5_on_guide", "human_right_arm", rows=list(rows), cols=COLS)


def test_one_blue_task_slowing_each_robot_task_is_enough():
    assert fig5_violations(matrix({"pick_orange_box": [0.98, 1.4, 1.0, 1.05],
                                   "place_orange_box": [2.3, 1.2, 0.97, 1.01]})) == []


def test_each_kind_of_violation_is_named():
    problems = fig5_violations(matrix({"pick_orange_box": [0.98, 1.0, 1.0, 1.0],      # no blue slows it
                                       "place_orange_box": [2.3, 1.2, 1.2, None]}))  # white slows; never seen
    assert problems == [
        "robot pick_orange_box while the human handles blue: s = 0.980 (pick_blue_box), "
        "1.000 (place_blue_box_human_right_arm), expected one > 1",
        "robot place_orange_box while the human does pick_white_box: s = 1.200, expected <= 1.05",
        "no synergy for robot place_orange_box while the human does place_white_box (never concurrent)",
    ]


def test_no_blue_column_at_all_cannot_confirm_it():
    m = synergy_matrix([{"agent": "ur5_on_guide", "concurrent_agent": "human_right_arm", "agent_skill": "pick_orange_box",
                         "concurrent_skill": "pick_white_box", "synergy": 1.0}], "ur5_on_guide", "human_right_arm")
    assert fig5_violations(m) == ["no synergy of the robot while the human handles blue (never concurrent)"]
