"""`hrc chaos`: a long learning campaign on the live simulated stack while a seeded fault
injector acts at random times, then an audit of what the store holds.

The campaign is `hrc experiment learn` itself, run as `make run` runs it (its own stack), or
on a stack `hrc up` started (`--stack up`). The injector finds the components' processes in
the supervisor's state file (`$HRC_DATA_DIR/stack.json`) and, at exponentially distributed
intervals, does one of:

- kill: kill -9 of one component (a service, the router or the docstore);
- kill_several: kill -9 of two to four components at once;
- store_pause: the docstore (both its processes) stopped with SIGSTOP for 1-8 s, then resumed;
- router_restart: the router stopped with SIGTERM, so the supervisor starts it again;
- clock_jump: one service's wall clock offset by 30 s to 3 h either way, or set right again
  (services.runtime.clock reads the offset from $HRC_CLOCK_SKEW_DIR/<pid>);
- delay: the router or one service stopped with SIGSTOP for 0.3-3 s, so every message
  through it waits, then resumed.

What the executors reported (executor/*/result) and what the task manager acknowledged to
the dispatcher (task/*/feedback, sent once a result is durable) are recorded from the bus
meanwhile. The audit compares them with the stored results by idempotency key (lost), counts
keys stored twice and tasks whose success is stored twice (duplicated), checks that every plan
run finished, or aborted with a stated reason, and that each finished run has a success stored
for each of its tasks, and waits until the stored statistics equal an offline fit of the
stored results. Processes are signalled only after checking, in their environment, that they
belong to this run.
"""
from __future__ import annotations

import json
import math
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections import Counter
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from services.runtime import contract
from services.runtime import store as st
from services.runtime.access import AUDITOR, OPERATOR
from services.runtime.bus import Bus
from services.runtime.collections import plan_runs, task_durations, task_results, task_synergies
from services.runtime.config import RuntimeConfig
from services.runtime.lifecycle import check

from .stack import alive_names
from .supervisor import state_path

FAULT_KINDS = ("kill", "kill_several", "store_pause", "router_restart", "clock_jump", "delay")
INFRA = ("router", "docstore")
RUN_MARK = "HRC_CHAOS_RUN"
HRC = [sys.executable, "-m", "services.hrc.main"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def marked_processes(variable: str, value: str) -> list[int]:
    """Live processes whose environment has variable=value (children inherit it; a zombie has
    already exited)."""
    needle = f"{variable}={value}".encode() + b"\0"
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/environ", "rb") as f:
                if needle not in f.read():
                    continue
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] != "Z":
                    found.append(int(pid))
        except OSError:
            pass
    return found


def processes_of(run: str) -> list[int]:
    """The live processes of one chaos run."""
    return marked_processes(RUN_MARK, run)


@dataclass
class Fault:
    t: float           # s since the injector started
    kind: str
    targets: list[str]
    detail: str = ""


