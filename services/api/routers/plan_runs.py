from __future__ import annotations

from typing import Annotated, Literal, Optional

from fastapi import Query

from services.runtime import store as st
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
    filt = {"status": status} if status else {}
    docs = store.find(st.PLAN_RUNS, filt, cell, sort=[("t_start", -1)], skip=offset, limit=limit,
                      projection={"plan": 0})
    return [to_plain(d) for d in docs]


@router.get("/{recipe}")
def get_plan_run(recipe: str, store: Store, cell: Cell) -> PlanRun:
    return to_plain(found(store.get(st.PLAN_RUNS, recipe, cell=cell), f"plan run {recipe!r}", cell))


@router.post("/{recipe}/cancel", dependencies=WRITER)
def cancel_plan_run(recipe: str, services: Forward) -> PlanRun:
    return services.ask("dispatcher", lambda client: client.cancel(recipe))
