"""The statistics service as a real process: rebuilt from the store at start, updated
incrementally as results are stored, recomputed on request, charts on request."""
from __future__ import annotations

import base64
import sys

import numpy as np
import pytest

from harness import SAFETY_AREAS, wait_until
from services.runtime import extjson
from services.runtime.bus import Bus, RemoteError
from services.runtime.store import Store


@pytest.fixture
def stats(start, stack_env, cfg):
    import os
    import subprocess
    r = subprocess.run([sys.executable, "-m", "services.hrc.main", "import", str(SAFETY_AREAS / "task_results.json")],
                       env={**os.environ, **stack_env}, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    start([sys.executable, "-m", "services.statistics"], {**stack_env, "HRC_STATISTICS_WRITE_INTERVAL": "0.1"}, "stats")
    with Bus(cfg, "operator") as bus, Store(cfg) as store:
        wait_until(lambda: "statistics" in bus.alive_services(0.3), 20, what="statistics alive")
        wait_until(lambda: store.count("task_synergies") == 32, 20, what="statistics written at start")
        yield bus, store


def by_key(docs, *keys):
    return {tuple(d[k] for k in keys): d for d in docs}


def test_rebuilt_at_start_equals_the_authors_durations_and_counters(stats):
    bus, store = stats
    ours = by_key(store.find("task_durations"), "agent", "name")
    theirs = by_key(extjson.read_documents(SAFETY_AREAS / "task_durations.json"), "agent", "name")
    assert ours.keys() == theirs.keys()
    for k, d in theirs.items():
        for f in ("expected_duration", "duration_stddev", "min", "max", "median", "success_rate", "counter"):
            assert ours[k][f] == pytest.approx(d[f], rel=1e-9), (k, f)
    keys = ("agent", "agent_skill", "concurrent_agent", "concurrent_skill")
    syn = by_key(store.find("task_synergies"), *keys)
    pub = by_key(extjson.read_documents(SAFETY_AREAS / "task_synergies.json"), *keys)
    assert syn.keys() == pub.keys()
    assert all(syn[k]["counter"] == pub[k]["counter"] for k in pub)


def test_recompute_bayes_matches_the_published_values(stats):
    bus, store = stats
    reply = bus.request(bus.key("statistics", "recompute"), {"method": "bayes"}, timeout=120)
    assert reply["method"] == "bayes" and reply["results"] == 1224 and reply["synergies"] == 32
    keys = ("agent", "agent_skill", "concurrent_agent", "concurrent_skill")
    syn = by_key(store.find("task_synergies"), *keys)
    pub = by_key(extjson.read_documents(SAFETY_AREAS / "task_synergies.json"), *keys)
    mae = np.mean([abs(syn[k]["synergy"] - pub[k]["dynamic_risk"]) for k in pub])
    assert mae <= 0.01, mae
    with pytest.raises(RemoteError) as exc:
        bus.request(bus.key("statistics", "recompute"), {"method": "rate", "outliers": True})
    assert exc.value.code == "invalid"


def test_new_results_update_incrementally_once_each(stats, cfg):
    _, store = stats
    before = by_key(store.find("task_durations"), "agent", "name")[("human_right_arm", "pick_white_box")]
    result = {"name": "pick_white_box", "agent": "human_right_arm", "outcome": 1, "recipe": "new-run",
              "t_start": 2e9, "t_end": 2e9 + 100.0, "idempotency_key": "new-run/a/0", "cell": store.cfg.cell}
    inserted, _ = store.insert_results([result])
    assert inserted
    with Bus(cfg, "task_manager") as bus:  # the one identity that announces stored results
        for _ in range(3):  # announced three times (e.g. a re-sent message): counted once
            bus.publish(bus.key("results", "stored"), {"result": result}, "result_stored")
    def updated():
        d = by_key(store.find("task_durations"), "agent", "name")[("human_right_arm", "pick_white_box")]
        return d if d["counter"] != before["counter"] else None
    after = wait_until(updated, 10, what="durations updated")
    assert after["counter"] == before["counter"] + 1
    assert after["max"] == pytest.approx(100.0)
    n = before["counter"]
    assert after["expected_duration"] == pytest.approx((before["expected_duration"] * n + 100.0) / (n + 1))


def test_charts_and_bad_chart_requests(stats):
    bus, _ = stats
    for req, magic in [({"kind": "durations"}, b"\x89PNG"), ({"kind": "synergy_bars", "format": "svg"}, b"<?xml"),
                       ({"kind": "synergy_heatmap", "agent": "ur5_on_guide"}, b"\x89PNG"),
                       ({"kind": "timeline", "recipe": "SAFETY_AREA_NO_AWARE_rec_0_rep_0_2023_07_11_17:42:37_1"}, b"\x89PNG")]:
        reply = bus.request(bus.key("statistics", "chart"), req, timeout=60)
        assert base64.b64decode(reply["data"]).startswith(magic), req
    for req, code in [({"kind": "timeline"}, "invalid"), ({"kind": "timeline", "recipe": "nope"}, "not_found"),
                      ({"kind": "synergy_heatmap", "agent": "nobody"}, "not_found"), ({"kind": "pie"}, "invalid")]:
        with pytest.raises(RemoteError) as exc:
            bus.request(bus.key("statistics", "chart"), req, timeout=30)
        assert exc.value.code == code, req