class Injector:
    """Seeded faults at exponentially distributed intervals on the components of one run."""

    def __init__(self, run: str, state_file: Path, skew_dir: Path, seed: int, mean_interval: float,
                 kinds: tuple[str, ...] = FAULT_KINDS):
        self.run, self.state_file, self.skew_dir = run, state_file, skew_dir
        self.rng = random.Random(seed)
        self.mean_interval, self.kinds = mean_interval, kinds
        self.faults: list[Fault] = []
        self.paused: set[int] = set()   # process groups stopped right now
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="injector", daemon=True)
        self._t0 = 0.0

    def start(self) -> None:
        self._t0 = time.monotonic()
        self._thread.start()

    def stop(self) -> None:
        """No more faults; whatever is paused runs again, every clock is set right."""
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(15)
        self.resume_all()
        for f in self.skew_dir.glob("*"):
            f.unlink(missing_ok=True)

    def counts(self) -> Counter:
        return Counter(f.kind for f in self.faults)

    # -- targets --------------------------------------------------------------------------
    def pids(self) -> dict[str, int]:
        """Component -> pid of those running now and verified to be ours."""
        try:
            comps = json.loads(self.state_file.read_text())["components"]
        except (OSError, ValueError, KeyError):
            return {}
        ours = set(processes_of(self.run))
        return {name: c["pid"] for name, c in comps.items() if c.get("pid") in ours}

    def _signal_group(self, pid: int, sig: int) -> bool:
        try:
            os.killpg(pid, sig)  # each component leads its own process group (the docstore has two processes)
            return True
        except (ProcessLookupError, PermissionError):
            return False

    def resume_all(self) -> None:
        for pgid in list(self.paused):
            self._signal_group(pgid, signal.SIGCONT)
            self.paused.discard(pgid)

    # -- the loop -------------------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop.wait(max(0.5, self.rng.expovariate(1.0 / self.mean_interval))):
            kind = self.rng.choice(self.kinds)
            try:
                fault = getattr(self, f"_{kind}")()
            except Exception as exc:  # a target gone between the choice and the act: try another time
                fault = None
                print(f"chaos: {kind} not injected: {exc}", file=sys.stderr)
            if fault is not None:
                fault.t = round(time.monotonic() - self._t0, 2)
                self.faults.append(fault)

    def _pause(self, pid: int, seconds: float) -> None:
        if self._signal_group(pid, signal.SIGSTOP):
            self.paused.add(pid)
            self._stop.wait(seconds)
            self._signal_group(pid, signal.SIGCONT)
            self.paused.discard(pid)

    def _kill(self) -> Fault | None:
        pids = self.pids()
        if not pids:
            return None
        name = self.rng.choice(sorted(pids))
        return Fault(0, "kill", [name]) if self._signal_group(pids[name], signal.SIGKILL) else None

    def _kill_several(self) -> Fault | None:
        pids = self.pids()
        if len(pids) < 2:
            return None
        names = self.rng.sample(sorted(pids), self.rng.randint(2, min(4, len(pids))))
        killed = [n for n in names if self._signal_group(pids[n], signal.SIGKILL)]
        return Fault(0, "kill_several", killed) if killed else None

    def _store_pause(self) -> Fault | None:
        pid = self.pids().get("docstore")
        if pid is None:
            return None
        seconds = round(self.rng.uniform(1.0, 8.0), 1)
        self._pause(pid, seconds)
        return Fault(0, "store_pause", ["docstore"], f"{seconds} s")

    def _router_restart(self) -> Fault | None:
        pid = self.pids().get("router")
        if pid is None or not self._signal_group(pid, signal.SIGTERM):
            return None
        return Fault(0, "router_restart", ["router"])

    def _clock_jump(self) -> Fault | None:
        pids = {n: p for n, p in self.pids().items() if n not in INFRA}
        if not pids:
            return None
        name = self.rng.choice(sorted(pids))
        jump = 0.0 if self.rng.random() < 0.2 else self.rng.choice((-1, 1)) * 10 ** self.rng.uniform(math.log10(30), 4)
        path = self.skew_dir / str(pids[name])
        tmp = path.with_suffix(".tmp")
        tmp.write_text(f"{jump:.3f}")
        tmp.replace(path)
        return Fault(0, "clock_jump", [name], f"{jump:+.0f} s" if jump else "set right")

    def _delay(self) -> Fault | None:
        pids = {n: p for n, p in self.pids().items() if n != "docstore"}
        if not pids:
            return None
        name = "router" if "router" in pids and self.rng.random() < 0.5 else self.rng.choice(sorted(pids))
        seconds = round(self.rng.uniform(0.3, 3.0), 1)
        self._pause(pids[name], seconds)
        return Fault(0, "delay", [name], f"{seconds} s")


class Observer:
    """What the executors reported and the task manager acknowledged, by idempotency key."""

    def __init__(self, cfg: RuntimeConfig):
        self.reported: dict[str, int] = {}   # goal id -> outcome, from executor/*/result
        self.told: dict[str, int] = {}       # idempotency key -> outcome, from finished/failed feedback
        self._lock = threading.Lock()
        self.bus = Bus(cfg, AUDITOR, wait=60)
        b = self.bus
        b.subscribe(contract.EXECUTOR_RESULT, self._on_result)
        b.subscribe(contract.TASK_FEEDBACK, self._on_feedback)

    def _on_result(self, key: str, msg: dict[str, Any]) -> None:
        with self._lock:
            self.reported[msg["goal_id"]] = msg["outcome"]

    def _on_feedback(self, key: str, msg: dict[str, Any]) -> None:
        if msg["status"] in ("finished", "failed") and msg.get("idempotency_key"):
            with self._lock:
                self.told[msg["idempotency_key"]] = msg.get("outcome", 0)

    def snapshot(self) -> tuple[dict[str, int], dict[str, int]]:
        """(reported, told) so far."""
        with self._lock:
            return dict(self.reported), dict(self.told)

    def close(self) -> None:
        self.bus.close()


