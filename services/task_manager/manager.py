"""The task manager: turns task requests into executor goals, stamps one result per task
attempt, makes it durable in its journal, tells the dispatcher, and stores it behind, exactly once.

Exactly once: the goal id `<recipe>/<task_id>/<attempt>` is the result's idempotency key (and,
with its cell, its `_id` in the store). Every goal sent and not yet answered is kept in a journal
file, so a restarted task manager asks the executors again (they answer a finished goal again);
every result is fsynced into the result journal before the feedback goes out, and written to the
store in batches behind the dispatch path; once the store has it, `results/stored` announces it
(to the statistics, and to the dispatcher, which ends a run only when all its results are stored).
"""
from __future__ import annotations

import json
import logging
import threading
from collections import OrderedDict
from datetime import datetime, timezone
from typing import Any

from services.runtime import contract
from services.runtime import store as st
from services.runtime.bus import Bus
from services.runtime.collections import task_properties, task_results

from .config import TaskManagerConfig
from .journal import ResultJournal, journal_path

log = logging.getLogger("task_manager")

DONE_MEMORY = 50_000  # answered goals remembered, to answer a re-sent request at once
STORE_BATCH = 500     # results per store write


def goal_id(req: dict[str, Any]) -> str:
    return task_results.attempt_key(req["recipe"], req["task_id"], req["attempt"])


