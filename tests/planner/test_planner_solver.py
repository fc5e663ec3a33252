"""Solver: constraints respected, known optima on hand-made goals, mosaic-24 against the authors' plans."""
from __future__ import annotations

import pytest

from planner.planner_testlib import HUMAN, ROBOT, toy_model, toy_properties
from services.planner import PlanningError, evaluate_plan, goal_from_dict, load_plan, solve_goal

R, H = "ur5_on_guide", "human_right_arm"


def _times(plan):
    return {t.id: (t.t_start_planned, t.t_end_planned) for t in plan.tasks}


def _assert_valid(plan, goal, model):
    """Assignment allowed, precedences and directly-after honoured, one task at a time per agent,
    planned times = the evaluator's ASAP prediction of the emitted plan."""
    times = _times(plan)
    by_id = {t.id: t for t in plan.tasks}
    assert sorted(by_id) == sorted(t.id for t in goal.tasks)
    starts = [t.t_start_planned for t in plan.tasks]
    assert starts == sorted(starts), "tasks must be listed by planned start"
    for gt in goal.tasks:
        pt = by_id[gt.id]
        assert gt.options.get(pt.agent) == pt.name
        for p in gt.precedence:
            assert p in pt.precedence
            assert times[p][1] <= times[gt.id][0] + 1e-9
        if gt.directly_after:
            # the place is the agent's next task after its pick, and starts at the pick's end unless it
            # must wait for another agent (a not-neighbouring separation or a goal precedence)
            pick = by_id[gt.directly_after]
            assert pick.agent == pt.agent
            mine = [t.id for t in plan.tasks if t.agent == pt.agent]
            assert mine.index(gt.id) == mine.index(pick.id) + 1
            if all(by_id[p].agent == pt.agent for p in pt.precedence):
                assert times[gt.id][0] == pytest.approx(times[pick.id][1])
    for agent in {t.agent for t in plan.tasks}:
        mine = sorted((times[t.id] for t in plan.tasks if t.agent == agent))
        for (s0, e0), (s1, e1) in zip(mine, mine[1:]):
            assert e0 <= s1 + 1e-9
    ev = evaluate_plan(plan, model)
    assert ev.makespan == pytest.approx(plan.planner["predicted_makespan"], abs=1e-3)
    for k, (s, e) in times.items():
        assert (ev.t_start[k], ev.t_end[k]) == pytest.approx((s, e), abs=1e-3)
    assert plan.planner["status"] in ("OPTIMAL", "FEASIBLE")
    assert plan.planner["bound"] <= plan.planner["objective"] + 1e-6


@pytest.fixture
def toy():
    props = toy_properties(("rt", "pick", [ROBOT]), ("ht", "pick", [HUMAN]), ("any", "pick", [ROBOT, HUMAN]),
                           ("pk", "pick", [ROBOT, HUMAN]), ("pr", "place", [ROBOT]), ("ph", "place", [HUMAN]))
    model = toy_model({(ROBOT, "rt"): 4, (HUMAN, "ht"): 4, (ROBOT, "any"): 3, (HUMAN, "any"): 5,
                       (ROBOT, "pk"): 2, (HUMAN, "pk"): 2, (ROBOT, "pr"): 2, (HUMAN, "ph"): 1})
    return props, model


def test_baseline_balances_assignment_optimally(toy):
    props, model = toy
    goal = goal_from_dict({"tasks": [{"id": "A", "name": "rt"}, {"id": "B", "name": "ht"},
                                     {"id": "C", "name": "any"}, {"id": "D", "name": "any", "agents": [HUMAN]}]}, props)
    plan = solve_goal(goal, model, "baseline", time_limit=2)
    _assert_valid(plan, goal, model)
    # robot: A 4 + C 3 = 7; human: B 4 + D 5 = 9 (D is human only) -> 9 is optimal
    assert plan.planner["status"] == "OPTIMAL"
    assert plan.planner["objective"] == pytest.approx(9.0)
    assert {t.id: t.agent for t in plan.tasks}["C"] == ROBOT


def test_solver_objective_honours_precedence_and_no_overlap(toy):
    # A (robot) -> B (human) -> C: serial by precedence; D must share an agent with one of them.
    props, model = toy
    goal = goal_from_dict({"tasks": [{"id": "A", "name": "rt"}, {"id": "B", "name": "ht", "precedence": ["A"]},
                                     {"id": "C", "name": "any", "precedence": ["B"]},
                                     {"id": "D", "name": "any", "agents": [ROBOT]}]}, props)
    for mode in ("baseline", "synergy"):
        plan = solve_goal(goal, model, mode, time_limit=2)
        _assert_valid(plan, goal, model)
        # A 0-4, B 4-8, C on the robot 8-11, D (robot, 3) fits during B: 11 is optimal
        assert plan.planner["objective"] == pytest.approx(11.0, abs=0.11)
        assert plan.planner["predicted_makespan"] == pytest.approx(11.0)