@dataclass
class Audit:
    plans: dict[str, tuple[str, str]]          # recipe -> (status, reason)
    stored: int
    reported: int
    told: int
    lost_told: list[str]                       # acknowledged to the dispatcher, neither stored nor journaled
    lost_reported: list[str]                   # reported by an executor, neither stored nor journaled
    late: list[str]                            # in the task manager's journal, not stored yet
    lost_finished: list[str]                   # tasks a finished run counts as done without a stored success
    duplicate_keys: int                        # results stored twice under one idempotency key
    duplicate_successes: list[str]             # tasks whose success is stored twice (two attempts)
    statistics_equal: bool
    statistics_detail: str
    unexplained: list[str] = field(default_factory=list)   # ended runs without a reason, runs still running

    @property
    def passed(self) -> bool:
        return not (self.lost_told or self.lost_reported or self.late or self.lost_finished or self.duplicate_keys
                    or self.duplicate_successes or self.unexplained) and self.statistics_equal


def statistics_match(store: st.Store, results: list[dict[str, Any]], method: str = "paper") -> tuple[bool, str]:
    """Stored durations and synergies against an offline fit of the stored results."""
    from services.statistics import fit

    offline = fit(results, method)
    key = task_synergies.KEY
    want_d = {(d["agent"], d["name"]): d for d in offline.task_durations}
    want_s = {tuple(d[k] for k in key): d for d in offline.task_synergies}
    have_d = {(d["agent"], d["name"]): d for d in task_durations.find(store)}
    have_s = {tuple(d[k] for k in key): d for d in task_synergies.find(store)}
    if have_d.keys() != want_d.keys() or have_s.keys() != want_s.keys():
        return False, (f"{len(have_d)} durations and {len(have_s)} synergies stored, the offline fit has "
                       f"{len(want_d)} and {len(want_s)}")
    worst = 0.0
    for have, want, fields in ((have_d, want_d, ("counter", "expected_duration")),
                               (have_s, want_s, ("counter", "synergy"))):
        for k, w in want.items():
            for f in fields:
                a, b = have[k].get(f), w.get(f)
                if a is None or b is None:
                    if a is not b:
                        return False, f"{k} {f}: stored {a}, offline {b}"
                    continue
                diff = abs(a - b) / max(1.0, abs(b))
                worst = max(worst, diff)
                if diff > 1e-7:
                    return False, f"{k} {f}: stored {a}, offline {b}"
    return True, (f"{len(want_d)} durations and {len(want_s)} synergies from {len(results)} results equal "
                  f"(largest relative difference {worst:.1e})")


