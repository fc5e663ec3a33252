"""`cell_state`: one document per cell (`_id` the cell) holding what would otherwise be counted
or searched for: the number of stored results and the dispatcher's running plan runs."""
from __future__ import annotations

from typing import Any

from ..store import CELL_STATE as NAME, Store


def get(store: Store, cell: str | None = None) -> dict[str, Any]:
    return store[NAME].find_one({"_id": cell or store.cfg.cell}) or {}


def result_count(store: Store, cell: str | None = None) -> int:
    """Results stored in the cell, from its counter (kept by task_results.insert)."""
    return int(get(store, cell).get("task_results", 0))


def count_results(store: Store, n: int, cell: str | None = None) -> None:
    cell = cell or store.cfg.cell
    store[NAME].update_one({"_id": cell}, {"$inc": {"task_results": n}, "$setOnInsert": {"cell": cell}}, upsert=True)


def running(store: Store, cell: str | None = None) -> list[str]:
    """The recipes of the cell's running plan runs, oldest first (the dispatcher's list)."""
    return list(get(store, cell).get("running") or [])


def set_running(store: Store, recipes: list[str], cell: str | None = None) -> None:
    cell = cell or store.cfg.cell
    store[NAME].update_one({"_id": cell}, {"$set": {"running": recipes, "cell": cell}}, upsert=True)
