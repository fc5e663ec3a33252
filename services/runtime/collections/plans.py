"""`plans`: computed plans (schema `plan`), kept so they can be dispatched later by id."""
from __future__ import annotations

from typing import Any

from ..store import PLANS as NAME, Store

SCHEMA = "plan"


def document(plan: dict[str, Any], plan_id: str) -> dict[str, Any]:
    """What the collection keeps of a computed plan (its `plan_id` first, the natural key)."""
    return {"plan_id": plan_id, **{k: v for k, v in plan.items() if k != "plan_id"}}


def put(store: Store, doc: dict[str, Any], cell: str | None = None) -> bool:
    return store.upsert(NAME, doc, cell)


def get(store: Store, plan_id: str, cell: str | None = None) -> dict[str, Any] | None:
    return store.get(NAME, plan_id, cell=cell)
