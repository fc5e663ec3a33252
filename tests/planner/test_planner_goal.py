"""Goal loading (authors' YAML and our JSON), bad goals, the model documents and solution import."""
from __future__ import annotations

import json

import pytest
import yaml

from planner.planner_testlib import HUMAN, ROBOT
from services.planner import CellModel, PlanningError, goal_from_dict, load_goal, load_plan

R, H = "ur5_on_guide", "human_right_arm"


def test_mosaic_goal_loads_with_agents_and_chains(mosaic_goal):
    g = mosaic_goal
    assert len(g.tasks) == 24
    assert g.agents == [H, R]
    # Orange is robot only, white human only (task properties); blue picks fixed by required_agents.
    assert g.task("pick_orange_box_3").options == {R: "pick_orange_box"}
    assert g.task("place_white_box_2").options == {H: "place_white_box"}
    assert g.task("pick_blue_box_1").options == {H: "pick_blue_box"}
    assert g.task("pick_blue_box_4").options == {R: "pick_blue_box"}
    # The blue place names the agent; its pick is the same agent and it directly follows it.
    assert g.task("place_blue_box_1").options == {H: "place_blue_box_human_right_arm"}
    assert g.task("place_blue_box_3").options == {R: "place_blue_box_ur5_on_guide"}
    for t in g.tasks:
        if t.id.startswith("place_"):
            pick = t.id.replace("place_", "pick_")
            assert t.directly_after == pick and t.precedence == (pick,)
        else:
            assert t.directly_after is None and t.precedence == ()
    assert g.followers()["pick_orange_box_2"] == "place_orange_box_2"


def test_chaining_can_be_switched_off(data_dir, properties):
    g = load_goal(data_dir / "task_goal_mosaic24.yaml", properties, chain_pick_place=False)
    assert all(t.directly_after is None for t in g.tasks)
    assert g.task("place_orange_box_1").precedence == ("pick_orange_box_1",)


def test_json_goal_free_blue_cube_gets_one_agent_for_pick_and_place(properties):
    g = goal_from_dict({"tasks": [
        {"id": "pb", "name": "pick_blue_box"},
        {"id": "qb", "name": ["place_blue_box_ur5_on_guide", "place_blue_box_human_right_arm"], "precedence": ["pb"]},
    ]}, properties)
    assert g.task("pb").options == {R: "pick_blue_box", H: "pick_blue_box"}
    assert g.task("qb").options == {R: "place_blue_box_ur5_on_guide", H: "place_blue_box_human_right_arm"}
    assert g.task("qb").directly_after == "pb"


def test_json_goal_required_agent_restricts_the_place_too(properties):
    g = goal_from_dict({"tasks": [
        {"id": "pb", "name": "pick_blue_box", "agents": [H]},
        {"id": "qb", "name": ["place_blue_box_ur5_on_guide", "place_blue_box_human_right_arm"], "precedence": ["pb"]},
    ]}, properties)
    assert g.task("qb").options == {H: "place_blue_box_human_right_arm"}


def test_json_goal_round_trips(mosaic_goal, properties):
    again = goal_from_dict(json.loads(json.dumps(mosaic_goal.to_dict())), properties)
    assert [(t.id, dict(t.options), t.precedence, t.directly_after) for t in again.tasks] == \
        [(t.id, dict(t.options), t.precedence, t.directly_after) for t in mosaic_goal.tasks]


@pytest.mark.parametrize("tasks, reason", [
    ([{"id": "a", "name": "fly_to_moon"}], "unknown task name 'fly_to_moon'"),
    ([{"id": "a", "name": "pick_orange_box", "agents": [H]}], "no agent can do it"),
    ([{"id": "a", "name": "pick_white_box", "precedence": ["b"]},
      {"id": "b", "name": "pick_white_box", "precedence": ["a"]}], "cyclic precedence"),
    ([{"id": "a", "name": "pick_white_box", "precedence": ["ghost"]}], "unknown task id 'ghost'"),
    ([{"id": "a", "name": "pick_white_box"}, {"id": "a", "name": "pick_white_box"}], "appears twice"),
    ([{"id": "a", "name": "pick_white_box", "precedence": ["a"]}], "precedence on itself"),
    # a white pick (human) followed by the robot's blue place: nobody can do both
    ([{"id": "p", "name": "pick_white_box"},
      {"id": "q", "name": "place_blue_box_ur5_on_guide", "precedence": ["p"]}], "share no agent"),
    # x waits for the pick, the place (explicitly directly after the pick) waits for x
    ([{"id": "p", "name": "pick_blue_box", "agents": [R]},
      {"id": "x", "name": "pick_white_box", "precedence": ["p"]},
      {"id": "q", "name": "place_blue_box_ur5_on_guide", "precedence": ["x"], "directly_after": "p"}],
     "between a pick"),
    ([{"id": "p", "name": "pick_white_box"}, {"id": "q", "name": "place_white_box", "directly_after": "zz"}],
     "directly_after names unknown task"),
    ([], "no tasks"),
])
def test_bad_goals_raise_with_reason(properties, tasks, reason):
    with pytest.raises(PlanningError, match=reason):
        goal_from_dict({"tasks": tasks}, properties)


