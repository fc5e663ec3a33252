"""`cell_model`: the statistics service's robust model, one document per (agent, task): the
nominal duration and its spread, and the synergies with every concurrent task, per phase."""
from __future__ import annotations

import base64
import binascii
from typing import Any, Iterable

import numpy as np

from ..store import BARE, NATURAL_KEYS, CELL_MODEL as NAME, Store, without_id

SCHEMA = "cell_model"
KEY = NATURAL_KEYS[NAME]


def find(store: Store, cell: str | None = None, bare: bool = False) -> list[dict[str, Any]]:
    """The cell's documents in key order; `bare`: without `_id` and `cell`."""
    return store.find(NAME, cell=cell, sort=[(k, 1) for k in KEY], projection=BARE if bare else None)


def replace_all(store: Store, docs: list[dict[str, Any]], previous=None, cell: str | None = None):
    """Make the cell's model exactly `docs` (see Store.replace_all for `previous`)."""
    return store.replace_all(NAME, docs, cell, previous)


def pack_floats(values: np.ndarray) -> str:
    """A long array of numbers as one field: base64 of little-endian float32. The store pays per array
    element (FerretDB decodes each), and a synergy's residuals by offset are thousands of them: as
    numbers, one refit's 8 documents took 0.3-0.75 s to write and 0.4 s to read; as strings 0.1 s
    and 0.05 s."""
    return base64.b64encode(np.ascontiguousarray(values, dtype="<f4").tobytes()).decode("ascii")


def unpack_floats(text: Any) -> np.ndarray:
    """pack_floats' array (float64); ValueError if `text` is not one."""
    if not isinstance(text, str):
        raise ValueError("not a string")
    try:
        raw = base64.b64decode(text, validate=True)
    except binascii.Error:
        raise ValueError("not base64") from None
    if len(raw) % 4:
        raise ValueError("not a whole number of float32")
    return np.frombuffer(raw, dtype="<f4").astype(np.float64)


# An imported document: its `_id` is ours to make.
from_authors = without_id


def get(store: Store, agent: str, name: str, cell: str | None = None,
        fields: Iterable[str] | None = None) -> dict[str, Any] | None:
    """The model of one (agent, task) (only `fields`, if given), by `_id`."""
    return store.get(NAME, agent, name, cell=cell, projection={f: 1 for f in fields} if fields else None)
