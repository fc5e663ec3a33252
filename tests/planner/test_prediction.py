"""The Monte Carlo prediction of a plan's makespan includes the cell model's gross executions (issue 13):
with probability outlier_share an execution's work is W plus a residual from outlier_residuals."""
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
    post.outlier_share, post.outlier_residuals = 0.5, np.full(21, 10.0)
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