def audit(cfg: RuntimeConfig, observer, plans: int, converge_timeout: float = 180.0) -> Audit:
    """What the store holds against what was reported and told. Read again until nothing is
    missing and the statistics match, or `converge_timeout` passed: a result in the task
    manager's journal (durable, stored behind), or statistics still being written, is late, not
    lost; only one in neither the store nor the journal is lost."""
    from services.task_manager import journal_path, unstored_in

    reported, told = observer.snapshot()
    journal = journal_path(cfg.data_dir, cfg.cell)
    deadline = time.monotonic() + converge_timeout
    with st.Store(cfg) as store:
        while True:
            runs = {d["recipe"]: (d["status"], d.get("reason") or "") for d in _retry(
                lambda: plan_runs.find_all(store, ("recipe", "status", "reason")))}
            run_tasks = {d["recipe"]: d["tasks"] for d in _retry(
                lambda: plan_runs.find_all(store, ("recipe", "tasks"), status="finished"))}
            results = _retry(lambda: task_results.find_all(store))
            keys = Counter(r["idempotency_key"] for r in results)
            stored_ok = {(r["recipe"], r["task_id"], r["attempt"]) for r in results if r.get("outcome") == 1}
            lost_finished = [f"{recipe}/{tid}/{ts.get('attempt', 0)}" for recipe, tasks in run_tasks.items()
                             for tid, ts in tasks.items()
                             if ts["status"] == "finished" and (recipe, tid, ts.get("attempt", 0)) not in stored_ok]
            # read after the store: a result stored meanwhile left the journal after it was stored
            late = set(unstored_in(journal)) - set(keys)
            lost_told, lost_reported = sorted(set(told) - set(keys) - late), sorted(set(reported) - set(keys) - late)
            equal, detail = _retry(lambda: statistics_match(store, results))
            settled = equal and not (late or lost_told or lost_reported or lost_finished)
            if settled or time.monotonic() > deadline:
                break
            time.sleep(2.0)
    successes = Counter((r["recipe"], r["task_id"]) for r in results if r.get("outcome") == 1)
    unexplained = [f"{r}: {s}" for r, (s, why) in runs.items() if s != "finished" and not why]
    if len(runs) != plans:
        unexplained.append(f"{len(runs)} plan runs stored for {plans} plans")
    return Audit(plans=runs, stored=len(results), reported=len(reported), told=len(told), lost_told=lost_told,
                 lost_reported=lost_reported, late=sorted(late), lost_finished=lost_finished,
                 duplicate_keys=sum(n - 1 for n in keys.values()),
                 duplicate_successes=[f"{r}/{t}" for (r, t), n in successes.items() if n > 1],
                 statistics_equal=equal, statistics_detail=detail, unexplained=unexplained)


def _retry(fn, timeout: float = 60.0):
    deadline = time.monotonic() + timeout
    while True:
        try:
            return fn()
        except st.StoreUnavailable:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


@dataclass
class ChaosRun:
    stack: str
    plans: int
    seed: int
    out: Path
    faults: list[Fault]
    audit: Audit | None
    campaign_exit: int | None
    campaign_wall: float
    stop_seconds: float | None
    left_behind: int
    problems: list[str]

    @property
    def passed(self) -> bool:
        return not self.problems and self.audit is not None and self.audit.passed and not self.left_behind


