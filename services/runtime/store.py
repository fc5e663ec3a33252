"""Document store on pymongo, for MongoDB 7 and FerretDB 1.24 alike.

Only plain CRUD, unique indexes and find/sort/skip/limit are used: FerretDB lacks $avg/$min/
$max/$push/$lookup and transactions, so statistics are computed in numpy, not in pipelines.
Every document carries its `cell`, so one database serves many cells.

Every keyed document's `_id` is its natural key (`<cell>/<key>`, see `doc_id`), and the hot paths
read and write by `_id`: the embedded store hands only `_id` filters to SQLite and decodes the whole
collection for any other, so a lookup by any other field costs more with every document stored.
Counts the services need often are kept as counters in `cell_state` instead of counted.

What each collection holds, and how it is written and queried, is its own module's business
(services.runtime.collections); this module knows natural keys and plain CRUD only.
"""
from __future__ import annotations

from typing import Any, Iterator
from urllib.parse import quote

import pymongo
from pymongo import ASCENDING, errors
from pymongo.write_concern import WriteConcern

from .config import RuntimeConfig

TASK_PROPERTIES = "task_properties"
TASK_RESULTS = "task_results"
TASK_DURATIONS = "task_durations"
TASK_SYNERGIES = "task_synergies"
CELL_MODEL = "cell_model"
PLANS = "plans"
PLAN_RUNS = "plan_runs"
CELL_STATE = "cell_state"  # one document per cell (_id: the cell): counters, the running plan runs
META = "meta"              # the store's own bookkeeping (the _id scheme's migration)

# Natural key of each collection (within a cell): what makes a document unique.
NATURAL_KEYS: dict[str, tuple[str, ...]] = {
    TASK_PROPERTIES: ("name",),
    TASK_RESULTS: ("idempotency_key",),
    TASK_DURATIONS: ("agent", "name"),
    TASK_SYNERGIES: ("agent", "agent_skill", "concurrent_agent", "concurrent_skill"),
    CELL_MODEL: ("agent", "name"),
    PLANS: ("plan_id",),
    PLAN_RUNS: ("recipe",),
}
SECONDARY_INDEXES: dict[str, list[tuple[str, ...]]] = {
    TASK_RESULTS: [("recipe",), ("agent", "name"), ("t_start",)],
}

# Server selection timeouts, lost connections and network timeouts all derive from this.
StoreUnavailable = errors.ConnectionFailure
# A document whose natural key is taken already.
Duplicate = errors.DuplicateKeyError
# For writes acknowledged to someone as kept (results, accepted plan runs): MongoDB's default
# acknowledges a write before its journal is on disk (up to 100 ms later), so a power cut could
# lose it. The embedded docstore commits every write to disk anyway and accepts the option.
JOURNALED = WriteConcern(j=True)
BARE = {"_id": 0, "cell": 0}  # a projection: the document without the store's own fields


def without_id(doc: dict[str, Any]) -> dict[str, Any]:
    """The document without its `_id` (an imported one's is not ours: the store makes its own)."""
    return {k: v for k, v in doc.items() if k != "_id"}
ID_SCHEME = 2  # version of the _id scheme; stores written before it are migrated once


def doc_id(collection: str, cell: str, doc: dict[str, Any] | None = None, *values: Any) -> str:
    """The `_id` of a keyed document: its cell and natural key (from `doc`, or the key values
    given), e.g. `cell1/learn-001` for a plan run, `cell1/learn-001/r0_pick/0` for a result.
    A single key value is taken as it is (a cell has no `/`, so it stays unambiguous); several
    are each percent-quoted, so that a `/` inside one cannot make two keys equal."""
    key = NATURAL_KEYS[collection]
    parts = [doc[k] for k in key] if doc is not None else list(values)
    if len(parts) != len(key):
        raise ValueError(f"{collection}: natural key {key} needs {len(key)} values, got {len(parts)}")
    if len(parts) == 1:
        return f"{cell}/{parts[0]}"
    return "/".join([cell, *(quote(str(v), safe="") for v in parts)])


