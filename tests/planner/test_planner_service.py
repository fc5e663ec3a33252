"""The planner as a service on the real pipeline: solve queries, the REST plan endpoints, `hrc plan solve`
from the store with --dispatch, and online re-planning of a run whose robot is slower than planned."""
from __future__ import annotations

import json
import re

import pytest

from planner.planner_service_lib import HUMAN, MODEL, ROBOT, authors_synergies, cube_goal, goal_yaml, hrc
from services.clients import DispatcherClient
from services.runtime import contract, schemas
from services.runtime import store as st
from services.runtime.bus import RemoteError


def executed(store, recipe: str) -> float:
    docs = store.find(st.TASK_RESULTS, {"recipe": recipe, "outcome": 1})
    return max(d["t_end"] for d in docs) - min(d["t_start"] for d in docs)


def test_solve_query_reads_the_model_from_the_store(stack):
    text = goal_yaml()  # the authors' mosaic-24 goal YAML, as text
    # the cell model asked for, none in this store (no statistics service): the paper's collections,
    # and the plan says so
    fallback = stack.solve({"goal": text, "mode": "baseline", "time_limit": 1, "model": "cell_model"})
    assert any("no cell model" in w for w in fallback["planner"]["warnings"])
    assert fallback["planner"]["model"] == {"source": "paper"} and "prediction" not in fallback["planner"]
    default = stack.solve({"goal": text, "mode": "baseline", "time_limit": 1})  # the cell model, by default
    assert default["planner"]["model"] == {"source": "paper"} and "no cell model" in " ".join(default["planner"]["warnings"])
    base = stack.solve({"goal": text, "mode": "baseline", "time_limit": 1, "model": "paper"})
    schemas.validate("plan", base)
    assert len(base["tasks"]) == 24 and base["plan_id"].startswith("p-")
    # durations come from the store: the robot's orange pick is planned at the stored 0.5 s
    orange = next(t for t in base["tasks"] if t["name"] == "pick_orange_box")
    assert orange["t_end_planned"] - orange["t_start_planned"] == pytest.approx(MODEL[(ROBOT, "pick_orange_box")])
    assert base["planner"]["mode"] == "baseline" and base["planner"]["goal"]["tasks"]
    stored = stack.store.find(st.PLANS, {"plan_id": base["plan_id"]})
    assert len(stored) == 1 and stored[0]["tasks"] == base["tasks"]
    syn = stack.solve({"goal": text, "mode": "synergy", "time_limit": 1, "model": "paper"})
    assert any("no synergies" in w for w in syn["planner"]["warnings"])

    # with synergies in the store, the synergy plan uses them and beats the baseline under the model
    docs = authors_synergies()
    try:
        for d in docs:
            stack.store.upsert(st.TASK_SYNERGIES, d)
        base = stack.solve({"goal": text, "mode": "baseline", "time_limit": 1, "model": "paper"})
        syn = stack.solve({"goal": json.dumps(cube_goal(4, 4, 0)), "mode": "synergy",
                           "time_limit": 1.5, "model": "paper"})
        assert "warnings" not in syn["planner"] and len(syn["tasks"]) == 16
        syn24 = stack.solve({"goal": text, "mode": "synergy", "time_limit": 2, "model": "paper"})
        print(f"mosaic-24 on the stored model: baseline predicted {base['planner']['predicted_makespan']:.2f} s, "
              f"synergy {syn24['planner']['predicted_makespan']:.2f} s")
        assert syn24["planner"]["predicted_makespan"] < base["planner"]["predicted_makespan"]
    finally:
        stack.store[st.TASK_SYNERGIES].delete_many({"cell": stack.store.cfg.cell})


