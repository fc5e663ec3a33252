"""Evaluator: hand-checkable coupled durations, ordering, deadlocks, and the authors' plans."""
from __future__ import annotations

import pytest

from planner.planner_testlib import HUMAN, ROBOT, toy_model
from services.planner import Plan, PlannedTask, PlanningError, evaluate_plan, load_plan


def plan(*rows) -> Plan:
    """rows: (id, name, agent, precedence...)"""
    return Plan(tasks=[PlannedTask(id=r[0], name=r[1], agent=r[2], precedence=tuple(r[3:])) for r in rows])


def test_two_overlapping_tasks_slowdown():
    # Robot task a (10 s alone) runs at rate 1/2 while the human does b (4 s, unaffected):
    # after 4 s a has done 2 s of work, the other 8 s alone: a ends at 12 = 10 + (1 - 1/2) * 4.
    m = toy_model({(ROBOT, "a"): 10.0, (HUMAN, "b"): 4.0}, {(ROBOT, "a", HUMAN, "b"): 2.0})
    ev = evaluate_plan(plan(("a1", "a", ROBOT), ("b1", "b", HUMAN)), m)
    assert ev.t_end["b1"] == pytest.approx(4.0)
    assert ev.t_end["a1"] == pytest.approx(12.0)
    assert ev.makespan == pytest.approx(12.0)


def test_two_overlapping_tasks_speedup():
    # s = 0.5: a progresses twice as fast while b runs: 8 s of work in 4 s, then 2 s alone -> 6 s.
    m = toy_model({(ROBOT, "a"): 10.0, (HUMAN, "b"): 4.0}, {(ROBOT, "a", HUMAN, "b"): 0.5})
    ev = evaluate_plan(plan(("a1", "a", ROBOT), ("b1", "b", HUMAN)), m)
    assert ev.t_end["a1"] == pytest.approx(6.0)


def test_mutual_coupling():
    # a: 10 s, s=2 while b; b: 3 s, s=1.5 while a. b runs at 2/3 -> ends at 4.5; a has done 2.25 by then,
    # 7.75 left alone -> ends at 12.25.
    m = toy_model({(ROBOT, "a"): 10.0, (HUMAN, "b"): 3.0},
                  {(ROBOT, "a", HUMAN, "b"): 2.0, (HUMAN, "b", ROBOT, "a"): 1.5})
    ev = evaluate_plan(plan(("a1", "a", ROBOT), ("b1", "b", HUMAN)), m)
    assert ev.t_end["b1"] == pytest.approx(4.5)
    assert ev.t_end["a1"] == pytest.approx(12.25)


def test_unknown_pair_has_no_effect_and_same_agent_runs_in_list_order():
    m = toy_model({(ROBOT, "a"): 10.0, (HUMAN, "b"): 4.0, (HUMAN, "c"): 1.0}, {(ROBOT, "a", HUMAN, "b"): 2.0})
    # human: c then b. a overlaps c (no coefficient: rate 1) for 1 s, then b for 4 s at rate 1/2:
    # work by t=5 is 1 + 2 = 3, 7 left -> a ends at 12; b runs 1..5.
    ev = evaluate_plan(plan(("c1", "c", HUMAN), ("a1", "a", ROBOT), ("b1", "b", HUMAN)), m)
    assert (ev.t_start["c1"], ev.t_end["c1"]) == pytest.approx((0.0, 1.0))
    assert (ev.t_start["b1"], ev.t_end["b1"]) == pytest.approx((1.0, 5.0))
    assert ev.t_end["a1"] == pytest.approx(12.0)


def test_cross_agent_precedence_serialises():
    m = toy_model({(ROBOT, "a"): 10.0, (HUMAN, "b"): 4.0}, {(ROBOT, "a", HUMAN, "b"): 2.0})
    ev = evaluate_plan(plan(("a1", "a", ROBOT), ("b1", "b", HUMAN, "a1")), m)
    assert ev.t_start["b1"] == pytest.approx(10.0)
    assert ev.makespan == pytest.approx(14.0)


def test_hold_to_planned():
    m = toy_model({(ROBOT, "a"): 10.0, (HUMAN, "b"): 4.0}, {(ROBOT, "a", HUMAN, "b"): 2.0})
    p = Plan(tasks=[PlannedTask("a1", "a", ROBOT), PlannedTask("b1", "b", HUMAN, t_start_planned=8.0)])
    ev = evaluate_plan(p, m, hold_to_planned=True)
    # a alone until 8 (8 s of work), then at 1/2 next to b: 2 s of work take 4 s -> 12.
    assert ev.t_start["b1"] == pytest.approx(8.0)
    assert ev.t_end["a1"] == pytest.approx(12.0)
    assert evaluate_plan(p, m).t_start["b1"] == 0.0


