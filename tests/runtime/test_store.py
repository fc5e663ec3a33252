"""The store against the real docstore: what is acknowledged as kept waits for the journal."""
from __future__ import annotations

import pytest
from pymongo import monitoring

from services.runtime import schemas
from services.runtime import store as st
from services.runtime.collections import cell_state, task_results
from services.runtime.store import Store


class Inserts(monitoring.CommandListener):
    """The write concern of every insert a client sends."""

    def __init__(self) -> None:
        self.seen: list[tuple[str, dict | None]] = []

    def started(self, event: monitoring.CommandStartedEvent) -> None:
        if event.command_name == "insert":
            self.seen.append((event.command["insert"], event.command.get("writeConcern")))

    def succeeded(self, event: monitoring.CommandSucceededEvent) -> None:
        pass

    def failed(self, event: monitoring.CommandFailedEvent) -> None:
        pass


def result(i: int) -> dict:
    return {"name": "pick_blue_box", "agent": "human_right_arm", "outcome": 1, "recipe": "r", "task_id": f"t{i}",
            "attempt": 0, "idempotency_key": f"r/t{i}/0", "t_start": 1.0, "t_end": 2.0}


def test_results_and_accepted_plan_runs_are_acknowledged_from_the_journal(cfg):
    inserts = Inserts()
    with Store(cfg, event_listeners=[inserts]) as store:
        store.ensure_indexes()
        assert task_results.insert(store, [result(0)]) == (["r/t0/0"], [])                       # the task manager's one
        assert task_results.insert(store, [result(1), result(2), result(0)]) == (["r/t1/0", "r/t2/0"], ["r/t0/0"])
        store.insert_new(st.PLAN_RUNS, {"recipe": "r", "status": "running"})
        with pytest.raises(st.Duplicate):
            store.insert_new(st.PLAN_RUNS, {"recipe": "r", "status": "running"})
        assert store.count(st.TASK_RESULTS) == 3
    assert [c for c, _ in inserts.seen] == [st.TASK_RESULTS] * 2 + [st.PLAN_RUNS] * 2
    assert all(wc == {"j": True} for _, wc in inserts.seen), inserts.seen


def test_keyed_documents_are_found_by_their_natural_key_as_id(cfg):
    with Store(cfg) as store:
        store.ensure_indexes()
        store.upsert(st.TASK_PROPERTIES, {"name": "pick_blue_box", "type": "pick", "agent": ["ur5_on_guide"], "goal": []})
        assert store.get(st.TASK_PROPERTIES, "pick_blue_box")["_id"] == f"{cfg.cell}/pick_blue_box"
        store.upsert(st.TASK_SYNERGIES, {"agent": "a", "agent_skill": "x/y", "concurrent_agent": "b",
                                         "concurrent_skill": "z", "synergy": 1.2})
        assert store.get(st.TASK_SYNERGIES, "a", "x/y", "b", "z")["synergy"] == 1.2
        assert store.get(st.TASK_SYNERGIES, "a", "x", "y/b", "z") is None  # a / inside a field stays apart
        task_results.insert(store, [result(0), result(1), result(0)])
        assert store.get(st.TASK_RESULTS, "r/t1/0")["_id"] == f"{cfg.cell}/r/t1/0"
        assert task_results.count(store) == 2  # the duplicate is not counted
        schemas.validate("cell_state", cell_state.get(store))
        assert store.delete(st.TASK_PROPERTIES, "pick_blue_box") and store.get(st.TASK_PROPERTIES, "pick_blue_box") is None


def test_a_store_from_before_the_id_scheme_is_migrated_once(cfg):
    with Store(cfg) as store:
        store.ensure_indexes()
        store.db[st.META].delete_many({})  # as a store written by an older version
        store.db[st.TASK_RESULTS].insert_many([{**result(i), "cell": cfg.cell} for i in range(3)])
        store.db[st.PLAN_RUNS].insert_one({"cell": cfg.cell, "recipe": "old", "status": "finished", "tasks": {}})
        assert store.get(st.PLAN_RUNS, "old") is None
        store.ensure_indexes()
        assert store.get(st.PLAN_RUNS, "old")["status"] == "finished"
        assert [store.get(st.TASK_RESULTS, f"r/t{i}/0")["task_id"] for i in range(3)] == ["t0", "t1", "t2"]
        assert store.count(st.TASK_RESULTS) == 3 and task_results.count(store) == 3
        schemas.validate("store_meta", store.db[st.META].find_one({"_id": "id_scheme"}))
        store.ensure_indexes()  # the marker: nothing moves, nothing is counted twice
        assert store.count(st.TASK_RESULTS) == 3 and task_results.count(store) == 3