class Store:
    def __init__(self, cfg: RuntimeConfig, timeout_ms: int = 3000, **client_options: Any):
        self.cfg = cfg
        self.client: pymongo.MongoClient = pymongo.MongoClient(
            cfg.mongo_url,
            serverSelectionTimeoutMS=timeout_ms,
            connectTimeoutMS=timeout_ms,
            socketTimeoutMS=max(timeout_ms, 10000),
            tz_aware=True,
            appname="coworkcell",
            **client_options,
        )
        self.db = self.client[cfg.mongo_db]

    def __enter__(self) -> "Store":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        self.client.close()

    def __getitem__(self, collection: str):
        return self.db[collection]

    def ping(self) -> None:
        self.client.admin.command("ping")

    def ensure_indexes(self) -> None:
        """Idempotent: create_index with the same spec twice is a no-op on both servers."""
        for coll, key in NATURAL_KEYS.items():
            self.db[coll].create_index(
                [("cell", ASCENDING)] + [(k, ASCENDING) for k in key], unique=True, name="natural_key"
            )
        for coll, indexes in SECONDARY_INDEXES.items():
            for key in indexes:
                self.db[coll].create_index([("cell", ASCENDING)] + [(k, ASCENDING) for k in key])
        self.migrate_ids()

    def migrate_ids(self) -> None:
        """A store written before the natural-key `_id`s (ObjectIds then) gets them, once: a scan
        of every keyed collection the first time, a single lookup of the marker afterwards."""
        if (self.db[META].find_one({"_id": "id_scheme"}) or {}).get("version", 0) >= ID_SCHEME:
            return
        moved_results: dict[str, int] = {}
        for coll, key in NATURAL_KEYS.items():
            for d in list(self.db[coll].find({})):
                if "cell" not in d or any(k not in d for k in key):
                    continue
                want = doc_id(coll, d["cell"], d)
                if d["_id"] == want:
                    continue
                # delete first: the natural-key index refuses a second copy
                self.db[coll].delete_one({"_id": d["_id"]})
                try:
                    self.db[coll].insert_one({**d, "_id": want})
                except errors.DuplicateKeyError:  # another service migrating at the same time moved it
                    continue
                if coll == TASK_RESULTS:  # stored before there was a counter: counted now, by who moved it
                    moved_results[d["cell"]] = moved_results.get(d["cell"], 0) + 1
        from .collections import cell_state  # its module imports this one

        for cell, n in moved_results.items():
            cell_state.count_results(self, n, cell)
        self.db[META].replace_one({"_id": "id_scheme"}, {"version": ID_SCHEME}, upsert=True)

    # -- keyed documents: upsert by natural key --------------------------------
    def _body(self, doc: dict[str, Any], cell: str | None) -> dict[str, Any]:
        """The document as stored: in its cell, without an _id of its own (the caller sets it)."""
        return {**{k: v for k, v in doc.items() if k != "_id"}, "cell": cell or self.cfg.cell}

    def journaled(self, collection: str):
        """The collection, for writes acknowledged only once in the journal (JOURNALED)."""
        return self.db.get_collection(collection, write_concern=JOURNALED)

    def upsert(self, collection: str, doc: dict[str, Any], cell: str | None = None) -> bool:
        """Insert or replace by natural key; returns True if a new document was created."""
        body = self._body(doc, cell)
        res = self.db[collection].replace_one({"_id": doc_id(collection, body["cell"], body)}, body, upsert=True)
        return res.upserted_id is not None

    def insert_new(self, collection: str, doc: dict[str, Any], cell: str | None = None) -> str:
        """Insert a document whose natural key must be new (raising Duplicate otherwise); returns
        its _id, once it is in the journal."""
        body = self._body(doc, cell)
        body["_id"] = doc_id(collection, body["cell"], body)
        return self.journaled(collection).insert_one(body).inserted_id

    def get(self, collection: str, *key: Any, cell: str | None = None,
            projection: dict[str, int] | None = None) -> dict[str, Any] | None:
        """The document with this natural key (e.g. get(PLAN_RUNS, recipe)), or None."""
        return self.db[collection].find_one({"_id": doc_id(collection, cell or self.cfg.cell, None, *key)}, projection)

    def delete(self, collection: str, *key: Any, cell: str | None = None) -> bool:
        return self.db[collection].delete_one({"_id": doc_id(collection, cell or self.cfg.cell, None, *key)}).deleted_count > 0

    def replace_by_id(self, collection: str, _id: Any, doc: dict[str, Any], cell: str | None = None) -> None:
        """Replace (or re-create) the document with this _id."""
        self.db[collection].replace_one({"_id": _id}, self._body(doc, cell), upsert=True)

    def replace_all(self, collection: str, docs: list[dict[str, Any]], cell: str | None = None,
                    previous: dict[tuple, dict[str, Any]] | None = None) -> dict[tuple, dict[str, Any]]:
        """Make the cell's collection hold exactly docs (derived collections: durations,
        synergies). Upserts first, then removes what is no longer computed, so readers never
        see an empty collection in between. With `previous` (what the last call returned) only
        documents that changed are written: each write is serialised in the store, and a
        recompute after one new result changes a handful of documents, not all of them."""
        cell = cell or self.cfg.cell
        key = NATURAL_KEYS[collection]
        current = {tuple(d[k] for k in key): d for d in docs}
        for k, d in current.items():
            if previous is None or previous.get(k) != d:
                self.upsert(collection, d, cell)
        if previous is None:  # a scan of the collection, but once (it holds no results)
            for old in self.db[collection].find({"cell": cell}, {k: 1 for k in key}):
                if tuple(old.get(k) for k in key) not in current:
                    self.db[collection].delete_one({"_id": old["_id"]})
        else:
            for k in previous.keys() - current.keys():
                self.delete(collection, *k, cell=cell)
        return current

    def find(self, collection: str, filt: dict[str, Any] | None = None, cell: str | None = None,
             sort: list[tuple[str, int]] | None = None, skip: int = 0, limit: int = 0,
             projection: dict[str, int] | None = None) -> list[dict[str, Any]]:
        q = {"cell": cell or self.cfg.cell, **(filt or {})}
        cur = self.db[collection].find(q, projection)
        if sort:
            cur = cur.sort(sort)
        if skip:
            cur = cur.skip(skip)
        if limit:
            cur = cur.limit(limit)
        return list(cur)

    def scan(self, collection: str, filt: dict[str, Any] | None = None, cell: str | None = None,
             projection: dict[str, int] | None = None, batch_size: int = 2000) -> Iterator[dict[str, Any]]:
        """Every document of the cell matching filt, streamed in batches. A scan of the whole
        collection on the embedded store: for exports and full refits, never a hot path."""
        yield from self.db[collection].find({"cell": cell or self.cfg.cell, **(filt or {})}, projection,
                                            batch_size=batch_size)

    def count(self, collection: str, filt: dict[str, Any] | None = None, cell: str | None = None) -> int:
        return self.db[collection].count_documents({"cell": cell or self.cfg.cell, **(filt or {})})
