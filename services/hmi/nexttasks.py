"""The agent's upcoming tasks, read from the dispatcher's plan run in the store."""
from __future__ import annotations

import logging
import threading
from typing import Any

from pymongo import errors as mongo_errors

from services.runtime import store as st
from services.runtime.collections import cell_state, plan_runs, task_properties

from .executor import HumanExecutor

log = logging.getLogger("hmi.next")

MAX_SHOWN = 20


def pending_tasks(store: st.Store, cell: str, agent: str, recipe: str | None,
                  current_task_id: str | None) -> list[dict[str, Any]]:
    """Pending tasks of `agent` after `current_task_id` in plan order (an agent runs its
    tasks in list order), from the run `recipe`, or the latest running one if none is known."""
    if not recipe:  # the newest running run, from the dispatcher's list (no scan of the runs)
        running = cell_state.running(store, cell)
        recipe = running[-1] if running else None
    run = plan_runs.get(store, recipe, cell) if recipe else None
    if run is None:
        return []
    plan_tasks = (run.get("plan") or {}).get("tasks") or []
    status = run.get("tasks") or {}
    mine = [t for t in plan_tasks if isinstance(t, dict) and t.get("agent") == agent]
    ids = [t.get("id") for t in mine]
    after = ids.index(current_task_id) + 1 if current_task_id in ids else 0
    upcoming = [t for t in mine[after:]
                if t.get("id") != current_task_id
                and (status.get(t.get("id")) or {}).get("status", "pending") == "pending"][:MAX_SHOWN]
    names = sorted({t["name"] for t in upcoming if t.get("name")})
    descriptions = {}
    for name in names:
        text = task_properties.description(store, name, cell)
        if text is not None:
            descriptions[name] = text
    return [{"source": "plan", "task_id": t.get("id"), "name": t.get("name", ""),
             "description": descriptions.get(t.get("name"), ""), "duration_planned": t.get("duration_planned"),
             "recipe": run.get("recipe")} for t in upcoming]


class NextTasksRefresher:
    """Re-reads the next tasks every `interval` seconds and whenever poked (a goal changed,
    a plan event arrived). Never raises: an unreachable store shows no next tasks."""

    def __init__(self, executor: HumanExecutor, store: st.Store, interval: float):
        self.executor = executor
        self.store = store
        self.interval = interval
        self._poke = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="hmi-next", daemon=True)
        self._down_logged = False

    def start(self) -> None:
        self._thread.start()

    def poke(self, *_: Any) -> None:
        self._poke.set()

    def stop(self) -> None:
        self._stop.set()
        self._poke.set()
        self._thread.join(timeout=5)

    def refresh(self) -> None:
        recipe, task_id = self.executor.plan_context()
        try:
            tasks = pending_tasks(self.store, self.executor.cfg.cell, self.executor.agent, recipe, task_id)
            status = "up"
            if self._down_logged:
                log.info("store reachable again")
                self._down_logged = False
        except (mongo_errors.PyMongoError, ValueError, TypeError, KeyError, AttributeError) as exc:
            tasks, status = [], "down"
            if not self._down_logged:
                log.warning("next tasks unavailable", extra={"reason": f"{type(exc).__name__}: {exc}"[:300]})
                self._down_logged = True
        self.executor.set_plan_next(tasks, status)

    def _loop(self) -> None:
        while not self._stop.is_set():
            self._poke.clear()
            try:
                self.refresh()
            except Exception:  # keep the page alive whatever the store returns
                log.exception("next-task refresh failed")
            self._poke.wait(self.interval)