def test_precedence_assignment_and_pick_place_chain(toy):
    props, model = toy
    goal = goal_from_dict({"tasks": [
        {"id": "A", "name": "rt"},
        {"id": "B", "name": "ht", "precedence": ["A"]},          # cross-agent precedence
        {"id": "P", "name": "pk"},                                # free pick ...
        {"id": "Q", "name": ["pr", "ph"], "precedence": ["P"]},   # ... its place names the agent
        {"id": "C", "name": "any"},
    ]}, props)
    assert goal.task("Q").directly_after == "P"
    for mode in ("baseline", "synergy"):
        plan = solve_goal(goal, model, mode, time_limit=2)
        _assert_valid(plan, goal, model)
        by_id = {t.id: t for t in plan.tasks}
        assert by_id["Q"].name == ("pr" if by_id["P"].agent == ROBOT else "ph")


def test_synergy_finds_the_coupled_optimum():
    # r2 and h1 speed each other up (s = 0.5), r1 is slowed by h1 (s = 2). Without coupling every
    # order takes 20 s; pairing r2 with h1 (5 s) and r1 with h2 (10 s) gives 15 s, the optimum.
    props = toy_properties(("r1", "pick", [ROBOT]), ("r2", "pick", [ROBOT]), ("h1", "pick", [HUMAN]),
                           ("h2", "pick", [HUMAN]))
    model = toy_model({(ROBOT, "r1"): 10, (ROBOT, "r2"): 10, (HUMAN, "h1"): 10, (HUMAN, "h2"): 10},
                      {(ROBOT, "r1", HUMAN, "h1"): 2.0, (ROBOT, "r2", HUMAN, "h1"): 0.5, (HUMAN, "h1", ROBOT, "r2"): 0.5})
    goal = goal_from_dict({"tasks": [{"id": n, "name": n} for n in ("r1", "r2", "h1", "h2")]}, props)
    plan = solve_goal(goal, model, "synergy", time_limit=3)
    _assert_valid(plan, goal, model)
    assert plan.planner["predicted_makespan"] == pytest.approx(15.0, abs=1e-6)
    t = _times(plan)
    assert min(t["r1"][1], t["h1"][1]) <= max(t["r1"][0], t["h1"][0]) + 1e-9, "r1 must not run next to h1"
    base = solve_goal(goal, model.without_synergies(), "baseline", time_limit=2)
    assert base.planner["objective"] == pytest.approx(20.0)


def test_not_neighbouring_pairs_never_overlap(toy):
    props, model = toy
    model = toy_model({(ROBOT, "rt"): 4, (HUMAN, "ht"): 4, (ROBOT, "any"): 3, (HUMAN, "any"): 3})
    goal = goal_from_dict({"tasks": [{"id": "A", "name": "rt"}, {"id": "B", "name": "ht"},
                                     {"id": "C", "name": "any"}, {"id": "D", "name": "any"}]}, props)
    plan = solve_goal(goal, model, "not-neighbouring", time_limit=2, avoid_pairs=[("rt", "ht")])
    _assert_valid(plan, goal, model)
    t = _times(plan)
    assert min(t["A"][1], t["B"][1]) <= max(t["A"][0], t["B"][0]) + 1e-9
    by_id = {x.id: x for x in plan.tasks}
    assert "A" in by_id["B"].precedence or "B" in by_id["A"].precedence  # kept apart at dispatch too
    # apart, A and B take 8 s (e.g. robot C 0-3, A 4-8; human B 0-4, D 4-7); together 7 s would do
    assert plan.planner["objective"] == pytest.approx(8.0)
    free = solve_goal(goal, model, "baseline", time_limit=2)
    assert free.planner["objective"] == pytest.approx(7.0)


MOSAIC_PAIRS = [("pick_blue_box", "pick_blue_box"), ("place_blue_box_human_right_arm", "place_orange_box")]


def _named_pairs(plan, pairs) -> list[tuple[str, str]]:
    """The task pairs of different agents that `pairs` name (both orders)."""
    return [(a.id, b.id) for a in plan.tasks for b in plan.tasks
            if a.agent != b.agent and ((a.name, b.name) in pairs or (b.name, a.name) in pairs)]


