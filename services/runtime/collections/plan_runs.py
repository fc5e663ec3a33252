"""`plan_runs`: the dispatcher's plan runs (the plan, each task's state, how the run ended),
written behind by the dispatcher; `_id` is the cell and the recipe. The running ones are listed
in `cell_state`, so nothing searches this collection on a hot path."""
from __future__ import annotations

import math
from typing import Any, Iterable

from ..store import BARE, PLAN_RUNS as NAME, Store

SCHEMA = "plan_run"


def insert_new(store: Store, doc: dict[str, Any], cell: str | None = None) -> Any:
    """Store an accepted run (journaled); raises Duplicate when its recipe exists. Returns its `_id`."""
    return store.insert_new(NAME, doc, cell)


def write(store: Store, _id: Any, doc: dict[str, Any], cell: str | None = None) -> None:
    """The run's current state, over the stored one."""
    store.replace_by_id(NAME, _id, doc, cell)


def get(store: Store, recipe: str, cell: str | None = None, bare: bool = False) -> dict[str, Any] | None:
    return store.get(NAME, recipe, cell=cell, projection=BARE if bare else None)


def page(store: Store, cell: str | None = None, status: str | None = None, offset: int = 0,
         limit: int = 100) -> list[dict[str, Any]]:
    """The cell's runs newest first, without their plans (a scan on the embedded store)."""
    return store.find(NAME, {"status": status} if status else {}, cell, sort=[("t_start", -1)], skip=offset,
                      limit=limit, projection={"plan": 0})


def find_all(store: Store, fields: Iterable[str], cell: str | None = None, status: str | None = None) -> list[dict[str, Any]]:
    """Every run of the cell (of one status), with these fields: a scan, for audits."""
    return store.find(NAME, {"status": status} if status else {}, cell, projection={f: 1 for f in fields})


def executed_makespan(run: dict[str, Any]) -> tuple[float, int]:
    """(last end - first start, tasks finished) of a run, from the times of its finished tasks
    (each the successful attempt's, stamped by its executor); NaN and 0 when none finished."""
    done = [ts for ts in (run.get("tasks") or {}).values()
            if ts.get("status") == "finished" and ts.get("t_start") is not None and ts.get("t_end") is not None]
    if not done:
        return math.nan, 0
    return max(ts["t_end"] for ts in done) - min(ts["t_start"] for ts in done), len(done)
