"""Runs the stack's components as child processes and keeps them running.

A child that dies is restarted with exponential backoff (reset once it has run for a while)
by poll(), which the command's main thread calls every 0.1 s whatever else it does (run(), or
lifecycle.work_until_stopped while a campaign runs); stop() stops every child: SIGTERM, then
SIGKILL for any still there after the grace.
"""
from __future__ import annotations

import functools
import json
import logging
import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

from services.runtime.lifecycle import check
from .stack import Component

log = logging.getLogger("supervisor")

FIRST_BACKOFF = 0.2   # s; a killed service is back well within 5 s
MAX_BACKOFF = 5.0
STABLE_AFTER = 10.0   # s of uptime after which the backoff resets
# s between SIGTERM and SIGKILL, services then router and docstore: the whole stop stays under 5 s
SERVICE_STOP_GRACE = 3.0
INFRA_STOP_GRACE = 1.5


@dataclass
class Child:
    component: Component
    proc: subprocess.Popen | None = None
    started: float = 0.0
    restarts: int = 0
    backoff: float = FIRST_BACKOFF
    restart_at: float | None = None


def port_open(host: str, port: int, timeout: float = 0.2) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def state_path(data_dir: Path | str) -> Path:
    """Where a stack's supervisor says which pid runs which component (`hrc status`, `hrc chaos`)."""
    return Path(data_dir) / "stack.json"


def live_supervisor(state_file: Path) -> int | None:
    """The pid of the live supervisor, other than this process, whose state file this is; None
    when there is none (no file, or the one who wrote it is gone)."""
    try:
        pid = int(json.loads(state_file.read_text())["supervisor"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if pid == os.getpid():
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:  # alive, another user's
        pass
    return pid


class Supervisor:
    def __init__(self, components: list[Component], log_dir: Path, state_file: Path | None = None):
        self.children = [Child(c) for c in components]
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.state_file = state_file
        self._stopping = False

    def _write_state(self) -> None:
        """Which pid runs which component, for operators and tests (`hrc status` shows it)."""
        if not self.state_file:
            return
        state = {ch.component.name: {"pid": ch.proc.pid if ch.proc else None, "restarts": ch.restarts}
                 for ch in self.children}
        tmp = self.state_file.with_suffix(".tmp")
        tmp.write_text(json.dumps({"supervisor": os.getpid(), "components": state}))
        tmp.replace(self.state_file)

    def _spawn(self, child: Child) -> None:
        c = child.component
        logfile = open(self.log_dir / f"{c.name}.log", "ab")
        env = {**os.environ, **c.env}
        # Own process group: a Ctrl-C in the terminal reaches the supervisor only, which
        # then stops the children in order.
        child.proc = subprocess.Popen(c.argv, env=env, stdout=logfile, stderr=subprocess.STDOUT,
                                      stdin=subprocess.DEVNULL, start_new_session=True,
                                      preexec_fn=functools.partial(os.nice, c.nice) if c.nice else None)
        logfile.close()
        child.started = time.monotonic()
        child.restart_at = None
        log.info("started", extra={"component": c.name, "pid": child.proc.pid, "restarts": child.restarts})
        self._write_state()

    def start(self, infra_timeout: float = 20.0, stop=None) -> None:
        """Router and docstore first, once listening the services. A set `stop` (a signal
        meanwhile) raises Stopped; what was started is then the caller's to stop()."""
        infra = [ch for ch in self.children if ch.component.infra]
        check(stop)
        for ch in infra:
            # Taken already (another stack on this machine): ours could not listen and would restart
            # forever, while the services talked to the other one's router and store.
            host, port = ch.component.port
            if port_open(host, port):
                raise RuntimeError(f"{host}:{port}, the {ch.component.name}'s port, is already in use (another "
                                   f"stack here?): choose a free one with {ch.component.address_setting or 'its setting'}")
        for ch in infra:
            self._spawn(ch)
        deadline = time.monotonic() + infra_timeout
        for ch in infra:
            host, port = ch.component.port
            while not port_open(host, port):
                check(stop)
                if ch.proc.poll() is not None:
                    raise RuntimeError(f"{ch.component.name} exited with code {ch.proc.returncode} at start; "
                                       f"see {self.log_dir / (ch.component.name + '.log')}")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{ch.component.name} is not listening on {host}:{port} after {infra_timeout:g} s")
                time.sleep(0.05)
        check(stop)
        for ch in self.children:
            if not ch.component.infra:
                self._spawn(ch)

    def poll(self) -> None:
        """Restart children that died; call periodically."""
        now = time.monotonic()
        for ch in self.children:
            if ch.proc is None or self._stopping:
                continue
            code = ch.proc.poll()
            if code is None:
                if now - ch.started > STABLE_AFTER:
                    ch.backoff = FIRST_BACKOFF
                continue
            if ch.restart_at is None:
                how = f"signal {-code}" if code < 0 else f"exit code {code}"
                ch.restart_at = now + ch.backoff
                log.warning("died; restarting", extra={"component": ch.component.name, "cause": how,
                                                       "restart_in": round(ch.backoff, 2)})
                ch.backoff = min(MAX_BACKOFF, ch.backoff * 2)
            elif now >= ch.restart_at:
                ch.restarts += 1
                self._spawn(ch)

    def run(self, stop) -> None:
        while not stop.is_set():
            self.poll()
            stop.wait(0.1)

    def stop(self) -> None:
        self._stopping = True
        # Services first, while the router and the docstore they hand their last state to are
        # still there (stopped together, a dispatcher's last plan-run write waited for a
        # docstore already gone, past the grace); then the infrastructure.
        for infra, grace in ((False, SERVICE_STOP_GRACE), (True, INFRA_STOP_GRACE)):
            self._stop_children([ch for ch in reversed(self.children) if ch.component.infra == infra], grace)
        if self.state_file:
            self.state_file.unlink(missing_ok=True)
        log.info("stopped", extra={"children": len(self.children)})

    @staticmethod
    def _stop_children(children: list[Child], grace: float) -> None:
        alive = [(ch.component.name, ch.proc) for ch in children if ch.proc and ch.proc.poll() is None]
        for _, p in alive:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace
        for _, p in alive:
            try:
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for name, p in alive:
            if p.poll() is None:
                log.warning("killed after grace", extra={"component": name, "pid": p.pid})
            try:
                os.killpg(p.pid, signal.SIGKILL)  # also reaps grandchildren left in the group
            except ProcessLookupError:
                pass
            p.wait()
