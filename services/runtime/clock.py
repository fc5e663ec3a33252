"""Time sources. Wall time for a real cell; results are stamped by the executor's clock,
which in simulation is the simulator's (sim seconds + a configured epoch).

Fault injection (`hrc chaos`): with HRC_CLOCK_SKEW_DIR set, the wall clock of this process is
offset by the number of seconds in the file <dir>/<pid>, re-read at most every 0.2 s, so a
test can make one service's clock jump while it runs, as an NTP step or a badly set clock
would. Monotonic time never jumps, there or anywhere (that is what it is for).
"""
from __future__ import annotations

import os
import time

SKEW_DIR = os.environ.get("HRC_CLOCK_SKEW_DIR") or None
_SKEW_REREAD = 0.2  # s
_skew, _skew_read_at = 0.0, float("-inf")


def _current_skew() -> float:
    global _skew, _skew_read_at
    t = time.monotonic()
    if t - _skew_read_at >= _SKEW_REREAD:
        _skew_read_at = t
        try:
            with open(os.path.join(SKEW_DIR, str(os.getpid()))) as f:
                _skew = float(f.read() or 0.0)
        except (OSError, ValueError):
            _skew = 0.0
    return _skew


def now() -> float:
    """Epoch seconds (float), the unit of t_start/t_end in task results."""
    if SKEW_DIR is None:
        return time.time()
    return time.time() + _current_skew()


def monotonic() -> float:
    """For timeouts and latencies: never jumps with NTP corrections."""
    return time.monotonic()
