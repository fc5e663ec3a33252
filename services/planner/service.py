"""The planner service: plans goals on request and re-plans running plans when they drift.

* ``hrc/<cell>/planner/solve`` (query, ``planner_solve_request`` -> ``plan``): the goal (our JSON goal,
  or the authors' goal YAML as text) is planned with the cell's learned model from the store
  (task_properties and the cell model, or task_durations and task_synergies with ``model: paper``); the
  plan, with its ``planner`` report (which also keeps the goal, so the plan can be re-planned later, the
  model it used and, from the cell model, the predicted mean makespan and 90 % interval), is stored in
  ``plans`` under a new ``plan_id``.
* plan events (``hrc/<cell>/plan/*/event``): every run whose plan carries a planner report (mode
  baseline or synergy, ``replan`` not false) is followed (``replan.RunTracker``). When a task ends off
  its planned end by more than the threshold, the tasks not yet started are re-planned from the run's
  current state (``replan.replan_run``) and, if that is predicted to end earlier, sent to the
  dispatcher as a ``replace`` command; the run goes on without stopping. Each re-plan reads the model
  again, so it uses what the statistics service learned meanwhile (this run's results included).

Handlers only record; re-plans run on their own thread, one at a time, so events keep being counted
while a re-plan searches. The dispatcher's status of the run is the truth about which tasks started:
it is read before each re-plan and again before the replace is sent.
"""
from __future__ import annotations

import logging
import queue
import threading
import uuid
from collections import OrderedDict
from typing import Any

from services.clients import DispatcherClient
from services.runtime import clock, contract, schemas
from services.runtime import store as st
from services.runtime.bus import Bus, BusError, RemoteError, RequestError
from services.runtime.collections import plans

from .errors import PlanningError
from .exploration import explore
from .goal import goal_from_dict, parse_goal_text
from .prediction import DEFAULT_SAMPLES
from .replan import RunTracker, replan_run
from .solver import MODES, solve_goal
from .storage import DEFAULT_MODEL, load_model, load_properties

log = logging.getLogger("planner")

REPLAN_MODES = ("baseline", "synergy")
TERMINAL = ("finished", "aborted", "cancelled")
MAX_ATTEMPTS = 4


def new_plan_id() -> str:
    return "p-" + uuid.uuid4().hex[:12]


