"""Request and response bodies of the REST API: what the OpenAPI document (and so /docs) shows.

Request bodies are closed (an unknown field is a 422) and are also checked against the
contract (schemas/) before they are stored or forwarded, so the contract stays the one
authority; tests/api/test_openapi.py keeps each request model's fields equal to its schema's.
Response bodies are the stored documents: fields an older store may hold pass through.
The shared constraints (name, cell, recipe, epoch) are read from schemas/common.schema.json."""
from __future__ import annotations

import json
from typing import Annotated, Any, Literal, Optional, Union

from fastapi import HTTPException
from pydantic import BaseModel, ConfigDict, Field, WrapValidator, model_validator

from services.runtime import schemas

COMMON = json.loads((schemas.SCHEMAS_DIR / "common.schema.json").read_text(encoding="utf-8"))["$defs"]
_CONSTRAINTS = {"minLength": "min_length", "maxLength": "max_length", "pattern": "pattern", "minimum": "ge",
                "maximum": "le", "exclusiveMinimum": "gt", "description": "description"}


def _common(name: str) -> Any:
    """A Field with the constraints of the contract's common type `name`."""
    return Field(**{ours: COMMON[name][theirs] for theirs, ours in _CONSTRAINTS.items() if theirs in COMMON[name]})


def _number_as_sent(value: Any, handler: Any) -> Any:
    # 100 stays 100, not 100.0: a result without idempotency key is keyed by a hash of its numbers as sent.
    out = handler(value)
    return value if type(value) is int else out


Number = Annotated[float, WrapValidator(_number_as_sent)]
Name = Annotated[str, _common("name")]
CellName = Annotated[str, _common("cell")]
Recipe = Annotated[str, _common("recipe")]
Epoch = Annotated[Number, _common("epoch")]
Oid = Union[str, dict[str, Any]]  # a string, or extended JSON {"$oid": ...}


class Closed(BaseModel):
    """A request body: strict (no "1" for 1) and without fields of its own invention."""
    model_config = ConfigDict(extra="forbid", strict=True)

    def sent(self) -> dict[str, Any]:
        """The body as sent: no defaults filled in."""
        return self.model_dump(mode="json", by_alias=True, exclude_unset=True)

    def contract(self, schema: str, where: str = "body") -> dict[str, Any]:
        """sent(), valid against the contract's `schema`."""
        try:
            return schemas.validate(schema, self.sent())
        except schemas.SchemaError as exc:
            raise HTTPException(422, f"{where}: {exc.reason}") from None

    def document(self, schema: str, where: str = "body") -> dict[str, Any]:
        """contract() without `cell`: a document is stored in the cell the query names."""
        return {k: v for k, v in self.contract(schema, where).items() if k != "cell"}


class Stored(BaseModel):
    """A response body: a stored document (fields an older store may hold pass through)."""
    model_config = ConfigDict(extra="allow")


class Error(BaseModel):
    detail: Any = Field(..., description="why: a sentence, or FastAPI's list of invalid fields")


# -- task properties -------------------------------------------------------------------------
class TaskPropertiesBody(Closed):
    id: Optional[Oid] = Field(None, alias="_id")
    cell: Optional[CellName] = Field(None, description="ignored: the `cell` query parameter decides")
    name: Name
    type: str = Field(..., min_length=1, max_length=64, description="pick, place, pickplace, goto, pause, ...")
    description: Optional[str] = Field(None, max_length=4096)
    agent: list[Name] = Field(..., min_length=1, description="agents able to do it")
    goal: Optional[list[Annotated[str, Field(max_length=256)]]] = None

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "name": "pick_white_box", "type": "pick", "description": "take a white cube",
        "agent": ["human_right_arm", "ur5_on_guide"], "goal": ["white_box"]}]})


class TaskProperties(Stored, TaskPropertiesBody):
    model_config = ConfigDict(extra="allow", strict=False)


