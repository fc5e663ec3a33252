"""`task_synergies`: the learned synergy coefficient of each ordered pair of concurrent tasks
(the authors' method), written whole by the statistics service after every recompute."""
from __future__ import annotations

from typing import Any

from ..store import BARE, NATURAL_KEYS, TASK_SYNERGIES as NAME, Store, without_id

SCHEMA = "task_synergy"
KEY = NATURAL_KEYS[NAME]


def find(store: Store, cell: str | None = None, bare: bool = False) -> list[dict[str, Any]]:
    """The cell's documents in key order; `bare`: without `_id` and `cell`."""
    return store.find(NAME, cell=cell, sort=[(k, 1) for k in KEY], projection=BARE if bare else None)


def count(store: Store, cell: str | None = None) -> int:
    return store.count(NAME, cell=cell)


def replace_all(store: Store, docs: list[dict[str, Any]], previous=None, cell: str | None = None):
    """Make the cell's synergies exactly `docs` (see Store.replace_all for `previous`)."""
    return store.replace_all(NAME, docs, cell, previous)


def from_authors(doc: dict[str, Any]) -> dict[str, Any]:
    """An imported document in our spelling: the authors called the synergy `dynamic_risk`, and
    their compound `_id` carries nothing its fields do not."""
    doc = without_id(doc)
    if "dynamic_risk" in doc:
        doc.setdefault("synergy", doc.pop("dynamic_risk"))
    return doc
