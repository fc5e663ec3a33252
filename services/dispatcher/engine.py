"""The dispatcher: runs plans by sending each agent its tasks in order, honouring precedence
across agents, and applying the failure policy.

All state changes happen on one engine thread fed by a queue (bus handlers only post to it),
so no locks are needed and the order of events is the order of decisions. The state of each
run is written behind to the store (`plan_runs`), coalesced, so a slow or absent store never
stalls dispatch, and a restarted dispatcher resumes every run that was still running (the
cell's `cell_state` document lists them, so resuming reads nothing but those runs by `_id`).

A task's feedback comes once its result is durable in the task manager's journal, which stores
it behind; a run's end is announced once its results are in the store (the task manager's
`results/stored` announcements), so whoever reads them after the end event finds them all, or
after STORED_WAIT when the store cannot take them now (the journal keeps them meanwhile).
"""
from __future__ import annotations

import heapq
import itertools
import logging
import queue
import threading
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Callable

from services.runtime import clock, contract
from services.runtime import store as st
from services.runtime.bus import Bus, RequestError
from services.runtime.collections import cell_state, plan_runs, task_properties, task_results

from .config import DispatcherConfig
from .validation import PlanRejected, check_plan, predecessors

log = logging.getLogger("dispatcher")

DONE = ("finished", "skipped")
STORED_WAIT = 2.0  # s a run's end waits at most for its results to be stored


@dataclass
class Run:
    recipe: str
    plan: dict[str, Any]
    tasks: dict[str, dict[str, Any]]          # id -> {status, attempt, t_start, t_end, reason}
    status: str = "running"
    reason: str = ""
    t_start: float = field(default_factory=clock.now)
    t_end: float | None = None
    pred: dict[str, list[str]] = field(default_factory=dict)
    by_id: dict[str, dict[str, Any]] = field(default_factory=dict)
    order: dict[str, list[str]] = field(default_factory=dict)   # agent -> task ids in plan order
    acked: set[str] = field(default_factory=set)
    resumed: bool = False                       # after a restart every send may be a repeat
    idle_told: set[str] = field(default_factory=set)   # agents announced idle since their last task
    store_id: Any = None                        # _id of its plan_runs document
    unstored: set[str] = field(default_factory=set)    # results reported by feedback, not yet announced stored
    after_stored: list[Callable[[], None]] = field(default_factory=list)  # to do once unstored is empty
    stored: set[str] = field(default_factory=set)      # results announced stored (before their feedback, too)

    def __post_init__(self) -> None:
        self.set_tasks(self.plan["tasks"])

    def set_tasks(self, tasks: list[dict[str, Any]]) -> None:
        self.plan = {**self.plan, "tasks": tasks}
        self.by_id = {t["id"]: t for t in tasks}
        self.pred = predecessors(tasks)
        self.order = {}
        for t in tasks:
            self.order.setdefault(t["agent"], []).append(t["id"])

    def doc(self) -> dict[str, Any]:
        return {"recipe": self.recipe, "status": self.status, "plan": self.plan, "tasks": self.tasks,
                "reason": self.reason, "t_start": self.t_start, "t_end": self.t_end, "updated": clock.now()}