# -- task results ------------------------------------------------------------------------------
class _TaskResultFields(BaseModel):
    id: Optional[Oid] = Field(None, alias="_id")
    cell: Optional[CellName] = Field(None, description="ignored: the `cell` query parameter decides")
    idempotency_key: Optional[str] = Field(None, min_length=1, max_length=512)
    name: Name
    type: Optional[str] = Field(None, max_length=64)
    outcome: Literal[0, 1] = Field(..., description="1 success, 0 failure")
    agent: Name
    recipe: Recipe
    task_id: Optional[str] = Field(None, max_length=256)
    attempt: Optional[int] = Field(None, ge=0)
    t_start: Epoch
    t_end: Epoch
    duration_planned: Optional[Number] = None
    duration_real: Optional[Number] = None
    planning_time: Optional[Number] = None
    path_length: Optional[Number] = None
    t_start_planned: Optional[Number] = None
    t_end_planned: Optional[Number] = None
    date: Optional[Union[str, dict[str, Any]]] = Field(None, description="ISO-8601, or extended JSON {$date}")
    reason: Optional[str] = Field(None, max_length=2000)


class TaskResultBody(Closed, _TaskResultFields):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "name": "pick_white_box", "agent": "human_right_arm", "outcome": 1, "recipe": "r1",
        "t_start": 1700000000.0, "t_end": 1700000005.5, "idempotency_key": "r1/t1/0"}]})

    @model_validator(mode="after")
    def _ends_after_start(self) -> "TaskResultBody":
        if self.t_end < self.t_start:
            raise ValueError("t_end is before t_start")
        return self


class TaskResult(Stored, _TaskResultFields):
    pass


class ResultsPage(BaseModel):
    total: int = Field(..., description="results matching the filter")
    limit: int
    offset: int
    items: list[TaskResult]
    next: Optional[str] = Field(None, description="pass as `after` for the next page (null: no more); "
                                                  "present when paging with `after` or on a full page")


class InsertReport(BaseModel):
    inserted: int = Field(..., description="results stored now")
    duplicates: list[str] = Field(..., description="idempotency keys already stored: not stored again")


# -- learned statistics ---------------------------------------------------------------------------
class TaskDuration(Stored):
    agent: str
    name: str
    expected_duration: Optional[float]
    duration_stddev: Optional[float] = None
    counter: int
    success_rate: float
    min: Optional[float] = None
    max: Optional[float] = None
    median: Optional[float] = None
    method: Optional[str] = None


class TaskSynergy(Stored):
    agent: str
    concurrent_agent: str
    agent_skill: str
    concurrent_skill: str
    synergy: Optional[float] = Field(None, description="s > 1: slowed down, s < 1: helped")
    dynamic_risk: Optional[float] = Field(None, description="the authors' name for synergy")
    std_err: Optional[float] = None
    success_rate: Optional[float] = None
    counter: int
    method: Optional[str] = None


Grid = list[list[Optional[float]]]


class SynergyMatrix(BaseModel):
    agent: str
    concurrent_agent: str
    rows: list[str] = Field(..., description="tasks of `agent`")
    cols: list[str] = Field(..., description="tasks of `concurrent_agent`")
    synergy: Grid = Field(..., description="synergy[r][c]: how much rows[r] stretches while cols[c] runs; "
                                           "null: never seen together")
    std_err: Grid
    counter: list[list[Optional[int]]]
    method: Literal["paper", "robust"] = Field(..., description="paper: task_synergies; robust: the cell model")


class CellModelSynergy(Stored):
    concurrent_agent: str
    concurrent_skill: str
    synergy: float = Field(..., description="the task's duration over its nominal while only this task of the "
                                            "other agent runs alongside")
    std_err: Optional[float] = None
    counter: int


class CellModelTask(Stored):
    """One (agent, task) of the cell model (schema cell_model)."""
    agent: str
    name: str
    method: str
    counter: int
    successes: int
    nominal: Optional[float] = Field(..., description="duration when working alone, s")
    nominal_sd: Optional[float] = None
    spread: Optional[float] = Field(None, description="std of one execution, s")
    synergies: list[CellModelSynergy]


class CellModel(BaseModel):
    cell: str
    method: Optional[str]
    results: int = Field(..., description="results the model was fitted to")
    updated: float = Field(..., description="epoch s of the latest fit")
    tasks: list[CellModelTask]


class RecomputeRequest(Closed):
    method: Literal["paper", "bayes", "rate", "robust"] = "paper"
    outliers: bool = False


class RecomputeReply(BaseModel):
    method: str
    outliers: Optional[bool] = None
    results: int
    durations: int
    synergies: int
    elapsed: Optional[float] = None


