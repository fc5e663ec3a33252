"""The dispatcher, the task manager and scripted executors in this process, on the in-process
bus (support.local_bus) and the real docstore: their state machines checked in seconds."""
from __future__ import annotations

import uuid
from contextlib import ExitStack

import pytest

from harness import SAFETY_AREAS
from services.dispatcher.config import DispatcherConfig
from services.dispatcher.engine import Dispatcher
from services.runtime import extjson
from services.runtime.config import RuntimeConfig
from services.runtime.store import Store
from services.task_manager.config import TaskManagerConfig
from services.task_manager.manager import TaskManager
from support.local_bus import LocalNetwork
from support.pipeline import EventLog
from support.scripted_executor import ScriptedExecutor


class LocalCell:
    def __init__(self, env: dict[str, str]):
        self.env = env
        self.net = LocalNetwork()
        self._stack = ExitStack()
        self.cfg = RuntimeConfig.from_env(env)
        self.store = self._stack.enter_context(Store(self.cfg))
        self.store.ensure_indexes()
        self.operator = self._bus(self.cfg, "operator")
        self.events = EventLog(self.operator)
        self.components: dict[str, object] = {}

    def _bus(self, cfg, identity: str):
        return self._stack.enter_context(self.net.bus(cfg, identity))

    def import_properties(self) -> None:
        docs = [{k: v for k, v in d.items() if k not in ("_id", "cell")}
                for d in extjson.read_documents(SAFETY_AREAS / "task_properties.json")]
        for d in docs:
            self.store.upsert("task_properties", d)

    def start(self, name: str, **overrides: str):
        """(Re)start the dispatcher or the task manager, as a restarted process would come back."""
        self.stop(name)
        env = {**self.env, **overrides}
        cls, cfg_cls = (Dispatcher, DispatcherConfig) if name == "dispatcher" else (TaskManager, TaskManagerConfig)
        cfg = cfg_cls.from_env(env)
        comp = cls(cfg, self.net.bus(cfg, name), Store(cfg))
        comp.start()
        self.components[name] = comp
        return comp

    def executor(self, agents: list[str], **script) -> ScriptedExecutor:
        ex = ScriptedExecutor(agents, **script)
        ex.attach(self._bus(self.cfg, "executor"))
        self.components.setdefault("executors", []).append(ex)
        return ex

    def stop(self, name: str) -> None:
        comp = self.components.pop(name, None)
        if comp is not None:  # as the process's end would: its session and store client go too
            comp.stop()
            comp.bus.close()
            comp.store.close()

    def close(self) -> None:
        for name in ("dispatcher", "task_manager"):
            self.stop(name)
        self._stack.close()


@pytest.fixture
def local_cell(docstore, tmp_path):
    tag = uuid.uuid4().hex[:10]
    env = {"HRC_MONGO_URL": docstore["url"], "HRC_MONGO_DB": f"t{tag}", "HRC_CELL": f"c{tag}",
           "HRC_DATA_DIR": str(tmp_path / "hrc"), "HRC_LOG_LEVEL": "WARNING"}
    cell = LocalCell(env)
    try:
        yield cell
    finally:
        cell.close()
