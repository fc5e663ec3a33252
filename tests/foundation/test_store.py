"""The store against the real docstore: what is acknowledged as kept waits for the journal."""
from __future__ import annotations

import pytest
from pymongo import monitoring

from services.runtime import store as st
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
        assert store.insert_results([result(0)]) == (["r/t0/0"], [])                       # the task manager's one
        assert store.insert_results([result(1), result(2), result(0)]) == (["r/t1/0", "r/t2/0"], ["r/t0/0"])
        store.insert_new(st.PLAN_RUNS, {"recipe": "r", "status": "running"})
        with pytest.raises(st.Duplicate):
            store.insert_new(st.PLAN_RUNS, {"recipe": "r", "status": "running"})
        assert store.count(st.TASK_RESULTS) == 3
    assert [c for c, _ in inserts.seen] == [st.TASK_RESULTS] * 2 + [st.PLAN_RUNS] * 2
    assert all(wc == {"j": True} for _, wc in inserts.seen), inserts.seen