def _overlapping_pairs(plan, pairs) -> tuple[int, list]:
    """(the agents' task pairs that `pairs` name, those of them that overlap in the planned times)"""
    t = _times(plan)
    named = _named_pairs(plan, pairs)
    return len(named), [(x, y) for x, y in named if min(t[x][1], t[y][1]) > max(t[x][0], t[y][0]) + 1e-9]


def test_mosaic_not_neighbouring_respected(mosaic_goal, authors_model):
    plan = solve_goal(mosaic_goal, authors_model, "not-neighbouring", time_limit=2, avoid_pairs=MOSAIC_PAIRS)
    _assert_valid(plan, mosaic_goal, authors_model)
    named, overlapping = _overlapping_pairs(plan, MOSAIC_PAIRS)
    assert named > 0 and overlapping == []


def test_mosaic_synergy_beats_the_authors_synergistic_plan(data_dir, mosaic_goal, authors_model):
    ours = solve_goal(mosaic_goal, authors_model, "synergy", time_limit=5, num_workers=2)
    _assert_valid(ours, mosaic_goal, authors_model)
    assert ours.planner["solve_time"] <= 5.5
    baseline = solve_goal(mosaic_goal, authors_model, "baseline", time_limit=5)
    report = {"ours synergy": ours.planner["predicted_makespan"], "ours baseline": baseline.planner["predicted_makespan"]}
    for name in ("baseline", "synergistic_ha_relaxed", "synergistic_ha_complete"):
        authors = load_plan(data_dir / "solutions" / f"{name}.yaml", goal=mosaic_goal)
        report[f"authors {name}"] = evaluate_plan(authors, authors_model).makespan
    print({k: round(v, 3) for k, v in report.items()})
    assert report["ours synergy"] <= report["authors synergistic_ha_complete"]
    assert report["ours synergy"] <= report["authors synergistic_ha_relaxed"]
    assert report["ours synergy"] < report["ours baseline"]


def test_the_time_limit_bounds_the_whole_call_with_its_predictions(data_dir, mosaic_goal):
    """With the cell model a synergy solve ends in predictions: each candidate plan's mean decides, then
    the chosen plan's interval. They are timed on a first plan and cut from CP-SAT's time and from the
    candidates scored, so the time limit bounds the whole call; solve_time says what it took (before:
    3.8-4.1 s of wall time for a 2 s limit, the predictions left out of solve_time)."""
    import time

    from services.planner.model import CellModel
    from services.runtime import extjson
    from services.statistics import fit

    fitted = fit(extjson.read_documents(data_dir / "task_results.json"), "robust")
    model = CellModel.from_cell_model(fitted.cell_model, fitted.task_durations)
    t = time.monotonic()
    plan = solve_goal(mosaic_goal, model, "synergy", time_limit=2)
    wall = time.monotonic() - t
    print(f"2 s limit: {wall:.2f} s of wall time, {len(plan.planner['candidates'])} candidates scored")
    assert wall <= 2.5 and plan.planner["solve_time"] == pytest.approx(wall, abs=0.05)
    assert plan.planner["prediction"]["samples"] == 1000 and len(plan.planner["candidates"]) >= 1
    assert plan.planner["source"] in plan.planner["candidates"]


@pytest.fixture
def no_cp_sat_time(monkeypatch):
    """CP-SAT given no time at all (its least time 0, and a 1e-6 s limit in the calls)."""
    import services.planner.solver as solver

    monkeypatch.setattr(solver, "MIN_SOLVER_TIME", 0.0)


def test_a_baseline_cp_sat_has_no_time_for_is_the_greedy_plan(mosaic_goal, authors_model, no_cp_sat_time):
    """Under load or with a short limit CP-SAT can end without a schedule (test_compare's 1 s limit did
    on a busy machine: "planner (baseline): no plan found within 1 s"). A baseline plan then is the
    greedy one, valid and reported as such, instead of a refusal."""
    plan = solve_goal(mosaic_goal, authors_model, "baseline", time_limit=1e-6)
    assert plan.planner["source"] == "greedy" and plan.planner["status"] == "FEASIBLE"
    _assert_valid(plan, mosaic_goal, authors_model)
    assert plan.planner["predicted_makespan"] == pytest.approx(evaluate_plan(plan, authors_model).makespan, abs=1e-3)


