"""Serves the executor protocol from the pybullet cell: the robot on executor/<robot>/…, the
simulated human on sim/<human>/… (the HMI forwards human tasks there in simulation mode).

Time must not leak: the simulation advances only while it knows what every agent does. When
an agent's task ends it is undetermined until its next goal arrives or the dispatcher says it
is idle (agent/<agent>/idle); an agent idle while it waits for another agent's task is undetermined
again whenever a task ends (the dispatcher says anew whether it still waits), so the task that end
releases is not late by the messages' latency; messaging and dispatch latency therefore cost no
simulated time.
One thread owns the pybullet world; bus handlers only post commands to it.
"""
from __future__ import annotations

import base64
import logging
import queue
import threading
import time
from concurrent.futures import Future
from typing import Any

from services.runtime import contract
from services.runtime import store as st
from services.runtime.bus import Bus
from services.runtime.collections import task_properties
from services.runtime.executor import Executor, ExecutorState, Job

from .config import ExecutorConfig

log = logging.getLogger("executor")

FINISHED_MEMORY = 10_000


class SimulatedCell(Executor):
    """The robot on executor/<robot>/…, and the simulated human on sim/<human>/… (a second
    Executor over the same cell: the doors differ)."""

    def __init__(self, cfg: ExecutorConfig, bus: Bus, store: st.Store):
        from sim import Cell  # pybullet loads here, not at import of the service package

        super().__init__([cfg.executor_robot], contract.EXECUTOR, ExecutorState(keep=FINISHED_MEMORY))
        self.cfg, self.store = cfg, store
        self.cell = Cell(cfg.sim_config or None, seed=cfg.sim_seed, epoch=cfg.sim_epoch)
        # the human's own keys are its HMI's (access.GRANTS): the simulated human is on sim/
        self.executors = [self] + ([_SimulatedHuman(self, cfg.executor_human)] if cfg.executor_human else [])
        self.inbox: queue.Queue = queue.Queue()
        self.running: dict[str, Job] = {}       # agent -> the job the cell is working on (simulation thread)
        self.recipe: str | None = None
        self.undetermined_since: dict[str, float] = {}
        self.waiting: set[str] = set()          # agents idle until another agent's task ends (dispatcher's word)
        self._bus = bus
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="simulation", daemon=True)

    def register_skills(self) -> bool:
        """Put the cell's task properties in the store; what the store already holds (an
        operator's own edits) is kept. False if the store is unreachable."""
        try:
            known = task_properties.names(self.store)
            for p in self.cell.task_properties():
                if p["name"] not in known:
                    task_properties.put(self.store, p)
            return True
        except st.StoreUnavailable:
            return False

    def _register_skills_later(self) -> None:
        while not self._stop.wait(1.0) and not self.register_skills():
            pass

    def start(self) -> None:
        # Registered before the service declares itself alive, so a plan sent as soon as the
        # executor is alive finds its tasks; with the store down, as soon as it is back.
        if not self.register_skills():
            log.warning("store unreachable; task properties will be registered when it is back")
            threading.Thread(target=self._register_skills_later, name="skills", daemon=True).start()
        b = self._bus
        for ex in self.executors:
            ex.attach(b)
            for agent in ex.agents:
                b.subscribe(contract.AGENT_IDLE, lambda k, m, a=agent: self.inbox.put(("idle", a, m)), agent=agent)
        b.serve(contract.CELL_RENDER, lambda k, r: self.render(r))
        self._thread.start()

    def render(self, req: dict[str, Any]) -> dict[str, Any]:
        """A PNG of the cell as it is now (TinyRenderer, no GPU), drawn on the simulation thread."""
        done: Future = Future()
        self.inbox.put(("render", "", {"req": req, "future": done}))
        png = done.result(timeout=30)
        return {"content_type": "image/png", "data": base64.b64encode(png).decode()}

    def stop(self) -> None:
        self._stop.set()
        self.inbox.put(("stop", "", {}))
        self._thread.join(timeout=5)
        self.cell.close()

    # -- the executor protocol: everything the pybullet world does happens on its thread ------
    def now(self) -> float:
        return self.cell.now

    def begin(self, job: Job) -> None:
        self.inbox.put(("begin", job.agent, job))

    def cancel(self, job: Job, reason: str) -> bool:
        self.inbox.put(("cancel", job.agent, {"job": job, "reason": reason}))
        return True  # the cell stops the task and its result follows

    # -- the simulation thread ---------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop.is_set():
            can_run = self._can_advance()
            try:
                cmd = self.inbox.get(block=not can_run, timeout=None if can_run else 0.5)
            except queue.Empty:
                cmd = None
            if cmd is not None:
                self._handle(*cmd)
                continue  # take every pending decision before time moves
            self._settle_stale_agents()
            if self._can_advance():
                self._advance()

    def _can_advance(self) -> bool:
        return bool(self.running) and not self.cell.undetermined_agents

    def _handle(self, kind: str, agent: str, msg: Any) -> None:
        try:
            if kind == "begin":
                self._begin(msg)
            elif kind == "cancel":
                job = msg["job"]
                if self.running.get(agent) is job:
                    del self.running[agent]
                    self._finish(job, self.cell.cancel(agent), msg["reason"] or "cancelled")
            elif kind == "render":
                req = msg["req"]
                msg["future"].set_result(self.cell.render_png(req.get("width", 960), req.get("height", 600)))
            elif kind == "idle":
                if self.cell.status(agent) == "undetermined" and self._executor_of(agent).current(agent) is None:
                    self.cell.set_idle(agent)
                    if msg.get("reason") == "waiting":
                        self.waiting.add(agent)
        except Exception:
            log.exception("simulation command failed", extra={"kind": kind, "agent": agent})

    def _executor_of(self, agent: str) -> Executor:
        return next(ex for ex in self.executors if agent in ex.agents)

    def _begin(self, job: Job) -> None:
        ex = self._executor_of(job.agent)
        if ex.current(job.agent) is not job:
            return  # cancelled before the cell got to it
        recipe = job.goal.get("recipe")
        if recipe and recipe != self.recipe and not self.running:
            if self.recipe is not None:
                self.cell.reset()  # a new plan run: cubes back, agents home; time runs on
            self.recipe = recipe
        try:
            handle = self.cell.start_task(job.agent, job.goal["name"])
        except Exception as exc:  # unknown task, empty hand, no free cube: the goal fails, the cell goes on
            now = self.cell.now
            ex.finish(job, 0, now, now, reason=f"{type(exc).__name__}: {exc}")
            return
        self.running[job.agent] = job
        ex.progress(job, 0.0, t_start=handle.t_start)

    def _settle_stale_agents(self) -> None:
        """An agent nobody decided about for long (a lost message) is taken as idle, so the
        cell never stalls; this costs simulated idle time only in that failure case."""
        now = time.monotonic()
        for agent in self.cell.undetermined_agents:
            since = self.undetermined_since.setdefault(agent, now)
            if self.running and now - since > self.cfg.sim_decide_timeout:
                log.warning("no decision about agent; taking it as idle", extra={"agent": agent})
                self.cell.set_idle(agent)
        for agent in list(self.undetermined_since):
            if agent not in self.cell.undetermined_agents:
                del self.undetermined_since[agent]

    def _advance(self) -> None:
        if self.cfg.sim_speed > 0:  # paced for a person watching: small steps, real-time sleeps
            t0, s0 = time.monotonic(), self.cell.sim_time
            events = self.cell.advance_until_event(max_sim_time=0.1)
            ahead = (self.cell.sim_time - s0) / self.cfg.sim_speed - (time.monotonic() - t0)
            if ahead > 0:
                self._stop.wait(ahead)
        else:
            events = self.cell.advance_until_event()
        if events:   # those ends may have released a waiting agent's next task (module docstring)
            for agent in self.waiting:
                self.cell.await_decision(agent)
            self.waiting.clear()
        for ev in events:
            job = self.running.pop(ev.agent, None)
            if job is not None:
                self._finish(job, ev)

    def _finish(self, job: Job, ev, reason: str | None = None) -> None:
        self._executor_of(job.agent).finish(job, int(ev.outcome), ev.t_start, ev.t_end, reason=reason or ev.reason,
                                            planning_time=ev.planning_time, path_length=ev.path_length)


class _SimulatedHuman(Executor):
    """The simulated human's side of the protocol (sim/<human>/…), worked by the same cell."""

    def __init__(self, cell: SimulatedCell, human: str):
        super().__init__([human], contract.SIMULATED_HUMAN, ExecutorState(keep=FINISHED_MEMORY))
        self.sim = cell

    def now(self) -> float:
        return self.sim.now()

    def begin(self, job: Job) -> None:
        self.sim.begin(job)

    def cancel(self, job: Job, reason: str) -> bool:
        return self.sim.cancel(job, reason)
