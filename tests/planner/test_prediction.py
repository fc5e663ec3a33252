"""The Monte Carlo prediction of a plan's makespan draws each execution's residual from the cell
model's residual quantiles of its own context (issue 13): beside which task, how far apart the two
starts, and alone."""
import numpy as np
import pytest

from services.planner.errors import PlanningError
from services.runtime.collections.cell_model import pack_floats, unpack_floats
from services.planner.model import CellModel
from services.planner.plan import Plan, PlannedTask
from services.planner.prediction import predict
from services.statistics import fit, random_cell, simulate

LEVELS = 41


@pytest.fixture(scope="module")
def fitted():
    cell = random_cell(0, n_agents=2, n_tasks=2)
    return cell, fit(simulate(cell, 40, plan_length=6, seed=1).documents(), "robust")


def _quiet(model: CellModel) -> None:
    """Every task's residuals 0 in every context (only the posterior's draws vary)."""
    for post in model.posterior.values():
        post.residuals = np.zeros(LEVELS)
        post.residuals_alone = np.zeros(LEVELS)
        post.residuals_by_offset = np.zeros_like(post.residuals_by_offset)


def _share(value: float, share: float) -> np.ndarray:
    """Quantiles of residuals that are `value` for about `share` of the executions, 0 otherwise."""
    q = np.zeros(LEVELS)
    q[LEVELS - round(share * LEVELS):] = value
    return q


def test_an_execution_alone_draws_its_residual_from_the_alone_quantiles(fitted):
    cell, result = fitted
    model = CellModel.from_cell_model(result.cell_model, result.task_durations)
    agent = cell.agents[0]
    name = cell.tasks(agent)[0]
    plan = Plan(tasks=[PlannedTask(id=f"t{k}", name=name, agent=agent, precedence=(f"t{k - 1}",) if k else ())
                       for k in range(4)])
    post = model.posterior[(agent, name)]
    assert post.residuals.size == LEVELS and post.residuals_by_offset.shape[2] == LEVELS
    _quiet(model)
    regular = predict(plan, model, samples=2000, seed=3)
    # the plan runs one agent only: its executions are alone; half of them 10 s longer
    post.residuals_alone = _share(10.0, 0.5)
    slow = predict(plan, model, samples=2000, seed=3)
    assert slow.mean - regular.mean == pytest.approx(4 * 10.0 * 20 / LEVELS, abs=1.5)
    assert slow.high > regular.high + 10.0
    post.residuals = _share(10.0, 0.5)   # the rows' whole residuals are not an alone execution's
    post.residuals_alone = np.zeros(LEVELS)
    assert predict(plan, model, samples=2000, seed=3).mean == pytest.approx(regular.mean)


def test_residual_quantiles_must_be_increasing_and_match_their_offsets(fitted):
    _, result = fitted
    docs = [dict(d) for d in result.cell_model]
    task = next(d for d in docs if d["synergies"])
    for bad, match in [({"residuals": task["residuals"][::-1]}, "residuals must be increasing"),
                       ({"residuals_alone": task["residuals_alone"][:-1]}, "residuals_alone must hold one number"),
                       ({"residual_offsets": task["residual_offsets"][::-1]}, "residual_offsets must be increasing"),
                       ({"residual_offsets": [0.0, 1.0]}, "residuals_by_offset must hold one number per residual_offsets")]:
        with pytest.raises(PlanningError, match=match):
            CellModel.from_cell_model([{**d, **bad} if d is task else d for d in docs], result.task_durations)
    packed = task["synergies"][0]["residuals_by_offset"]
    with_nan = unpack_floats(packed)
    with_nan[3] = np.nan
    for bad, match in [(packed[:-8], "must hold one number per residual_offsets"), ("not base64!", "must hold one number"),
                       (pack_floats(with_nan), "must be increasing quantiles"), ([1.0] * 3, "must hold one number")]:
        syn = [{**task["synergies"][0], "residuals_by_offset": bad}, *task["synergies"][1:]]
        with pytest.raises(PlanningError, match=match):
            CellModel.from_cell_model([{**d, "synergies": syn} if d is task else d for d in docs], result.task_durations)


