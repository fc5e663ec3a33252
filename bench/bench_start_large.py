"""`hrc up` on a store that already holds many results: how long until every service is alive,
how long the statistics service takes to rebuild, and whether what it then stores equals an
offline fit of the same results.

The results are the paper authors' 1 224 executions (../shared/data/safety_areas), copied
under new recipes until the store holds --results of them, so durations and synergies are real.

    .venv/bin/python bench/bench_start_large.py [--results 100000]

Exits 1 if a service is not alive within 20 s or the statistics differ from the offline fit.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import REPO, free_port
from services.hrc.stack import alive_names, components
from services.hrc.supervisor import Supervisor
from services.runtime import extjson
from services.runtime.access import OPERATOR
from services.runtime.bus import Bus
from services.runtime.collections import task_durations, task_results, task_synergies
from services.runtime.config import RuntimeConfig
from services.runtime.store import Store
from services.statistics import fit

AUTHORS = Path(os.environ.get("HRC_SHARED_DIR", REPO.parent / "shared")) / "data" / "safety_areas"


def load(store: Store, n: int, cell: str) -> None:
    base = [extjson.to_plain(d) for d in extjson.read_documents(AUTHORS / "task_results.json")]
    copy = 0
    while task_results.count(store, cell) < n:
        docs = []
        for d in base[: n - task_results.count(store, cell)]:
            oid = d.get("_id")
            docs.append({**{k: v for k, v in d.items() if k != "_id"}, "recipe": f"{d['recipe']}-copy{copy}",
                         "idempotency_key": f"copy{copy}:{oid}"})
        task_results.insert(store, docs, cell)
        copy += 1


def equal_docs(stored: list[dict], offline: list[dict], key: tuple[str, ...]) -> list[str]:
    """What differs between two sets of statistics documents (numbers to 1e-7 relative)."""
    def index(docs):
        return {tuple(d[k] for k in key): {f: v for f, v in d.items() if f not in ("_id", "cell")} for d in docs}
    a, b = index(stored), index(offline)
    problems = [f"{k}: only {'stored' if k in a else 'offline'}" for k in a.keys() ^ b.keys()]
    for k in a.keys() & b.keys():
        for f in a[k].keys() | b[k].keys():
            x, y = a[k].get(f), b[k].get(f)
            if isinstance(x, float) and isinstance(y, float):
                if abs(x - y) > 1e-7 * max(1.0, abs(y)):  # incremental vs batch rounding
                    problems.append(f"{k} {f}: stored {x} offline {y}")
            elif x != y:
                problems.append(f"{k} {f}: stored {x!r} offline {y!r}")
    return problems


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=int, default=100_000)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-start-"))
    env = {"HRC_DATA_DIR": str(tmp), "HRC_CELL": "big", "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}",
           "HRC_MONGO_URL": f"mongodb://127.0.0.1:{free_port()}", "HRC_API_PORT": str(free_port()),
           "HRC_HMI_PORT": str(free_port()), "HRC_HMI_MODE": "simulation", "HRC_LOG_LEVEL": "WARNING"}
    cfg = RuntimeConfig.from_env(env)
    up = None
    try:
        docstore = Supervisor([c for c in components(cfg, with_router=False, services=()) if c.name == "docstore"],
                              tmp / "logs")
        docstore.start()
        t0 = time.monotonic()
        with Store(cfg) as store:
            store.ensure_indexes()
            load(store, args.results, cfg.cell)
            print(f"{task_results.count(store):,} results stored in {time.monotonic() - t0:.0f} s", flush=True)
        docstore.stop()

        t0 = time.monotonic()
        up = subprocess.Popen([str(REPO / ".venv/bin/hrc"), "up"], env={**os.environ, **env}, cwd=REPO,
                              stdout=subprocess.DEVNULL, stderr=open(tmp / "up.log", "wb"), start_new_session=True)
        alive_after = None
        with Bus(cfg, OPERATOR, wait=30) as bus:
            while time.monotonic() - t0 < 60:
                if set(alive_names(cfg)) <= bus.alive_services(0.5):
                    alive_after = time.monotonic() - t0
                    break
        print(f"every service alive after {alive_after:.1f} s" if alive_after else "not all services alive after 60 s",
              flush=True)
        with Store(cfg) as store:
            n = task_results.count(store)
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:
                learned = sum(d["counter"] for d in task_durations.find(store))
                if learned == n:
                    break
                time.sleep(0.5)
            rebuilt_after = time.monotonic() - t0
            print(f"statistics over {learned:,} of {n:,} results {rebuilt_after:.1f} s after start", flush=True)
            time.sleep(2.0)  # its last write
            results = list(task_results.scan(store))
            offline = fit(results, "paper", skip_invalid=True)
            problems = equal_docs(task_durations.find(store), offline.task_durations, task_durations.KEY) + \
                equal_docs(task_synergies.find(store), offline.task_synergies, task_synergies.KEY)
        print(f"stored statistics vs offline fit of the {len(results):,} stored results: "
              + ("equal" if not problems else f"{len(problems)} differences, e.g. {problems[:3]}"))
        return 0 if alive_after is not None and alive_after <= 20 and not problems else 1
    finally:
        if up is not None:
            os.killpg(up.pid, signal.SIGINT)
            try:
                up.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(up.pid, signal.SIGKILL)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
