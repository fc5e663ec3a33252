"""The Monte Carlo prediction of a plan's makespan includes the cell model's gross executions (issue 13):
with the probability of the contexts the plan runs it in (the gross share beside each task, or alone), an
execution's work is W plus a residual from outlier_residuals."""
import numpy as np
import pytest

from services.planner.errors import PlanningError
from services.planner.model import CellModel
from services.planner.plan import Plan, PlannedTask
from services.planner.prediction import predict
from services.statistics import fit, random_cell, simulate


@pytest.fixture(scope="module")
def fitted():
    cell = random_cell(0, n_agents=2, n_tasks=2)
    return cell, fit(simulate(cell, 40, plan_length=6, seed=1).documents(), "robust")


def test_a_gross_execution_adds_its_residual_with_the_outlier_share(fitted):
    cell, result = fitted
    model = CellModel.from_cell_model(result.cell_model, result.task_durations)
    agent = cell.agents[0]
    name = cell.tasks(agent)[0]
    plan = Plan(tasks=[PlannedTask(id=f"t{k}", name=name, agent=agent, precedence=(f"t{k - 1}",) if k else ())
                       for k in range(4)])
    post = model.posterior[(agent, name)]
    post.outlier_share, post.outlier_residuals = 0.0, None
    regular = predict(plan, model, samples=2000, seed=3)
    # the plan runs one agent only: its executions are alone, at the share the fit found while the others
    # idled (per size class: half of them in all)
    classes = post.outlier_share_by_offset.shape[1]
    post.alone_outlier_share, post.outlier_residuals = np.full(classes, 0.5 / classes), np.full(21, 10.0)
    gross = predict(plan, model, samples=2000, seed=3)
    # half of the 4 executions 10 s longer on average (the same draws otherwise: common random numbers)
    assert gross.mean - regular.mean == pytest.approx(4 * 0.5 * 10.0, abs=1.5)
    assert gross.high > regular.high + 10.0 and gross.gross_share == pytest.approx(1 - 0.5 ** 4)


def test_outlier_residuals_must_be_increasing_quantiles(fitted):
    _, result = fitted
    docs = [dict(d) for d in result.cell_model]
    docs[0]["outlier_residuals"] = [3.0, 1.0]
    with pytest.raises(PlanningError, match="outlier_residuals must be increasing"):
        CellModel.from_cell_model(docs, result.task_durations)


def test_gross_shares_by_offset_must_match_their_offsets(fitted):
    _, result = fitted
    docs = [dict(d) for d in result.cell_model]
    task = next(d for d in docs if d["synergies"])
    task["outlier_offsets"] = task["outlier_offsets"][::-1]
    with pytest.raises(PlanningError, match="outlier_offsets must be increasing"):
        CellModel.from_cell_model(docs, result.task_durations)
    task["outlier_offsets"] = [0.0, 1.0]   # fewer than the shares
    with pytest.raises(PlanningError, match="one number per outlier_offsets"):
        CellModel.from_cell_model(docs, result.task_durations)


def test_gross_shares_must_match_their_size_classes(fitted):
    _, result = fitted
    docs = [dict(d) for d in result.cell_model]
    task = next(d for d in docs if d["synergies"])
    assert task["outlier_size_classes"] > 1 and len(task["outlier_share_alone"]) == task["outlier_size_classes"]
    for bad, match in [({"outlier_size_classes": 0}, "outlier_size_classes must be a positive integer"),
                       ({"outlier_size_classes": task["outlier_size_classes"] + 1}, "one number per outlier_offsets"),
                       ({"outlier_share_alone": task["outlier_share_alone"][:-1]}, "outlier_share_alone must hold one"),
                       ({"outlier_share_alone": [2.0] * task["outlier_size_classes"]}, "probabilities in")]:
        with pytest.raises(PlanningError, match=match):
            CellModel.from_cell_model([{**d, **bad} if d is task else d for d in docs], result.task_durations)


def test_a_document_from_before_the_size_classes_is_read_as_one_class(fitted):
    # a store written by an earlier version: total shares by offset, one number alone, no classes
    _, result = fitted
    docs = [dict(d) for d in result.cell_model]
    old = []
    for d in docs:
        k, n = d["outlier_size_classes"], len(d["outlier_offsets"])
        syn = [{**x, "outlier_share_by_offset": np.reshape(x["outlier_share_by_offset"], (k, n)).sum(axis=0).tolist()}
               for x in d["synergies"]]
        old.append({key: v for key, v in d.items() if key != "outlier_size_classes"}
                   | {"synergies": syn, "outlier_share_alone": float(sum(d["outlier_share_alone"]))})
    new_model = CellModel.from_cell_model(docs, result.task_durations)
    old_model = CellModel.from_cell_model(old, result.task_durations)
    for key, post in old_model.posterior.items():
        assert post.outlier_share_by_offset.shape[1] == 1
        beside = [(c, 1.0, 0.5 / len(post.columns)) for c in range(len(post.columns))]
        # the same total probability; one class draws from all of outlier_residuals
        assert post.gross_probability(beside).sum() == pytest.approx(
            new_model.posterior[key].gross_probability(beside).sum())


