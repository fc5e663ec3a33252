from __future__ import annotations

import uuid
from typing import Annotated, Optional

from fastapi import Body, Path

from services.runtime.collections import plans
from services.runtime.extjson import to_plain

from ..dependencies import WRITER, Cell, Forward, Router, Store, found
from ..models import DispatchOptions, Plan, PlanSubmitReply, SolveRequest

router = Router(prefix="/plans", tags=["plans"])
PlanId = Annotated[str, Path(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9_.:-]+$", description="plan id")]


@router.post("", status_code=201, dependencies=WRITER)
def create_plan(request: SolveRequest, services: Forward) -> Plan:
    """Plan a goal with the cell's learned durations and synergies. Body: `goal` (our JSON goal, or the
    authors' goal YAML as a string), `mode` (baseline, synergy, not-neighbouring), `time_limit` (s).
    The plan is stored; dispatch it with `POST /plans/{plan_id}/dispatch`."""
    body = request.sent()
    return services.ask("planner", lambda client: client.solve(body))


@router.get("/{plan_id}")
def get_plan(plan_id: PlanId, store: Store, cell: Cell) -> Plan:
    return to_plain(found(plans.get(store, plan_id, cell), f"plan {plan_id!r}", cell))


@router.post("/{plan_id}/dispatch", status_code=202, dependencies=WRITER)
def dispatch_plan(plan_id: PlanId, store: Store, services: Forward,
                  options: Annotated[Optional[DispatchOptions], Body()] = None) -> PlanSubmitReply:
    """Run a stored plan: it goes to the dispatcher as a new plan run (a fresh recipe unless the body
    names one: `{"recipe": ...}`; `{"replan": false}` keeps the planner from re-planning it)."""
    given = options.sent() if options else {}
    doc = to_plain(found(plans.get(store, plan_id, services.cell), f"plan {plan_id!r}", services.cell))
    plan = {k: doc[k] for k in ("tasks", "planner", "policy") if k in doc}
    plan.update(recipe=given.get("recipe") or f"{plan_id}.r{uuid.uuid4().hex[:8]}", cell=services.cell,
                plan_id=plan_id)
    if "policy" in given:
        plan["policy"] = given["policy"]
    if "replan" in given:
        plan["planner"] = {**(plan.get("planner") or {}), "replan": given["replan"]}
    return services.ask("dispatcher", lambda client: client.submit(plan))