def _spawn(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    with open(log, "ab") as f:
        return subprocess.Popen(HRC + args, env=env, stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT,
                                start_new_session=True)


def _alive(cfg: RuntimeConfig, timeout: float, stop) -> bool:
    deadline = time.monotonic() + timeout
    with Bus(cfg, OPERATOR, wait=timeout, stop=stop) as bus:
        while time.monotonic() < deadline:
            check(stop)
            if set(alive_names(cfg)) <= bus.alive_services(0.5):
                return True
    return False


def _stop_process(p: subprocess.Popen, timeout: float = 30.0) -> float | None:
    """SIGTERM, as systemd or docker stop would; s until it exited (None: it had to be killed)."""
    if p.poll() is not None:
        return 0.0
    t = time.monotonic()
    os.killpg(p.pid, signal.SIGTERM)
    try:
        p.wait(timeout)
        return time.monotonic() - t
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        return None


def run_chaos(plans: int, seed: int, stack: str, mean_interval: float, out: Path, stop, say=print,
              kinds: tuple[str, ...] = FAULT_KINDS) -> ChaosRun:
    """One campaign on free ports with its own data folder and cell, faults meanwhile, the audit,
    the stop; the report is written to <out>/<stack>-<stamp>/chaos.md and chaos.json."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S")
    run = f"{stamp}-{uuid.uuid4().hex[:8]}"
    out = out / f"{stack}-{stamp}"
    data = out / "data"
    (data / "clock").mkdir(parents=True)
    env = {**os.environ, "HRC_DATA_DIR": str(data), "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}",
           "HRC_MONGO_URL": f"mongodb://127.0.0.1:{free_port()}", "HRC_API_PORT": str(free_port()),
           "HRC_HMI_PORT": str(free_port()), "HRC_CELL": "chaos", "HRC_CLOCK_SKEW_DIR": str(data / "clock"),
           RUN_MARK: run}
    for k in ("HRC_ZENOH_LISTEN", "HRC_CELLS"):
        env.pop(k, None)
    cfg = RuntimeConfig.from_env({k: v for k, v in env.items() if k in {
        "HRC_DATA_DIR", "HRC_ZENOH_CONNECT", "HRC_MONGO_URL", "HRC_CELL", "HRC_MONGO_DB", "HRC_CREDENTIALS_DIR",
        "HRC_ROBOTS", "HRC_HUMANS"}})
    learn = ["experiment", "learn", "--plans", str(plans), "--seed", str(seed), "--out", str(out / "experiment")]
    say(f"chaos run {run}: {plans} plans through `hrc experiment learn` "
        + ("with its own stack" if stack == "own" else "on a stack started by `hrc up`")
        + f", a fault every {mean_interval:g} s on average; logs in {data / 'logs'}")
    problems: list[str] = []
    owner = campaign = observer = injector = None
    t_campaign = time.monotonic()
    try:
        if stack == "up":
            owner = _spawn(["up"], {**env, "HRC_HMI_MODE": "simulation", "HRC_HMI_PIN": ""}, out / "up.log")
            if not _alive(cfg, 120, stop):
                raise RuntimeError(f"the stack of `hrc up` is not alive after 120 s; see {out / 'up.log'}")
            campaign = _spawn(learn + ["--exit"], env, out / "experiment.log")
        else:
            campaign = owner = _spawn(learn + ["--serve"], env, out / "experiment.log")
        observer = Observer(cfg)
        if not _alive(cfg, 180, stop):
            raise RuntimeError(f"the stack is not alive after 180 s; see {data / 'logs'}")
        injector = Injector(run, state_path(data), data / "clock", seed, mean_interval, kinds)
        injector.start()
        t_campaign = time.monotonic()
        log = out / "experiment.log"
        while campaign.poll() is None and not (stack == "own" and "Ctrl-C stops" in " ".join(
                log.read_text(errors="replace").split())):
            check(stop)
            stop.wait(1.0)
        wall = time.monotonic() - t_campaign
        injector.stop()
        say(f"campaign over after {wall:.0f} s, {len(injector.faults)} faults injected; auditing")
        code = campaign.poll()
        result = None
        if code not in (None, 0):
            problems.append(f"`hrc experiment learn` exited with {code}: "
                            + (log.read_text(errors="replace").strip().splitlines() or [""])[-1][:300])
        if stack == "own" and code is not None:
            problems.append("no audit: the campaign's own stack ended with it")
        elif not _alive(cfg, 120, stop):
            problems.append("the stack was not alive again within 120 s of the last fault")
        if stack == "up" or code is None:
            result = audit(cfg, observer, plans)
    finally:
        if injector is not None:
            injector.stop()
        if observer is not None:
            observer.close()
        stop_s = 0.0
        for p in (campaign, owner):
            if p is not None and p.poll() is None:
                stop_s = _stop_process(p)
        time.sleep(0.5)
        left = processes_of(run)
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    if stop_s is None:
        problems.append("the stack's owner did not exit within 30 s of SIGTERM")
    chaos = ChaosRun(stack, plans, seed, out, injector.faults, result, campaign.returncode, wall, stop_s, len(left),
                     problems)
    write_report(chaos)
    return chaos


def report_lines(c: ChaosRun) -> list[str]:
    """The closing table, as markdown."""
    a = c.audit
    counts = Counter(f.kind for f in c.faults)
    components = Counter(t for f in c.faults if f.kind in ("kill", "kill_several") for t in f.targets)
    lines = [f"# Chaos campaign: {c.plans} plans, `{'hrc experiment learn (own stack)' if c.stack == 'own' else 'hrc up'}`, "
             f"seed {c.seed}", "",
             f"- campaign {c.campaign_wall:.0f} s wall, {len(c.faults)} faults of {len(counts)} kinds; "
             f"result: **{'PASSED' if c.passed else 'FAILED'}**", "",
             "| fault | injected | detail |", "|---|---|---|"]
    for kind in FAULT_KINDS:
        detail = ""
        if kind in ("kill", "kill_several"):
            detail = ", ".join(f"{n} {k}" for n, k in sorted(
                Counter(t for f in c.faults if f.kind == kind for t in f.targets).items()))
        elif kind in ("store_pause", "delay"):
            secs = [float(f.detail.split()[0]) for f in c.faults if f.kind == kind]
            detail = f"{sum(secs):.0f} s in all, up to {max(secs):.1f} s" if secs else ""
            if kind == "delay":
                detail += "; " + ", ".join(f"{n} {k}" for n, k in sorted(
                    Counter(f.targets[0] for f in c.faults if f.kind == kind).items()))
        elif kind == "clock_jump":
            detail = ", ".join([f.detail + f" ({f.targets[0]})" for f in c.faults if f.kind == kind][:6])
            detail += " …" if counts[kind] > 6 else ""
        lines.append(f"| {kind} | {counts[kind]} | {detail} |")
    lines.append(f"| **all** | **{len(c.faults)}** | kills per component: "
                 + ", ".join(f"{k} {n}" for k, n in sorted(components.items())) + " |")
    if a is not None:
        statuses = Counter(s for s, _ in a.plans.values())
        reasons = Counter(f"{s}: {why}" for s, why in a.plans.values() if s != "finished")
        lines += ["", "| plans | count |", "|---|---|"]
        lines += [f"| {s} | {n} |" for s, n in sorted(statuses.items(), key=lambda kv: kv[0] != "finished")]
        lines += ["", "| reason a plan did not finish | plans |", "|---|---|"]
        lines += [f"| {why[:160]} | {n} |" for why, n in reasons.most_common()] or ["| (none) | 0 |"]
        lines += ["", "| results | count |", "|---|---|",
                  f"| stored | {a.stored} |", f"| reported by the executors (seen on the bus) | {a.reported} |",
                  f"| acknowledged to the dispatcher (seen on the bus) | {a.told} |",
                  f"| late: in the task manager's journal, not stored yet | {len(a.late)} |",
                  f"| lost: acknowledged, neither stored nor journaled | {len(a.lost_told)} |",
                  f"| lost: reported by an executor, neither stored nor journaled | {len(a.lost_reported)} |",
                  f"| lost: counted done by a finished run, no success stored | {len(a.lost_finished)} |",
                  f"| duplicated: stored twice under one key | {a.duplicate_keys} |",
                  f"| duplicated: one task's success stored twice | {len(a.duplicate_successes)} |",
                  "", f"- statistics equal to an offline fit of the stored results: "
                      f"**{'yes' if a.statistics_equal else 'NO'}** ({a.statistics_detail})"]
        for name, items in (("late (journaled)", a.late), ("lost (acknowledged)", a.lost_told),
                            ("lost (reported)", a.lost_reported),
                            ("lost (finished runs)", a.lost_finished), ("duplicated successes", a.duplicate_successes),
                            ("unexplained", a.unexplained)):
            if items:
                lines.append(f"- {name}: {', '.join(items[:10])}" + (" …" if len(items) > 10 else ""))
    lines.append(f"- `hrc experiment learn` exit code {c.campaign_exit}; stack stopped by SIGTERM in "
                 + (f"{c.stop_seconds:.1f} s" if c.stop_seconds is not None else "(not within 30 s)")
                 + f", processes left behind: {c.left_behind}")
    lines += [f"- problem: {p}" for p in c.problems]
    return lines


def write_report(c: ChaosRun) -> None:
    (c.out / "chaos.md").write_text("\n".join(report_lines(c)) + "\n")
    faults = [{"t": f.t, "kind": f.kind, "targets": f.targets, "detail": f.detail} for f in c.faults]
    summary = {"stack": c.stack, "plans": c.plans, "seed": c.seed, "passed": c.passed, "faults": faults,
               "campaign_wall": round(c.campaign_wall, 1), "campaign_exit": c.campaign_exit,
               "stop_seconds": c.stop_seconds, "left_behind": c.left_behind, "problems": c.problems}
    if c.audit is not None:
        a = c.audit
        summary["audit"] = {"plans": {r: list(v) for r, v in a.plans.items()}, "stored": a.stored,
                            "reported": a.reported, "told": a.told, "lost_told": a.lost_told,
                            "lost_reported": a.lost_reported, "late": a.late, "lost_finished": a.lost_finished,
                            "duplicate_keys": a.duplicate_keys, "duplicate_successes": a.duplicate_successes,
                            "statistics_equal": a.statistics_equal, "statistics_detail": a.statistics_detail,
                            "unexplained": a.unexplained}
    (c.out / "chaos.json").write_text(json.dumps(summary, indent=1) + "\n")
