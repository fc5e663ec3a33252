"""The statistics service as a real process: rebuilt from the store at start, updated
incrementally as results are stored, recomputed on request, charts on request."""
from __future__ import annotations

import base64
import sys

import numpy as np
import pytest

from harness import SAFETY_AREAS, wait_until
from services.clients import StatisticsClient
from services.runtime import contract, extjson, schemas
from services.runtime.bus import Bus, RemoteError
from services.runtime.collections import task_results
from services.runtime.store import Store


def import_authors_results(stack_env) -> None:
    """The authors' 1 224 results into the test's store, as `hrc import` puts them."""
    import os
    import subprocess
    r = subprocess.run([sys.executable, "-m", "services.hrc.main", "import", str(SAFETY_AREAS / "task_results.json")],
                       env={**os.environ, **stack_env}, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


@pytest.fixture
def stats(start, stack_env, cfg):
    import_authors_results(stack_env)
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
    reply = StatisticsClient(bus).recompute({"method": "bayes"}, timeout=120)
    assert reply["method"] == "bayes" and reply["results"] == 1224 and reply["synergies"] == 32
    keys = ("agent", "agent_skill", "concurrent_agent", "concurrent_skill")
    syn = by_key(store.find("task_synergies"), *keys)
    pub = by_key(extjson.read_documents(SAFETY_AREAS / "task_synergies.json"), *keys)
    mae = np.mean([abs(syn[k]["synergy"] - pub[k]["dynamic_risk"]) for k in pub])
    assert mae <= 0.01, mae
    with pytest.raises(schemas.SchemaError, match="method"):  # refused by the client before it is sent
        StatisticsClient(bus).recompute({"method": "magic"})


def test_new_results_update_incrementally_once_each(stats, cfg):
    _, store = stats
    before = by_key(store.find("task_durations"), "agent", "name")[("human_right_arm", "pick_white_box")]
    result = {"name": "pick_white_box", "agent": "human_right_arm", "outcome": 1, "recipe": "new-run",
              "t_start": 2e9, "t_end": 2e9 + 100.0, "idempotency_key": "new-run/a/0", "cell": store.cfg.cell}
    inserted, _ = task_results.insert(store, [result])
    assert inserted
    with Bus(cfg, "task_manager") as bus:  # the one identity that announces stored results
        for _ in range(3):  # announced three times (e.g. a re-sent message): counted once
            bus.publish(contract.RESULTS_STORED, {"result": result})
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
        reply = StatisticsClient(bus).chart(req, timeout=60)
        assert base64.b64decode(reply["data"]).startswith(magic), req
    for req, code in [({"kind": "timeline"}, "invalid"), ({"kind": "timeline", "recipe": "nope"}, "not_found"),
                      ({"kind": "synergy_heatmap", "agent": "nobody"}, "not_found"), ({"kind": "pie"}, "invalid")]:
        # a request outside the schema is refused by the client before it is sent
        with pytest.raises((RemoteError, schemas.SchemaError)) as exc:
            StatisticsClient(bus).chart(req, timeout=30)
        assert exc.value.code == code if isinstance(exc.value, RemoteError) else code == "invalid", req


def test_cell_model_kept_current_from_every_stored_result(stats, cfg):
    """The cell model (collection cell_model) is written at start from the stored results, equals an
    offline fit of them, and reflects a new result; the authors' collections keep the paper's values."""
    from services.statistics import fit

    bus, store = stats
    results_docs = extjson.read_documents(SAFETY_AREAS / "task_results.json")
    wait_until(lambda: store.count("cell_model") == 8, 30, what="cell model written at start")
    stored = by_key(store.find("cell_model"), "agent", "name")
    offline = by_key(fit(results_docs, "robust").cell_model, "agent", "name")
    assert stored.keys() == offline.keys()
    for k, d in stored.items():
        schemas.validate("cell_model", {f: v for f, v in d.items() if f != "_id"})
        assert d["results"] == 1224
        assert d["nominal"] == pytest.approx(offline[k]["nominal"], rel=1e-3)
        for a, b in zip(d["synergies"], offline[k]["synergies"]):
            assert (a["concurrent_agent"], a["concurrent_skill"]) == (b["concurrent_agent"], b["concurrent_skill"])
            assert a["synergy"] == pytest.approx(b["synergy"], rel=1e-3)
    # task_synergies stay the paper method's (the service's default), not the cell model's
    keys = ("agent", "agent_skill", "concurrent_agent", "concurrent_skill")
    paper = by_key(fit(results_docs, "paper").task_synergies, *keys)
    for k, d in by_key(store.find("task_synergies"), *keys).items():
        assert d["synergy"] == pytest.approx(paper[k]["synergy"], rel=1e-7)
    result = {"name": "place_white_box", "agent": "human_right_arm", "outcome": 1, "recipe": "model-run",
              "t_start": 2e9, "t_end": 2e9 + 4.9, "idempotency_key": "model-run/a/0", "cell": store.cfg.cell}
    assert task_results.insert(store, [result])[0]
    with Bus(cfg, "task_manager") as announcer:  # the one identity that announces stored results
        announcer.publish(contract.RESULTS_STORED, {"result": result})

    def counted():
        d = by_key(store.find("cell_model"), "agent", "name")[("human_right_arm", "place_white_box")]
        return d if d["results"] == 1225 else None
    d = wait_until(counted, 15, what="cell model refitted after the new result")
    assert d["counter"] == stored[("human_right_arm", "place_white_box")]["counter"] + 1


def test_recompute_fits_the_cell_model_from_scratch(stack_env, monkeypatch):
    """Warm refits follow the posterior mode they start in; a recompute on request starts cold (both
    starts, the better kept), so a learning campaign's last recompute gives the model a batch fit gives,
    and so does a refit once the results have grown by half since the last fit from scratch."""
    import services.statistics.service as service_module
    from services.statistics.config import StatisticsConfig

    import_authors_results(stack_env)
    warm_starts = []
    fit_tasks = service_module.fit_tasks
    monkeypatch.setattr(service_module, "fit_tasks",
                        lambda *a, **k: warm_starts.append(len(k.get("warm") or {})) or fit_tasks(*a, **k))
    cfg = StatisticsConfig.from_env(stack_env)
    with Bus(cfg, "statistics") as bus, Store(cfg) as store:
        svc = service_module.StatisticsService(cfg, bus, store)
        assert svc.recompute({"method": "robust"})["cell_model"] == 8
        svc.recompute({"method": "robust"})
        svc._write(force=True)  # what the writer loop does after a new result: warm
        # once the results have grown by half since the last fit from scratch: from scratch again
        for k, d in enumerate(extjson.read_documents(SAFETY_AREAS / "task_results.json")[:700]):
            svc.on_result({**d, "recipe": f"grown-{d['recipe']}", "idempotency_key": f"grown/{k}"})
        svc._write(force=True)
        svc._write(force=True)
    assert warm_starts == [0, 0, 8, 0, 8]


def test_convergence_chart_of_the_learning_campaigns(start, stack_env, cfg):
    """Two learning campaigns in the store (recipes <campaign>-NNN, one designed): the statistics service
    draws their convergence, over the bus and at GET /charts/convergence.png; an unknown reference
    campaign and a cell without campaigns are 'not found' (HTTP 404)."""
    import httpx

    from harness import free_port, wait_port
    from services.statistics import random_cell, simulate

    port = free_port()
    start([sys.executable, "-m", "services.statistics"], stack_env, "stats")
    api = start([sys.executable, "-m", "services.api"], {**stack_env, "HRC_API_PORT": str(port)}, "api")
    wait_port(port, api.p)
    cell = random_cell(2, n_agents=2, n_tasks=3)
    with Bus(cfg, "operator") as bus, Store(cfg) as store, \
            httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=300) as client:
        wait_until(lambda: "statistics" in bus.alive_services(0.3), 20, what="statistics alive")
        assert client.get("/charts/convergence.png").status_code == 404  # no results yet
        docs = []
        for k, campaign in enumerate(("learn-20260101T000000-s0", "learn-20260101T000000-s0-designed")):
            res = simulate(cell, 3, 6, seed=k, t0=1.8e9 + 1e6 * k)
            for d in res.documents(with_ids=False):
                n = int(d["recipe"].rsplit("_", 1)[1])
                docs.append({**d, "recipe": f"{campaign}-{n:03d}", "idempotency_key": f"{campaign}/{len(docs)}"})
        inserted, _ = task_results.insert(store, docs)
        assert len(inserted) == len(docs)
        with Bus(cfg, "task_manager") as tm:  # announced as the task manager does
            for d in docs:
                tm.publish(contract.RESULTS_STORED, {"result": {**d, "cell": cfg.cell}})
        wait_until(lambda: store.count("cell_model") == 6, 60, what="the statistics service counted the results")
        reply = StatisticsClient(bus).chart({"kind": "convergence"}, timeout=300)
        assert base64.b64decode(reply["data"]).startswith(b"\x89PNG")
        r = client.get("/charts/convergence.png", params={"reference": "learn-20260101T000000-s0-designed"})
        assert r.status_code == 200 and r.content.startswith(b"\x89PNG"), r.text[:300]
        assert client.get("/charts/convergence.svg", params={"reference": "learn-20260101T000000-s0-designed"}
                          ).content.startswith(b"<?xml")  # the same curves: not refitted
        r = client.get("/charts/convergence.png", params={"reference": "learn-nope"})
        assert r.status_code == 404 and "unknown reference campaign" in r.text
