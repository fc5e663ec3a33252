"""Fault injection on a running stack (`hrc up`, the real supervisor): during a plan, each
component is killed with SIGKILL in turn. The plan completes (or, when the executor's state is
lost, aborts with a stored reason), every result is stored exactly once, and the statistics
converge to a fault-free fit of the same results.

The summary table is printed (run with -s) and written to faults-summary.md in the log folder."""
from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time

import pytest

from harness import free_port, wait_until
from services.hrc.experiment import random_plan, wait_for_end
from services.hrc.stack import alive_names
from services.runtime.bus import Bus
from services.runtime.config import RuntimeConfig
from services.runtime.store import Store
from services.statistics import fit

VICTIMS = ["dispatcher", "task_manager", "executor", "hmi-human_right_arm", "statistics", "planner", "api", "router",
           "docstore"]


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("faults")
    env = {**os.environ, "HRC_DATA_DIR": str(tmp / "hrc"), "HRC_MONGO_URL": f"mongodb://127.0.0.1:{free_port()}",
           "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}", "HRC_API_PORT": str(free_port()),
           "HRC_HMI_PORT": str(free_port()), "HRC_CELL": "faults", "HRC_HMI_MODE": "simulation", "HRC_HMI_PIN": "",
           "HRC_SIM_SPEED": "25", "HRC_DISPATCHER_ACK_TIMEOUT": "1", "HRC_DISPATCHER_RESEND_INTERVAL": "2",
           "HRC_STATISTICS_RECONCILE": "2", "HRC_STATISTICS_WRITE_INTERVAL": "0.2"}
    up = subprocess.Popen([sys.executable, "-m", "services.hrc.main", "up"], env=env, stdin=subprocess.DEVNULL,
                          stdout=open(tmp / "up.log", "wb"), stderr=subprocess.STDOUT, start_new_session=True)
    cfg = RuntimeConfig.from_env({k: v for k, v in env.items() if k.startswith("HRC_")})
    try:
        with Bus(cfg, "operator", wait=30) as bus:
            wait_until(lambda: set(alive_names(cfg)) <= bus.alive_services(0.5), 60, 0.2, what="stack alive")
        yield cfg, tmp, tmp / "hrc" / "stack.json"
    finally:
        os.killpg(up.pid, signal.SIGTERM)
        try:
            up.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(up.pid, signal.SIGKILL)


def pid_of(state_file, name: str) -> int:
    return json.loads(state_file.read_text())["components"][name]["pid"]


def retrying(fn, timeout: float = 60.0):
    """Call fn until it works: the router or the store may be on its way back."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return fn()
        except Exception:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)


@pytest.fixture
def keep_logs_on_failure(stack, request):
    """A failure here is hard to reproduce: print what every component logged as a warning."""
    yield
    rep = getattr(request.node, "rep_call", None)
    if rep is None or rep.passed:
        return
    _, tmp, _ = stack
    for log in sorted((tmp / "hrc" / "logs").glob("*.log")):
        lines = [line for line in log.read_text(errors="replace").splitlines()
                 if '"WARNING"' in line or '"ERROR"' in line or "level=ERROR" in line or "panic" in line]
        print(f"== {log.name}: {len(lines)} warnings/errors, last ones:\n" + "\n".join(l[:400] for l in lines[-15:]))


def test_each_component_killed_mid_plan(stack, logdir, keep_logs_on_failure):
    cfg, tmp, state_file = stack
    rng = random.Random(11)
    rows = []
    with Bus(cfg, "operator") as bus, Store(cfg) as store:
        import queue
        events: queue.Queue = queue.Queue()
        bus.subscribe(bus.key("plan", "*", "event"), "plan_event", lambda k, m: events.put(m))
        for victim in VICTIMS:
            recipe = f"fault-{victim}"
            plan = random_plan(rng, recipe)
            plan["policy"] = {"on_failure": "abort"}
            retrying(lambda: bus.request(bus.key("dispatcher", "plan"), plan, timeout=10))
            wait_until(lambda: store.count("task_results", {"recipe": recipe}) >= 4, 60, 0.05, what=f"{recipe} under way")
            old = pid_of(state_file, victim)
            os.kill(old, signal.SIGKILL)
            t_kill = time.monotonic()
            wait_until(lambda: pid_of(state_file, victim) != old, 10, 0.05, what=f"{victim} restarted")
            try:
                wait_for_end(bus, events, recipe, 120)
                outcome, reason = "finished", ""
            except RuntimeError as exc:
                outcome, reason = "aborted", str(exc)
            recovery = time.monotonic() - t_kill
            results = retrying(lambda: store.find("task_results", {"recipe": recipe}))
            keys = [(r["task_id"], r["attempt"]) for r in results]
            duplicated = len(keys) - len(set(keys))
            run = retrying(lambda: store.find("plan_runs", {"recipe": recipe})[0])
            done_ids = {t for t, s in run["tasks"].items() if s["status"] == "finished"}
            stored_ok = {r["task_id"] for r in results if r["outcome"] == 1}
            lost = len(done_ids - stored_ok) + (24 - len(stored_ok) if outcome == "finished" else 0)
            rows.append((victim, outcome, round(recovery, 1), lost, duplicated, reason or run.get("reason", "")))
            events.queue.clear()
        # the statistics converge to what a fault-free fit of the same results gives
        offline = fit(retrying(lambda: store.find("task_results")), "paper")
        key = ("agent", "agent_skill", "concurrent_agent", "concurrent_skill")
        theirs = {tuple(d[k] for k in key): d["synergy"] for d in offline.task_synergies}

        def converged():
            durations = {(d["agent"], d["name"]): d["counter"] for d in store.find("task_durations")}
            ours = {tuple(d[k] for k in key): d["synergy"] for d in store.find("task_synergies")}
            return durations == {(d["agent"], d["name"]): d["counter"] for d in offline.task_durations} \
                and ours.keys() == theirs.keys() \
                and all(ours[k] == pytest.approx(v, rel=1e-7) for k, v in theirs.items() if v is not None)  # incremental vs batch rounding
        t = time.monotonic()
        wait_until(converged, 30, 0.3, what="statistics converged to the fault-free fit")
        rows.append(("(statistics)", "converged", round(time.monotonic() - t, 1), 0, 0, "equal to an offline fit"))
    table = ["| component killed | plan | recovered in (s) | results lost | duplicated | reason |", "|---|---|---|---|---|---|"]
    table += [f"| {v} | {o} | {r} | {lost} | {dup} | {why[:80]} |" for v, o, r, lost, dup, why in rows]
    text = "\n".join(table)
    (logdir / "faults-summary.md").write_text(text + "\n")
    print("\n" + text)
    for victim, outcome, _, lost, dup, why in rows[:-1]:
        assert lost == 0 and dup == 0, (victim, lost, dup)
        assert outcome == "finished" or (victim == "executor" and why), (victim, outcome, why)