class PlannerService:
    def __init__(self, cfg, bus: Bus, store: st.Store):
        self.cfg, self.bus, self.store = cfg, bus, store
        self.dispatcher = DispatcherClient(bus)
        self._lock = threading.Lock()
        self.tracked: dict[str, RunTracker] = {}
        self._ignored: OrderedDict[str, None] = OrderedDict()  # runs not ours to re-plan (bounded memory)
        self._work: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._replan_loop, name="replan", daemon=True)

    def start(self) -> None:
        b = self.bus
        b.serve(contract.PLANNER_SOLVE, lambda k, r: self.solve(r))
        if self.cfg.planner_replan:
            b.subscribe(contract.PLAN_EVENT, lambda k, ev: self.on_event(ev))
            self._worker.start()

    def stop(self) -> None:
        self._stop.set()
        self._work.put(None)
        if self._worker.is_alive():
            self._worker.join(timeout=5)

    # -- solving -----------------------------------------------------------------------------
    def solve(self, req: dict[str, Any]) -> dict[str, Any]:
        mode = req.get("mode", "synergy")
        time_limit = float(req.get("time_limit", self.cfg.planner_time_limit))
        if mode not in MODES:
            raise RequestError("invalid", f"mode must be one of {', '.join(MODES)}")
        if time_limit > self.cfg.planner_max_time_limit:
            raise RequestError("invalid", f"time_limit {time_limit:g} s exceeds the limit of "
                                          f"{self.cfg.planner_max_time_limit:g} s (HRC_PLANNER_MAX_TIME_LIMIT)")
        goal_data = req["goal"]
        try:
            if isinstance(goal_data, str):
                goal_data = parse_goal_text(goal_data, "goal")
            properties = load_properties(self.store)
            model = load_model(self.store, source=req.get("model", DEFAULT_MODEL))
            goal = goal_from_dict(goal_data, properties)
            plan = solve_goal(goal, model, mode, time_limit=time_limit, time_unit=self.cfg.planner_time_unit,
                              num_workers=self.cfg.planner_workers, seed=int(req.get("seed", 0)), cell=self.cfg.cell,
                              recipe=req.get("recipe"))
            if req.get("explore") is not None:
                plan = explore(goal, model, plan, float(req["explore"]), seed=int(req.get("seed", 0)),
                               samples=DEFAULT_SAMPLES)
        except PlanningError as exc:
            raise RequestError("invalid", str(exc)) from None
        except st.StoreUnavailable:
            raise RequestError("unavailable", "document store unreachable: cannot read the cell's model") from None
        warnings = list(model.warnings)
        if mode == "synergy" and not model.synergies:
            warnings.append("the store has no synergies for this cell: the synergy plan ignores coupling")
        plan_id = new_plan_id()
        plan.planner.update(goal=goal.to_dict(), replan=bool(req.get("replan", True)), created=clock.now(),
                            plan_id=plan_id, **({"warnings": warnings} if warnings else {}))
        doc = plans.document(plan.to_dict(), plan_id)
        schemas.validate("plan", doc)
        try:
            plans.put(self.store, doc)
        except st.StoreUnavailable:
            raise RequestError("unavailable", "document store unreachable: the plan was computed but not stored") from None
        log.info("plan computed", extra={"plan_id": plan_id, "mode": mode, "tasks": len(doc["tasks"]),
                                         "predicted_makespan": plan.planner["predicted_makespan"]})
        return doc

    # -- following runs ----------------------------------------------------------------------------
    def _status(self, recipe: str) -> dict[str, Any]:
        return self.dispatcher.status(recipe)

    def _ignore(self, recipe: str) -> None:
        self._ignored[recipe] = None
        while len(self._ignored) > 10_000:
            self._ignored.popitem(last=False)

    def _track(self, recipe: str) -> RunTracker | None:
        """A tracker for a run we have not seen yet, if its plan is one to re-plan."""
        try:
            run = self._status(recipe)
        except BusError as exc:
            log.warning("cannot read the run's plan; not following it", extra={"recipe": recipe, "reason": str(exc)})
            self._ignore(recipe)  # asking again at each of its events would stall this handler
            return None
        plan = run.get("plan") or {}
        report = plan.get("planner")
        if run.get("status") != "running" or not isinstance(report, dict) or report.get("replan") is False \
                or report.get("mode") not in REPLAN_MODES:
            self._ignore(recipe)
            return None
        try:
            properties = load_properties(self.store)
            model = self._run_model(report)
            goal = None
            if isinstance(report.get("goal"), dict):
                goal = goal_from_dict(report["goal"], properties)
            tracker = RunTracker(recipe, plan, goal, model, properties=properties, fraction=self.cfg.planner_replan_fraction,
                                 min_seconds=self.cfg.planner_replan_min, cooldown=self.cfg.planner_replan_cooldown)
        except (PlanningError, st.StoreUnavailable) as exc:
            log.warning("cannot re-plan this run", extra={"recipe": recipe, "reason": str(exc)})
            self._ignore(recipe)
            return None
        for tid, ts in (run.get("tasks") or {}).items():  # joined mid-run: what already finished
            if ts.get("status") == "finished":
                tracker.on_finished(tid, ts.get("t_start"), ts.get("t_end"))
        log.info("following plan run", extra={"recipe": recipe, "mode": report["mode"]})
        return tracker

    def _run_model(self, report: dict[str, Any]):
        """The model a run's re-plans use: the same source as its plan, as the store holds it now."""
        source = (report.get("model") or {}).get("source", "cell_model")
        model = load_model(self.store, source=source if source in ("cell_model", "paper") else "cell_model")
        if report["mode"] == "baseline":
            model = model.without_synergies()  # a baseline run stays a no-synergy plan when re-planned
        return model

    def on_event(self, ev: dict[str, Any]) -> None:
        recipe, kind = ev["recipe"], ev["event"]
        if recipe in self._ignored:
            return
        with self._lock:
            tracker = self.tracked.get(recipe)
        if kind in TERMINAL:
            if tracker is not None:
                with self._lock:
                    self.tracked.pop(recipe, None)
                log.info("plan run ended", extra={"recipe": recipe, "event": kind, "replans": tracker.replans,
                                                  "checks": tracker.checks})
            self._ignore(recipe)
            return
        if tracker is None:
            tracker = self._track(recipe)
            if tracker is None:
                return
            with self._lock:
                tracker = self.tracked.setdefault(recipe, tracker)
        if kind != "task_finished" or "task_id" not in ev:
            return
        with self._lock:
            dev = tracker.on_finished(ev["task_id"], ev.get("t_start"), ev.get("t_end"), ev.get("agent"), ev.get("name"))
            if dev is None or not tracker.due(dev.run_time):
                return
            tracker.busy = True
        log.info("task off plan; re-planning", extra={"recipe": recipe, "task": dev.task_id,
                                                      "deviation": round(dev.deviation, 3),
                                                      "threshold": round(dev.threshold, 3)})
        self._work.put((recipe, dev))

    # -- re-planning ---------------------------------------------------------------------------------
    def _replan_loop(self) -> None:
        while (item := self._work.get()) is not None:
            recipe, dev = item
            with self._lock:
                tracker = self.tracked.get(recipe)
            if tracker is None:
                continue
            try:
                self._replan(tracker, dev)
            except Exception:
                log.exception("re-plan failed", extra={"recipe": recipe})
            finally:
                tracker.busy = False

    def _replan(self, tracker: RunTracker, dev) -> None:
        recipe = tracker.recipe
        for attempt in range(MAX_ATTEMPTS):
            try:
                run = self._status(recipe)
            except BusError as exc:
                log.warning("re-plan skipped: no run status", extra={"recipe": recipe, "reason": str(exc)})
                return
            if run.get("status") != "running":
                return
            states = run["tasks"]
            with self._lock:
                for tid, ts in states.items():
                    if ts.get("status") == "finished":
                        tracker.on_finished(tid, ts.get("t_start"), ts.get("t_end"))
                factors = tracker.corrections.factors()
                t0 = tracker.t0
            ends = [ts["t_end"] for ts in states.values() if ts.get("status") == "finished"
                    and isinstance(ts.get("t_end"), (int, float))]
            if t0 is None or not ends:
                return
            try:
                tracker.model = self._run_model(run["plan"].get("planner") or {})
            except st.StoreUnavailable:
                log.warning("store unreachable: re-planning with the model read before", extra={"recipe": recipe})
            except PlanningError as exc:
                log.warning("cannot read the model: re-planning with the one read before",
                            extra={"recipe": recipe, "reason": str(exc)})
            try:
                result = replan_run(tracker.goal, tracker.model, run["plan"]["tasks"], states, t0=t0, now=max(ends),
                                    corrections=factors, properties=tracker.properties,
                                    time_limit=self.cfg.planner_replan_time_limit, seed=tracker.checks + attempt,
                                    min_gain=self.cfg.planner_replan_min_gain)
            except PlanningError as exc:
                log.warning("cannot re-plan this run", extra={"recipe": recipe, "reason": str(exc)})
                return
            if result is None:
                return
            if not result.changed:
                with self._lock:
                    tracker.apply(result)
                log.info("re-plan: the current schedule stays", extra={
                    "recipe": recipe, "predicted_end": round(result.current_makespan, 3)})
                return
            tasks = self._still_pending(recipe, result.tasks)
            if tasks is None:
                continue  # something started meanwhile in a way the new schedule did not foresee: again
            previous = {k: v for k, v in (run["plan"].get("planner") or {}).items() if k != "prediction"}  # of the first plan
            report = {**previous, "source": "replan", "replans": tracker.replans + 1,
                      "predicted_makespan": round(result.makespan, 4), "model": dict(tracker.model.info),
                      "replanned": {"run_time": round(result.now, 4), "task_id": dev.task_id,
                                    "deviation": round(dev.deviation, 4),
                                    "previous_predicted_makespan": round(result.current_makespan, 4),
                                    "moved": result.moved, "search_evaluations": result.evaluations,
                                    "solve_time": round(result.solve_time, 4),
                                    "corrections": {f"{a}/{n}": round(f, 4) for (a, n), f in sorted(factors.items())}}}
            try:
                self.dispatcher.replace(recipe, tasks, report)
            except RemoteError as exc:
                if exc.code == "invalid" and ("not pending" in exc.reason or "missing" in exc.reason):
                    continue  # a task started between our status read and the replace
                log.warning("re-plan refused by the dispatcher", extra={"recipe": recipe, "reason": exc.reason})
                return
            except BusError as exc:
                log.warning("re-plan not delivered", extra={"recipe": recipe, "reason": str(exc)})
                return
            with self._lock:
                tracker.apply(result)
            log.info("re-planned", extra={"recipe": recipe, "predicted_end": round(result.makespan, 3),
                                          "previous_predicted_end": round(result.current_makespan, 3),
                                          "moved": result.moved, "attempt": attempt})
            return
        log.warning("re-plan given up: the run kept moving ahead of it", extra={"recipe": recipe})

    def _still_pending(self, recipe: str, tasks: list[dict[str, Any]]) -> list[dict[str, Any]] | None:
        """The new list without the tasks that started while we searched, if those form the head of their
        agent's new sequence on the agent they were sent to; None if the new schedule no longer fits."""
        try:
            run = self._status(recipe)
        except BusError:
            return None
        states = run.get("tasks") or {}
        sent_to = {t["id"]: t["agent"] for t in (run.get("plan") or {}).get("tasks", [])}
        started = {tid for tid, ts in states.items() if ts.get("status") != "pending"}
        if not started & {t["id"] for t in tasks}:
            return tasks
        out: list[dict[str, Any]] = []
        heads_done: set[str] = set()  # agents whose started prefix has ended
        for t in tasks:
            if t["id"] in started:
                if t["agent"] in heads_done or sent_to.get(t["id"]) != t["agent"]:
                    return None
                continue
            heads_done.add(t["agent"])
            out.append(t)
        return out or None
