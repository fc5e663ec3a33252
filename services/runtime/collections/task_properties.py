"""`task_properties`: what each task is (type, agents that can do it, goal, description)."""
from __future__ import annotations

from typing import Any

from ..store import BARE, TASK_PROPERTIES as NAME, Store

SCHEMA = "task_properties"


def find(store: Store, cell: str | None = None, agent: str | None = None, type: str | None = None,
         bare: bool = False) -> list[dict[str, Any]]:
    """The cell's task properties by name, optionally of one agent or one type; `bare`: without
    the store's own fields (`_id`, `cell`)."""
    filt = {k: v for k, v in {"agent": agent, "type": type}.items() if v is not None}
    return store.find(NAME, filt, cell, sort=[("name", 1)], projection=BARE if bare else None)


def by_name(store: Store, cell: str | None = None) -> dict[str, dict[str, Any]]:
    return {p["name"]: p for p in find(store, cell, bare=True)}


def names(store: Store, cell: str | None = None) -> set[str]:
    return {p["name"] for p in store.find(NAME, cell=cell, projection={"name": 1})}


def get(store: Store, name: str, cell: str | None = None) -> dict[str, Any] | None:
    return store.get(NAME, name, cell=cell)


def exists(store: Store, name: str, cell: str | None = None) -> bool:
    return store.get(NAME, name, cell=cell, projection={"_id": 1}) is not None


def description(store: Store, name: str, cell: str | None = None) -> str | None:
    """What the operator is told about the task; None for an unknown task."""
    doc = store.get(NAME, name, cell=cell, projection={"description": 1})
    return None if doc is None else doc.get("description") or ""


def put(store: Store, doc: dict[str, Any], cell: str | None = None) -> bool:
    """Insert or replace by name; True if the task is new."""
    return store.upsert(NAME, doc, cell)


def delete(store: Store, name: str, cell: str | None = None) -> bool:
    return store.delete(NAME, name, cell=cell)
