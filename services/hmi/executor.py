"""The human agent's executor: goals in, exactly one result per goal_id out.

Thread-safe (bus workers, the web handlers and the timer thread all call in); every change
is saved to the durable state file before it is published, so a result the task manager
has seen is always one the HMI can answer again after a crash.
"""
from __future__ import annotations

import logging
from typing import Any, Callable

from services.runtime import clock, contract

from services.runtime.executor import Executor, Job

from .config import HmiConfig
from .durable import StateFile

log = logging.getLogger("hmi.executor")

class Conflict(Exception):
    """An operator action that does not fit the current state (HTTP 409)."""


class HumanExecutor(Executor):
    """The protocol is the base's (services.runtime.executor); what is the HMI's own: a goal is
    shown to the operator, who ends it (done or problem), or in simulation mode handed to the
    simulated human on sim/<human>/…, whose answers it relays; and the state is durable."""

    def __init__(self, cfg: HmiConfig, state_file: StateFile, on_change: Callable[[], None] = lambda: None,
                 on_view: Callable[[], None] | None = None, now: Callable[[], float] = clock.now):
        """on_change: the goals changed; on_view: only what the page shows changed."""
        super().__init__([cfg.hmi_agent], contract.EXECUTOR, state_file.load())
        self.cfg = cfg
        self.agent = cfg.hmi_agent
        self.simulation = cfg.hmi_mode == "simulation"
        self.file = state_file
        self.on_change = on_change
        self.on_view = on_view or on_change
        self._now = now
        self._plan_next: list[dict[str, Any]] = []
        self._store_status = "unknown"
        # not durable: when the current goal was last sent to the simulated human, and
        # when a forwarded cancel gives up waiting for it (monotonic seconds)
        self._sim_sent_at: float | None = None
        self._cancel_deadline: float | None = None

    # -- the base's hooks ------------------------------------------------------------
    def now(self) -> float:
        return self._now()

    def saved(self) -> None:
        self.file.save(self.state)

    def begin(self, job: Job) -> None:
        if self.simulation:
            self._forward(job)
        else:
            self._announce(job)
        log.info("goal current", extra={"goal_id": job.goal_id, "task": job.goal["name"]})

    def again(self, job: Job) -> None:
        if self.simulation:
            self._forward(job)  # the task manager asks again: the simulated cell may have restarted
        else:
            self._announce(job)

    def cancel(self, job: Job, reason: str) -> bool:
        if not self.simulation:
            return False  # ended here, now
        job.data["cancel_reason"] = reason
        self.saved()
        self._send(contract.SIM_CANCEL, {"goal_id": job.goal_id, "reason": reason})
        self._cancel_deadline = clock.monotonic() + self.cfg.hmi_sim_cancel_grace_s
        return True  # the simulated human's answer ends it

    def finish(self, job: Job, outcome: int, t_start: float | None = None, t_end: float | None = None,
               reason: str | None = None, **extra: Any) -> dict[str, Any] | None:
        extra.setdefault("duration_planned", job.goal.get("duration_planned"))
        return super().finish(job, outcome, t_start, t_end, reason, **extra)

    def finished(self, job: Job, result: dict[str, Any]) -> None:
        self.state.last = {"goal_id": job.goal_id, "name": job.goal["name"], "recipe": job.goal.get("recipe"),
                           "outcome": result["outcome"], "duration": result["t_end"] - result["t_start"],
                           "reason": result.get("reason", "")}
        self._sim_sent_at = self._cancel_deadline = None

    # -- bus handlers ------------------------------------------------------------
    def on_goal(self, agent: str, goal: dict[str, Any], key: str = "") -> None:
        super().on_goal(agent, goal, key)
        self.on_change()

    def on_cancel(self, agent: str, msg: dict[str, Any]) -> None:
        super().on_cancel(agent, msg)
        self.on_change()

    def on_sim_progress(self, key: str, msg: dict[str, Any]) -> None:
        with self._lock:
            job = self.current(self.agent)
            if not self.simulation or not job or job.goal_id != msg["goal_id"]:
                return
            job.data.update(progress=float(msg["progress"]), detail=msg.get("detail", ""))
            if not job.data.get("sim_started"):
                job.data["sim_started"] = True
                self.saved()
            self._publish(self.agent, "progress", msg)
        self.on_view()

    def on_sim_result(self, key: str, msg: dict[str, Any]) -> None:
        with self._lock:
            job = self.current(self.agent)
            if not self.simulation or not job or job.goal_id != msg["goal_id"]:
                return
            extra = {k: v for k, v in msg.items() if k not in ("goal_id", "outcome", "t_start", "t_end", "reason")}
            self.finish(job, msg["outcome"], msg["t_start"], msg["t_end"], msg.get("reason"), **extra)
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
            job = self.current(self.agent)
            if not job or job.goal_id != goal_id:
                raise Conflict(self._why_not_current(goal_id))
            result = self.finish(job, outcome, reason=reason)
            if announce:
                event = {"event": "done" if outcome else "problem", "goal_id": goal_id}
                if reason:
                    event["reason"] = reason
                self._send(contract.HMI_EVENT, event)
        self.on_change()
        return result

    def _why_not_current(self, goal_id: str) -> str:
        st, job = self.state, self.current(self.agent)
        if goal_id in st.finished:
            return f"goal {goal_id!r} is already finished"
        if any(j.goal_id == goal_id for j in st.waiting.get(self.agent, [])):
            return f"goal {goal_id!r} is queued, not the current task"
        if job is None:
            return f"goal {goal_id!r} is not the current task: there is no current task"
        return f"goal {goal_id!r} is not the current task ({job.goal_id!r} is)"

    # -- timer -------------------------------------------------------------------
    def tick(self) -> None:
        """Called often by a timer thread: re-send the current goal to a simulated human that
        has not answered yet (it may have started after us), and give up on a cancel it ignores."""
        if not self.simulation:
            return
        changed = False
        with self._lock:
            job = self.current(self.agent)
            mono = clock.monotonic()
            if job and self._cancel_deadline is not None and mono >= self._cancel_deadline:
                log.warning("simulated human did not answer a cancel; ending the goal here",
                            extra={"goal_id": job.goal_id})
                self.finish(job, 0, reason=f"cancelled: {job.data.get('cancel_reason')} "
                                           "(the simulated human did not answer)")
                changed = True
            elif job and not job.data.get("sim_started") and self._sim_sent_at is not None \
                    and mono - self._sim_sent_at >= self.cfg.hmi_sim_resend_s:
                self._forward(job)
        if changed:
            self.on_change()

    # -- internals (lock held) ---------------------------------------------------
    def _send(self, door: contract.Door, message: dict[str, Any]) -> None:
        try:
            self.bus.publish(door, message, agent=self.agent)
        except Exception:
            # the state is saved: the task manager re-sends the goal and gets it then
            log.exception("publish failed", extra={"key": door.template})

    def _announce(self, job: Job) -> None:
        self.progress(job, 0.0, t_start=job.t_start, detail="shown to the operator")

    def _forward(self, job: Job) -> None:
        self._send(contract.SIM_GOAL, job.goal)
        self._sim_sent_at = clock.monotonic()
        if job.data.get("cancel_reason"):  # a cancel was pending when we restarted
            self._send(contract.SIM_CANCEL, {"goal_id": job.goal_id, "reason": job.data["cancel_reason"]})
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
            cur = self.current(self.agent)
            for job in ([cur] if cur else []) + self.state.waiting.get(self.agent, []):
                if job.goal.get("recipe"):
                    return job.goal["recipe"], (cur.goal.get("task_id") if cur else None)
            return (self.state.last or {}).get("recipe"), None

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            cur = self.current(self.agent)
            current = None
            if cur:
                g = cur.goal
                current = {"goal_id": g["goal_id"], "name": g["name"], "type": g.get("type", ""),
                           "description": g.get("description", ""), "goal": g.get("goal", []),
                           "duration_planned": g.get("duration_planned"), "recipe": g.get("recipe"),
                           "task_id": g.get("task_id"), "t_start": cur.t_start, "progress": cur.data.get("progress"),
                           "detail": cur.data.get("detail", ""), "cancelling": cur.data.get("cancel_reason") is not None}
            queued = [{"source": "queued", "goal_id": j.goal_id, "name": j.goal["name"],
                       "task_id": j.goal.get("task_id"), "description": j.goal.get("description", ""),
                       "duration_planned": j.goal.get("duration_planned")} for j in self.state.waiting.get(self.agent, [])]
            taken = {q["task_id"] for q in queued if q["task_id"]}
            if cur and cur.goal.get("task_id"):
                taken.add(cur.goal["task_id"])
            planned = [t for t in self._plan_next if t.get("task_id") not in taken]
            return {"agent": self.agent, "cell": self.cfg.cell, "mode": self.cfg.hmi_mode,
                    "auth_required": self.cfg.auth_required,
                    "server_time": self.now(), "current": current, "next": queued + planned,
                    "store": self._store_status, "last": self.state.last}