def test_a_document_from_before_the_residuals_draws_the_fit_s_spread(fitted):
    # a store written by an earlier version: no residual quantiles; the prediction still gives an interval
    _, result = fitted
    old = [{k: v for k, v in d.items() if k not in ("residuals", "residuals_alone", "residual_offsets")}
           | {"synergies": [{k: v for k, v in x.items() if k != "residuals_by_offset"} for x in d["synergies"]]}
           for d in result.cell_model]
    model = CellModel.from_cell_model(old, result.task_durations)
    assert all(p.residuals is None for p in model.posterior.values())
    cell, _ = fitted
    agent = cell.agents[0]
    plan = Plan(tasks=[PlannedTask(id="t0", name=cell.tasks(agent)[0], agent=agent)])
    p = predict(plan, model, samples=500, seed=1)
    assert p.low < p.mean < p.high


def _stop_beside_one_task(fitted, offsets: np.ndarray, risky_at: np.ndarray):
    """The model where only the robot's first task x has residuals: 20 s stops beside the human's first
    task ("risky"), for the share risky_at of its executions at each of offsets, none beside the other
    ("safe") or alone."""
    cell, result = fitted
    model = CellModel.from_cell_model(result.cell_model, result.task_durations)
    _quiet(model)
    robot, human = cell.agents
    x = cell.tasks(robot)[0]
    risky, safe = cell.tasks(human)
    post = model.posterior[(robot, x)]
    post.residual_offsets = offsets
    post.residuals_by_offset = np.array([np.array([_share(20.0, s) for s in risky_at]) if name == risky
                                         else np.zeros((offsets.size, LEVELS)) for _, name in post.columns])
    return model, robot, human, x, risky, safe


def _beside(robot: str, x: str, human: str, humans: list[str]) -> Plan:
    """x alone for the robot; the human's tasks in a row from the same start."""
    return Plan(tasks=[PlannedTask(id="x", name=x, agent=robot)] + [
        PlannedTask(id=f"h{k}", name=n, agent=human, precedence=(f"h{k - 1}",) if k else ())
        for k, n in enumerate(humans)])


def test_the_residual_follows_the_plan_s_own_pairs(fitted):
    # a protective stop happens beside one task of the other agent only: a plan that runs the task
    # beside that one is predicted to meet it, a plan that runs it beside the other is not
    model, robot, human, x, risky, safe = _stop_beside_one_task(fitted, np.array([-30.0, 30.0]), np.full(2, 0.8))
    # the human's three executions last longer than x: x runs beside them throughout
    predicted = {beside: predict(_beside(robot, x, human, [beside] * 3), model, samples=2000, seed=5)
                 for beside in (risky, safe)}
    assert predicted[risky].mean > predicted[safe].mean + 0.5 * 20.0 * 0.8
    assert predicted[risky].high > predicted[safe].high + 15.0


def test_the_residual_follows_the_offset_between_the_starts(fitted):
    # a protective stop as the simulated cell makes them: only when the two tasks start together
    # (within 0.5 s); the same pairing started later is predicted clear of it
    offsets = np.arange(-20.0, 20.01, 0.25)
    model, robot, human, x, risky, safe = _stop_beside_one_task(fitted, offsets, np.where(abs(offsets) <= 0.5, 0.8, 0.0))
    together = predict(_beside(robot, x, human, [risky]), model, samples=500, seed=5)
    later = predict(_beside(robot, x, human, [safe, risky]), model, samples=500, seed=5)
    model.posterior[(robot, x)].residuals_by_offset[:] = 0.0
    clear = predict(_beside(robot, x, human, [safe, risky]), model, samples=500, seed=5)
    assert together.high > together.low + 15.0
    assert later.mean == pytest.approx(clear.mean) and later.high == pytest.approx(clear.high)
