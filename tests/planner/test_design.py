"""Designed experiments (services/planner/design.py): designed plans are valid plans of the learning goal,
their predicted timelines are the planner's evaluator's, and on the rate-process generator they pin the
coefficients down faster than random plans."""
from __future__ import annotations

import random

import numpy as np
import pytest

from services.dispatcher.validation import check_plan
from services.hrc import experiment as exp
from services.planner import design
from services.planner.evaluator import simulate as evaluator_simulate
from services.planner.model import CellModel
from services.runtime import schemas
from services.statistics import fit, random_cell, simulate
from services.statistics.synthetic import SyntheticCell


def goal_cell(seed: int = 0) -> SyntheticCell:
    """A generator cell with the learning goal's agents and task names."""
    rng = np.random.default_rng(seed)
    work = {a: {t: float(rng.uniform(3, 8)) for u in exp.goal_units(a) for t in u} for a in exp.GOAL}
    slowdown = {(a, i, b, j): float(rng.uniform(0.8, 2.5)) for a in work for i in work[a] for b in work if b != a
                for j in work[b]}
    return SyntheticCell(agents=list(exp.GOAL), work=work, slowdown=slowdown)


def check_goal_plan(plan: dict) -> None:
    """Valid for the learning goal: the dispatcher accepts it, the agents' domains and cube counts are the
    goal's, each place right after its pick by the same agent and preceded by it."""
    schemas.validate("plan", plan)
    check_plan(plan, {p["name"]: p for p in exp.goal_task_properties()})
    for agent in exp.GOAL:
        mine = [t for t in plan["tasks"] if t["agent"] == agent]
        pairs = [(p["name"], q["name"]) for p, q in zip(mine[::2], mine[1::2])]
        assert sorted(pairs) == sorted(exp.goal_units(agent)), agent
        for pick, place in zip(mine[::2], mine[1::2]):
            assert place["precedence"] == [pick["id"]]
    assert {t["agent"] for t in plan["tasks"]} == set(exp.GOAL)
    assert len(plan["tasks"]) == exp.TASKS_PER_PLAN


def test_designed_plans_are_valid_for_the_goal():
    cell = goal_cell()
    docs = fit(simulate(cell, 4, 12, seed=1).documents(), "robust").cell_model
    for model_docs, criterion in (([], "A"), (docs, "A"), (docs, "D")):
        plan, seconds = exp.designed_plan(model_docs, "designed-000", criterion)
        check_goal_plan(plan)
        assert seconds < 30  # the figure (<= 2 s) is bench/bench_design.py's; this only catches a hang
    units = {a: exp.goal_units(a) for a in exp.GOAL}
    prior = design.design_prior({a: [t for u in us for t in u] for a, us in units.items()},
                                CellModel.from_cell_model(docs))
    cands = design.order_candidates(prior, units)
    assert len({c.tobytes() for c in cands}) == len(cands) == 15 * 15  # every distinct order of 4 + 2 pairs, per agent
    for c in cands[::17]:
        seqs = design.plan_sequences(prior, c, units)
        check_goal_plan(exp.goal_plan({a: list(zip(s[::2], s[1::2])) for a, s in seqs.items()}, "x"))


def test_random_plans_stay_as_they_were():
    """The default strategy's plans are the same random draws as before designed plans existed."""
    rng, ref = random.Random(5), random.Random(5)
    plan = exp.random_plan(rng, "r")
    for agent in exp.GOAL:
        pairs = exp.goal_units(agent)
        ref.shuffle(pairs)
        mine = [t["name"] for t in plan["tasks"] if t["agent"] == agent]
        assert mine == [x for p in pairs for x in p]


def test_timelines_are_the_evaluators():
    """The vectorised timeline of the candidates is the planner's event simulation of the same plans."""
    cell = goal_cell(3)
    model = CellModel.from_cell_model(fit(simulate(cell, 6, 12, seed=2).documents(), "robust").cell_model)
    units = {a: exp.goal_units(a) for a in exp.GOAL}
    prior = design.design_prior({a: [t for u in us for t in u] for a, us in units.items()}, model)
    cands = design.order_candidates(prior, units)[::37]
    start, end = design.timelines(prior, cands)
    coupling = np.where(prior.pair, 1.0 - np.exp(-prior.log_s), 0.0).tolist()
    for k, cand in enumerate(cands):
        sequences, node, off = [], [], 0
        for row in cand:
            tasks = [int(t) for t in row if t >= 0]
            sequences.append(list(range(off, off + len(tasks))))
            node += tasks
            off += len(tasks)
        preds = [[] for _ in node]
        s, e = evaluator_simulate(sequences, preds, [prior.work[t] for t in node], coupling, node=node)
        assert np.allclose(start[k][cand >= 0], s, atol=1e-6)
        assert np.allclose(end[k][cand >= 0], e, atol=1e-6)