class TaskManager:
    def __init__(self, cfg: TaskManagerConfig, bus: Bus, store: st.Store):
        self.cfg, self.bus, self.store = cfg, bus, store
        results = journal_path(cfg.data_dir, cfg.cell)
        state = results.parent
        state.mkdir(parents=True, exist_ok=True)
        self.journal_path = state / "pending.json"
        self.results = ResultJournal(results, legacy_outbox=state / "outbox.jsonl")
        self._lock = threading.RLock()
        self.pending: dict[str, dict[str, Any]] = self._load_journal()
        for doc in self.results.unstored():  # answered already; only its store write is left
            self.pending.pop(doc["idempotency_key"], None)
        self.done: OrderedDict[str, dict[str, Any]] = OrderedDict()
        self.properties: dict[str, dict[str, Any]] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._writer = threading.Thread(target=self._store_loop, name="store-writer", daemon=True)
        self._refresher = threading.Thread(target=self._refresh_loop, name="properties", daemon=True)
        self._journal_dirty = threading.Event()
        self._journaler = threading.Thread(target=self._journal_loop, name="journal", daemon=True)

    # -- wiring -------------------------------------------------------------------
    def start(self) -> None:
        self.refresh_properties()
        for doc in self.results.unstored():
            self._remember(doc["idempotency_key"], self._feedback_of(doc))
        b = self.bus
        b.subscribe(contract.TASK_REQUEST, lambda k, m: self.on_request(m))
        b.subscribe(contract.EXECUTOR_RESULT, lambda k, m: self.on_result(k, m))
        self._writer.start()
        self._refresher.start()
        self._journaler.start()
        with self._lock:
            for gid, entry in self.pending.items():  # ask again: answered if finished meanwhile
                log.info("re-sending goal after restart", extra={"goal_id": gid})
                self._send_goal(entry)

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._journal_dirty.set()
        self._writer.join(timeout=3)  # stores what it can meanwhile; the rest waits in the journal
        self._journaler.join(timeout=2)
        if not self._writer.is_alive():
            self.results.close()

    # -- journal of goals in flight ---------------------------------------------------
    def _load_journal(self) -> dict[str, dict[str, Any]]:
        try:
            return json.loads(self.journal_path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return {}

    def _save_journal(self) -> None:
        """Written behind, coalesced, off the dispatch path. The journal only speeds up recovery:
        a goal it missed is asked for again by the dispatcher's repeated request, and the
        executor answers a finished goal again, so nothing depends on it being current."""
        self._journal_dirty.set()

    def _journal_loop(self) -> None:
        while not self._stop.is_set():
            self._journal_dirty.wait()
            self._journal_dirty.clear()
            with self._lock:
                text = json.dumps(self.pending)
            # Atomic replace; no fsync: it must survive the process dying, which the page cache does.
            tmp = self.journal_path.with_suffix(".tmp")
            tmp.write_text(text)
            tmp.replace(self.journal_path)
            self._stop.wait(0.2)  # a rename a moment: each one joins the disk journal our fsyncs commit

    def _remember(self, gid: str, feedback: dict[str, Any]) -> None:
        self.done[gid] = feedback
        self.done.move_to_end(gid)
        while len(self.done) > DONE_MEMORY:
            self.done.popitem(last=False)

    # -- properties -------------------------------------------------------------------
    def _refresh_loop(self) -> None:
        while not self._stop.wait(self.cfg.tm_properties_refresh):  # they change rarely
            self.refresh_properties()

    def refresh_properties(self) -> bool:
        try:
            self.properties = task_properties.by_name(self.store)
            return True
        except st.StoreUnavailable:
            return False

    # -- requests ----------------------------------------------------------------------
    def on_request(self, req: dict[str, Any]) -> None:
        gid = goal_id(req)
        with self._lock:
            if gid in self.done:
                self._publish_feedback(self.done[gid])
                return
            if gid in self.pending:
                self._publish_feedback(self._started(req))
                self._send_goal(self.pending[gid])
                return
        # Only a re-sent request can have a result stored already (by an earlier process of ours).
        stored = self._stored_result(gid) if req.get("resend") else None
        if stored is not None:
            fb = self._feedback_of(stored)
            with self._lock:
                self._remember(gid, fb)
            self._publish_feedback(fb)
            return
        prop = self.properties.get(req["name"])
        if prop is None and self.refresh_properties():
            prop = self.properties.get(req["name"])
        reason = None
        if prop is None:
            reason = f"no task properties for {req['name']!r}"
        elif req["agent"] not in prop.get("agent", []):
            reason = f"agent {req['agent']!r} cannot do {req['name']!r}"
        if reason:
            fb = {**self._started(req), "status": "failed", "outcome": 0, "reason": reason}
            with self._lock:
                self._remember(gid, fb)
            self._publish_feedback(fb)
            return
        goal = {"goal_id": gid, "recipe": req["recipe"], "task_id": req["task_id"], "name": req["name"],
                "agent": req["agent"], "type": prop.get("type", ""), "goal": prop.get("goal", []),
                "description": prop.get("description", "")}
        for f in ("duration_planned", "timeout"):
            if req.get(f) is not None:
                goal[f] = req[f]
        if goal.get("duration_planned") is None and req.get("t_end_planned") is not None \
                and req.get("t_start_planned") is not None:
            goal["duration_planned"] = req["t_end_planned"] - req["t_start_planned"]
        entry = {"request": req, "goal": goal}
        with self._lock:
            self.pending[gid] = entry  # before the goal goes out: its result may come back at once
        self._send_goal(entry)
        self._publish_feedback(self._started(req))
        self._save_journal()  # after the messages, so the journal thread does not compete with them

    def _stored_result(self, gid: str) -> dict[str, Any] | None:
        try:
            return task_results.get(self.store, gid)
        except st.StoreUnavailable:
            return None  # the journal's copy, if any, is already in self.done

    def _send_goal(self, entry: dict[str, Any]) -> None:
        self.bus.publish(contract.EXECUTOR_GOAL, entry["goal"], agent=entry["goal"]["agent"])

    # -- results -------------------------------------------------------------------------
    def on_result(self, key: str, res: dict[str, Any]) -> None:
        gid = res["goal_id"]
        with self._lock:
            entry = self.pending.get(gid)
        if entry is None:
            return  # a repeat of a result already stored, or a goal that is not ours
        req, goal = entry["request"], entry["goal"]
        if key.split("/")[-2] != req["agent"]:
            self.bus.reject(key, f"result for goal {gid} came from another agent's executor")
            return
        if res["t_end"] < res["t_start"]:
            self.bus.reject(key, f"result for goal {gid}: t_end before t_start")
            return
        doc = {
            "name": req["name"], "type": goal.get("type", ""), "outcome": res["outcome"], "agent": req["agent"],
            "recipe": req["recipe"], "task_id": req["task_id"], "attempt": req["attempt"], "idempotency_key": gid,
            "t_start": res["t_start"], "t_end": res["t_end"], "duration_real": res["t_end"] - res["t_start"],
            "duration_planned": goal.get("duration_planned"), "planning_time": res.get("planning_time"),
            "path_length": res.get("path_length"), "t_start_planned": req.get("t_start_planned"),
            "t_end_planned": req.get("t_end_planned"), "date": datetime.now(timezone.utc).isoformat(),
            "cell": self.cfg.cell,
        }
        if res.get("reason"):
            doc["reason"] = res["reason"]
        self.results.append(doc)  # durable before anyone hears of it
        fb = self._feedback_of(doc)
        with self._lock:
            self.pending.pop(gid, None)
            self._remember(gid, fb)
        self._publish_feedback(fb)
        self._wake.set()
        self._save_journal()

    # -- the store, behind ------------------------------------------------------------------
    def _store_loop(self) -> None:
        """Journaled results into the store, in batches, in arrival order. A result the store
        has already (an earlier attempt of ours that crashed before marking it) is a duplicate,
        never a second copy; either way it is announced once stored: the statistics count each
        idempotency key once, and the dispatcher waits for the announcement to end a run."""
        down = False
        while True:
            batch = self.results.unstored(STORE_BATCH)
            if not batch:
                if self._stop.is_set():
                    return
                self._wake.wait(self.cfg.tm_outbox_retry)
                self._wake.clear()
                continue
            try:
                task_results.insert(self.store, batch, self.cfg.cell)
            except st.StoreUnavailable:
                if not down:
                    log.warning("store unreachable; results kept in the journal", extra={"results": len(batch)})
                    down = True
                if self._stop.wait(self.cfg.tm_outbox_retry):
                    return  # what is left is in the journal for the next start
                continue
            if down:
                log.info("store reachable again; journal flushed", extra={"results": len(batch)})
                down = False
            for d in batch:
                self._announce(d)
            self.results.mark_stored([d["idempotency_key"] for d in batch])
            # The next write gathers what arrives meanwhile: a store write per result at full
            # speed would compete with the dispatch path for the CPU and the disk.
            self._stop.wait(self.cfg.tm_store_interval)

    def _announce(self, doc: dict[str, Any]) -> None:
        self.bus.publish(contract.RESULTS_STORED, {"result": doc})

    # -- feedback ----------------------------------------------------------------------------
    @staticmethod
    def _started(req: dict[str, Any]) -> dict[str, Any]:
        return {"recipe": req["recipe"], "task_id": req["task_id"], "name": req["name"], "agent": req["agent"],
                "attempt": req["attempt"], "status": "started", "idempotency_key": goal_id(req)}

    @staticmethod
    def _feedback_of(doc: dict[str, Any]) -> dict[str, Any]:
        fb = {"recipe": doc["recipe"], "task_id": doc["task_id"], "name": doc["name"], "agent": doc["agent"],
              "attempt": doc["attempt"], "status": "finished" if doc["outcome"] == 1 else "failed",
              "outcome": doc["outcome"], "t_start": doc["t_start"], "t_end": doc["t_end"],
              "idempotency_key": doc["idempotency_key"]}
        if doc.get("reason"):
            fb["reason"] = doc["reason"]
        return fb

    def _publish_feedback(self, fb: dict[str, Any]) -> None:
        self.bus.publish(contract.TASK_FEEDBACK, fb, agent=fb["agent"])
