from __future__ import annotations

from typing import Annotated, Literal, Optional

from fastapi import Query

from services.runtime.collections import plan_runs
from services.runtime.extjson import to_plain

from ..dependencies import WRITER, Cell, Forward, Router, Store, found
from ..models import PlanBody, PlanRun, PlanRunSummary, PlanSubmitReply

router = Router(prefix="/plan-runs", tags=["plan runs"])


@router.post("", status_code=202, dependencies=WRITER)
def submit_plan(plan: PlanBody, services: Forward) -> PlanSubmitReply:
    """Hand a plan to the cell's dispatcher; it is checked (tasks, agents, precedence) before it runs."""
    body = {**plan.sent(), "cell": services.cell}
    return services.ask("dispatcher", lambda client: client.submit(body))


@router.get("")
def list_plan_runs(store: Store, cell: Cell,
                   status: Annotated[Optional[Literal["running", "finished", "aborted", "cancelled"]], Query()] = None,
                   limit: Annotated[int, Query(ge=1, le=1000)] = 100,
                   offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0) -> list[PlanRunSummary]:
    """The cell's plan runs, newest first, without their plans."""
    return [to_plain(d) for d in plan_runs.page(store, cell, status, offset, limit)]


@router.get("/{recipe}")
def get_plan_run(recipe: str, store: Store, cell: Cell) -> PlanRun:
    return to_plain(found(plan_runs.get(store, recipe, cell), f"plan run {recipe!r}", cell))


@router.post("/{recipe}/cancel", dependencies=WRITER)
def cancel_plan_run(recipe: str, services: Forward) -> PlanRun:
    return services.ask("dispatcher", lambda client: client.cancel(recipe))
