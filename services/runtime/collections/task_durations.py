"""`task_durations`: the learned expected duration of each (agent, task), written whole by the
statistics service after every recompute."""
from __future__ import annotations

from typing import Any

from ..store import BARE, NATURAL_KEYS, TASK_DURATIONS as NAME, Store, without_id

SCHEMA = "task_duration"
KEY = NATURAL_KEYS[NAME]


def find(store: Store, cell: str | None = None, agent: str | None = None, name: str | None = None,
         bare: bool = False) -> list[dict[str, Any]]:
    """The cell's durations by agent and task; `bare`: without `_id` and `cell`."""
    filt = {k: v for k, v in {"agent": agent, "name": name}.items() if v is not None}
    return store.find(NAME, filt, cell, sort=[(k, 1) for k in KEY], projection=BARE if bare else None)


def replace_all(store: Store, docs: list[dict[str, Any]], previous=None, cell: str | None = None):
    """Make the cell's durations exactly `docs` (see Store.replace_all for `previous`)."""
    return store.replace_all(NAME, docs, cell, previous)


# An imported document: the authors' compound `_id` carries nothing its fields do not.
from_authors = without_id
