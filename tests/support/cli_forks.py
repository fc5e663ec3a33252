"""Runs many `hrc` command lines fast: imports the CLI once, then runs each command line in a
forked child of its own (fresh process, own session, stdin from /dev/null, stdout and stderr
captured), exactly as the `hrc` script runs it, uncaught exceptions printed as Python would.
A child still running after its timeout is killed with its whole session and counted as hung;
any process the case started that is still there after it (found by a marker in its
environment, which children inherit) is killed and counted as left behind.

stdin: a JSON list of {"id", "argv", "timeout"}; stdout: one JSON line per case with
id, code, stdout, stderr, elapsed, hung, left. Run with OPENBLAS_NUM_THREADS=1 (and the like) so
that no thread exists when it forks.
"""
from __future__ import annotations

import ctypes
import json
import os
import signal
import sys
import tempfile
import threading
import time
import traceback

from services.hrc.chaos import marked_processes

MARK = "HRC_CLI_FORKS_CASE"


def run_case(app, case: dict, n: int) -> dict:
    out, err = tempfile.TemporaryFile(), tempfile.TemporaryFile()
    mark = f"{os.getpid()}-{n}"
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:  # the child: the command line, as the console script runs it
        code = 1
        try:
            os.environ[MARK] = mark
            os.setsid()
            ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG: gone if the driver is killed
            devnull = os.open(os.devnull, os.O_RDONLY)
            os.dup2(devnull, 0)
            os.dup2(out.fileno(), 1)
            os.dup2(err.fileno(), 2)
            sys.argv = ["hrc", *case["argv"]]
            try:
                app(case["argv"], prog_name="hrc")
                code = 0
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            except BaseException:
                traceback.print_exc()
                code = 1
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    hung = False
    deadline = t0 + case.get("timeout", 30)
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.monotonic() > deadline:
            hung = True
            os.killpg(pid, signal.SIGKILL)
            _, status = os.waitpid(pid, 0)
            break
        time.sleep(0.01)
    elapsed = time.monotonic() - t0
    left = marked_processes(MARK, mark)
    for p in left:
        try:
            os.kill(p, signal.SIGKILL)
        except ProcessLookupError:
            pass
    out.seek(0)
    err.seek(0)
    return {"id": case["id"], "code": os.waitstatus_to_exitcode(status), "hung": hung, "elapsed": round(elapsed, 3),
            "left": len(left), "stdout": out.read().decode(errors="replace")[-4000:],
            "stderr": err.read().decode(errors="replace")[-4000:]}


def main() -> None:
    cases = json.load(sys.stdin)
    import matplotlib

    matplotlib.use("Agg")
    import importlib

    # what the commands import when they run, imported once here
    for module in ("matplotlib.pyplot", "services.statistics.charts", "services.hrc.exchange", "services.hrc.experiment",
                   "services.runtime.store", "services.runtime.bus", "services.planner", "sim.cell", "sim.coupling",
                   "sim.experiment"):
        importlib.import_module(module)
    from services.hrc.main import app

    assert threading.active_count() == 1 and len(os.listdir("/proc/self/task")) == 1, "threads before fork"
    for n, case in enumerate(cases):
        print(json.dumps(run_case(app, case, n)), flush=True)


if __name__ == "__main__":
    main()
