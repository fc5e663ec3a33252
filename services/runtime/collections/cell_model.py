"""`cell_model`: the statistics service's robust model, one document per (agent, task): the
nominal duration and its spread, and the synergies with every concurrent task, per phase."""
from __future__ import annotations

from typing import Any, Iterable

from ..store import BARE, NATURAL_KEYS, CELL_MODEL as NAME, Store, without_id

SCHEMA = "cell_model"
KEY = NATURAL_KEYS[NAME]


def find(store: Store, cell: str | None = None, bare: bool = False) -> list[dict[str, Any]]:
    """The cell's documents in key order; `bare`: without `_id` and `cell`."""
    return store.find(NAME, cell=cell, sort=[(k, 1) for k in KEY], projection=BARE if bare else None)


def replace_all(store: Store, docs: list[dict[str, Any]], previous=None, cell: str | None = None):
    """Make the cell's model exactly `docs` (see Store.replace_all for `previous`)."""
    return store.replace_all(NAME, docs, cell, previous)


# An imported document: its `_id` is ours to make.
from_authors = without_id


def get(store: Store, agent: str, name: str, cell: str | None = None,
        fields: Iterable[str] | None = None) -> dict[str, Any] | None:
    """The model of one (agent, task) (only `fields`, if given), by `_id`."""
    return store.get(NAME, agent, name, cell=cell, projection={f: 1 for f in fields} if fields else None)
