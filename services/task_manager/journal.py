"""The task manager's result journal: every result is made durable here (appended and fsynced)
before the dispatcher hears of it, and written to the store behind, in batches.

The file is append-only JSON lines: `{"result": doc}` when a result arrives, `{"stored": [keys]}`
once the store has acknowledged those (a marker lost in a crash only means a repeated write,
which the store's unique idempotency key turns into a duplicate, never a second copy). It is
rewritten with just the results still to store when the markers have grown it, so it stays small.
A torn last line (a crash mid-append) was never acknowledged, and is skipped.
"""
from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from typing import Any

COMPACT_BYTES = 1 << 20  # rewrite the file once it is this big and twice its last rewrite


def journal_path(data_dir: str | Path, cell: str) -> Path:
    """Where the task manager of `cell` keeps its result journal."""
    return Path(data_dir) / "task_manager" / cell / "results.jsonl"


def unstored_in(path: Path) -> dict[str, dict[str, Any]]:
    """Idempotency key -> result of what a journal file holds and the store has not acknowledged.
    Only reads, so it may watch a live task manager's journal (a torn last line is one being
    appended; a rewrite replaces the file whole)."""
    unstored: dict[str, dict[str, Any]] = {}
    try:
        f = open(path, encoding="utf-8", errors="replace")
    except FileNotFoundError:
        return unstored
    with f:
        for line in f:
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                continue  # torn by a crash mid-write: never acknowledged
            if not isinstance(entry, dict):
                continue
            if "stored" in entry:
                for key in entry["stored"]:
                    unstored.pop(key, None)
                continue
            doc = entry.get("result", entry)  # the old outbox held bare documents
            if isinstance(doc, dict) and doc.get("idempotency_key"):
                unstored[doc["idempotency_key"]] = doc
    return unstored


class ResultJournal:
    def __init__(self, path: Path, legacy_outbox: Path | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._unstored: dict[str, dict[str, Any]] = {}  # idempotency key -> result, in arrival order
        self._load(self.path)
        carried = self._load(legacy_outbox) if legacy_outbox and legacy_outbox.exists() else False
        self._base = self._rewrite()
        if carried:  # an older version's outbox: its results are in the journal now
            legacy_outbox.unlink()
        self._file = open(self.path, "a", encoding="utf-8")

    def _load(self, path: Path) -> bool:
        if not path.exists():
            return False
        self._unstored.update(unstored_in(path))
        return True

    def _rewrite(self) -> int:
        """The file with just the results still to store; returns its size."""
        tmp = self.path.with_suffix(".tmp")
        with open(tmp, "w", encoding="utf-8") as f:
            f.writelines(json.dumps({"result": d}) + "\n" for d in self._unstored.values())
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(self.path)
        dir_fd = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)  # the rename itself survives a power cut
        finally:
            os.close(dir_fd)
        return self.path.stat().st_size

    def __len__(self) -> int:
        with self._lock:
            return len(self._unstored)

    def close(self) -> None:
        with self._lock:
            self._file.close()

    def unstored(self, limit: int | None = None) -> list[dict[str, Any]]:
        with self._lock:
            docs = list(self._unstored.values())
        return docs[:limit] if limit else docs

    def append(self, doc: dict[str, Any]) -> None:
        """Durable when this returns (written and fsynced)."""
        line = json.dumps({"result": doc}) + "\n"
        with self._lock:
            self._file.write(line)
            self._file.flush()
            os.fsync(self._file.fileno())
            self._unstored[doc["idempotency_key"]] = doc

    def mark_stored(self, keys: list[str]) -> None:
        """The store has these; no fsync: losing the marker only repeats a write."""
        with self._lock:
            for key in keys:
                self._unstored.pop(key, None)
            self._file.write(json.dumps({"stored": keys}) + "\n")
            self._file.flush()
            if self._file.tell() > max(COMPACT_BYTES, 2 * self._base):
                self._file.close()
                self._base = self._rewrite()
                self._file = open(self.path, "a", encoding="utf-8")
