"""The dispatcher as its callers use it (the API, the command line, the planner, the experiment
commands, benchmarks, tests): submit, status, cancel, replace, and follow a run to its end.

It and the dispatcher are the only code that knows its doors (services/runtime/contract.py).
"""
from __future__ import annotations

import queue
import threading
import time
from typing import Any, Callable

from services.runtime import contract
from services.runtime.bus import Bus, BusError
from services.runtime.lifecycle import check

TERMINAL = ("finished", "aborted", "cancelled")


class RunFailed(RuntimeError):
    """A followed run ended other than finished."""


class DispatcherClient:
    """With `watch`, the client hears every plan event of its cell from now on (so a run
    submitted next is followed from its first event): `follow` needs it."""

    def __init__(self, bus: Bus, watch: bool = False, cell: str | None = None):
        self.bus, self.cell = bus, cell  # cell: another cell than the bus's (the API serves any), for requests
        self.events: queue.Queue | None = None
        if watch:
            self.events = queue.Queue()
            bus.subscribe(contract.PLAN_EVENT, lambda k, m: self.events.put(m))

    def submit(self, plan: dict[str, Any], timeout: float | None = None) -> dict[str, Any]:
        """The dispatcher's plan_submit_reply; RemoteError (invalid, conflict) if refused."""
        return self.bus.request(contract.DISPATCHER_PLAN, plan, timeout, cell=self.cell)

    def status(self, recipe: str, timeout: float | None = None) -> dict[str, Any]:
        """The run's plan_run document; RemoteError not_found for an unknown recipe."""
        return self._command(recipe, "status", timeout)

    def cancel(self, recipe: str) -> dict[str, Any]:
        return self._command(recipe, "cancel")

    def replace(self, recipe: str, tasks: list[dict[str, Any]], planner: dict[str, Any] | None = None) -> dict[str, Any]:
        """Replace the run's tasks not yet started (online re-planning)."""
        extra = {"tasks": tasks, **({"planner": planner} if planner else {})}
        return self._command(recipe, "replace", **extra)

    def _command(self, recipe: str, command: str, timeout: float | None = None, **extra: Any) -> dict[str, Any]:
        return self.bus.request(contract.DISPATCHER_COMMAND, {"recipe": recipe, "command": command, **extra}, timeout,
                                cell=self.cell)

    def follow(self, recipe: str, timeout: float, on_event: Callable[[dict[str, Any]], None] | None = None,
               stop: threading.Event | None = None) -> dict[str, Any]:
        """Until the run ends: {status, reason}; TimeoutError if it does not within timeout, and
        lifecycle.Stopped once `stop` is set (a command told to stop). Events can be lost (a router
        restart), so the dispatcher is asked for the run's status whenever no event came for a
        few seconds."""
        if self.events is None:
            raise RuntimeError("DispatcherClient(watch=True) is needed to follow runs")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            check(stop)
            try:
                ev = self.events.get(timeout=min(3.0, max(0.05, deadline - time.monotonic())))
            except queue.Empty:
                try:
                    run = self.status(recipe, timeout=5.0)
                except BusError:
                    continue  # the dispatcher restarting: ask again later
                if run.get("status") in TERMINAL:
                    return {"status": run["status"], "reason": run.get("reason", "")}
                continue
            if ev.get("recipe") != recipe:
                continue
            if on_event is not None:
                on_event(ev)
            if ev["event"] in TERMINAL:
                return {"status": ev["event"], "reason": ev.get("reason", "")}
        raise TimeoutError(f"plan run {recipe} did not end within {timeout:g} s")
