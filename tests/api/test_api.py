"""REST API as a real process on the real docstore and router."""
from __future__ import annotations

import os
import subprocess
import sys

import httpx
import pytest

from services.runtime import extjson
from harness import SAFETY_AREAS, wait_port, wait_until


def import_reference(env):
    out = subprocess.run([sys.executable, "-m", "services.hrc.main", "import", str(SAFETY_AREAS)],
                         env={**os.environ, **env}, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr


RESULT = {"name": "pick_white_box", "agent": "human_right_arm", "outcome": 1, "recipe": "r1",
          "t_start": 100.0, "t_end": 105.5, "idempotency_key": "r1/a/0"}


def test_properties_crud(api):
    doc = {"name": "pick_white_box", "type": "pick", "description": "", "agent": ["human_right_arm"], "goal": ["white_box"]}
    assert api.post("/task-properties", json=doc).status_code == 201
    assert api.post("/task-properties", json=doc).status_code == 409
    assert api.get("/task-properties/pick_white_box").json()["goal"] == ["white_box"]
    doc["description"] = "take a white cube"
    assert api.put("/task-properties/pick_white_box", json=doc).json()["description"] == "take a white cube"
    assert [d["name"] for d in api.get("/task-properties", params={"agent": "human_right_arm"}).json()] == ["pick_white_box"]
    assert api.get("/task-properties", params={"agent": "ur5_on_guide"}).json() == []
    assert api.delete("/task-properties/pick_white_box").status_code == 204
    assert api.get("/task-properties/pick_white_box").status_code == 404


def test_results_bulk_post_is_exactly_once_and_filterable(api):
    second = {**RESULT, "idempotency_key": "r1/b/0", "agent": "ur5_on_guide", "name": "pick_orange_box",
              "t_start": 200.0, "t_end": 204.0, "outcome": 0}
    r = api.post("/task-results", json=[RESULT, second, RESULT])
    assert r.status_code == 200, r.text
    assert r.json() == {"inserted": 2, "duplicates": ["r1/a/0"]}
    again = api.post("/task-results", json=[RESULT]).json()
    assert again == {"inserted": 0, "duplicates": ["r1/a/0"]}
    page = api.get("/task-results").json()
    assert page["total"] == 2 and [d["idempotency_key"] for d in page["items"]] == ["r1/a/0", "r1/b/0"]
    assert api.get("/task-results", params={"agent": "ur5_on_guide"}).json()["total"] == 1
    assert api.get("/task-results", params={"outcome": 0}).json()["items"][0]["name"] == "pick_orange_box"
    assert api.get("/task-results", params={"t_from": 150}).json()["total"] == 1
    assert api.get("/task-results", params={"t_from": 0, "t_to": 150}).json()["total"] == 1
    assert api.get("/task-results", params={"limit": 1, "offset": 1}).json()["items"][0]["t_start"] == 200.0
    assert api.get("/task-results", params={"recipe": "nope"}).json()["total"] == 0


def test_reference_import_is_served(api):
    import_reference(api.env)
    import_reference(api.env)  # twice: nothing stored twice
    durations = api.get("/task-durations").json()
    assert len(durations) == 8
    expected = {(d["agent"], d["name"]): d for d in extjson.read_documents(
        SAFETY_AREAS / "task_durations.json")}
    for d in durations:
        ref = expected[(d["agent"], d["name"])]
        for f in ("expected_duration", "duration_stddev", "counter", "success_rate", "min", "max", "median"):
            assert d[f] == ref[f]
    assert api.get("/task-results", params={"limit": 1}).json()["total"] == 1224
    assert len(api.get("/task-synergies").json()) == 32
    m = api.get("/synergy-matrix", params={"agent": "ur5_on_guide", "concurrent_agent": "human_right_arm"}).json()
    assert len(m["rows"]) == 4 and len(m["cols"]) == 4
    assert all(isinstance(v, float) for row in m["synergy"] for v in row)
    i, j = m["rows"].index("pick_orange_box"), m["cols"].index("pick_blue_box")
    assert m["synergy"][i][j] == pytest.approx(1.0334560871124268)


def test_cell_model_is_served(api):
    """GET /cell-model and /synergy-matrix?method=robust serve the cell model the statistics service
    keeps (here written as it would); the default method stays the authors'."""
    from services.runtime.config import RuntimeConfig
    from services.runtime.store import CELL_MODEL, Store
    from services.statistics import fit

    import_reference(api.env)
    model = fit(extjson.read_documents(SAFETY_AREAS / "task_results.json"), "robust").cell_model
    cfg = RuntimeConfig.from_env(api.env)
    with Store(cfg) as store:
        store.replace_all(CELL_MODEL, [{**d, "results": 1224, "updated": 1.7e9} for d in model])
    served = api.get("/cell-model").json()
    assert served["method"] == "robust" and served["results"] == 1224 and len(served["tasks"]) == 8
    by_task = {(d["agent"], d["name"]): d for d in served["tasks"]}
    for d in model:
        assert by_task[(d["agent"], d["name"])]["nominal"] == pytest.approx(d["nominal"])
        assert by_task[(d["agent"], d["name"])]["cell"] == cfg.cell
    one = api.get("/cell-model", params={"agent": "ur5_on_guide", "name": "pick_blue_box"}).json()
    assert [(t["agent"], t["name"]) for t in one["tasks"]] == [("ur5_on_guide", "pick_blue_box")]
    params = {"agent": "ur5_on_guide", "concurrent_agent": "human_right_arm"}
    paper = api.get("/synergy-matrix", params=params).json()
    robust = api.get("/synergy-matrix", params={**params, "method": "robust"}).json()
    assert paper["method"] == "paper" and robust["method"] == "robust"
    assert robust["rows"] == paper["rows"] and robust["cols"] == paper["cols"]
    i, j = paper["rows"].index("pick_orange_box"), paper["cols"].index("pick_blue_box")
    assert paper["synergy"][i][j] == pytest.approx(1.0334560871124268)
    expected = [s["synergy"] for d in model if (d["agent"], d["name"]) == ("ur5_on_guide", "pick_orange_box")
                for s in d["synergies"] if s["concurrent_skill"] == "pick_blue_box"]
    assert robust["synergy"][i][j] == pytest.approx(expected[0])
    assert all(e is not None and e > 0 for row in robust["std_err"] for e in row)


BAD = [
    ("get", "/task-properties", {"params": {"cell": "not a cell!"}}, 422),
    ("get", "/task-properties/{name}", {"path": "/task-properties/unknown_task"}, 404),
    ("post", "/task-properties", {"content": b"{not json", "headers": {"content-type": "application/json"}}, 422),
    ("post", "/task-properties", {"json": {"name": "x"}}, 422),
    ("put", "/task-properties/{name}", {"path": "/task-properties/a", "json": {"name": "b", "type": "pick", "agent": ["r"]}}, 422),
    ("delete", "/task-properties/{name}", {"path": "/task-properties/unknown_task"}, 404),
    ("get", "/task-results", {"params": {"limit": 0}}, 422),
    ("get", "/task-results", {"params": {"outcome": 5}}, 422),
    ("get", "/task-results", {"params": {"t_from": 10, "t_to": 5}}, 400),
    ("post", "/task-results", {"json": {"not": "a list"}}, 422),
    ("post", "/task-results", {"json": [{**RESULT, "outcome": "yes"}]}, 422),
    ("post", "/task-results", {"json": [{**RESULT, "t_end": 1.0}]}, 422),
    ("post", "/task-results", {"json": [RESULT] * 2000}, 413),
    ("get", "/task-durations", {"params": {"agent": ""}}, 422),
    ("get", "/task-synergies", {"params": {"concurrent_skill": "x" * 500}}, 422),
    ("get", "/synergy-matrix", {"params": {"agent": "ur5_on_guide"}}, 422),
    ("get", "/synergy-matrix", {"params": {"agent": "a", "concurrent_agent": "a"}}, 400),
    ("get", "/synergy-matrix", {"params": {"agent": "nobody", "concurrent_agent": "none"}}, 404),
    ("get", "/synergy-matrix", {"params": {"agent": "a", "concurrent_agent": "b", "method": "magic"}}, 422),
    ("get", "/cell-model", {"params": {"agent": ""}}, 422),
    ("get", "/cell-model", {"params": {"name": "nothing_like_it"}}, 404),
    ("post", "/statistics/recompute", {"json": {"method": "guess"}}, 422),
    ("get", "/charts/{kind}.{fmt}", {"path": "/charts/pie.png"}, 422),
    ("get", "/cell.png", {"params": {"width": 5}}, 422),
    ("post", "/plan-runs", {"json": {"recipe": "x"}}, 422),
    ("get", "/plan-runs", {"params": {"status": "bogus"}}, 422),
    ("get", "/plan-runs/{recipe}", {"path": "/plan-runs/nope"}, 404),
    ("post", "/plan-runs/{recipe}/cancel", {"path": "/plan-runs/bad*recipe/cancel"}, 422),
    ("post", "/plans", {"json": {"goal": 5}}, 422),
    ("post", "/plans", {"json": {"goal": {"tasks": []}, "mode": "fastest"}}, 422),
    ("get", "/plans/{plan_id}", {"path": "/plans/nope"}, 404),
    ("post", "/plans/{plan_id}/dispatch", {"path": "/plans/nope/dispatch"}, 404),
    ("post", "/plans/{plan_id}/dispatch", {"path": "/plans/p-1/dispatch", "json": {"colour": "red"}}, 422),
]


def test_every_endpoint_answers_bad_input_with_4xx(api):
    covered = set()
    for method, route, kw, status in BAD:
        kw = dict(kw)
        path = kw.pop("path", route)
        r = api.request(method, path, **kw)
        assert r.status_code == status, (method, path, r.status_code, r.text)
        assert r.json()["detail"], "a 4xx carries a reason"
        covered.add((method, route))
    spec = api.get("/openapi.json").json()
    endpoints = {(m, p) for p, ops in spec["paths"].items() for m in ops if p != "/health"}
    assert endpoints <= covered, f"endpoints without a bad-input case: {endpoints - covered}"


def test_writes_need_the_token(api):
    anon = httpx.Client(base_url=str(api.base_url))
    assert anon.get("/task-durations").status_code == 200
    for method, path in [("post", "/task-properties"), ("post", "/task-results"), ("delete", "/task-properties/x"),
                         ("put", "/task-properties/x"), ("post", "/statistics/recompute"), ("post", "/plan-runs"),
                         ("post", "/plan-runs/x/cancel"), ("post", "/plans"), ("post", "/plans/x/dispatch")]:
        r = anon.request(method, path, json={})
        assert r.status_code == 401, (method, path, r.status_code)
    bad = anon.post("/task-results", json=[RESULT], headers={"Authorization": "Bearer wrong"})
    assert bad.status_code == 401


def test_store_down_gives_503_and_recovers(api, docstore):
    docstore["proc"].stop()
    try:
        r = api.get("/task-durations")
        assert r.status_code == 503 and "unreachable" in r.json()["detail"]
    finally:
        docstore["proc"].start()
        wait_port(docstore["port"], docstore["proc"].p)
    wait_until(lambda: api.get("/task-durations").status_code == 200, 15, what="API back after store restart")