class Dispatcher:
    def __init__(self, cfg: DispatcherConfig, bus: Bus, store: st.Store):
        self.cfg, self.bus, self.store = cfg, bus, store
        self.runs: dict[str, Run] = {}
        self._events: queue.Queue = queue.Queue()
        self._timers: list[tuple[float, int, Callable[[], None]]] = []
        self._seq = itertools.count()
        self._dirty: dict[str, tuple[Any, dict[str, Any]]] = {}   # recipe -> (store id, document)
        self._running: list[str] | None = None   # the running runs, when changed and not yet written
        self._dirty_lock = threading.Condition()
        # One writer of the running list at a time (the submit and the write-behind), so that an
        # older list never lands after a newer one and unlists a run just accepted; held by the
        # write-behind while it writes a batch, which is then neither dirty nor stored.
        self._listing = threading.Lock()
        self._stop = threading.Event()
        self._engine = threading.Thread(target=self._loop, name="engine", daemon=True)
        self._persister = threading.Thread(target=self._persist_loop, name="persister", daemon=True)

    # -- wiring ----------------------------------------------------------------
    def start(self) -> None:
        self._engine.start()
        self._persister.start()
        self.call(self._resume_all)
        b = self.bus
        b.serve(contract.DISPATCHER_PLAN, lambda k, plan: self.call(self._submit, plan))
        b.serve(contract.DISPATCHER_COMMAND, lambda k, cmd: self.call(self._command, cmd))
        # Feedback is parsed and handled on the engine thread itself (no worker in between).
        b.subscribe(contract.TASK_FEEDBACK, lambda k, fb: self._feedback(fb), deliver=self.post)
        b.subscribe(contract.RESULTS_STORED, lambda k, m: self._stored(m["result"]), deliver=self.post)

    def stop(self) -> None:
        self._stop.set()
        self.post(lambda: None)
        self._engine.join(timeout=2)
        with self._dirty_lock:
            self._dirty_lock.notify()
        self._persister.join(timeout=3)

    def post(self, fn: Callable, *args: Any) -> None:
        self._events.put((fn, args, None))

    def call(self, fn: Callable, *args: Any, timeout: float = 30.0) -> Any:
        """Run fn on the engine thread and return its result (for query handlers)."""
        fut: Future = Future()
        self._events.put((fn, args, fut))
        return fut.result(timeout)

    def after(self, delay: float, fn: Callable[[], None]) -> None:
        heapq.heappush(self._timers, (clock.monotonic() + delay, next(self._seq), fn))

    def _loop(self) -> None:
        while not self._stop.is_set():
            wait = None
            if self._timers:
                wait = max(0.0, self._timers[0][0] - clock.monotonic())
            try:
                fn, args, fut = self._events.get(timeout=wait)
            except queue.Empty:
                fn, args, fut = None, (), None
            if fn is not None:
                try:
                    result = fn(*args)
                    if fut:
                        fut.set_result(result)
                except Exception as exc:
                    if fut:
                        fut.set_exception(exc)
                    else:
                        log.exception("engine event failed")
            now = clock.monotonic()
            while self._timers and self._timers[0][0] <= now:
                _, _, timer = heapq.heappop(self._timers)
                try:
                    timer()
                except Exception:
                    log.exception("engine timer failed")

    # -- persistence (write-behind) ---------------------------------------------
    def _save(self, run: Run) -> None:
        with self._dirty_lock:
            self._dirty[run.recipe] = (run.store_id, run.doc())
            if run.status != "running":
                self._running = self._running_recipes()
            self._dirty_lock.notify()

    def _running_recipes(self) -> list[str]:
        """The runs still running, oldest first (the HMI shows the newest)."""
        return sorted((r.recipe for r in self.runs.values() if r.status == "running"),
                      key=lambda rc: self.runs[rc].t_start)

    def _with_unwritten(self, running: list[str]) -> list[str]:
        """A list of running runs to store, with every run whose state is not written yet: one
        that ended is unlisted only once its end is stored, else a dispatcher killed meanwhile
        would leave it marked running in the store, never resumed. They go first: the newest
        running run is the last (the HMI shows it). Under _dirty_lock."""
        return [rc for rc in self._dirty if rc not in running] + running

    def _persist_loop(self) -> None:
        while True:
            with self._dirty_lock:
                while not self._dirty and not self._stop.is_set():
                    self._dirty_lock.wait()
                if not self._dirty and self._stop.is_set():
                    return
            # Coalesce: a run that changes many times a second is written a few times a second.
            self._stop.wait(self.cfg.dispatcher_persist_interval)
            with self._listing:
                with self._dirty_lock:
                    batch, self._dirty = self._dirty, {}
                for recipe, (store_id, doc) in batch.items():
                    try:
                        plan_runs.write(self.store, store_id, doc)
                    except st.StoreUnavailable:
                        with self._dirty_lock:  # keep the newest version and try again shortly
                            self._dirty.setdefault(recipe, (store_id, doc))
                        log.warning("store unreachable; plan run state kept in memory", extra={"recipe": recipe})
                        self._stop.wait(0.5)
                        if self._stop.is_set():
                            return
                with self._dirty_lock:
                    running, self._running = self._running, None
                    if running is not None:
                        running = self._with_unwritten(running)
                if running is not None:
                    try:
                        cell_state.set_running(self.store, running)
                    except st.StoreUnavailable:
                        with self._dirty_lock:
                            if self._running is None:
                                self._running = running
                                self._dirty_lock.notify()

    # -- plan submission and commands --------------------------------------------
    def _properties(self) -> dict[str, dict[str, Any]]:
        try:
            return task_properties.by_name(self.store)
        except st.StoreUnavailable:
            raise RequestError("unavailable", "document store unreachable: cannot check the plan's tasks") from None

    def _submit(self, plan: dict[str, Any]) -> dict[str, Any]:
        recipe = plan["recipe"]
        if plan.get("cell") not in (None, self.cfg.cell):
            raise RequestError("invalid", f"plan is for cell {plan['cell']!r}, this dispatcher serves {self.cfg.cell!r}")
        if recipe in self.runs:
            run = self.runs[recipe]
            if run.status == "running" and run.plan["tasks"] == plan["tasks"]:
                return {"recipe": recipe, "accepted": True, "resumed": True}
            raise RequestError("conflict", f"plan run {recipe!r} exists ({run.status}); use a new recipe")
        try:
            check_plan(plan, self._properties())
        except PlanRejected as exc:
            log.info("plan rejected", extra={"recipe": recipe, "reason": str(exc)})
            raise RequestError("invalid", str(exc)) from None
        log.info("plan accepted", extra={"recipe": recipe, "tasks": len(plan["tasks"])})
        plan = {**plan, "cell": self.cfg.cell}
        run = Run(recipe, plan, {t["id"]: {"status": "pending", "attempt": 0} for t in plan["tasks"]})
        # Stored before it is accepted: a dispatcher killed a moment later resumes it. Later
        # changes are written behind; the stored results tell a resumed run what finished.
        # The unique index on the recipe refuses a run that exists already (of an earlier
        # process, or ended and forgotten).
        try:
            # Listed first: a listed run that is not stored is passed over when resuming.
            with self._listing:
                with self._dirty_lock:
                    running = self._running_recipes() + [recipe]
                    listed = self._with_unwritten(running)
                cell_state.set_running(self.store, listed)
                with self._dirty_lock:
                    # A list waiting to be written behind is older than this one; the runs this
                    # one lists only until their end is stored are unlisted behind.
                    self._running = running if listed != running else None
            run.store_id = plan_runs.insert_new(self.store, run.doc())
        except st.Duplicate:
            raise RequestError("conflict", f"plan run {recipe!r} exists in the store; use a new recipe") from None
        except st.StoreUnavailable:
            raise RequestError("unavailable", "document store unreachable: the plan run cannot be kept") from None
        self.runs[recipe] = run
        self._event(run, "started")
        self._advance(run)
        self._save(run)
        return {"recipe": recipe, "accepted": True, "resumed": False}

    def _command(self, cmd: dict[str, Any]) -> dict[str, Any]:
        run = self.runs.get(cmd["recipe"])
        if run is None:
            try:
                doc = plan_runs.get(self.store, cmd["recipe"], bare=True)
            except st.StoreUnavailable:
                raise RequestError("unavailable", "document store unreachable") from None
            if doc is None:
                raise RequestError("not_found", f"no plan run {cmd['recipe']!r}")
            return doc
        if cmd["command"] == "cancel" and run.status == "running":
            self._end(run, "cancelled", "cancelled on request")
        elif cmd["command"] == "replace":
            self._replace(run, cmd["tasks"], cmd.get("planner"))
        return run.doc()

    def _replace(self, run: Run, new: list[dict[str, Any]], planner: dict[str, Any] | None) -> None:
        """Re-planning: the tasks not yet started get a new agent, order and precedence; what
        has started keeps its agent and runs on, so the cell never stops."""
        if run.status != "running":
            raise RequestError("conflict", f"plan run {run.recipe!r} is {run.status}; nothing to re-plan")
        pending = {tid for tid, ts in run.tasks.items() if ts["status"] == "pending"}
        given = [t["id"] for t in new]
        if set(given) != pending or len(given) != len(pending):
            missing, extra = sorted(pending - set(given)), sorted(set(given) - pending)
            raise RequestError("invalid", "replace must list exactly the tasks not yet started"
                               + (f"; missing: {', '.join(missing)}" if missing else "")
                               + (f"; not pending: {', '.join(extra)}" if extra else ""))
        tasks = [t for t in run.plan["tasks"] if t["id"] not in pending] + new
        try:
            check_plan({**run.plan, "tasks": tasks}, self._properties())
        except PlanRejected as exc:
            raise RequestError("invalid", str(exc)) from None
        run.set_tasks(tasks)
        if planner is not None:
            run.plan["planner"] = planner
        run.idle_told.clear()
        log.info("plan run re-planned", extra={"recipe": run.recipe, "tasks": len(new)})
        self._event(run, "replanned")
        self._advance(run)
        self._save(run)

    def _resume_all(self) -> None:
        """Take up every run still marked running. The stored state is written behind, so the
        results in the store are the truth about which tasks finished; everything else is
        sent again, flagged as a repeat, and the task manager answers from what it knows."""
        try:
            docs = [d for d in (plan_runs.get(self.store, rc) for rc in cell_state.running(self.store))
                    if d is not None and d.get("status") == "running" and d["recipe"] not in self.runs]
            results = {d["recipe"]: self._stored_results(d) for d in docs}
        except st.StoreUnavailable:
            log.warning("store unreachable at start; will retry resuming runs")
            self.after(1.0, self._resume_all)
            return
        for d in docs:
            tasks = {tid: {"status": "skipped" if ts["status"] == "skipped" else "pending",
                           "attempt": ts.get("attempt", 0)} for tid, ts in d["tasks"].items()}
            for tid, r in results[d["recipe"]].items():
                ts = tasks[tid]
                ts["attempt"] = max(ts["attempt"], r["attempt"])
                if r["outcome"] == 1:
                    ts.update(status="finished", t_start=r["t_start"], t_end=r["t_end"])
            run = Run(d["recipe"], d["plan"], tasks, t_start=d.get("t_start") or clock.now(), resumed=True,
                      store_id=d["_id"])
            self.runs[run.recipe] = run
            log.info("resuming plan run", extra={"recipe": run.recipe})
            self._event(run, "resumed")
            self._advance(run)
            self._save(run)

    def _stored_results(self, doc: dict[str, Any]) -> dict[str, dict[str, Any]]:
        """Per task of a stored run, its last stored result: attempts are looked up by `_id`
        from 0 (or the stored attempt) on, until one is missing or succeeded."""
        out = {}
        for tid, ts in doc["tasks"].items():
            attempt = ts.get("attempt", 0)
            while True:
                r = task_results.get(self.store, task_results.attempt_key(doc["recipe"], tid, attempt),
                                     fields=("attempt", "outcome", "t_start", "t_end"))
                if r is None:
                    break
                out[tid] = r
                if r["outcome"] == 1:
                    break
                attempt += 1
        return out

    # -- dispatch ------------------------------------------------------------------
    def _policy(self, run: Run) -> tuple[str, int, float]:
        p = run.plan.get("policy") or {}
        return (p.get("on_failure", self.cfg.dispatcher_on_failure), p.get("retries", self.cfg.dispatcher_retries),
                p.get("task_timeout", self.cfg.dispatcher_task_timeout))

    def _advance(self, run: Run, finished: str | None = None) -> None:
        """Send each agent its next task if its predecessors are done, and end the run when all
        are. `finished`: the task whose end led here; its event goes out after the requests it
        released (the cell waits for those, observers can wait) and before the run's own end."""
        if run.status == "running":
            if finished is not None:
                run.idle_told.clear()   # a simulated cell holds a waiting agent at every task's end until told again
            self._dispatch_ready(run)
        if finished is not None:
            self._event(run, "task_finished", finished)
        if run.status == "running" and not run.after_stored and all(ts["status"] in DONE for ts in run.tasks.values()):
            self._when_stored(run, lambda: run.status == "running" and self._end(run, "finished"))

    # -- results in the store ----------------------------------------------------------
    def _when_stored(self, run: Run, then: Callable[[], Any]) -> None:
        """then() once every result the run's feedback reported is in the store (announced on
        results/stored), so whoever reads a run's results after its end event finds them; or
        after STORED_WAIT if the store cannot take them now (they are durable in the task
        manager's journal, which stores them when it can), so the cell never waits for the store."""
        if not run.unstored:
            then()
            return
        run.after_stored.append(then)
        if len(run.after_stored) == 1:
            self.after(STORED_WAIT, lambda: self._stored_wait_over(run))

    def _stored_wait_over(self, run: Run) -> None:
        if run.after_stored:
            log.info("results not in the store yet; going on (the task manager's journal holds them)",
                     extra={"recipe": run.recipe, "results": len(run.unstored)})
            run.unstored.clear()
            self._run_after_stored(run)

    def _run_after_stored(self, run: Run) -> None:
        todo, run.after_stored = run.after_stored, []
        for then in todo:
            then()

    def _stored(self, doc: dict[str, Any]) -> None:
        run = self.runs.get(doc["recipe"])
        if run is None:
            return
        key = doc["idempotency_key"]
        run.stored.add(key)
        if key in run.unstored:
            run.unstored.discard(key)
            if not run.unstored:
                self._run_after_stored(run)

    def _dispatch_ready(self, run: Run) -> None:
        for agent, ids in run.order.items():
            nxt = next((i for i in ids if run.tasks[i]["status"] not in DONE), None)
            if nxt is not None and run.tasks[nxt]["status"] == "running":
                continue
            if nxt is not None and all(run.tasks[p]["status"] in DONE for p in run.pred[nxt]):
                run.idle_told.discard(agent)
                self._dispatch(run, nxt)
            elif agent not in run.idle_told:
                # Nothing for this agent right now: say so, so a simulated cell lets time run on.
                run.idle_told.add(agent)
                self.bus.publish(contract.AGENT_IDLE,
                                 {"agent": agent, "recipe": run.recipe, "reason": "done" if nxt is None else "waiting",
                                  "t": clock.now()}, agent=agent)

    def _dispatch(self, run: Run, tid: str) -> None:
        ts = run.tasks[tid]
        ts.update(status="running", t_start=None, t_end=None)
        self._send(run, tid)
        _, _, timeout = self._policy(run)
        if timeout:
            attempt = ts["attempt"]
            self.after(timeout, lambda: self._timed_out(run, tid, attempt))
        self._save(run)

    def _goal_id(self, run: Run, tid: str) -> str:
        return task_results.attempt_key(run.recipe, tid, run.tasks[tid]["attempt"])

    def _send(self, run: Run, tid: str, resend: bool = False) -> None:
        t, ts = run.by_id[tid], run.tasks[tid]
        req = {"recipe": run.recipe, "task_id": tid, "name": t["name"], "agent": t["agent"], "attempt": ts["attempt"]}
        if resend or run.resumed:
            req["resend"] = True
        for f in ("t_start_planned", "t_end_planned", "duration_planned"):
            if t.get(f) is not None:
                req[f] = t[f]
        _, _, timeout = self._policy(run)
        if timeout:
            req["timeout"] = timeout
        run.acked.discard(self._goal_id(run, tid))
        self.bus.publish(contract.TASK_REQUEST, req, agent=t["agent"])
        attempt = ts["attempt"]
        self.after(self.cfg.dispatcher_ack_timeout, lambda: self._check_ack(run, tid, attempt))

    def _still_running(self, run: Run, tid: str, attempt: int) -> bool:
        ts = run.tasks[tid]
        return run.status == "running" and ts["status"] == "running" and ts["attempt"] == attempt

    def _check_ack(self, run: Run, tid: str, attempt: int) -> None:
        if not self._still_running(run, tid, attempt):
            return
        if self._goal_id(run, tid) in run.acked:
            # Started: ask again now and then, so that a feedback lost on the way (a router
            # restart) is repeated and a restarted executor gets its goal again.
            self.after(self.cfg.dispatcher_resend_interval,
                       lambda: self._still_running(run, tid, attempt) and self._send(run, tid, resend=True))
        else:
            log.warning("no feedback yet; sending the task request again", extra={"recipe": run.recipe, "task": tid})
            self._send(run, tid, resend=True)

    def _timed_out(self, run: Run, tid: str, attempt: int) -> None:
        if not self._still_running(run, tid, attempt):
            return
        agent = run.by_id[tid]["agent"]
        self.bus.publish(contract.EXECUTOR_CANCEL, {"goal_id": self._goal_id(run, tid), "reason": "task timeout"},
                         agent=agent)
        # If the executor is gone and never answers the cancel, fail the attempt anyway.
        self.after(self.cfg.dispatcher_cancel_grace,
                   lambda: self._fail_if_still(run, tid, attempt, "task timeout; executor did not answer the cancel"))

    def _fail_if_still(self, run: Run, tid: str, attempt: int, reason: str) -> None:
        if self._still_running(run, tid, attempt):
            self._failed(run, tid, reason)

    # -- feedback --------------------------------------------------------------------
    def _feedback(self, fb: dict[str, Any]) -> None:
        run = self.runs.get(fb["recipe"])
        if run is None or fb["task_id"] not in run.tasks:
            return
        ts = run.tasks[fb["task_id"]]
        if fb["attempt"] != ts["attempt"] or ts["status"] != "running":
            return  # stale: an earlier attempt, or already decided
        tid = fb["task_id"]
        if fb["status"] == "started":
            run.acked.add(self._goal_id(run, tid))
            self._event(run, "task_started", tid)
            return
        ts.update(t_start=fb.get("t_start"), t_end=fb.get("t_end"))
        if fb.get("t_end") is not None and fb.get("idempotency_key") and fb["idempotency_key"] not in run.stored:
            run.unstored.add(fb["idempotency_key"])  # the attempt ran: its result is being stored
        if run.status != "running":
            # The answer to the cancel of a run that ended (failed: plan aborted): recorded, but it
            # decides nothing, least of all a second end with itself as the reason.
            ok = fb["status"] == "finished" and fb.get("outcome", 1) == 1
            ts.update(status="finished" if ok else "failed", **({} if ok else {"reason": fb.get("reason") or ""}))
            self._save(run)
            return
        if fb["status"] == "finished" and fb.get("outcome", 1) == 1:
            ts["status"] = "finished"
            self._advance(run, finished=tid)
            self._save(run)
        else:
            self._failed(run, tid, fb.get("reason") or "task failed")

    def _failed(self, run: Run, tid: str, reason: str) -> None:
        ts = run.tasks[tid]
        on_failure, retries, _ = self._policy(run)
        ts.update(status="failed", reason=reason)
        self._event(run, "task_failed", tid, reason=reason)
        if on_failure == "retry" and ts["attempt"] < retries:
            ts["attempt"] += 1
            ts["status"] = "pending"
            self._advance(run)
        elif on_failure == "skip":
            ts["status"] = "skipped"
            self._event(run, "task_skipped", tid, reason=reason)
            self._advance(run)
        else:
            self._end(run, "aborted", f"task {tid} failed: {reason}")
        self._save(run)

    def _end(self, run: Run, status: str, reason: str = "") -> None:
        if status != "finished":
            for tid, ts in run.tasks.items():
                if ts["status"] == "running":
                    agent = run.by_id[tid]["agent"]
                    self.bus.publish(contract.EXECUTOR_CANCEL,
                                     {"goal_id": self._goal_id(run, tid), "reason": f"plan {status}"}, agent=agent)
        run.status, run.reason, run.t_end = status, reason, clock.now()
        self._when_stored(run, lambda: self._event(run, status, reason=reason or None))
        self._save(run)

    def _event(self, run: Run, event: str, tid: str | None = None, reason: str | None = None) -> None:
        msg: dict[str, Any] = {"recipe": run.recipe, "cell": self.cfg.cell, "event": event, "t": clock.now()}
        if tid is not None:
            t, ts = run.by_id[tid], run.tasks[tid]
            msg.update(task_id=tid, agent=t["agent"], name=t["name"], attempt=ts["attempt"])
            for f in ("t_start", "t_end"):
                if ts.get(f) is not None:
                    msg[f] = ts[f]
        if reason:
            msg["reason"] = reason
        self.bus.publish(contract.PLAN_EVENT, msg, recipe=run.recipe)