def test_solve_plans_with_the_cell_model_and_predicts_an_interval(stack):
    """With model=cell_model the planner plans with the stored cell model: nominal durations, rate synergies
    and a predicted mean and 90 % interval for one run; model=paper (the default) plans from the authors'
    collections."""
    from harness import SAFETY_AREAS
    from services.runtime import extjson
    from services.statistics import fit

    fitted = fit(extjson.read_documents(SAFETY_AREAS / "task_results.json"), "robust")
    model = fitted.cell_model
    # the model's own d̂ beside it, as the statistics service keeps both (not the module's made-up durations)
    saved_durations = stack.store.find(st.TASK_DURATIONS, projection={"_id": 0})
    try:
        stack.store.replace_all(st.CELL_MODEL, [{**d, "results": 1224, "updated": 1.7e9} for d in model])
        stack.store.replace_all(st.TASK_DURATIONS, fitted.task_durations)
        syn = stack.solve({"goal": goal_yaml(), "mode": "synergy", "time_limit": 2, "model": "cell_model"})
        report = syn["planner"]
        assert report["model"] == {"source": "cell_model", "results": 1224} and "warnings" not in report
        p = report["prediction"]
        assert p["level"] == 0.9 and p["samples"] == 1000
        assert p["interval"][0] < p["mean"] < p["interval"][1] and p["point"] == pytest.approx(report["predicted_makespan"])
        # the synergy plan is the candidate with the lowest predicted mean, its own baseline plan among them
        assert "baseline" in report["candidates"]
        assert report["source"] == min(report["candidates"], key=report["candidates"].get)
        paper = stack.solve({"goal": goal_yaml(), "mode": "baseline", "time_limit": 1, "model": "paper"})
        assert paper["planner"]["model"] == {"source": "paper"}
        with pytest.raises(schemas.SchemaError) as exc:  # refused by the client before it is sent
            stack.solve({"goal": goal_yaml(), "model": "tea_leaves"})
        assert "model" in exc.value.reason
    finally:
        stack.store[st.CELL_MODEL].delete_many({"cell": stack.store.cfg.cell})
        stack.store.replace_all(st.TASK_DURATIONS, saved_durations)


def test_a_cell_model_read_while_it_is_written_is_read_again_until_whole(stack):
    """The statistics service writes the durations, then the cell model's documents one by one: a read
    meanwhile is read again until the model covers the durations (CI: a solve just after the stack's first
    fit was refused, "no expected duration" for a task whose document was not written yet). One that still
    lacks tasks plans with the paper's values and says which tasks."""
    import threading

    from harness import SAFETY_AREAS
    from services.planner.storage import load_model
    from services.runtime import extjson
    from services.statistics import fit

    fitted = fit(extjson.read_documents(SAFETY_AREAS / "task_results.json"), "robust")
    docs = [{**d, "results": 1224, "updated": 1.7e9} for d in fitted.cell_model]
    saved_durations = stack.store.find(st.TASK_DURATIONS, projection={"_id": 0})
    try:
        stack.store.replace_all(st.TASK_DURATIONS, fitted.task_durations)
        stack.store.replace_all(st.CELL_MODEL, docs[:2])
        half = stack.solve({"goal": goal_yaml(), "mode": "baseline", "time_limit": 1, "model": "cell_model"})
        assert half["planner"]["model"] == {"source": "paper"} and len(half["tasks"]) == 24
        assert f"lacks {docs[2]['agent']}:{docs[2]['name']}" in " ".join(half["planner"]["warnings"])
        writer = threading.Timer(0.3, lambda: [stack.store.upsert(st.CELL_MODEL, d) for d in docs[2:]])
        writer.start()
        whole = load_model(stack.store)  # its first read sees two documents
        writer.join()
        assert whole.info["source"] == "cell_model" and not whole.warnings
        assert len(whole.posterior) == len(docs)
    finally:
        stack.store[st.CELL_MODEL].delete_many({"cell": stack.store.cfg.cell})
        stack.store.replace_all(st.TASK_DURATIONS, saved_durations)


@pytest.mark.xfail(strict=True, reason="known bug (issue 13): a baseline planned with model=cell_model gives "
                   "pick_orange_box 6.43 s, neither d̂ (6.85 s) nor at least the nominal alone (6.44 s)")
def test_a_cell_model_baseline_plans_with_the_mean_over_contexts(stack):
    """A plan that ignores coupling plans each task with d̂, its mean over all contexts (task_durations
    beside the cell model), which is not below its nominal duration alone."""
    from harness import SAFETY_AREAS
    from services.runtime import extjson
    from services.statistics import fit

    fitted = fit(extjson.read_documents(SAFETY_AREAS / "task_results.json"), "robust")
    nominal = {(d["agent"], d["name"]): d["nominal"] for d in fitted.cell_model}
    d_hat = {(d["agent"], d["name"]): d["expected_duration"] for d in fitted.task_durations}
    saved_durations = stack.store.find(st.TASK_DURATIONS, projection={"_id": 0})
    try:
        stack.store.replace_all(st.CELL_MODEL, [{**d, "results": 1224, "updated": 1.7e9} for d in fitted.cell_model])
        stack.store.replace_all(st.TASK_DURATIONS, fitted.task_durations)
        base = stack.solve({"goal": goal_yaml(), "mode": "baseline", "time_limit": 1, "model": "cell_model"})
        orange = next(t for t in base["tasks"] if t["name"] == "pick_orange_box")
        planned = orange["t_end_planned"] - orange["t_start_planned"]
        assert planned == pytest.approx(d_hat[(ROBOT, "pick_orange_box")], abs=1e-3)
        assert planned >= nominal[(ROBOT, "pick_orange_box")] - 1e-6
    finally:
        stack.store[st.CELL_MODEL].delete_many({"cell": stack.store.cfg.cell})
        stack.store.replace_all(st.TASK_DURATIONS, saved_durations)


