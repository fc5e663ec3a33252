"""The long-running `hrc` commands and their stop signals: SIGTERM, SIGINT or SIGHUP at any moment
of `hrc up`, `hrc router`, `hrc experiment learn` and `compare` (with their own stack or on a
running one) and `hrc plan solve --dispatch` end the command, and within the supervisor's grace
every process it started; none is left behind. And the experiment's own stack restarts a
killed service while the campaign runs, as `hrc up` does.

Every process of a command carries a marker in its environment (children inherit it), so what
it left behind is found whatever it was (router, docstore and its worker, services). The full
matrix of commands x signals x moments is marked slow; the default run takes one of each."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from harness import SAFETY_AREAS, free_port, wait_until
from services.hrc.chaos import marked_processes
from services.hrc.stack import alive_names
from services.runtime.access import OPERATOR

HRC = [sys.executable, "-m", "services.hrc.main"]
GRACE = 5.0       # the supervisor stops services (3 s) then router and docstore (1.5 s)
EXIT_BOUND = 12.0  # s from the signal to the command's exit: the grace, and a loaded machine's slack


def marked(mark: str) -> list[int]:
    """Live processes whose environment carries HRC_TEST_MARK=mark."""
    return marked_processes("HRC_TEST_MARK", mark)


def stack_env(tmp: Path, **extra: str) -> dict[str, str]:
    return {"HRC_DATA_DIR": str(tmp / "hrc"), "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}",
            "HRC_MONGO_URL": f"mongodb://127.0.0.1:{free_port()}", "HRC_API_PORT": str(free_port()),
            "HRC_HMI_PORT": str(free_port()), "HRC_CELL": "stop", **extra}


class Command:
    """An hrc command line in its own session, marked, its output in a file."""

    def __init__(self, args: list[str], env: dict[str, str], tmp: Path):
        self.mark = uuid.uuid4().hex
        self.env = {**os.environ, **env, "HRC_TEST_MARK": self.mark}
        self.log = tmp / f"cmd-{self.mark[:8]}.log"
        self.t0 = time.monotonic()
        self.proc = subprocess.Popen(HRC + args, env=self.env, stdin=subprocess.DEVNULL, stdout=open(self.log, "wb"),
                                     stderr=subprocess.STDOUT, start_new_session=True)

    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def printed(self, text: str) -> bool:
        return text in " ".join(self.output().split())

    def wait_for(self, predicate, timeout: float, interval: float, what: str) -> None:
        """Until predicate() holds; a command that ended first, or a wait past timeout (within the
        test's 300 s, so the failure is ours, with the output), fails with what it printed."""
        def reached():
            if predicate():
                return True
            if self.proc.poll() is not None:
                raise AssertionError(f"the command ended with exit {self.proc.returncode} before {what}")
            return False
        try:
            wait_until(reached, timeout, interval, what=what)
        except AssertionError as exc:
            raise AssertionError(f"{exc}; it printed:\n{self.output()[-3000:]}") from None

    def state(self) -> dict:
        try:
            return json.loads((Path(self.env["HRC_DATA_DIR"]) / "stack.json").read_text())["components"]
        except (OSError, ValueError, KeyError):
            return {}

    def children(self) -> list[int]:
        return [p for p in marked(self.mark) if p != self.proc.pid]

    def stop_with(self, sig: int) -> tuple[int, float, float]:
        """Send sig; (exit code, s until every child was gone, s until the command exited)."""
        assert self.proc.poll() is None, f"ended before the signal:\n{self.output()[-2000:]}"
        t = time.monotonic()
        self.proc.send_signal(sig)
        children_gone = None
        while self.proc.poll() is None and time.monotonic() - t < 60:
            if children_gone is None and not self.children():
                children_gone = time.monotonic() - t
            time.sleep(0.02)
        exited = time.monotonic() - t
        if self.proc.poll() is None:
            self.kill()
            raise AssertionError(f"still running 60 s after {signal.Signals(sig).name}:\n{self.output()[-2000:]}")
        return self.proc.returncode, exited if children_gone is None else children_gone, exited

    def kill(self) -> None:
        for p in marked(self.mark):
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass


@pytest.fixture
def commands():
    started: list[Command] = []
    yield started
    for c in started:  # whatever a failed test left
        c.kill()


def config(env: dict[str, str]):
    from services.runtime.config import RuntimeConfig

    return RuntimeConfig.from_env({k: v for k, v in env.items() if k.startswith("HRC_") and k != "HRC_TEST_MARK"})


def alive(env: dict[str, str]) -> bool:
    from services.runtime.bus import Bus

    cfg = config(env)
    try:
        with Bus(cfg, OPERATOR) as bus:
            return set(alive_names(cfg)) <= bus.alive_services(0.5)
    except Exception:
        return False


def plan_runs(env: dict[str, str]) -> int:
    import pymongo

    try:
        with pymongo.MongoClient(env["HRC_MONGO_URL"], serverSelectionTimeoutMS=500) as c:
            return c[os.environ.get("HRC_MONGO_DB", "coworkcell")]["plan_runs"].count_documents({})
    except pymongo.errors.PyMongoError:
        return 0


# -- moments: each waits until the command has got there ---------------------------------------------------------

def importing(cmd: Command) -> None:
    time.sleep(0.3)  # the interpreter still importing: no handler, no child yet


def children_starting(cmd: Command) -> None:
    cmd.wait_for(lambda: cmd.state(), 60, 0.02, "the first child started")


def services_spawned(cmd: Command) -> None:
    cmd.wait_for(lambda: all(v.get("pid") for v in cmd.state().values())
                 and set(alive_names(config(cmd.env))) <= set(cmd.state()), 90, 0.05, "every service spawned")


def all_alive(cmd: Command) -> None:
    cmd.wait_for(lambda: alive(cmd.env), 120, 0.2, "every service alive")


def campaign_running(cmd: Command) -> None:
    cmd.wait_for(lambda: plan_runs(cmd.env) >= 1, 180, 0.2, "the first plan run")


def serving(cmd: Command) -> None:
    cmd.wait_for(lambda: cmd.printed("Ctrl-C stops"), 200, 0.2, "the serving phase")


def line(text: str):
    def wait(cmd: Command) -> None:
        cmd.wait_for(lambda: cmd.printed(text), 200, 0.1, repr(text))
    wait.__name__ = f"after {text!r}"
    return wait


SIGNALS = [signal.SIGTERM, signal.SIGINT, signal.SIGHUP]


def check_stop(cmd: Command, moment, sig: int, codes) -> None:
    moment(cmd)
    code, children_gone, exited = cmd.stop_with(sig)
    left = marked(cmd.mark)
    print(f"{signal.Signals(sig).name} {moment.__name__}: exit {code}, children gone {children_gone:.2f} s, "
          f"exited {exited:.2f} s")
    assert not left, f"left behind: {left}\n{cmd.output()[-2000:]}"
    assert children_gone <= GRACE + 2.0, (children_gone, cmd.output()[-2000:])
    assert exited <= EXIT_BOUND, (exited, cmd.output()[-2000:])
    if codes is not None and moment is not importing:  # while importing, the default action
        assert code in codes, (code, cmd.output()[-2000:])
    assert "Traceback" not in cmd.output() or moment is importing, cmd.output()[-3000:]


def stopped(sig: int) -> set[int]:
    return {128 + sig}


# -- hrc up and hrc router ---------------------------------------------------------------------------------------

UP_MOMENTS = [importing, children_starting, services_spawned, all_alive]


@pytest.mark.parametrize("sig,moment", [(signal.SIGTERM, children_starting), (signal.SIGINT, all_alive)]
                         + [pytest.param(s, m, marks=pytest.mark.slow) for s in SIGNALS for m in UP_MOMENTS
                            if (s, m) not in ((signal.SIGTERM, children_starting), (signal.SIGINT, all_alive))])
def test_hrc_up(commands, tmp_path, sig, moment):
    cmd = Command(["up"], stack_env(tmp_path), tmp_path)
    commands.append(cmd)
    check_stop(cmd, moment, sig, {0})


@pytest.mark.parametrize("sig", SIGNALS)
def test_hrc_router(commands, tmp_path, sig):
    port = free_port()
    cmd = Command(["router"], {"HRC_ZENOH_LISTEN": f"tcp/127.0.0.1:{port}"}, tmp_path)
    commands.append(cmd)
    check_stop(cmd, line("router listening"), sig, {0})


# -- the experiment commands with their own stack ------------------------------------------------------------------

LEARN_MOMENTS = [importing, children_starting, services_spawned, campaign_running, serving]
DEFAULT_LEARN = ((signal.SIGTERM, campaign_running), (signal.SIGINT, serving), (signal.SIGHUP, services_spawned))


@pytest.mark.parametrize("sig,moment", list(DEFAULT_LEARN)
                         + [pytest.param(s, m, marks=pytest.mark.slow) for s in SIGNALS for m in LEARN_MOMENTS
                            if (s, m) not in DEFAULT_LEARN])
def test_experiment_learn_own_stack(commands, tmp_path, sig, moment):
    plans = "2" if moment is serving else "50"
    cmd = Command(["experiment", "learn", "--plans", plans, "--out", str(tmp_path / "out")], stack_env(tmp_path),
                  tmp_path)
    commands.append(cmd)
    check_stop(cmd, moment, sig, {0} if moment is serving else stopped(sig))
    if moment is not importing and moment is not serving:
        assert "the stack it started is stopped" in cmd.output()


@pytest.mark.parametrize("sig,moment", [(signal.SIGINT, campaign_running)]
                         + [pytest.param(s, m, marks=pytest.mark.slow) for s in SIGNALS
                            for m in (children_starting, all_alive, campaign_running, line("baseline plan"))
                            if (s, m) != (signal.SIGINT, campaign_running)])
def test_experiment_compare_own_stack(commands, tmp_path, sig, moment):
    cmd = Command(["experiment", "compare", "--runs", "5", "--learn-plans", "5", "--time-limit", "1", "--no-docs",
                   "--out", str(tmp_path / "out")], stack_env(tmp_path), tmp_path)
    commands.append(cmd)
    check_stop(cmd, moment, sig, stopped(sig))


# -- commands on a running stack: they stop, the stack goes on ---------------------------------------------------

@pytest.fixture(scope="module")
def running_stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("running")
    env = stack_env(tmp, HRC_HMI_MODE="simulation", HRC_HMI_PIN="", HRC_SIM_SPEED="5")
    up = Command(["up", "--import", str(SAFETY_AREAS)], env, tmp)
    try:
        all_alive(up)
        up.wait_for(lambda: up.printed("imported task_synergies"), 60, 0.2, "the import")
        yield env, tmp
    finally:
        up.stop_with(signal.SIGTERM)
        up.kill()


@pytest.mark.parametrize("sig", [signal.SIGHUP, pytest.param(signal.SIGTERM, marks=pytest.mark.slow),
                                 pytest.param(signal.SIGINT, marks=pytest.mark.slow)])
def test_experiment_learn_on_a_running_stack(commands, running_stack, sig, tmp_path):
    env, _ = running_stack
    before = plan_runs(env)
    cmd = Command(["experiment", "learn", "--plans", "20", "--out", str(tmp_path / "out")], env, tmp_path)
    commands.append(cmd)
    check_stop(cmd, lambda c: c.wait_for(lambda: plan_runs(env) > before, 120, 0.2, "a plan run"), sig,
               stopped(sig))
    assert "the running stack goes on" in cmd.output()
    assert alive(env), "the running stack was stopped with the command"


@pytest.mark.parametrize("sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow),
                                 pytest.param(signal.SIGHUP, marks=pytest.mark.slow)])
