"""What the benchmarks share: a throw-away local stack (router, docstore, chosen services and
extra components) on free ports, stopped and removed afterwards."""
from __future__ import annotations

import shutil
import signal
import socket
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.hrc.stack import Component, components  # noqa: E402
from services.hrc.supervisor import Supervisor  # noqa: E402
from services.runtime.collections import plan_runs, task_results  # noqa: E402
from services.runtime.config import RuntimeConfig  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_alive(bus, names, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not set(names) <= bus.alive_services(0.5):
        if time.monotonic() > deadline:
            raise SystemExit(f"not alive after {timeout:g} s: {sorted(set(names) - bus.alive_services(0.5))}")


def scripted_executor(cfg: RuntimeConfig, **env: str) -> Component:
    """The zero-duration test executor (tests/support), as a stack component."""
    return Component("scripted_executor", [sys.executable, str(REPO / "tests/support/scripted_executor.py")],
                     {**cfg.env(), "SCRIPTED_DEFAULT": "0", **env})


@contextmanager
def bench_stack(services: tuple[str, ...], extra=lambda cfg: [], env: dict[str, str] | None = None,
                **config) -> Iterator[RuntimeConfig]:
    tmp = Path(tempfile.mkdtemp(prefix="bench-"))
    cfg = RuntimeConfig.from_env({}, zenoh_connect=f"tcp/127.0.0.1:{free_port()}",
                                 mongo_url=f"mongodb://127.0.0.1:{free_port()}", data_dir=tmp, **config)
    comps = components(cfg, services=services) + extra(cfg)
    for c in comps:
        c.env.update(env or {})
    sup = Supervisor(comps, tmp / "logs")
    # SIGTERM (timeout, kill) unwinds like Ctrl-C, so the children are stopped, not orphaned.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    sup.start()
    try:
        yield cfg
    finally:
        sup.stop()
        shutil.rmtree(tmp, ignore_errors=True)


def preload(store, n_results: int, cell: str, tasks_per_run: int = 24, batch: int = 1000) -> None:
    """n_results stored results of finished plan runs (a run's worth of plan runs too), as a cell
    that has worked for a while leaves them: the store's size, not its content, is what matters."""
    from services.runtime import store as st

    runs = -(-n_results // tasks_per_run)
    for first in range(0, runs, batch // tasks_per_run or 1):
        docs, run_docs = [], []
        for r in range(first, min(runs, first + (batch // tasks_per_run or 1))):
            recipe = f"preload-{r:06d}"
            t0 = 1.7e9 + r * 100.0
            tasks = {}
            for k in range(min(tasks_per_run, n_results - r * tasks_per_run)):
                tid = f"t{k}"
                docs.append({"name": "pick_orange_box", "type": "pick", "agent": "ur5_on_guide", "outcome": 1,
                             "recipe": recipe, "task_id": tid, "attempt": 0,
                             "idempotency_key": task_results.attempt_key(recipe, tid, 0),
                             "t_start": t0 + k, "t_end": t0 + k + 0.9, "duration_real": 0.9})
                tasks[tid] = {"status": "finished", "attempt": 0, "t_start": t0 + k, "t_end": t0 + k + 0.9}
            run_docs.append({"recipe": recipe, "status": "finished", "t_start": t0, "t_end": t0 + tasks_per_run,
                             "updated": t0 + tasks_per_run, "tasks": tasks, "reason": "",
                             "plan": {"recipe": recipe, "tasks": [{"id": t, "name": "pick_orange_box",
                                                                   "agent": "ur5_on_guide"} for t in tasks]}})
        task_results.insert(store, docs, cell)
        for run in run_docs:
            try:
                plan_runs.insert_new(store, run, cell)
            except st.Duplicate:
                pass
