"""`hrc import` / `hrc export`: mongoexport files <-> the store, idempotently. Like mongoexport
it works on whole collections by natural key; what a document means is its collection module's."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.runtime import extjson, schemas, store as st
from services.runtime.collections import EXCHANGED, SCHEMAS as COLLECTION_SCHEMAS, task_results

# An imported document in our spelling, per collection that has another (the authors').
FROM_AUTHORS = {m.NAME: m.from_authors for m in EXCHANGED if hasattr(m, "from_authors")}


class ImportError_(ValueError):
    pass


@dataclass
class ImportReport:
    collection: str
    read: int = 0
    new: int = 0
    present: int = 0
    skipped: int = 0


def normalise(collection: str, doc: dict[str, Any]) -> dict[str, Any]:
    """The authors' spellings to ours (see each collection's `from_authors`)."""
    return FROM_AUTHORS[collection](doc) if collection in FROM_AUTHORS else dict(doc)


def files_to_import(path: Path, collection: str | None) -> list[tuple[str, Path]]:
    if path.is_dir():
        found = [(c, path / f"{c}.json") for c in COLLECTION_SCHEMAS if (path / f"{c}.json").is_file()]
        if not found:
            raise ImportError_(f"{path}: no file named like a collection ({', '.join(c + '.json' for c in COLLECTION_SCHEMAS)})")
        return found
    if not path.is_file():
        raise ImportError_(f"{path}: no such file or folder")
    name = collection or path.name.split(".")[0]
    if name not in COLLECTION_SCHEMAS:
        raise ImportError_(f"{path}: cannot tell the collection from the file name; pass --collection "
                           f"({', '.join(COLLECTION_SCHEMAS)})")
    return [(name, path)]


def load_valid(collection: str, path: Path, skip_invalid: bool) -> tuple[list[dict[str, Any]], int]:
    docs = extjson.read_documents(path)
    good, skipped = [], 0
    for i, raw in enumerate(docs):
        doc = normalise(collection, raw)
        try:
            schemas.validate(COLLECTION_SCHEMAS[collection], extjson.to_plain(doc))
        except schemas.SchemaError as exc:
            if not skip_invalid:
                ident = f" (_id {raw['_id']})" if "_id" in raw else ""
                raise ImportError_(f"{path}: record {i}{ident}: {exc.reason}") from None
            skipped += 1
            continue
        good.append(doc)
    return good, skipped


def load_import(path: Path, collection: str | None = None,
                skip_invalid: bool = False) -> list[tuple[str, list[dict[str, Any]], int]]:
    """Every file of an import read and validated, before anything is written:
    [(collection, documents, skipped)]."""
    return [(c, *load_valid(c, p, skip_invalid)) for c, p in files_to_import(Path(path), collection)]


def write_import(store: st.Store, loaded: list[tuple[str, list[dict[str, Any]], int]],
                 cell: str | None = None) -> list[ImportReport]:
    reports = []
    for coll, docs, skipped in loaded:
        rep = ImportReport(coll, read=len(docs) + skipped, skipped=skipped)
        if coll == task_results.NAME:
            inserted, dup = task_results.insert(store, docs, cell)
            rep.new, rep.present = len(inserted), len(dup)
        else:
            for d in docs:
                if store.upsert(coll, d, cell):
                    rep.new += 1
                else:
                    rep.present += 1
        reports.append(rep)
    return reports


def export_cell(store: st.Store, out: Path, cell: str | None = None,
                collections: list[str] | None = None) -> dict[str, int]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    counts = {}
    for coll in collections or list(COLLECTION_SCHEMAS):
        if coll == task_results.NAME:
            docs = task_results.find_all(store, cell)
        else:
            docs = store.find(coll, cell=cell, sort=[("_id", 1)])
        extjson.write_documents(out / f"{coll}.json", docs)
        counts[coll] = len(docs)
    return counts