def test_designed_plans_pin_the_coefficients_down_faster_than_random_ones():
    """On the generator (planted slowdowns 0.8-2.5, 2 x 4 tasks, 8 per agent and plan), 8 designed plans
    leave every coefficient's std_err, their sum of variances and their error below 8 random plans'."""
    cell = random_cell(4, n_agents=2, n_tasks=4)
    tasks = {a: cell.tasks(a) for a in cell.agents}
    truth = cell.slowdown
    plans = 8

    def measures(model_docs):
        coef = {(d["agent"], d["name"], s["concurrent_agent"], s["concurrent_skill"]): s for d in model_docs
                for s in d["synergies"]}
        se = np.array([coef[k]["std_err"] if k in coef else np.inf for k in truth])
        err = np.array([abs(coef[k]["synergy"] - v) if k in coef else abs(1 - v) for k, v in truth.items()])
        return se.max(), (se ** 2).sum(), err.mean()

    rnd = measures(fit(simulate(cell, plans, 8, seed=11).documents(), "robust").cell_model)
    rng = np.random.default_rng(0)
    docs, model = [], None
    for k in range(plans):
        prior = design.design_prior(tasks, model)
        plan = design.choose_free(prior, tasks, 8, rng)
        within = np.array([[tasks[a].index(prior.keys[t][1]) for t in row] for a, row in zip(cell.agents, plan)])
        res = simulate(cell, 1, 8, seed=100 + k, t0=1.8e9 + 1e4 * k, plans=within[None])
        res.recipe_prefix = f"d{k}"
        docs += res.documents(with_ids=False)
        fitted = fit(docs, "robust").cell_model
        model = CellModel.from_cell_model(fitted)
    des = measures(fitted)
    assert des[0] < rnd[0], (des, rnd)
    assert des[1] < rnd[1], (des, rnd)
    assert des[2] < rnd[2], (des, rnd)


def test_bad_criterion_and_bad_plans_are_refused():
    cell = random_cell(0)
    tasks = {a: cell.tasks(a) for a in cell.agents}
    prior = design.design_prior(tasks)
    cands = design.free_candidates(prior, tasks, 4, 3, np.random.default_rng(0))
    with pytest.raises(ValueError, match="criterion"):
        design.score(prior, cands, "E")
    with pytest.raises(ValueError, match="task indices"):
        simulate(cell, 1, 4, plans=np.full((1, 2, 4), 9))


def test_exploration_stays_within_its_bound_and_valid(mosaic_goal, data_dir):
    """Exploration on mosaic-24 with the cell model of the authors' results: the explored plan is a valid
    plan of the goal (every task once, by an allowed agent, each place right after its pick), predicted at
    most 3 % slower than the production plan, and expected to bring more information."""
    from services.planner.evaluator import evaluate_plan
    from services.planner.exploration import explore
    from services.planner.solver import solve_goal
    from services.runtime import extjson

    model = CellModel.from_cell_model(fit(extjson.read_documents(data_dir / "task_results.json"), "robust").cell_model)
    plan = solve_goal(mosaic_goal, model, "synergy", time_limit=2.0, samples=0)
    explored = explore(mosaic_goal, model, plan, 0.03, candidates=200)
    x = explored.planner["exploration"]
    base = evaluate_plan(plan, model).makespan
    assert x["production_makespan"] == pytest.approx(base, abs=1e-3)
    assert evaluate_plan(explored, model).makespan <= base * 1.03 + 1e-6
    assert x["explored"] and x["information"] > x["production_information"] > 0
    schemas.validate("plan", explored.to_dict())
    goal_tasks = {t.id: t for t in mosaic_goal.tasks}
    assert sorted(t.id for t in explored.tasks) == sorted(goal_tasks)
    seqs = explored.sequences()
    for t in explored.tasks:
        assert goal_tasks[t.id].options.get(t.agent) == t.name
        pick = goal_tasks[t.id].directly_after
        if pick:
            mine = [s.id for s in seqs[t.agent]]
            assert mine.index(t.id) == mine.index(pick) + 1, (t.id, pick)
    with pytest.raises(ValueError, match="fraction"):
        explore(mosaic_goal, model, plan, 3.0)
