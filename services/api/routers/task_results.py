from __future__ import annotations

from typing import Annotated, Any, Optional

from fastapi import Body, HTTPException, Query

from services.runtime.collections import task_results
from services.runtime.extjson import to_plain

from ..dependencies import WRITER, Cell, NameFilter, Router, Store
from ..models import InsertReport, ResultsPage, TaskResultBody

router = Router(prefix="/task-results", tags=["task results"])


@router.get("")
def list_results(
    store: Store, cell: Cell, agent: NameFilter = None, name: NameFilter = None,
    recipe: Annotated[Optional[str], Query(min_length=1, max_length=256)] = None,
    outcome: Annotated[Optional[int], Query(ge=0, le=1, description="1 success, 0 failure")] = None,
    t_from: Annotated[Optional[float], Query(ge=0, description="t_start >= t_from (epoch s)")] = None,
    t_to: Annotated[Optional[float], Query(ge=0, description="t_start < t_to (epoch s)")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100, offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
    after: Annotated[Optional[str], Query(min_length=1, max_length=600,
                                          description="the `next` of the previous page: results after it, in _id order")] = None,
) -> ResultsPage:
    """Stored results, filtered. Pages in `_id` order with `after` (the previous page's `next`;
    no skipping over earlier pages), or in time order with `offset`. On the embedded store
    any filter reads the whole collection; `total` without a filter is the cell's counter."""
    if t_from is not None and t_to is not None and t_to < t_from:
        raise HTTPException(400, "t_to must not be before t_from")
    filt: dict[str, Any] = {k: v for k, v in {"agent": agent, "name": name, "recipe": recipe,
                                              "outcome": outcome}.items() if v is not None}
    if t_from is not None or t_to is not None:
        filt["t_start"] = {k: v for k, v in (("$gte", t_from), ("$lt", t_to)) if v is not None}
    total = task_results.count(store, cell, **filt)
    items = task_results.page(store, cell, after=after, offset=offset, limit=limit, **filt)
    page = {"total": total, "limit": limit, "offset": offset, "items": [to_plain(d) for d in items]}
    if after is not None or len(items) == limit:
        page["next"] = items[-1]["_id"] if len(items) == limit else None
    return page


@router.post("", dependencies=WRITER)
def add_results(docs: Annotated[list[TaskResultBody], Body(max_length=10000)], store: Store, cell: Cell) -> InsertReport:
    """Store results in bulk. Each is validated; a result whose idempotency key (or, for
    imports, _id/content) is already stored is reported as a duplicate, not stored again.
    Like imported ones, they reach the statistics by its reconcile pass: only the task
    manager announces stored results on the bus (services.runtime.access)."""
    valid = [d.document("task_result", f"item {i}") for i, d in enumerate(docs)]
    inserted, duplicates = task_results.insert(store, valid, cell)
    return InsertReport(inserted=len(inserted), duplicates=duplicates)
