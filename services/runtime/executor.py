"""The executor protocol, done once: what every executor of an agent (a robot driver, the HMI of
a human, the simulated cell) owes the task manager (schemas/KEYS.md, "Executor protocol").

On its doors (contract.EXECUTOR: executor/<agent>/…, or contract.SIMULATED_HUMAN) for each
agent it serves, an Executor
- takes `executor_goal`s, one at a time per agent: a goal that arrives while the agent works
  waits its turn, in order of arrival;
- answers each goal_id with exactly one `executor_result`, and a goal_id it has finished with
  the same result again (a restarted task manager asks again); a goal asked again while it is
  current or waiting is not started twice;
- on `executor_cancel` of the current goal asks the subclass to stop it (the result follows
  with outcome 0), of a waiting one or one not received yet answers outcome 0 at once.

A subclass implements only what is its own: `begin(job)` starts the work of the agent's
current job, and it calls `finish(job, outcome, t_start, t_end)` when the work ends (and
`progress(job, fraction)` meanwhile if it likes); `cancel(job, reason)` to end it early;
`again(job)` if a goal asked again while current needs something (default: nothing);
`saved()` to persist `state` before anything is published, for an executor that must answer
after a crash what it answered before.

Calls into an Executor may come from any thread; its state is guarded by one lock, which is
held while the hooks run, so the hooks must not block (hand work to a thread of your own).
"""
from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Iterable

from . import clock, contract

log = logging.getLogger("executor")


@dataclass
class Job:
    """A goal the executor has taken for one of its agents."""

    agent: str
    goal: dict[str, Any]
    t_start: float | None = None   # when it became the agent's current job (the executor's clock)
    data: dict[str, Any] = field(default_factory=dict)  # the subclass's own, kept with the job

    @property
    def goal_id(self) -> str:
        return self.goal["goal_id"]

    def to_doc(self) -> dict[str, Any]:
        return {"agent": self.agent, "goal": self.goal, "t_start": self.t_start, "data": self.data}

    @classmethod
    def from_doc(cls, doc: dict[str, Any]) -> "Job":
        return cls(doc["agent"], doc["goal"], doc.get("t_start"), dict(doc.get("data") or {}))


@dataclass
class ExecutorState:
    """What an executor must remember: per agent its current job and those waiting, and the
    results it has given (the oldest forgotten beyond `keep`)."""

    current: dict[str, Job] = field(default_factory=dict)
    waiting: dict[str, list[Job]] = field(default_factory=dict)
    finished: "OrderedDict[str, dict[str, Any]]" = field(default_factory=OrderedDict)
    keep: int = 10_000

    def remember(self, result: dict[str, Any]) -> None:
        self.finished[result["goal_id"]] = result
        self.finished.move_to_end(result["goal_id"])
        while len(self.finished) > self.keep:
            self.finished.popitem(last=False)

    def to_doc(self) -> dict[str, Any]:
        return {"current": {a: j.to_doc() for a, j in self.current.items()},
                "waiting": {a: [j.to_doc() for j in js] for a, js in self.waiting.items() if js},
                "finished": list(self.finished.items())}

    @classmethod
    def from_doc(cls, doc: dict[str, Any], keep: int = 10_000) -> "ExecutorState":
        return cls(current={a: Job.from_doc(j) for a, j in (doc.get("current") or {}).items()},
                   waiting={a: [Job.from_doc(j) for j in js] for a, js in (doc.get("waiting") or {}).items()},
                   finished=OrderedDict((str(k), v) for k, v in doc.get("finished") or []), keep=keep)


