"""The HMI's small durable state: the current goal, those waiting, and the finished results.

One JSON file, replaced atomically (write, fsync, rename) on every change, so a process
killed at any moment leaves either the old or the new state, never a torn file.
"""
from __future__ import annotations

import json
import logging
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.runtime.executor import ExecutorState

log = logging.getLogger("hmi.durable")

FORMAT = 2
KEEP_FINISHED = 2000  # goal_ids remembered for re-answering; the oldest are forgotten first


class StateFileError(RuntimeError):
    """The state file exists but cannot be used."""


@dataclass
class State(ExecutorState):
    """The executor's state (services.runtime.executor: the current goal shown to the operator or
    handed to the simulated human, those waiting, the results given), and the last finished
    task for the page. A job's `data` holds what the page shows of it: progress, detail,
    sim_started (the simulated human answered for it), cancel_reason (a cancel forwarded to it)."""

    keep: int = KEEP_FINISHED
    last: dict[str, Any] | None = None

    def to_doc(self) -> dict[str, Any]:
        return {"format": FORMAT, **super().to_doc(), "last": self.last}

    @classmethod
    def from_doc(cls, doc: dict[str, Any], keep: int = KEEP_FINISHED) -> "State":
        if doc.get("format") == 1:  # before the executor base: one agent's current goal and queue
            doc = _from_format_1(doc)
        elif doc.get("format") != FORMAT:
            raise StateFileError(f"unknown state format {doc.get('format')!r}")
        base = ExecutorState.from_doc(doc, keep)
        return cls(current=base.current, waiting=base.waiting, finished=base.finished, keep=keep, last=doc.get("last"))


def _from_format_1(doc: dict[str, Any]) -> dict[str, Any]:
    def job(a: dict[str, Any]) -> dict[str, Any]:
        return {"agent": a["goal"]["agent"], "goal": a["goal"], "t_start": float(a["t_start"]),
                "data": {k: a[k] for k in ("progress", "detail", "sim_started", "cancel_reason") if k in a}}
    current = [job(doc["current"])] if doc.get("current") else []
    queue = [job(a) for a in doc.get("queue", [])]
    return {"format": FORMAT, "current": {j["agent"]: j for j in current},
            "waiting": {j["agent"]: [q for q in queue if q["agent"] == j["agent"]] for j in current + queue},
            "finished": doc.get("finished", []), "last": doc.get("last")}


class StateFile:
    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)

    def load(self) -> State:
        """The saved state; an empty one if there is none. A corrupt file is kept aside
        (renamed *.corrupt) and reported, so the HMI still starts."""
        try:
            raw = self.path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return State()
        try:
            return State.from_doc(json.loads(raw))
        except (ValueError, KeyError, TypeError, StateFileError) as exc:
            aside = self.path.with_suffix(".corrupt")
            os.replace(self.path, aside)
            log.error("state file unusable; starting empty", extra={"path": str(self.path), "moved_to": str(aside),
                                                                    "reason": str(exc)})
            return State()

    def save(self, state: State) -> None:
        data = json.dumps(state.to_doc(), separators=(",", ":")).encode()
        fd, tmp = tempfile.mkstemp(prefix=".state-", dir=self.path.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            raise
        dir_fd = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