def test_deadlock_and_missing_duration_raise():
    m = toy_model({(ROBOT, "a"): 1.0, (HUMAN, "b"): 1.0})
    with pytest.raises(PlanningError, match="deadlocks: .*a1 waits for b1"):
        evaluate_plan(plan(("a1", "a", ROBOT, "b1"), ("b1", "b", HUMAN, "a1")), m)
    with pytest.raises(PlanningError, match="deadlocks"):  # same agent, listed before its precedence
        evaluate_plan(plan(("a1", "a", ROBOT, "a2"), ("a2", "a", ROBOT)), m)
    with pytest.raises(PlanningError, match="no expected duration for task 'zz'"):
        evaluate_plan(plan(("z1", "zz", ROBOT)), m)


def _check_rate_law(p: Plan, ev, model):
    """Every task's evaluated duration satisfies d_i = d̂_i + Σ_j (1 - 1/s_ij) o_ij."""
    for t in p.tasks:
        extra = 0.0
        for o in p.tasks:
            if o.agent == t.agent:
                continue
            ov = max(0.0, min(ev.t_end[t.id], ev.t_end[o.id]) - max(ev.t_start[t.id], ev.t_start[o.id]))
            extra += model.slowdown(t.agent, t.name, o.agent, o.name) * ov
        d = ev.t_end[t.id] - ev.t_start[t.id]
        assert d == pytest.approx(model.expected_duration(t.agent, t.name) + extra, abs=1e-6), t.id


@pytest.mark.parametrize("name", ["baseline", "synergistic_ha_relaxed", "synergistic_ha_complete"])
def test_authors_solutions(data_dir, mosaic_goal, authors_model, name):
    p = load_plan(data_dir / "solutions" / f"{name}.yaml", goal=mosaic_goal)
    # Without coupling the robot's 12 tasks run back to back: the sum of its expected durations.
    robot_work = sum(authors_model.expected_duration(t.agent, t.name) for t in p.tasks if t.agent == "ur5_on_guide")
    assert evaluate_plan(p, authors_model.without_synergies()).makespan == pytest.approx(robot_work)
    ev = evaluate_plan(p, authors_model)
    _check_rate_law(p, ev, authors_model)
    print(f"{name}: predicted makespan {ev.makespan:.3f} s (planned {max(t.t_end_planned for t in p.tasks):.2f} s)")


def test_phases_of_the_cell_model():
    # Robot a (4 s alone, split at 2 s) slowed 2x by human b only while both are past their splits;
    # b: 4 s, split 1 s, unaffected. Both start at 0: a runs at 1 until 2 s (b is past its split from
    # 1 s but a is not), then at 1/2 while b runs (to 4 s: 1 s more work), then 1 s alone -> 5 s.
    m = toy_model({(ROBOT, "a"): 4.0, (HUMAN, "b"): 4.0}, {(ROBOT, "a", HUMAN, "b"): 1.41})
    m.phase_split = {(ROBOT, "a"): 2.0, (HUMAN, "b"): 1.0}
    m.phases = {(ROBOT, "a", HUMAN, "b"): (1.0, 1.0, 1.0, 2.0)}
    ev = evaluate_plan(plan(("a1", "a", ROBOT), ("b1", "b", HUMAN)), m)
    assert ev.t_end["b1"] == pytest.approx(4.0)
    assert ev.t_end["a1"] == pytest.approx(5.0)
    # b starting after a ended: no phase pair meets, no slowdown
    ev = evaluate_plan(plan(("a1", "a", ROBOT), ("b1", "b", HUMAN, "a1")), m)
    assert ev.t_end["a1"] == pytest.approx(4.0) and ev.t_end["b1"] == pytest.approx(8.0)
    # only the first phases meet (a before its split, b likewise): the (before, before) value applies
    m.phases = {(ROBOT, "a", HUMAN, "b"): (3.0, 1.0, 1.0, 1.0)}
    ev = evaluate_plan(plan(("a1", "a", ROBOT), ("b1", "b", HUMAN)), m)
    # 0-1 s: both early, a at 1/3 (1/3 s of work); 1-2 s: b late, a early: rate 1 (4/3); 2-4 s: a late: 1 (10/3);
    # then alone: 2/3 s more -> 4.667 s
    assert ev.t_end["a1"] == pytest.approx(4.0 + 2.0 / 3.0)
