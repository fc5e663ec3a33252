"""The paper's experiment in simulation: random plans respecting the agents' domains and
pick-before-place, executed, synergies fitted by the statistics library, and the Fig. 5 claim
(every robot task s > 1 while the human picks or places blue, at least one of the two, and
s <= 1.05 while it handles white; services/statistics/fig5.py says why not both)"""

from __future__ import annotations

import numpy as np
import pytest

from sim.experiment import experiment_check, format_report, random_plan, run_experiment


def test_random_plans_respect_domains_and_pick_before_place(shared_cell):
    rng = np.random.default_rng(3)
    r, h = shared_cell.robot_name, shared_cell.human_name
    orders = set()
    for _ in range(20):
        plan = random_plan(shared_cell, rng)
        for agent, tasks in plan.items():
            assert len(tasks) == 12
            assert all(agent in shared_cell.tasks[t].agents for t in tasks)
            picks, places = tasks[0::2], tasks[1::2]
            assert all(shared_cell.tasks[t].type == "pick" for t in picks)
            for pick, place in zip(picks, places):  # each place right after its pick, same colour
                assert shared_cell.tasks[place].type == "place"
                assert shared_cell.tasks[pick].color == shared_cell.tasks[place].color
        colours = lambda agent: sorted(shared_cell.tasks[t].color for t in plan[agent][0::2])  # noqa: E731
        assert colours(r) == ["blue"] * 2 + ["orange"] * 4
        assert colours(h) == ["blue"] * 2 + ["white"] * 4
        orders.add(tuple(plan[r]))
    assert len(orders) > 5  # the order really is random


@pytest.fixture(scope="module")
def report():
    return experiment_check(plans=20, seed=0)


def test_experiment_reproduces_fig5(report):
    assert report.passed, format_report(report)
    m = report.robot_matrix
    assert m["cols"] == ["pick_blue_box", "place_blue_box_human_right_arm", "pick_white_box", "place_white_box"]
    for i, row in enumerate(m["synergy"]):
        assert max(row[0], row[1]) > 1.0, m["rows"][i]
        assert row[2] <= 1.05 and row[3] <= 1.05, m["rows"][i]
    assert "check passed" in format_report(report)
    # where the robot works at its mosaic beside the shared area, both human blue tasks slow it
    for name in ("place_orange_box", "place_blue_box_ur5_on_guide"):
        row = m["synergy"][m["rows"].index(name)]
        assert row[0] > 1.0 and row[1] > 1.0, name


def test_experiment_results_are_complete_task_results(report):
    assert len(report.results) == 20 * 24
    assert all(d["outcome"] == 1 for d in report.results)
    assert len({d["recipe"] for d in report.results}) == 20
    for d in report.results[:24]:
        assert {"name", "agent", "outcome", "recipe", "t_start", "t_end", "duration_real"} <= set(d)
    # Durations stay near the range of the authors' data (their means are 4.2 to 7.9 s); the
    # paper's mean duration includes the executions slowed by the other agent (a human creeping
    # next to the robot's mosaic, a robot stopped by a human in the shared area).
    for d in report.task_durations:
        assert 4.0 <= d["expected_duration"] <= 12.0, d
    # Recipes run one after the other on one clock.
    ends = {}
    for d in report.results:
        lo, hi = ends.get(d["recipe"], (np.inf, -np.inf))
        ends[d["recipe"]] = (min(lo, d["t_start"]), max(hi, d["t_end"]))
    spans = sorted(ends.values())
    assert all(a[1] <= b[0] + 1e-9 for a, b in zip(spans, spans[1:]))


def test_bad_plan_count():
    with pytest.raises(ValueError, match="plans must be >= 1"):
        run_experiment(0)