def test_plan_solve_dispatch(commands, running_stack, sig, tmp_path):
    env, _ = running_stack
    cmd = Command(["plan", "solve", "mosaic24", "--dispatch", "--time-limit", "2"], env, tmp_path)
    commands.append(cmd)
    check_stop(cmd, line("dispatched as plan run"), sig, stopped(sig))
    recipe = re.search(r"dispatched as plan run (\S+)", cmd.output()).group(1)
    assert f"no longer following plan run {recipe}" in cmd.output()


# -- supervision while the campaign runs -------------------------------------------------------------------------------

def test_experiment_stack_restarts_killed_services_during_the_campaign(commands, tmp_path):
    """kill -9 of the dispatcher, the task manager and the executor (the issue's case) while
    `hrc experiment learn` runs on its own stack: restarted at once, and the campaign ends with
    every plan finished or aborted with its reason."""
    cmd = Command(["experiment", "learn", "--plans", "6", "--exit", "--out", str(tmp_path / "out")],
                  stack_env(tmp_path), tmp_path)
    commands.append(cmd)
    campaign_running(cmd)
    before = cmd.state()
    for name in ("dispatcher", "task_manager", "executor"):
        os.kill(before[name]["pid"], signal.SIGKILL)
    wait_until(lambda: all(cmd.state().get(n, {}).get("pid") not in (None, before[n]["pid"])
                           for n in ("dispatcher", "task_manager", "executor")), 10, 0.05, what="restarted")
    assert cmd.proc.wait(timeout=600) == 0, cmd.output()[-3000:]
    summary = " ".join(cmd.output().split())
    assert re.search(r"results stored for 6 plans \((\d+) finished", summary), summary[-2000:]
    assert not marked(cmd.mark)


# -- offline commands that run long: no child, they end on the signal ------------------------------------------------

OFFLINE = {"sim coupling": ["sim", "coupling", "-n", "50"], "sim experiment-check": ["sim", "experiment-check"]}


@pytest.mark.parametrize("name,sig", [("sim coupling", signal.SIGTERM)]
                         + [pytest.param(n, s, marks=pytest.mark.slow) for n in OFFLINE for s in SIGNALS
                            if (n, s) != ("sim coupling", signal.SIGTERM)])
def test_offline_commands(commands, tmp_path, name, sig):
    cmd = Command(OFFLINE[name], {"HRC_DATA_DIR": str(tmp_path / "hrc")}, tmp_path)
    commands.append(cmd)
    check_stop(cmd, lambda c: time.sleep(10), sig, None)  # importing or computing, whichever it is by then