@pytest.mark.parametrize("request_, code, needle", [
    ({"goal": {"tasks": [{"id": "a", "name": "juggle_chainsaws"}]}}, "invalid", "unknown task name"),
    ({"goal": {"tasks": [{"id": "a", "name": "pick_white_box", "precedence": ["b"]},
                         {"id": "b", "name": "pick_white_box", "precedence": ["a"]}]}}, "invalid", "cyclic precedence"),
    ({"goal": "goal: [unclosed"}, "invalid", "not valid JSON/YAML"),
    ({"goal": {"tasks": []}}, "invalid", "no tasks"),
    ({"goal": {"tasks": [{"id": "a", "name": "pick_white_box"}]}, "mode": "fastest"}, "invalid", "mode"),
    ({"goal": {"tasks": [{"id": "a", "name": "pick_white_box"}]}, "time_limit": 500}, "invalid", "exceeds the limit"),
    ({"goal": 5}, "invalid", "goal"),
])
def test_bad_goals_get_an_error_reply_with_the_reason(stack, request_, code, needle):
    # a request outside the schema is refused by the client before it is sent (the service's own
    # answer to such bytes is the fuzz test's), the rest by the planner with its reason
    with pytest.raises((RemoteError, schemas.SchemaError)) as exc:
        stack.solve(request_)
    assert needle in exc.value.reason, exc.value.reason
    assert not isinstance(exc.value, RemoteError) or exc.value.code == code


def test_rest_plans_solve_get_and_dispatch(stack):
    api = stack.api
    r = api.post("/plans", json={"goal": cube_goal(1, 1, 0), "mode": "baseline", "time_limit": 1})
    assert r.status_code == 201, r.text
    plan = r.json()
    assert plan["plan_id"] and len(plan["tasks"]) == 4
    got = api.get(f"/plans/{plan['plan_id']}")
    assert got.status_code == 200 and got.json()["tasks"] == plan["tasks"]
    assert api.post("/plans", json={"goal": {"tasks": [{"id": "a", "name": "nope"}]}}).status_code == 422
    assert api.post(f"/plans/{plan['plan_id']}/dispatch", headers={"Authorization": "Bearer wrong"}).status_code == 401
    runs = []
    for _ in range(2):  # a stored plan can be run again: each dispatch is a new plan run
        r = api.post(f"/plans/{plan['plan_id']}/dispatch", json={"replan": False})
        assert r.status_code == 202, r.text
        assert r.json()["accepted"] is True
        runs.append(r.json()["recipe"])
    assert runs[0] != runs[1]
    for recipe in runs:
        assert stack.events.wait_for(recipe, timeout=30)["event"] == "finished"
        assert stack.store.count(st.TASK_RESULTS, {"recipe": recipe, "outcome": 1}) == 4
        run = api.get(f"/plan-runs/{recipe}").json()
        assert run["plan"]["plan_id"] == plan["plan_id"]
    assert api.post("/plans/p-unknown/dispatch").status_code == 404


def test_cli_solve_from_the_store_and_dispatch(stack, tmp_path):
    goal = tmp_path / "goal.json"
    goal.write_text(json.dumps(cube_goal(1, 1, 1)))
    r = hrc(["plan", "solve", str(goal), "--mode", "baseline", "--time-limit", "1"], stack.env)
    assert r.returncode == 0, r.stderr
    plan = json.loads(r.stdout)
    assert stack.store.count(st.PLANS, {"plan_id": plan["plan_id"]}) == 1
    r = hrc(["plan", "solve", str(goal), "--mode", "baseline", "--time-limit", "1", "--dispatch", "--no-replan"],
            stack.env)
    assert r.returncode == 0, r.stderr
    m = re.search(r"executed makespan ([\d.]+) s \(predicted ([\d.]+) s\), 6 results, 0 re-plans, plan run (\S+)",
                  r.stdout)
    assert m, r.stdout + r.stderr
    assert float(m.group(1)) == pytest.approx(executed(stack.store, m.group(3)), abs=6e-3)  # printed to 0.01 s
    print(r.stdout.strip())
    bad = hrc(["plan", "solve", str(tmp_path / "nope.yaml")], stack.env)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "goal file not found" in bad.stderr
    off = hrc(["plan", "solve", "mosaic24", "--time-limit", "1"], {**stack.env, "HRC_MONGO_URL": "mongodb://127.0.0.1:9"})
    assert off.returncode == 2 and off.stderr.startswith("error: store unreachable") \
        and len(off.stderr.strip().splitlines()) == 1, off.stderr


