"""`task_results`: one document per executed task attempt, append-only and stored exactly once
(its `_id` is the cell and the idempotency key `<recipe>/<task_id>/<attempt>`)."""
from __future__ import annotations

import hashlib
import json
from datetime import datetime
from typing import Any, Iterable, Iterator

from ..store import TASK_RESULTS as NAME, Duplicate, Store, doc_id, errors
from . import cell_state

SCHEMA = "task_result"


def result_key(doc: dict[str, Any]) -> str:
    """Idempotency key of a result: the one it carries, else one derived from the
    authors' ObjectId, else from its content (so re-importing a file stores nothing twice)."""
    if doc.get("idempotency_key"):
        return str(doc["idempotency_key"])
    if doc.get("_id") is not None:
        return f"import:{doc['_id']}"
    basis = json.dumps([doc.get(k) for k in ("recipe", "agent", "name", "t_start", "t_end")], default=str)
    return "content:" + hashlib.sha1(basis.encode()).hexdigest()


def attempt_key(recipe: str, task_id: str, attempt: int) -> str:
    """The idempotency key the task manager gives a task attempt's goal and result."""
    return f"{recipe}/{task_id}/{attempt}"


def insert(store: Store, docs: Iterable[dict[str, Any]], cell: str | None = None) -> tuple[list[str], list[str]]:
    """Insert results; returns (inserted keys, duplicate keys). A duplicate (same
    idempotency key in the cell) is reported, never stored twice."""
    cell = cell or store.cfg.cell
    batch = []
    for d in docs:
        doc = {k: v for k, v in d.items() if k != "_id"}
        doc["cell"] = cell
        doc["idempotency_key"] = result_key(d)
        doc["_id"] = doc_id(NAME, cell, doc)
        if isinstance(doc.get("date"), str):  # JSON messages carry ISO dates; store BSON dates
            try:
                doc["date"] = datetime.fromisoformat(doc["date"].replace("Z", "+00:00"))
            except ValueError:
                pass
        batch.append(doc)
    if not batch:
        return [], []
    keys = [d["idempotency_key"] for d in batch]
    rejected: set[int] = set()
    try:
        results = store.journaled(NAME)
        if len(batch) == 1:  # the task manager's case: cheaper than a bulk of one
            results.insert_one(batch[0])
        else:
            results.insert_many(batch, ordered=False)
    except Duplicate:
        rejected = {0}
    except errors.BulkWriteError as exc:
        other = [e for e in exc.details.get("writeErrors", []) if e.get("code") != 11000]
        if other:
            raise
        rejected = {e["index"] for e in exc.details["writeErrors"]}
    inserted = [k for i, k in enumerate(keys) if i not in rejected]
    dup = [k for i, k in enumerate(keys) if i in rejected]
    if inserted:
        # After the insert, so the counter never exceeds what is stored; a writer killed in
        # between leaves it short by that batch (a lost announcement of those results would
        # then go unseen by the statistics' check until its next full recompute).
        cell_state.count_results(store, len(inserted), cell)
    return inserted, dup


def get(store: Store, key: str, cell: str | None = None, fields: Iterable[str] | None = None) -> dict[str, Any] | None:
    """The result with this idempotency key (by `_id`), or None."""
    return store.get(NAME, key, cell=cell, projection=_only(fields))


def count(store: Store, cell: str | None = None, **filt: Any) -> int:
    """Results stored in the cell: its counter without a filter, a count (a scan on the
    embedded store) with one."""
    return store.count(NAME, filt, cell) if filt else cell_state.result_count(store, cell)


def page(store: Store, cell: str | None = None, *, after: str | None = None, offset: int = 0, limit: int = 100,
         **filt: Any) -> list[dict[str, Any]]:
    """One page of results: after the `_id` `after` in `_id` order, else from `offset` in time order."""
    if after is not None:
        return store.find(NAME, {**filt, "_id": {"$gt": after}}, cell, sort=[("_id", 1)], limit=limit)
    return store.find(NAME, filt, cell, sort=[("t_start", 1), ("_id", 1)], skip=offset, limit=limit)


def find_all(store: Store, cell: str | None = None, fields: Iterable[str] | None = None) -> list[dict[str, Any]]:
    """Every result of the cell (only `fields`, if given), in time order: a scan (exports, audits),
    never a hot path."""
    return store.find(NAME, cell=cell, sort=[("t_start", 1), ("_id", 1)], projection=_only(fields))


def scan(store: Store, fields: Iterable[str] | None = None, cell: str | None = None) -> Iterator[dict[str, Any]]:
    """Every result of the cell, streamed (a full refit)."""
    return store.scan(NAME, cell=cell, projection=_only(fields))


def _only(fields: Iterable[str] | None) -> dict[str, int] | None:
    return {f: 1 for f in fields} if fields else None