# -- plans and plan runs ---------------------------------------------------------------------------
class PlanTask(Closed):
    id: Name
    name: Name
    agent: Name
    precedence: Optional[list[Name]] = Field(None, description="ids of tasks that must end first")
    t_start_planned: Optional[Number] = None
    t_end_planned: Optional[Number] = None
    duration_planned: Optional[Number] = None


class Policy(Closed):
    on_failure: Optional[Literal["abort", "retry", "skip"]] = None
    retries: Optional[int] = Field(None, ge=0, le=100)
    task_timeout: Optional[Number] = Field(None, gt=0)


class PlanBody(Closed):
    """Each agent executes its tasks in list order; precedence adds cross-agent constraints."""
    id: Optional[Any] = Field(None, alias="_id")
    cell: Optional[CellName] = Field(None, description="replaced by the `cell` query parameter")
    plan_id: Optional[str] = Field(None, max_length=256)
    recipe: Recipe
    tasks: list[PlanTask] = Field(..., min_length=1, max_length=10000)
    policy: Optional[Policy] = None
    planner: Optional[dict[str, Any]] = Field(None, description="solver report: mode, predicted_makespan, "
                                                                "objective, bound, gap, solve_time, status")

    model_config = ConfigDict(json_schema_extra={"examples": [{"recipe": "run-1", "tasks": [
        {"id": "t1", "name": "pick_blue_box", "agent": "ur5_on_guide"},
        {"id": "t2", "name": "place_blue_box", "agent": "human_right_arm", "precedence": ["t1"]}]}]})


class StoredPlanTask(Stored, PlanTask):
    model_config = ConfigDict(extra="allow", strict=False)


class Plan(Stored, PlanBody):
    model_config = ConfigDict(extra="allow", strict=False)
    tasks: list[StoredPlanTask]
    policy: Optional[dict[str, Any]] = None


class PlanSubmitReply(BaseModel):
    recipe: str
    accepted: bool
    resumed: Optional[bool] = None


class PlanRunSummary(Stored):
    recipe: str
    status: Literal["running", "finished", "aborted", "cancelled"]
    reason: Optional[str] = None
    t_start: Optional[float] = None
    t_end: Optional[float] = None
    updated: Optional[float] = None
    tasks: dict[str, dict[str, Any]] = Field(..., description="per task id: its status, times and attempts")


class PlanRun(PlanRunSummary):
    plan: Plan


class SolveRequest(Closed):
    goal: Union[dict[str, Any], Annotated[str, Field(min_length=1, max_length=1_000_000)]] = Field(
        ..., description="our JSON goal ({tasks: [...]}) or the authors' goal ({goal: [...]}), as an object or as "
                         "JSON/YAML text")
    mode: Literal["baseline", "synergy", "not-neighbouring"] = "synergy"
    time_limit: Optional[Number] = Field(None, gt=0, le=3600,
                                         description="seconds for the whole solve (default: HRC_PLANNER_TIME_LIMIT)")
    recipe: Optional[Recipe] = None
    seed: Optional[int] = Field(None, ge=0, le=2147483647)
    replan: bool = Field(True, description="false: the planner service does not re-plan runs of this plan")
    model: Literal["cell_model", "paper"] = Field(
        "cell_model", description="cell_model: the statistics' cell model (the plan gets a predicted mean and 90 % "
                             "interval); paper: task_durations and task_synergies as the authors compute them")
    explore: Optional[Number] = Field(None, ge=0, le=1, description=(
        "exploration for the cell model: the most informative plan near the planned one whose predicted makespan "
        "is at most (1 + explore) times its (e.g. 0.03); planner.exploration reports the increase and the "
        "expected information (nats)"))

    model_config = ConfigDict(json_schema_extra={"examples": [{"goal": {"tasks": [
        {"id": "pick_blue_box_1", "name": "pick_blue_box"},
        {"id": "place_blue_box_1", "name": ["place_blue_box_ur5_on_guide", "place_blue_box_human_right_arm"],
         "precedence": ["pick_blue_box_1"]}]}, "mode": "synergy", "time_limit": 5}]})


class DispatchOptions(Closed):
    recipe: Optional[Recipe] = Field(None, description="the new run's id (default: <plan_id>.r<random>)")
    replan: Optional[bool] = Field(None, description="false keeps the planner from re-planning this run")
    policy: Optional[Policy] = None


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    store: Literal["up", "down"]
    cell: str
