"""The human agent's executor: goals in, exactly one result per goal_id out.

Thread-safe (bus workers, the web handlers and the timer thread all call in); every change
is saved to the durable state file before it is published, so a result the task manager
has seen is always one the HMI can answer again after a crash.
"""
from __future__ import annotations

import logging
import threading
from typing import Any, Callable

from services.runtime import clock

from .config import HmiConfig
from .durable import Active, State, StateFile

log = logging.getLogger("hmi.executor")

Publish = Callable[[str, dict[str, Any], str], None]


class Conflict(Exception):
    """An operator action that does not fit the current state (HTTP 409)."""


class HumanExecutor:
    def __init__(self, cfg: HmiConfig, state_file: StateFile, on_change: Callable[[], None] = lambda: None,
                 on_view: Callable[[], None] | None = None, now: Callable[[], float] = clock.now):
        """on_change: the goals changed; on_view: only what the page shows changed."""
        self.cfg = cfg
        self.agent = cfg.hmi_agent
        self.simulation = cfg.hmi_mode == "simulation"
        self.file = state_file
        self.on_change = on_change
        self.on_view = on_view or on_change
        self.now = now
        self._lock = threading.RLock()
        self.state: State = state_file.load()
        self._publish: Publish = lambda key, msg, schema: None
        self._plan_next: list[dict[str, Any]] = []
        self._store_status = "unknown"
        # not durable: when the current goal was last sent to the simulated human, and
        # when a forwarded cancel gives up waiting for it (monotonic seconds)
        self._sim_sent_at: float | None = None
        self._cancel_deadline: float | None = None
        base = f"hrc/{cfg.cell}"
        self.keys = {
            "goal": f"{base}/executor/{self.agent}/goal",
            "cancel": f"{base}/executor/{self.agent}/cancel",
            "progress": f"{base}/executor/{self.agent}/progress",
            "result": f"{base}/executor/{self.agent}/result",
            "hmi_event": f"{base}/hmi/{self.agent}/event",
            "sim_goal": f"{base}/sim/{self.agent}/goal",
            "sim_cancel": f"{base}/sim/{self.agent}/cancel",
            "sim_progress": f"{base}/sim/{self.agent}/progress",
            "sim_result": f"{base}/sim/{self.agent}/result",
        }

    # -- wiring ------------------------------------------------------------------
    def attach(self, publish: Publish) -> None:
        """Start working: publishing through `publish`; a goal that was current before a
        restart is announced (operator) or handed to the simulated human again."""
        with self._lock:
            self._publish = publish
            if self.state.current:
                self._began(self.state.current, again=True)

    def _send(self, key: str, message: dict[str, Any], schema: str) -> None:
        try:
            self._publish(key, message, schema)
        except Exception:
            # the state is saved: the task manager re-sends the goal and gets it then
            log.exception("publish failed", extra={"key": key})

    def _save(self) -> None:
        self.file.save(self.state)

    # -- bus handlers ------------------------------------------------------------
    def on_goal(self, key: str, goal: dict[str, Any]) -> None:
        gid = goal["goal_id"]
        if goal["agent"] != self.agent:
            log.warning("goal for another agent ignored", extra={"goal_id": gid, "agent": goal["agent"]})
            return
        with self._lock:
            st = self.state
            if gid in st.finished:
                log.info("finished goal received again; answering with its result", extra={"goal_id": gid})
                self._send(self.keys["result"], st.finished[gid], "executor_result")
                return
            if st.current and st.current.goal["goal_id"] == gid:
                if self.simulation:
                    self._forward(st.current)  # the task manager asks again: the simulated cell may have restarted
                else:
                    self._announce(st.current)
                return
            if any(a.goal["goal_id"] == gid for a in st.queue):
                return
            active = Active(goal=goal, t_start=self.now())
            if st.current is None:
                st.current = active
                self._save()
                self._began(active)
            else:
                st.queue.append(active)
                self._save()
                log.info("goal queued", extra={"goal_id": gid, "queued": len(st.queue)})
        self.on_change()

    def on_cancel(self, key: str, msg: dict[str, Any]) -> None:
        gid = msg["goal_id"]
        reason = msg.get("reason") or "by the task manager"
        with self._lock:
            st = self.state
            if st.current and st.current.goal["goal_id"] == gid:
                if self.simulation:
                    st.current.cancel_reason = reason
                    self._save()
                    self._send(self.keys["sim_cancel"], {"goal_id": gid, "reason": reason}, "executor_cancel")
                    self._cancel_deadline = clock.monotonic() + self.cfg.hmi_sim_cancel_grace_s
                else:
                    t = self.now()
                    self._finish(self._result(st.current, 0, t, f"cancelled: {reason}"))
            else:
                for i, a in enumerate(st.queue):
                    if a.goal["goal_id"] == gid:
                        del st.queue[i]
                        t = self.now()
                        result = {"goal_id": gid, "outcome": 0, "t_start": t, "t_end": t,
                                  "reason": f"cancelled before it was started: {reason}"}
                        st.remember(gid, result)
                        self._save()
                        self._send(self.keys["result"], result, "executor_result")
                        break
                else:
                    log.info("cancel for a goal that is not active ignored", extra={"goal_id": gid})
                    return
        self.on_change()

    def on_sim_progress(self, key: str, msg: dict[str, Any]) -> None:
        with self._lock:
            cur = self.state.current
            if not self.simulation or not cur or cur.goal["goal_id"] != msg["goal_id"]:
                return
            cur.progress = float(msg["progress"])
            cur.detail = msg.get("detail", "")
            if not cur.sim_started:
                cur.sim_started = True
                self._save()
            self._send(self.keys["progress"], msg, "executor_progress")
        self.on_view()

    def on_sim_result(self, key: str, msg: dict[str, Any]) -> None:
        with self._lock:
            cur = self.state.current
            if not self.simulation or not cur or cur.goal["goal_id"] != msg["goal_id"]:
                return
            result = dict(msg)
            if "duration_planned" not in result and cur.goal.get("duration_planned") is not None:
                result["duration_planned"] = cur.goal["duration_planned"]
            self._finish(result)
        self.on_change()

    def on_hmi_event(self, key: str, msg: dict[str, Any]) -> None:
        """An operator action from another front end on the bus (the page's own actions
        come back here too, and are then no longer current: ignored)."""
        try:
            if msg["event"] == "done":
                self.done(msg["goal_id"], announce=False)
            else:
                self.problem(msg["goal_id"], msg.get("reason") or "problem reported", announce=False)
        except Conflict as exc:
            log.debug("hmi event ignored", extra={"goal_id": msg["goal_id"], "reason": str(exc)})

    # -- operator actions --------------------------------------------------------
    def done(self, goal_id: str, announce: bool = True) -> dict[str, Any]:
        return self._operator_end(goal_id, 1, None, announce)

    def problem(self, goal_id: str, reason: str, announce: bool = True) -> dict[str, Any]:
        return self._operator_end(goal_id, 0, reason, announce)

    def _operator_end(self, goal_id: str, outcome: int, reason: str | None, announce: bool) -> dict[str, Any]:
        with self._lock:
            if self.simulation:
                raise Conflict("simulation mode: the simulated human ends its own tasks")
            cur = self.state.current
            if not cur or cur.goal["goal_id"] != goal_id:
                raise Conflict(self._why_not_current(goal_id))
            result = self._result(cur, outcome, self.now(), reason)
            self._finish(result)
            if announce:
                event = {"event": "done" if outcome else "problem", "goal_id": goal_id}
                if reason:
                    event["reason"] = reason
                self._send(self.keys["hmi_event"], event, "hmi_event")
        self.on_change()
        return result

    def _why_not_current(self, goal_id: str) -> str:
        st = self.state
        if goal_id in st.finished:
            return f"goal {goal_id!r} is already finished"
        if any(a.goal["goal_id"] == goal_id for a in st.queue):
            return f"goal {goal_id!r} is queued, not the current task"
        if st.current is None:
            return f"goal {goal_id!r} is not the current task: there is no current task"
        return f"goal {goal_id!r} is not the current task ({st.current.goal['goal_id']!r} is)"

    # -- timer -------------------------------------------------------------------
    def tick(self) -> None:
        """Called often by a timer thread: re-send the current goal to a simulated human that
        has not answered yet (it may have started after us), and give up on a cancel it ignores."""
        if not self.simulation:
            return
        changed = False
        with self._lock:
            cur = self.state.current
            mono = clock.monotonic()
            if cur and self._cancel_deadline is not None and mono >= self._cancel_deadline:
                log.warning("simulated human did not answer a cancel; ending the goal here",
                            extra={"goal_id": cur.goal["goal_id"]})
                self._finish(self._result(cur, 0, self.now(),
                                          f"cancelled: {cur.cancel_reason} (the simulated human did not answer)"))
                changed = True
            elif cur and not cur.sim_started and self._sim_sent_at is not None \
                    and mono - self._sim_sent_at >= self.cfg.hmi_sim_resend_s:
                self._forward(cur)
        if changed:
            self.on_change()

    # -- internals (lock held) ---------------------------------------------------
    def _result(self, cur: Active, outcome: int, t_end: float, reason: str | None) -> dict[str, Any]:
        t_start = cur.t_start
        result: dict[str, Any] = {"goal_id": cur.goal["goal_id"], "outcome": outcome,
                                  "t_start": t_start, "t_end": max(t_end, t_start)}
        if cur.goal.get("duration_planned") is not None:
            result["duration_planned"] = cur.goal["duration_planned"]
        if reason:
            result["reason"] = reason
        return result

    def _finish(self, result: dict[str, Any]) -> None:
        st = self.state
        cur = st.current
        st.remember(result["goal_id"], result)
        st.last = {"goal_id": result["goal_id"], "name": cur.goal["name"] if cur else "",
                   "recipe": cur.goal.get("recipe") if cur else None,
                   "outcome": result["outcome"], "duration": result["t_end"] - result["t_start"],
                   "reason": result.get("reason", "")}
        st.current = None
        self._sim_sent_at = None
        self._cancel_deadline = None
        nxt = None
        if st.queue:
            nxt = st.queue.pop(0)
            # the human can start a queued task only once it is shown: its clock starts now
            nxt.t_start = self.now()
            st.current = nxt
        self._save()
        self._send(self.keys["result"], result, "executor_result")
        log.info("goal finished", extra={"goal_id": result["goal_id"], "outcome": result["outcome"]})
        if nxt:
            self._began(nxt)

    def _began(self, active: Active, again: bool = False) -> None:
        if self.simulation:
            self._forward(active)
        else:
            self._announce(active)
        log.info("goal current", extra={"goal_id": active.goal["goal_id"], "task": active.goal["name"],
                                        "restored": again})

    def _announce(self, active: Active) -> None:
        self._send(self.keys["progress"], {"goal_id": active.goal["goal_id"], "progress": 0.0, "t": self.now(),
                                           "t_start": active.t_start, "detail": "shown to the operator"},
                   "executor_progress")

    def _forward(self, active: Active) -> None:
        self._send(self.keys["sim_goal"], active.goal, "executor_goal")
        self._sim_sent_at = clock.monotonic()
        if active.cancel_reason:  # a cancel was pending when we restarted
            self._send(self.keys["sim_cancel"], {"goal_id": active.goal["goal_id"], "reason": active.cancel_reason},
                       "executor_cancel")
            self._cancel_deadline = clock.monotonic() + self.cfg.hmi_sim_cancel_grace_s

    # -- what the page shows -----------------------------------------------------
    def set_plan_next(self, tasks: list[dict[str, Any]], store_status: str) -> None:
        with self._lock:
            changed = tasks != self._plan_next or store_status != self._store_status
            self._plan_next, self._store_status = tasks, store_status
        if changed:
            self.on_view()

    def plan_context(self) -> tuple[str | None, str | None]:
        """(recipe, task_id) whose plan run the next tasks come from."""
        with self._lock:
            st = self.state
            for a in ([st.current] if st.current else []) + st.queue:
                if a.goal.get("recipe"):
                    return a.goal["recipe"], (st.current.goal.get("task_id") if st.current else None)
            return (st.last or {}).get("recipe"), None

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            st = self.state
            cur = st.current
            current = None
            if cur:
                g = cur.goal
                current = {"goal_id": g["goal_id"], "name": g["name"], "type": g.get("type", ""),
                           "description": g.get("description", ""), "goal": g.get("goal", []),
                           "duration_planned": g.get("duration_planned"), "recipe": g.get("recipe"),
                           "task_id": g.get("task_id"), "t_start": cur.t_start, "progress": cur.progress,
                           "detail": cur.detail, "cancelling": cur.cancel_reason is not None}
            queued = [{"source": "queued", "goal_id": a.goal["goal_id"], "name": a.goal["name"],
                       "task_id": a.goal.get("task_id"), "description": a.goal.get("description", ""),
                       "duration_planned": a.goal.get("duration_planned")} for a in st.queue]
            taken = {q["task_id"] for q in queued if q["task_id"]}
            if cur and cur.goal.get("task_id"):
                taken.add(cur.goal["task_id"])
            planned = [t for t in self._plan_next if t.get("task_id") not in taken]
            return {"agent": self.agent, "cell": self.cfg.cell, "mode": self.cfg.hmi_mode,
                    "auth_required": self.cfg.auth_required,
                    "server_time": self.now(), "current": current, "next": queued + planned,
                    "store": self._store_status, "last": st.last}
