"""Common life cycle of a service process: config, logging, bus, liveliness, clean stop."""
from __future__ import annotations

import signal
import sys
import threading
from contextlib import ExitStack
from typing import Callable, Protocol, TypeVar

import zenoh

from .bus import Bus
from .config import ConfigError, RuntimeConfig
from .log import setup_logging
from .store import Store, StoreUnavailable

C = TypeVar("C", bound=RuntimeConfig)


def load_config(config_cls: type[C]) -> C:
    """Read the service's config from the environment; exit 2 with one line if unusable."""
    try:
        return config_cls.from_env()
    except ConfigError as exc:
        print(f"config error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


class StopEvent(threading.Event):
    """Set by the first stop signal; `signum` says which one (None: set by the program)."""

    signum: int | None = None


def stop_event() -> StopEvent:
    """An event set by SIGTERM, SIGINT or SIGHUP (a closed terminal), so the main thread can
    shut down in order instead of dying with its children left running."""
    stop = StopEvent()

    def handler(signum, _frame) -> None:
        if not stop.is_set():
            stop.signum = signum
        stop.set()

    for sig in STOP_SIGNALS:
        signal.signal(sig, handler)
    return stop


def run(name: str, config_cls: type[C], setup: Callable[[C, Bus], Callable[[], None] | None]) -> None:
    """Run a bus service until SIGTERM/SIGINT: for each cell it serves (HRC_CELLS, default
    HRC_CELL) setup(cfg, bus) declares subscriptions and queryables on that cell's session and
    may return a cleanup; each cell's liveliness token is declared once it is ready."""
    cfg = load_config(config_cls)
    log = setup_logging(name, cfg.log_level)
    stop = stop_event()
    with ExitStack() as sessions:
        cleanups = []
        try:
            for cell in cfg.cell_list():
                cell_cfg = cfg.for_cell(cell)
                try:
                    bus = sessions.enter_context(Bus(cell_cfg, name, wait=30.0, stop=stop))
                except zenoh.ZError as exc:
                    if stop.is_set():  # told to stop while it waited for the router
                        break
                    print(f"{name}: no Zenoh router at {cell_cfg.zenoh_connect} within 30 s: {exc}", file=sys.stderr)
                    raise SystemExit(1) from None
                cleanups.append(setup(cell_cfg, bus))
                bus.declare_alive()
            else:
                log.info("ready", extra={"cells": cfg.cell_list()})
            stop.wait()
            log.info("stopping")
        finally:
            for cleanup in reversed(cleanups):
                if cleanup:
                    cleanup()


class Component(Protocol):
    def start(self) -> None: ...

    def stop(self) -> None: ...


def run_with_store(name: str, config_cls: type[C], component: Callable[[C, Bus, Store], Component]) -> None:
    """run() for the usual service: per cell, a store client and component(cfg, bus, store)
    started; stopped and closed in reverse at the end. The store may come up later than the
    service: indexes are then created by whichever client reaches it first."""
    def setup(cfg: C, bus: Bus):
        store = Store(cfg)
        try:
            store.ensure_indexes()
        except StoreUnavailable:
            pass
        comp = component(cfg, bus, store)
        comp.start()

        def cleanup() -> None:
            comp.stop()
            store.close()

        return cleanup

    run(name, config_cls, setup)