class Executor:
    """Base of every executor; see the module's doc."""

    def __init__(self, agents: Iterable[str], doors: contract.ExecutorDoors = contract.EXECUTOR,
                 state: ExecutorState | None = None):
        self.agents = tuple(agents)
        self.doors = doors
        self.state = state or ExecutorState()
        self._lock = threading.RLock()
        self.bus = None

    # -- what a subclass implements ---------------------------------------------------
    def begin(self, job: Job) -> None:
        """The job is now its agent's current one: start its work (without blocking)."""
        raise NotImplementedError

    def cancel(self, job: Job, reason: str) -> bool:
        """Asked to cancel the current job. Return True if its result will follow (finish()
        called later, e.g. once the arm has stopped), False to have it ended now, outcome 0."""
        return False

    def again(self, job: Job) -> None:
        """The current job's goal came again (the task manager repeats a goal it has no result for)."""

    def finished(self, job: Job, result: dict[str, Any]) -> None:
        """The job has its result (state updated, not yet saved or published)."""

    def saved(self) -> None:
        """Persist self.state; called after every change, before anything is published."""

    def now(self) -> float:
        """The executor's clock, which stamps results (a simulator's own, for a simulated cell)."""
        return clock.now()

    # -- what a subclass calls -----------------------------------------------------------
    def progress(self, job: Job, fraction: float, **extra: Any) -> None:
        msg = {"goal_id": job.goal_id, "progress": float(fraction), "t": self.now(), **extra}
        self._publish(job.agent, "progress", msg)

    def finish(self, job: Job, outcome: int, t_start: float | None = None, t_end: float | None = None,
               reason: str | None = None, **extra: Any) -> dict[str, Any] | None:
        """The job's work ended: publish its one result (t_start defaults to when the job became
        current, t_end to now) and begin the agent's next job. None if the job was not current
        (finished already, or cancelled meanwhile)."""
        with self._lock:
            if self.state.current.get(job.agent) is not job:
                return None
            t_start = job.t_start if t_start is None else t_start
            t_end = self.now() if t_end is None else t_end
            result = {"goal_id": job.goal_id, "outcome": int(outcome), "t_start": t_start,
                      "t_end": max(t_end, t_start), **{k: v for k, v in extra.items() if v is not None}}
            if reason:
                result["reason"] = reason
            del self.state.current[job.agent]
            self.state.remember(result)
            nxt = self._next(job.agent)
            self.finished(job, result)
            self.saved()
            self._publish(job.agent, "result", result)
            log.info("goal finished", extra={"goal_id": job.goal_id, "outcome": result["outcome"]})
            if nxt is not None:
                self.begin(nxt)
            return result

    def current(self, agent: str) -> Job | None:
        with self._lock:
            return self.state.current.get(agent)

    # -- the protocol ----------------------------------------------------------------------
    def attach(self, bus) -> None:
        """Serve the protocol on bus; jobs current before a restart are begun again."""
        self.bus = bus
        for agent in self.agents:
            bus.subscribe(self.doors.goal, lambda k, m, a=agent: self.on_goal(a, m, k), agent=agent)
            bus.subscribe(self.doors.cancel, lambda k, m, a=agent: self.on_cancel(a, m), agent=agent)
        with self._lock:
            for job in list(self.state.current.values()):
                self.begin(job)

    def on_goal(self, agent: str, goal: dict[str, Any], key: str = "") -> None:
        gid = goal["goal_id"]
        if goal.get("agent", agent) != agent:
            if self.bus is not None:
                self.bus.reject(key, f"goal {gid} is for agent {goal['agent']!r}, sent on {agent!r}'s key")
            return
        with self._lock:
            st = self.state
            if gid in st.finished:
                log.info("finished goal asked again; answering with its result", extra={"goal_id": gid})
                self._publish(agent, "result", st.finished[gid])
                return
            cur = st.current.get(agent)
            if cur is not None and cur.goal_id == gid:
                self.again(cur)
                return
            waiting = st.waiting.setdefault(agent, [])
            if any(j.goal_id == gid for j in waiting):
                return
            job = Job(agent, goal)
            if cur is None:
                job.t_start = self.now()
                st.current[agent] = job
                self.saved()
                self.begin(job)
            else:
                waiting.append(job)
                self.saved()
                log.info("goal waits its turn", extra={"goal_id": gid, "waiting": len(waiting)})

    def on_cancel(self, agent: str, msg: dict[str, Any]) -> None:
        gid, reason = msg["goal_id"], msg.get("reason") or "cancelled"
        with self._lock:
            st = self.state
            cur = st.current.get(agent)
            if cur is not None and cur.goal_id == gid:
                if not self.cancel(cur, reason):
                    self.finish(cur, 0, reason=f"cancelled: {reason}")
                return
            if gid in st.finished:
                log.info("cancel of a finished goal ignored", extra={"goal_id": gid})
                return
            waiting = st.waiting.get(agent, [])
            queued = next((j for j in waiting if j.goal_id == gid), None)  # on_goal queues a goal once
            if queued is not None:
                waiting.remove(queued)
            # A goal not seen yet is cancelled all the same: goal and cancel come from different
            # services on different keys, so the cancel may overtake its goal; the goal, when it
            # comes, is answered with this result instead of being started.
            t = self.now()
            result = {"goal_id": gid, "outcome": 0, "t_start": t, "t_end": t,
                      "reason": f"cancelled before it was {'received' if queued is None else 'started'}: {reason}"}
            st.remember(result)
            self.saved()
            self._publish(agent, "result", result)

    def _next(self, agent: str) -> Job | None:
        waiting = self.state.waiting.get(agent) or []
        if not waiting:
            return None
        job = waiting.pop(0)
        job.t_start = self.now()  # it becomes current now: its time starts
        self.state.current[agent] = job
        return job

    def _publish(self, agent: str, what: str, msg: dict[str, Any]) -> None:
        try:
            self.bus.publish(getattr(self.doors, what), msg, agent=agent)
        except Exception:  # the state is kept: the task manager asks again and gets it then
            log.exception("publish failed", extra={"agent": agent, "what": what})