def _stop_beside_one_task(fitted, offsets: np.ndarray, share_at: np.ndarray, safe_at: np.ndarray | None = None,
                          residuals: np.ndarray = np.full(21, 20.0)):
    """The model with gross executions (20 s longer) for the robot's first task x only, beside the
    human's first task ("risky") at share_at (per offset, and per size class if 2-D), beside the
    other ("safe") at safe_at (never without)."""
    cell, result = fitted
    model = CellModel.from_cell_model(result.cell_model, result.task_durations)
    robot, human = cell.agents
    x = cell.tasks(robot)[0]
    risky, safe = cell.tasks(human)
    post = model.posterior[(robot, x)]
    post.outlier_offsets = offsets
    share_at = np.atleast_2d(share_at)   # (size classes, offsets)
    safe_at = np.zeros_like(share_at) if safe_at is None else safe_at
    post.outlier_share_by_offset = np.array([share_at if name == risky else safe_at for _, name in post.columns])
    post.alone_outlier_share, post.outlier_residuals = np.zeros(share_at.shape[0]), residuals
    for key, other in model.posterior.items():
        if key != (robot, x):
            other.outlier_residuals = None   # only x's gross executions
    return model, robot, human, x, risky, safe


def _beside(robot: str, x: str, human: str, humans: list[str]) -> Plan:
    """x alone for the robot; the human's tasks in a row from the same start."""
    return Plan(tasks=[PlannedTask(id="x", name=x, agent=robot)] + [
        PlannedTask(id=f"h{k}", name=n, agent=human, precedence=(f"h{k - 1}",) if k else ())
        for k, n in enumerate(humans)])


def test_the_gross_probability_follows_the_plan_s_own_pairs(fitted):
    # a protective stop happens beside one task of the other agent only: a plan that runs the task
    # beside that one is predicted to meet it, a plan that runs it beside the other is not
    model, robot, human, x, risky, safe = _stop_beside_one_task(fitted, np.array([-30.0, 30.0]), np.full(2, 0.8))
    # the human's three executions last longer than x: x runs beside them throughout
    predicted = {beside: predict(_beside(robot, x, human, [beside] * 3), model, samples=2000, seed=5)
                 for beside in (risky, safe)}
    assert predicted[safe].gross_share == 0.0
    assert predicted[risky].gross_share == pytest.approx(0.8)
    assert predicted[risky].mean > predicted[safe].mean + 0.5 * 20.0 * 0.8


def test_the_gross_probability_follows_the_offset_between_the_starts(fitted):
    # a protective stop as the simulated cell makes them: only when the two tasks start together
    # (within 0.5 s); the same pairing started later is predicted clear of it
    offsets = np.arange(-20.0, 20.01, 0.25)
    model, robot, human, x, risky, safe = _stop_beside_one_task(fitted, offsets, np.where(abs(offsets) <= 0.5, 0.8, 0.0))
    together = predict(_beside(robot, x, human, [risky]), model, samples=500, seed=5)
    later = predict(_beside(robot, x, human, [safe, risky]), model, samples=500, seed=5)
    assert together.gross_share > 0.3
    assert later.gross_share == 0.0


def test_the_size_of_a_gross_execution_follows_the_plan_s_own_pairs(fitted):
    # the same share of gross executions beside both tasks, but beside one they are 1 s slowdowns
    # (the lower size class), beside the other 20 s stops (the upper): a plan that meets the stops
    # is predicted that much longer
    offsets = np.array([-30.0, 30.0])
    small, large = np.array([[0.8, 0.8], [0.0, 0.0]]), np.array([[0.0, 0.0], [0.8, 0.8]])
    model, robot, human, x, risky, safe = _stop_beside_one_task(
        fitted, offsets, large, safe_at=small, residuals=np.r_[np.full(11, 1.0), np.full(10, 20.0)])
    predicted = {beside: predict(_beside(robot, x, human, [beside] * 3), model, samples=2000, seed=5)
                 for beside in (risky, safe)}
    assert predicted[safe].gross_share == pytest.approx(0.8) == predicted[risky].gross_share
    # class 1 draws from the upper half of the levels (about 19 s on average), class 0 1 s
    assert predicted[risky].mean > predicted[safe].mean + 0.5 * 0.8 * 19.0
    assert predicted[risky].high > predicted[safe].high + 10.0
    model.posterior[(robot, x)].outlier_residuals = None   # no gross execution at all
    # the slowdowns cost about 0.8 · 1 s (their draws replace the regular noise), not the stops' 15 s
    assert predicted[safe].mean - predict(_beside(robot, x, human, [safe] * 3), model, samples=2000, seed=5).mean < 2.0
