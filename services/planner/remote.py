"""Running a plan on the live stack from the command line: submit it to the dispatcher, follow its
events until it ends."""
from __future__ import annotations

import queue
import time
from typing import Any, Callable

from services.runtime.bus import Bus, BusError
from services.runtime.lifecycle import check

TERMINAL = ("finished", "aborted", "cancelled")


def follow_run(bus: Bus, events: queue.Queue, recipe: str, timeout: float,
               on_event: Callable[[dict[str, Any]], None] | None = None, stop=None) -> dict[str, Any]:
    """Until the run ends; returns {status, reason}. Events can be lost (a router restart), so the
    dispatcher is asked for the run's status whenever no event came for a few seconds. A set
    `stop` raises Stopped."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        check(stop)
        try:
            ev = events.get(timeout=min(3.0, max(0.05, deadline - time.monotonic())))
        except queue.Empty:
            try:
                run = bus.request(bus.key("dispatcher", "command"), {"recipe": recipe, "command": "status"}, timeout=5)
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


def subscribe_events(bus: Bus) -> queue.Queue:
    events: queue.Queue = queue.Queue()
    bus.subscribe(bus.key("plan", "*", "event"), "plan_event", lambda k, m: events.put(m))
    return events
