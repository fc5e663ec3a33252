"""What a plan run document (the dispatcher's status reply, or `plan_runs` in the store) tells."""
from __future__ import annotations

import math
from typing import Any


def executed_makespan(run: dict[str, Any]) -> tuple[float, int]:
    """(last end - first start, tasks finished) of a run, from the times of its finished tasks
    (each the successful attempt's, stamped by its executor); NaN and 0 when none finished."""
    done = [ts for ts in (run.get("tasks") or {}).values()
            if ts.get("status") == "finished" and ts.get("t_start") is not None and ts.get("t_end") is not None]
    if not done:
        return math.nan, 0
    return max(ts["t_end"] for ts in done) - min(ts["t_start"] for ts in done), len(done)
