"""`?cell=` is read the same way by every route: stored documents are read and written in the
named cell, and requests forwarded to another service go to that cell's service."""
from __future__ import annotations


PROPS = {"name": "pick_white_box", "type": "pick", "agent": ["human_right_arm"], "goal": ["white_box"]}
RESULT = {"name": "pick_white_box", "agent": "human_right_arm", "outcome": 1, "recipe": "r1",
          "t_start": 100, "t_end": 105.5, "idempotency_key": "r1/a/0"}
PLAN = {"recipe": "run-1", "tasks": [{"id": "t1", "name": "pick_white_box", "agent": "human_right_arm"}]}


def test_every_operation_takes_the_same_cell_parameter(api):
    spec = api.get("/openapi.json").json()
    seen = []
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            cell = [p for p in op.get("parameters", []) if p["name"] == "cell"]
            if path == "/health":
                assert not cell
                continue
            assert len(cell) == 1 and cell[0]["in"] == "query", (method, path)
            seen.append(cell[0]["schema"])
    assert all(s == seen[0] for s in seen)


def test_documents_are_read_and_written_in_the_named_cell(api):
    other = {"cell": "other-cell"}
    assert api.post("/task-properties", json=PROPS, params=other).status_code == 201
    assert api.get("/task-properties/pick_white_box").status_code == 404
    assert api.get("/task-properties/pick_white_box", params=other).json()["cell"] == "other-cell"
    assert api.post("/task-results", json=[RESULT], params=other).json() == {"inserted": 1, "duplicates": []}
    assert api.get("/task-results").json()["total"] == 0
    stored = api.get("/task-results", params=other).json()["items"]
    assert stored[0]["t_start"] == 100 and stored[0]["cell"] == "other-cell"
    assert api.delete("/task-properties/pick_white_box").status_code == 404
    assert api.delete("/task-properties/pick_white_box", params=other).status_code == 204


def test_forwarded_requests_go_to_the_named_cell(api):
    """The API's own cell has the API on the bus but no statistics, executor or dispatcher here
    (503: is it running?); a cell with no service on the bus is unknown (404)."""
    calls = [("post", "/statistics/recompute", {}), ("get", "/cell.png", None), ("get", "/charts/durations.png", None),
             ("post", "/plans", {"goal": {"tasks": []}}), ("post", "/plan-runs", PLAN), ("post", "/plan-runs/run-1/cancel", None)]
    for method, path, body in calls:
        own = api.request(method, path, json=body)
        assert own.status_code == 503 and "did not answer" in own.json()["detail"], (path, own.text)
        unknown = api.request(method, path, json=body, params={"cell": "nowhere"})
        assert unknown.status_code == 404 and "no cell 'nowhere'" in unknown.json()["detail"], (path, unknown.text)
