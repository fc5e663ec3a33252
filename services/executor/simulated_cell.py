"""Serves the executor protocol from the pybullet cell: the robot on executor/<robot>/…, the
simulated human on sim/<human>/… (the HMI forwards human tasks there in simulation mode).

Time must not leak: the simulation advances only while it knows what every agent does. When
an agent's task ends it is undetermined until its next goal arrives or the dispatcher says it
is idle (agent/<agent>/idle); messaging and dispatch latency therefore cost no simulated time.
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

from services.runtime import store as st
from services.runtime.bus import Bus

from .config import ExecutorConfig

log = logging.getLogger("executor")

FINISHED_MEMORY = 10_000


class SimulatedCell:
    def __init__(self, cfg: ExecutorConfig, bus: Bus, store: st.Store):
        from sim import Cell  # pybullet loads here, not at import of the service package

        self.cfg, self.bus, self.store = cfg, bus, store
        self.cell = Cell(cfg.sim_config or None, seed=cfg.sim_seed, epoch=cfg.sim_epoch)
        self.prefix = {cfg.executor_robot: "executor"}
        if cfg.executor_human:
            self.prefix[cfg.executor_human] = "sim"  # the human's own keys are its HMI's (access.GRANTS)
        self.inbox: queue.Queue = queue.Queue()
        self.running: dict[str, dict[str, Any]] = {}      # agent -> goal
        self.waiting: dict[str, list[dict[str, Any]]] = {a: [] for a in self.prefix}
        self.finished: dict[str, dict[str, Any]] = {}     # goal_id -> result
        self.recipe: str | None = None
        self.undetermined_since: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="simulation", daemon=True)

    def register_skills(self) -> bool:
        """Put the cell's task properties in the store; what the store already holds (an
        operator's own edits) is kept. False if the store is unreachable."""
        try:
            known = {p["name"] for p in self.store.find(st.TASK_PROPERTIES, projection={"name": 1})}
            for p in self.cell.task_properties():
                if p["name"] not in known:
                    self.store.upsert(st.TASK_PROPERTIES, p)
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
        b = self.bus
        for agent, prefix in self.prefix.items():
            b.subscribe(b.key(prefix, agent, "goal"), "executor_goal", lambda k, m, a=agent: self.inbox.put(("goal", a, m)))
            b.subscribe(b.key(prefix, agent, "cancel"), "executor_cancel",
                        lambda k, m, a=agent: self.inbox.put(("cancel", a, m)))
            b.subscribe(b.key("agent", agent, "idle"), "agent_idle", lambda k, m, a=agent: self.inbox.put(("idle", a, m)))
        b.serve(b.key("executor", "render"), "cell_render_request", lambda k, r: self.render(r))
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

    def _handle(self, kind: str, agent: str, msg: dict[str, Any]) -> None:
        try:
            if kind == "goal":
                self._on_goal(agent, msg)
            elif kind == "cancel":
                self._on_cancel(agent, msg)
            elif kind == "render":
                req = msg["req"]
                msg["future"].set_result(self.cell.render_png(req.get("width", 960), req.get("height", 600)))
            elif kind == "idle":
                if self.cell.status(agent) == "undetermined" and not self.waiting[agent]:
                    self.cell.set_idle(agent)
        except Exception:
            log.exception("simulation command failed", extra={"kind": kind, "agent": agent})

    def _on_goal(self, agent: str, goal: dict[str, Any]) -> None:
        gid = goal["goal_id"]
        if gid in self.finished:
            self._publish(agent, "result", self.finished[gid])  # asked again: same answer
            return
        if self.running.get(agent, {}).get("goal_id") == gid or any(g["goal_id"] == gid for g in self.waiting[agent]):
            return
        if agent in self.running:
            self.waiting[agent].append(goal)  # one task at a time per agent; the next waits its turn
            return
        recipe = goal.get("recipe")
        if recipe and recipe != self.recipe and not self.running:
            if self.recipe is not None:
                self.cell.reset()  # a new plan run: cubes back, agents home; time runs on
            self.recipe = recipe
        try:
            handle = self.cell.start_task(agent, goal["name"])
        except Exception as exc:  # unknown task, empty hand, no free cube: the goal fails, the cell goes on
            now = self.cell.now
            self._finish(agent, goal, {"goal_id": gid, "outcome": 0, "t_start": now, "t_end": now,
                                       "reason": f"{type(exc).__name__}: {exc}"})
            return
        self.running[agent] = goal
        self._publish(agent, "progress", {"goal_id": gid, "progress": 0.0, "t": handle.t_start, "t_start": handle.t_start})

    def _on_cancel(self, agent: str, msg: dict[str, Any]) -> None:
        gid = msg["goal_id"]
        self.waiting[agent] = [g for g in self.waiting[agent] if g["goal_id"] != gid]
        goal = self.running.get(agent)
        if goal is None or goal["goal_id"] != gid:
            return
        ev = self.cell.cancel(agent)
        self._finish(agent, goal, self._result(goal, ev, msg.get("reason") or "cancelled"))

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
        for ev in events:
            goal = self.running.get(ev.agent)
            if goal is None:
                continue
            self._finish(ev.agent, goal, self._result(goal, ev))

    def _finish(self, agent: str, goal: dict[str, Any], result: dict[str, Any]) -> None:
        self.running.pop(agent, None)
        self.finished[goal["goal_id"]] = result
        if len(self.finished) > FINISHED_MEMORY:
            self.finished.pop(next(iter(self.finished)))
        self._publish(agent, "result", result)
        if self.waiting[agent]:
            self._on_goal(agent, self.waiting[agent].pop(0))

    @staticmethod
    def _result(goal: dict[str, Any], ev, reason: str | None = None) -> dict[str, Any]:
        res = {"goal_id": goal["goal_id"], "outcome": int(ev.outcome), "t_start": ev.t_start, "t_end": ev.t_end,
               "planning_time": ev.planning_time, "path_length": ev.path_length}
        if reason or ev.reason:
            res["reason"] = reason or ev.reason
        return res

    def _publish(self, agent: str, what: str, msg: dict[str, Any]) -> None:
        self.bus.publish(self.bus.key(self.prefix[agent], agent, what), msg, f"executor_{what}")
