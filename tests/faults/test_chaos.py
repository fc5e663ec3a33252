"""`hrc chaos`: its parts checked against what they must catch (the audit finds a lost result,
a duplicated success, a run ended without a reason and statistics unlike the offline fit; the
injector acts on its run's processes only; a service's clock jumps on request), and a short
campaign end to end (slow; the 200-plan campaigns are bench/bench_chaos.py)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from harness import REPO
from services.hrc import chaos
from services.runtime.collections import task_results
from services.runtime.config import RuntimeConfig
from services.runtime.store import Store
from services.task_manager import journal_path
from services.statistics import fit


class FakeObserver:
    def __init__(self, reported, told):
        self.reported, self.told = reported, told

    def snapshot(self):
        return dict(self.reported), dict(self.told)


def result(recipe, task, attempt, outcome=1, t=0.0, agent="ur5_on_guide", name="pick_orange_box"):
    return {"recipe": recipe, "task_id": task, "attempt": attempt, "outcome": outcome, "agent": agent, "name": name,
            "t_start": t, "t_end": t + 5.0, "idempotency_key": f"{recipe}/{task}/{attempt}"}


def test_audit_finds_what_was_lost_duplicated_or_left_unexplained(stack_env, tmp_path):
    cfg = RuntimeConfig.from_env({**stack_env, "HRC_DATA_DIR": str(tmp_path)})
    with Store(cfg) as store:
        store.ensure_indexes()
        done = {"status": "finished", "attempt": 0}
        store.insert_new("plan_runs", {"recipe": "r1", "status": "finished", "tasks": {"a": done, "b": done}})
        store.insert_new("plan_runs", {"recipe": "r2", "status": "aborted", "reason": "task a failed: x", "tasks": {}})
        store.insert_new("plan_runs", {"recipe": "r3", "status": "aborted", "reason": "", "tasks": {}})
        # r1/b's success never stored; r2/a succeeded twice (two attempts)
        task_results.insert(store, [result("r1", "a", 0), result("r2", "a", 0, t=10), result("r2", "a", 1, t=20)])
        observer = FakeObserver({"r1/a/0": 1, "r2/a/0": 1, "r9/x/0": 1}, {"r1/a/0": 1, "r1/b/0": 1})
        a = chaos.audit(cfg, observer, plans=3, converge_timeout=0)
        assert a.lost_told == ["r1/b/0"] and a.lost_reported == ["r9/x/0"] and a.lost_finished == ["r1/b/0"]
        assert a.duplicate_successes == ["r2/a"] and a.duplicate_keys == 0
        assert a.unexplained == ["r3: aborted"]
        assert not a.statistics_equal and not a.passed  # nothing computed yet
        # r1/b/0 in the task manager's journal, not stored yet: late, not lost (yet not passed)
        journal = journal_path(cfg.data_dir, cfg.cell)
        journal.parent.mkdir(parents=True)
        journal.write_text(json.dumps({"result": result("r1", "b", 0)}) + "\n")
        a = chaos.audit(cfg, observer, plans=3, converge_timeout=0)
        assert a.late == ["r1/b/0"] and a.lost_told == [] and a.lost_reported == ["r9/x/0"] and not a.passed
        journal.unlink()
        offline = fit(store.find("task_results"), "paper")
        store.replace_all("task_durations", offline.task_durations)
        store.replace_all("task_synergies", offline.task_synergies)
        assert chaos.audit(cfg, observer, plans=3, converge_timeout=0).statistics_equal
        changed = dict(offline.task_durations[0], counter=offline.task_durations[0]["counter"] + 1)
        store.upsert("task_durations", changed)
        assert not chaos.audit(cfg, observer, plans=3, converge_timeout=0).statistics_equal


def _state(pid: int) -> str:
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0]


def test_injector_acts_on_its_own_processes_only(tmp_path):
    run = "test-" + os.urandom(4).hex()
    procs = {}
    for name in ("router", "docstore", "dispatcher", "executor", "stranger"):
        env = {**os.environ, chaos.RUN_MARK: run} if name != "stranger" else dict(os.environ)
        procs[name] = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"], env=env,
                                       start_new_session=True)
    try:
        state = tmp_path / "stack.json"
        state.write_text(json.dumps({"components": {n: {"pid": p.pid} for n, p in procs.items()}}))
        (tmp_path / "clock").mkdir()
        inj = chaos.Injector(run, state, tmp_path / "clock", seed=3, mean_interval=1.0)
        assert set(inj.pids()) == {"router", "docstore", "dispatcher", "executor"}  # not the stranger
        paused = threading.Thread(target=inj._store_pause)
        paused.start()
        time.sleep(0.5)
        assert _state(procs["docstore"].pid) == "T"
        paused.join()
        assert _state(procs["docstore"].pid) != "T" and inj.paused == set()
        fault = inj._clock_jump()
        pid = procs[fault.targets[0]].pid
        assert fault.targets[0] in ("dispatcher", "executor")
        assert float((tmp_path / "clock" / str(pid)).read_text()) == pytest.approx(
            0.0 if fault.detail == "set right" else float(fault.detail.split()[0]), abs=1)
        assert inj._router_restart().targets == ["router"]
        assert procs["router"].wait(5) == -signal.SIGTERM
        killed = inj._kill().targets[0]
        assert procs[killed].wait(5) == -signal.SIGKILL
        inj.stop()
        assert not list((tmp_path / "clock").iterdir())  # every clock set right again
        assert procs["stranger"].poll() is None
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()


def test_a_service_clock_jumps_on_request(tmp_path):
    code = ("import os, sys, time\n"
            "from services.runtime import clock\n"
            "before = clock.now() - time.time()\n"
            "open(os.path.join(sys.argv[1], str(os.getpid())), 'w').write('-3600')\n"
            "time.sleep(0.3)\n"
            "print(round(before), round(clock.now() - time.time()), round(clock.monotonic() - time.monotonic()))\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "HRC_CLOCK_SKEW_DIR": str(tmp_path)}, cwd=REPO)
    assert r.stdout.split() == ["0", "-3600", "0"], r.stderr


@pytest.mark.slow
def test_short_chaos_campaign_under_hrc_up(tmp_path):
    r = subprocess.run([sys.executable, "-m", "services.hrc.main", "chaos", "--plans", "3", "--stack", "up",
                        "--fault-every", "4", "--seed", "5", "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=1200, cwd=REPO, env={**os.environ, "COLUMNS": "200"})
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    summary = json.loads(next(tmp_path.glob("up-*/chaos.json")).read_text())
    assert summary["passed"] and summary["faults"] and summary["left_behind"] == 0
