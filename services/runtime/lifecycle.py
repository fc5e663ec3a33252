"""How a long-running `hrc` command stops: SIGTERM, SIGINT and SIGHUP set one stop event
(service.stop_event) from any phase, and the main thread acts on it at once.

The main thread never blocks in the work itself: the work (a campaign, an import) runs on a
worker thread while the main thread restarts dead children of the command's own stack and
watches the stop event. A signal is thus acted upon within 0.1 s even while the work waits in
a Zenoh query or on a paused store, and the children are stopped within their grace.
"""
from __future__ import annotations

import signal
import threading
from typing import Any, Callable

# s the worker gets to end by itself once told to stop (it watches the same event and its
# waits are short), so its sessions close cleanly before the command exits
WORKER_STOP_WAIT = 1.0


class Stopped(Exception):
    """The command was told to stop by a signal before its work was done."""

    def __init__(self, signum: int | None, worker: threading.Thread | None = None):
        self.signum = signum
        self.worker = worker
        super().__init__(f"stopped by {signal_name(signum)}")

    @property
    def exit_code(self) -> int:
        return 128 + (self.signum or signal.SIGTERM)

    def wait_for_worker(self) -> None:
        """Give the abandoned work a moment to end (call once the children are stopped)."""
        if self.worker is not None:
            self.worker.join(WORKER_STOP_WAIT)


def signal_name(signum: int | None) -> str:
    return signal.Signals(signum).name if signum else "a stop request"


def check(stop) -> None:
    """Raise Stopped if the stop event is set (called between steps of long work)."""
    if stop is not None and stop.is_set():
        raise Stopped(getattr(stop, "signum", None))


def work_until_stopped(stop, work: Callable[[], Any], supervisor=None) -> Any:
    """work() on a worker thread; meanwhile this thread restarts the supervisor's dead children
    (if any) and watches `stop`. Returns work's result or raises its exception; Stopped if a
    signal came first."""
    outcome: dict[str, Any] = {}

    def target() -> None:
        try:
            outcome["value"] = work()
        except BaseException as exc:  # handed to the main thread, which decides
            outcome["error"] = exc

    worker = threading.Thread(target=target, name="command", daemon=True)
    worker.start()
    while worker.is_alive():
        if supervisor is not None:
            supervisor.poll()
        if stop.wait(0.1):
            raise Stopped(getattr(stop, "signum", None), worker)
    if "error" in outcome:
        raise outcome["error"]
    return outcome.get("value")