def test_bad_goal_documents(properties, tmp_path):
    with pytest.raises(PlanningError, match="expected a 'goal' list"):
        goal_from_dict({"foo": 1}, properties)
    with pytest.raises(PlanningError, match="missing task_name"):
        goal_from_dict({"goal": [{"t1": {"required_agents": []}}]}, properties)
    with pytest.raises(PlanningError, match="neither a task id nor a task name"):
        goal_from_dict({"tasks": [{"id": "a", "name": "pick_white_box"}], "not_neighbouring": [["a", "zz"]]},
                       properties)
    bad = tmp_path / "bad.yaml"
    bad.write_text("goal: [unclosed\n")
    with pytest.raises(PlanningError, match="not valid JSON/YAML"):
        load_goal(bad, properties)
    with pytest.raises(PlanningError, match="no such file"):
        load_goal(tmp_path / "missing.yaml", properties)


def test_authors_yaml_cycle_detected(properties, tmp_path):
    doc = {"goal": [
        {"a": {"task_name": "pick_white_box", "required_agents": [], "precedence_constraints": ["b"]}},
        {"b": {"task_name": "pick_white_box", "required_agents": [], "precedence_constraints": ["a"]}},
    ]}
    path = tmp_path / "cyclic.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(PlanningError, match="cyclic precedence"):
        load_goal(path, properties)


def test_model_documents_accept_dynamic_risk_and_default_missing_pairs():
    m = CellModel.from_documents(
        [{"agent": ROBOT, "name": "a", "expected_duration": 2.0}],
        [{"agent": ROBOT, "agent_skill": "a", "concurrent_agent": HUMAN, "concurrent_skill": "b", "dynamic_risk": 1.5},
         {"agent": HUMAN, "agent_skill": "b", "concurrent_agent": ROBOT, "concurrent_skill": "a", "synergy": None},
         {"agent": HUMAN, "agent_skill": "c", "concurrent_agent": ROBOT, "concurrent_skill": "a", "synergy": -0.2}],
    )
    assert m.synergy(ROBOT, "a", HUMAN, "b") == 1.5
    assert m.synergy(HUMAN, "b", ROBOT, "a") == 1.0      # null coefficient: no effect
    assert m.synergy(ROBOT, "a", HUMAN, "zzz") == 1.0    # never seen together: no effect
    assert m.synergy(HUMAN, "c", ROBOT, "a") == pytest.approx(0.1)  # negative LS value raised to the floor
    assert m.warnings and "raised" in m.warnings[0]
    assert m.slowdown(ROBOT, "a", HUMAN, "b") == pytest.approx(1 - 1 / 1.5)


@pytest.mark.parametrize("docs, reason", [
    ([{"agent": ROBOT, "name": "a", "expected_duration": 0}], "positive number"),
    ([{"agent": ROBOT, "name": "a", "expected_duration": "x"}], "positive number"),
    ([{"name": "a", "expected_duration": 1}], "needs string 'agent'"),
    ([{"agent": ROBOT, "name": "a", "expected_duration": 1}] * 2, "defined twice"),
])
def test_bad_duration_documents(docs, reason):
    with pytest.raises(PlanningError, match=reason):
        CellModel.from_documents(docs)


def test_authors_model_files(authors_model):
    assert len(authors_model.durations) == 8 and len(authors_model.synergies) == 32
    assert authors_model.expected_duration(R, "pick_blue_box") == pytest.approx(7.329088505576639)
    assert authors_model.synergy(R, "place_orange_box", H, "pick_blue_box") == pytest.approx(2.34, abs=0.01)


@pytest.mark.parametrize("name", ["baseline", "synergistic_ha_relaxed", "synergistic_ha_complete"])
def test_authors_solutions_load_with_and_without_goal(data_dir, mosaic_goal, authors_model, name):
    path = data_dir / "solutions" / f"{name}.yaml"
    with_goal = load_plan(path, goal=mosaic_goal)
    guessed = load_plan(path, model=authors_model)
    assert len(with_goal.tasks) == 24
    assert [(t.id, t.name, t.agent) for t in with_goal.tasks] == [(t.id, t.name, t.agent) for t in guessed.tasks]
    starts = [t.t_start_planned for t in with_goal.tasks]
    assert starts == sorted(starts)
    blue = {t.id: t for t in with_goal.tasks}["place_blue_box_1"]
    assert (blue.agent, blue.name) == (H, "place_blue_box_human_right_arm")
    assert blue.precedence == ("pick_blue_box_1",)


def test_bad_solution_and_plan_files(tmp_path, mosaic_goal):
    bad = tmp_path / "s.yaml"
    bad.write_text(yaml.safe_dump({"pick_orange_box_1": {"t_start": 0, "t_end": 1, "agent": H}}))
    with pytest.raises(PlanningError, match="not allowed by the goal"):
        load_plan(bad, goal=mosaic_goal)
    bad.write_text(json.dumps({"tasks": [{"id": "a", "name": "x", "agent": "r", "precedence": ["nope"]}]}))
    with pytest.raises(PlanningError, match="unknown task id 'nope'"):
        load_plan(bad)
    bad.write_text(json.dumps({"tasks": [{"id": "a", "name": "x"}]}))
    with pytest.raises(PlanningError, match="'agent'"):
        load_plan(bad)