def test_a_not_neighbouring_cp_sat_has_no_time_for_is_the_greedy_plan_kept_apart(mosaic_goal, authors_model,
                                                                                    no_cp_sat_time):
    """As in baseline mode, but the greedy schedule overlaps the pairs: its later task of each such pair
    waits for the other, and every named pair is ordered by a precedence, so dispatch keeps them apart."""
    greedy = solve_goal(mosaic_goal, authors_model, "baseline", time_limit=1e-6)
    assert _overlapping_pairs(greedy, MOSAIC_PAIRS)[1], "the greedy schedule itself must overlap the pairs"
    plan = solve_goal(mosaic_goal, authors_model, "not-neighbouring", time_limit=1e-6, avoid_pairs=MOSAIC_PAIRS)
    assert plan.planner["source"] == "greedy" and plan.planner["status"] == "FEASIBLE"
    _assert_valid(plan, mosaic_goal, authors_model)
    named, overlapping = _overlapping_pairs(plan, MOSAIC_PAIRS)
    assert named > 0 and overlapping == []
    by_id = {t.id: t for t in plan.tasks}
    t = _times(plan)
    for x, y in _named_pairs(plan, MOSAIC_PAIRS):
        if t[x][0] <= t[y][0]:
            assert x in by_id[y].precedence, (x, y)


def test_plan_matches_the_plan_schema(toy):
    schemas = pytest.importorskip("services.runtime.schemas")
    props, model = toy
    goal = goal_from_dict({"tasks": [{"id": "A", "name": "rt"}, {"id": "B", "name": "ht", "precedence": ["A"]}]}, props)
    doc = solve_goal(goal, model, "synergy", time_limit=1, cell="cell7", recipe="run-42").to_dict()
    schemas.validator("plan").validate(doc)
    assert doc["cell"] == "cell7" and doc["recipe"] == "run-42"
    assert set(doc["planner"]) >= {"mode", "predicted_makespan", "objective", "bound", "gap", "solve_time", "status"}


def test_solver_errors(toy, mosaic_goal):
    props, model = toy
    goal = goal_from_dict({"tasks": [{"id": "A", "name": "rt"}]}, props)
    with pytest.raises(PlanningError, match="unknown planner mode"):
        solve_goal(goal, model, "fastest")
    with pytest.raises(PlanningError, match="time limit"):
        solve_goal(goal, model, "baseline", time_limit=0)
    with pytest.raises(PlanningError, match="no expected duration"):
        solve_goal(mosaic_goal, model, "baseline", time_limit=1)


def test_with_drift_the_search_keeps_a_margin_before_a_cliff():
    # The robot's a (4 s, in its second phase from 2 s) stalls (s = 20) while the human's b is in its
    # second phase (from 0.1 s into it); the robot has d (4 s) to do too, the human c before b. The
    # point model's best schedule runs a first and b right after c, so b starts exactly as a ends: at
    # the edge of the stall, and a robot 10 % slower runs into it. Scored with drift, the search has b
    # wait for a (a precedence the dispatcher keeps whatever the timing); without, that wait gains
    # nothing and is pruned.
    from services.planner.problem import prepare_tasks
    from services.planner.search import SequenceSearch

    props = toy_properties(("a", "pick", [ROBOT]), ("d", "pick", [ROBOT]), ("c", "pick", [HUMAN]),
                           ("b", "pick", [HUMAN]))
    model = toy_model({(ROBOT, "a"): 4.0, (ROBOT, "d"): 4.0, (HUMAN, "c"): 4.0, (HUMAN, "b"): 4.0},
                      {(ROBOT, "a", HUMAN, "b"): 4.47})
    model.phase_split = {(ROBOT, "a"): 2.0, (ROBOT, "d"): 2.0, (HUMAN, "b"): 0.1, (HUMAN, "c"): 2.0}
    model.phases = {(ROBOT, "a", HUMAN, "b"): (1.0, 1.0, 1.0, 20.0)}
    goal = goal_from_dict({"tasks": [{"id": n, "name": n} for n in "adc"] +
                           [{"id": "b", "name": "b", "precedence": ["c"]}]}, props)
    tasks = prepare_tasks(goal, model)
    chosen = {}
    for drift in (0.0, 0.1):
        search = SequenceSearch(tasks, model, seed=0)
        search.drift = drift
        best, _ = search.run(search.greedy_candidate(), time_limit=5.0, max_evaluations=2000)
        chosen[drift] = (search.decode(best), search.decode(best, [1.1 if a == ROBOT else 1.0 for a in search.agents]))
    (point, point_slow), (margin, margin_slow) = chosen[0.0], chosen[0.1]
    assert point.makespan == pytest.approx(8.0) and margin.makespan == pytest.approx(8.0)
    assert "a" not in point.precedence["b"] and point_slow.makespan > 12.0   # a stalls beside b
    assert "a" in margin.precedence["b"] and margin_slow.makespan == pytest.approx(8.8)