def test_a_robot_slower_than_planned_triggers_a_replan_that_shortens_the_run(stack):
    """The store says the robot picks a blue cube in 0.5 s; it takes 1.5 s. The baseline plan gives most
    blue cubes to the robot. The same plan runs twice at once: without re-planning, and with it."""
    plan = stack.solve({"goal": cube_goal(2, 2, 6), "mode": "baseline", "time_limit": 1})
    robot_blue = [t["id"] for t in plan["tasks"] if t["agent"] == ROBOT and t["name"] == "pick_blue_box"]
    assert len(robot_blue) >= 3, "the plan should give the (modelled) quicker robot most blue cubes"
    fixed = {**plan, "recipe": plan["recipe"] + "-fixed", "planner": {**plan["planner"], "replan": False}}
    online = {**plan, "recipe": plan["recipe"] + "-online"}
    for p in (fixed, online):
        assert DispatcherClient(stack.bus).submit(p)["accepted"]
    for p in (fixed, online):
        assert stack.events.wait_for(p["recipe"], timeout=60)["event"] == "finished"
    replans = [e for e in stack.events.events if e["recipe"] == online["recipe"] and e["event"] == "replanned"]
    assert replans, "the slow blue pick should have triggered a re-plan"
    assert not [e for e in stack.events.events if e["recipe"] == fixed["recipe"] and e["event"] == "replanned"]
    for p in (fixed, online):
        assert stack.store.count(st.TASK_RESULTS, {"recipe": p["recipe"], "outcome": 1}) == len(plan["tasks"])
    run = DispatcherClient(stack.bus).status(online["recipe"])
    report = run["plan"]["planner"]
    assert report["source"] == "replan" and report["replanned"]["moved"]
    assert report["replanned"]["corrections"][f"{ROBOT}/pick_blue_box"] == pytest.approx(3.0, rel=0.15)
    results = {d["task_id"]: d for d in stack.store.find(st.TASK_RESULTS, {"recipe": online["recipe"]})}
    moved_to_human = [t for t in robot_blue if results[t]["agent"] == HUMAN]
    assert moved_to_human, "blue cubes should have moved from the slow robot to the human"
    without, with_ = executed(stack.store, fixed["recipe"]), executed(stack.store, online["recipe"])
    print(f"planned {plan['planner']['predicted_makespan']:.2f} s; executed without re-planning {without:.2f} s, "
          f"with re-planning {with_:.2f} s ({len(replans)} re-plans, moved {report['replanned']['moved']})")
    assert with_ < 0.92 * without


def test_solve_survives_garbage_and_answers_every_query(stack):
    """Random bytes, wrong shapes and mutated valid requests: every query gets a reply (an error naming
    the problem for invalid ones) and the planner still plans afterwards."""
    import random

    from harness import REPO
    from support.fuzzing import GARBAGE, mutate

    rng = random.Random(7)
    examples = [json.loads(p.read_text()) for p in sorted((REPO / "tests" / "examples").glob("planner_solve_request.*.json"))]
    payloads = GARBAGE + [json.dumps(mutate(rng, rng.choice(examples))).encode() for _ in range(30)]
    errors = 0
    for payload in payloads:
        replies = list(stack.bus._session.get(contract.PLANNER_SOLVE.key(stack.bus.cfg.cell), payload=payload, timeout=30))
        assert replies, f"no reply to {payload[:80]!r}"
        if replies[0].err is not None:
            errors += 1
            err = json.loads(replies[0].err.payload.to_bytes())["error"]
            assert err["code"] == "invalid" and err["reason"], err
        else:
            schemas.validate("plan", json.loads(replies[0].ok.payload.to_bytes()))
    assert errors >= 20
    assert stack.solve({"goal": cube_goal(1, 0, 0), "mode": "baseline", "time_limit": 0.5})["tasks"]
