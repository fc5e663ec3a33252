"""A cell's synergy (or cell model) documents held in memory: read far more often than they change."""
from __future__ import annotations

import threading
import time
from typing import Any, Callable


class SynergyCache:
    """A cell's documents (`load(cell)`: its task_synergies, or its cell model), read once and kept
    until the statistics service announces a change: the matrix is read far more often than it
    changes, and a document-store query per request does not scale. After `ttl` (an announcement
    may be lost) the copy is refreshed in the background while requests keep getting the
    previous one, so no request waits for it."""

    def __init__(self, load: Callable[[str], list[dict[str, Any]]], ttl: float):
        self.load, self.ttl = load, ttl
        self._docs: dict[str, tuple[float, list[dict[str, Any]]]] = {}
        self._refreshing: set[str] = set()
        self._lock = threading.Lock()
        self._load_lock = threading.Lock()

    def _load(self, cell: str) -> list[dict[str, Any]]:
        t = time.monotonic()
        docs = self.load(cell)
        with self._lock:
            self._docs[cell] = (t, docs)
            self._refreshing.discard(cell)
        return docs

    def _refresh(self, cell: str) -> None:
        try:
            self._load(cell)
        except Exception:  # the store is down: keep serving what we have, try again later
            with self._lock:
                self._refreshing.discard(cell)

    def get(self, cell: str) -> list[dict[str, Any]]:
        with self._lock:
            hit = self._docs.get(cell)
            stale = hit is not None and time.monotonic() - hit[0] >= self.ttl
            if stale and cell not in self._refreshing:
                self._refreshing.add(cell)
                threading.Thread(target=self._refresh, args=(cell,), daemon=True).start()
        if hit is not None:
            return hit[1]
        with self._load_lock:  # one first load per cell, not one per waiting request
            with self._lock:
                hit = self._docs.get(cell)
            return hit[1] if hit else self._load(cell)

    def invalidate(self, cell: str) -> None:
        with self._lock:
            self._docs.pop(cell, None)
