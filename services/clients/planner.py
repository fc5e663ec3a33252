"""The planner service as its callers use it (the API, the command line, the experiment
commands): solve. It and the planner are the only code that knows its door."""
from __future__ import annotations

from typing import Any

from services.runtime import contract
from services.runtime.bus import Bus

LONGEST_TIME_LIMIT = 120.0  # s: the planner's default HRC_PLANNER_MAX_TIME_LIMIT


class PlannerClient:
    def __init__(self, bus: Bus, cell: str | None = None):
        self.bus, self.cell = bus, cell  # cell: another cell than the bus's (the API serves any)

    def solve(self, request: dict[str, Any]) -> dict[str, Any]:
        """A plan for the request's goal (planner_solve_request), stored in `plans`: the caller
        waits the request's time limit (without one, the longest a service may take) more than
        the door's time."""
        wait = contract.PLANNER_SOLVE.timeout + float(request.get("time_limit") or LONGEST_TIME_LIMIT)
        return self.bus.request(contract.PLANNER_SOLVE, request, wait, cell=self.cell)
