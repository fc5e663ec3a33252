"""The HMI as the human's executor on the bus, and its JSON endpoints, against a real process."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import httpx

from harness import REPO, wait_until
from support.pipeline import HUMAN as AGENT
from services.runtime import contract

PIN = "482916"


def test_executor_protocol_on_the_bus(hmi, probe, make_goal):
    h = hmi()
    result_key, progress_key = h.goal_key("result"), h.goal_key("progress")
    probe.listen(contract.EXECUTOR_RESULT, agent=AGENT)
    probe.listen(contract.EXECUTOR_PROGRESS, agent=AGENT)
    errors_key = probe.listen(contract.ERRORS, service=h.identity)
    api = h.client(PIN)

    # -- malformed messages on the subscribed keys are rejected with a reason; the service keeps serving
    probe.put_raw(h.goal_key(), b"{not json")
    probe.publish(h.goal_key(), {"goal_id": "x", "name": "pick_white_box"})          # no agent, no type
    probe.publish(h.goal_key(), {**make_goal("x2"), "colour": "red"})                 # unknown field
    probe.publish(h.goal_key("cancel"), {"goal_id": 7})
    for n in range(1, 5):
        probe.wait(errors_key, count=n)
    reasons = [e["error"]["reason"] for e in probe.seen(errors_key)]
    assert any("not valid JSON" in r for r in reasons) and any("agent" in r for r in reasons), reasons
    assert all(e["error"]["key"].startswith(f"hrc/{probe.cell}/") for e in probe.seen(errors_key))

    # -- a goal for another agent is ignored: the next one for us becomes current, not queued
    probe.publish(h.goal_key(), make_goal("foreign", agent="ur5_on_guide"), "executor_goal")
    probe.publish(h.goal_key(), make_goal("g-1", duration_planned=5.0), "executor_goal")
    started = probe.wait(progress_key, lambda m: m["goal_id"] == "g-1")
    assert started["progress"] == 0.0 and started["t_start"] > 0
    state = h.state()
    assert state["current"]["goal_id"] == "g-1" and state["next"] == []

    # -- the same goal again while active changes nothing; another one is queued
    probe.publish(h.goal_key(), make_goal("g-1", duration_planned=5.0), "executor_goal")
    probe.publish(h.goal_key(), make_goal("g-2", "pick_blue_box"), "executor_goal")
    probe.publish(h.goal_key(), make_goal("g-3", "pick_green_box"), "executor_goal")
    wait_until(lambda: [n["goal_id"] for n in h.state()["next"]] == ["g-2", "g-3"], 5, what="two queued goals")
    assert h.state()["current"]["t_start"] == state["current"]["t_start"]

    # -- done -> exactly one result; the finished goal_id sent again gets the same result again
    r = api.post("/api/done", json={"goal_id": "g-1"})
    assert r.status_code == 200, r.text
    r1 = probe.wait(result_key, lambda m: m["goal_id"] == "g-1")
    assert r1 == r.json()["result"] and r1["outcome"] == 1 and r1["t_end"] > r1["t_start"]
    assert api.post("/api/done", json={"goal_id": "g-1"}).status_code == 409  # already finished
    probe.publish(h.goal_key(), make_goal("g-1", duration_planned=5.0), "executor_goal")
    again = probe.wait(result_key, lambda m: m["goal_id"] == "g-1", count=2)
    assert again == r1
    assert h.state()["current"]["goal_id"] == "g-2"

    # -- cancel: a queued goal ends with outcome 0 at once; so does the current one, with the reason
    probe.publish(h.goal_key("cancel"), {"goal_id": "g-3", "reason": "plan changed"}, "executor_cancel")
    r3 = probe.wait(result_key, lambda m: m["goal_id"] == "g-3")
    assert r3["outcome"] == 0 and "plan changed" in r3["reason"]
    probe.publish(h.goal_key("cancel"), {"goal_id": "g-2", "reason": "operator absent"}, "executor_cancel")
    r2 = probe.wait(result_key, lambda m: m["goal_id"] == "g-2")
    assert r2["outcome"] == 0 and r2["reason"] == "cancelled: operator absent" and r2["t_end"] >= r2["t_start"]
    # a cancel that overtook its goal: answered at once, and the goal is then not started
    probe.publish(h.goal_key("cancel"), {"goal_id": "never-seen"}, "executor_cancel")
    rn = probe.wait(result_key, lambda m: m["goal_id"] == "never-seen")
    assert rn["outcome"] == 0 and rn["reason"] == "cancelled before it was received: cancelled"
    probe.publish(h.goal_key(), make_goal("never-seen"), "executor_goal")
    wait_until(lambda: [m["goal_id"] for m in probe.seen(result_key)].count("never-seen") == 2, 5,
               what="the late goal answered with its cancel's result")
    assert h.state()["current"] is None

    # -- problem via the API
    probe.publish(h.goal_key(), make_goal("g-4"), "executor_goal")
    wait_until(lambda: (h.state()["current"] or {}).get("goal_id") == "g-4", 5, what="g-4 current")
    r = api.post("/api/problem", json={"goal_id": "g-4", "reason": "  gripper of the robot blocks the bin "})
    assert r.status_code == 200, r.text
    r4 = probe.wait(result_key, lambda m: m["goal_id"] == "g-4")
    assert r4["outcome"] == 0 and r4["reason"] == "gripper of the robot blocks the bin"

    # exactly one result per goal_id (plus the deliberate re-answers of g-1 and of the late goal)
    ids = [m["goal_id"] for m in probe.seen(result_key)]
    assert sorted(ids) == ["g-1", "g-1", "g-2", "g-3", "g-4", "never-seen", "never-seen"], ids
    api.close()


def test_json_endpoints_refuse_bad_input_and_need_the_pin(hmi, probe, make_goal):
    h = hmi(HRC_HMI_LOGIN_ATTEMPTS="3")
    probe.publish(h.goal_key(), make_goal("cur"), "executor_goal")
    probe.publish(h.goal_key(), make_goal("queued", "pick_blue_box"), "executor_goal")
    wait_until(lambda: len(h.state()["next"]) == 1, 5, what="a current and a queued goal")
    api = h.client(PIN)
    anon = h.client(None)
    big = {"goal_id": "x" * 20000}
    cases = [
        ("post", "/api/login", {"content": b"pin=1", "headers": {"content-type": "application/x-www-form-urlencoded"}}, 422),
        ("post", "/api/login", {"json": {"pin": ""}}, 422),
        ("post", "/api/login", {"json": {"pin": 482916}}, 422),
        ("post", "/api/login", {"json": {"pin": PIN, "admin": True}}, 422),
        ("post", "/api/logout", {"json": big}, 413),
        ("get", "/api/state", {"headers": {"Authorization": "Bearer nope"}}, 401),
        ("get", "/api/state", {"headers": {"Authorization": "", "Cookie": "hmi_session_human_right_arm=4102444800.abc." + "0" * 64}}, 401),
        ("post", "/api/done", {"content": b"{not json", "headers": {"content-type": "application/json"}}, 422),
        ("post", "/api/done", {"json": {}}, 422),
        ("post", "/api/done", {"json": {"goal_id": ""}}, 422),
        ("post", "/api/done", {"json": ["cur"]}, 422),
        ("post", "/api/done", {"json": big}, 413),
        ("post", "/api/done", {"json": {"goal_id": "unknown"}}, 409),
        ("post", "/api/done", {"json": {"goal_id": "queued"}}, 409),
        ("post", "/api/problem", {"json": {"goal_id": "cur"}}, 422),
        ("post", "/api/problem", {"json": {"goal_id": "cur", "reason": "   "}}, 422),
        ("post", "/api/problem", {"json": {"goal_id": "cur", "reason": "x" * 501}}, 422),
        ("post", "/api/problem", {"json": {"goal_id": "queued", "reason": "r"}}, 409),
        ("get", "/events", {"headers": {"Authorization": "Bearer 000000"}}, 401),
    ]
    covered = set()
    for method, path, kw, status in cases:
        r = api.request(method, path, **kw)
        assert r.status_code == status, (method, path, kw, r.status_code, r.text)
        assert r.json()["detail"], "a 4xx carries a reason"
        covered.add((method, path))
    spec = api.get("/openapi.json").json()
    endpoints = {(m, p) for p, ops in spec["paths"].items() for m in ops if p != "/health"}
    assert endpoints <= covered, f"endpoints without a bad-input case: {endpoints - covered}"
    assert h.state()["current"]["goal_id"] == "cur", "bad input changed nothing"

    # without credentials every operator endpoint is refused
    for method, path, body in [("get", "/api/state", None), ("get", "/events", None),
                               ("post", "/api/done", {"goal_id": "cur"}),
                               ("post", "/api/problem", {"goal_id": "cur", "reason": "r"})]:
        assert anon.request(method, path, json=body).status_code == 401, path
    # a session token from /api/login works as cookie and as bearer
    login = anon.post("/api/login", json={"pin": PIN})
    assert login.status_code == 200 and "hmi_session_human_right_arm" in login.cookies
    assert "httponly" in login.headers["set-cookie"].lower() and "samesite=strict" in login.headers["set-cookie"].lower()
    assert anon.get("/api/state").status_code == 200  # the cookie jar now holds the session
    with h.client(login.json()["token"]) as bearer:
        assert bearer.get("/api/state").json()["current"]["goal_id"] == "cur"
    tampered = login.json()["token"][:-1] + ("0" if login.json()["token"][-1] != "0" else "1")
    with h.client(tampered) as forged:
        assert forged.get("/api/state").status_code == 401

    # wrong PINs are rate-limited per client: 3 tries, then 429 (even for the right PIN)
    fresh = h.client(None)
    for _ in range(3):
        assert fresh.post("/api/login", json={"pin": "111111"}).status_code == 401
    blocked = fresh.post("/api/login", json={"pin": PIN})
    assert blocked.status_code == 429 and int(blocked.headers["retry-after"]) > 0
    assert "too many" in blocked.json()["detail"]
    for c in (api, anon, fresh):
        c.close()


def test_config_errors_exit_with_one_line(tmp_path):
    base = {**os.environ, "HRC_DATA_DIR": str(tmp_path), "HRC_ZENOH_CONNECT": "tcp/127.0.0.1:1"}
    base.pop("HRC_HMI_PIN", None)
    for extra, needle in [({"HRC_HMI_MODE": "operator"}, "HRC_HMI_PIN"),
                          ({"HRC_HMI_MODE": "robot", "HRC_HMI_PIN": "1"}, "HRC_HMI_MODE"),
                          ({"HRC_HMI_PIN": "1", "HRC_HMI_PORT": "99999"}, "HRC_HMI_PORT"),
                          ({"HRC_HMI_PIN": "1", "HRC_HMI_AGENT": "bad agent/with slash"}, "HRC_HMI_AGENT")]:
        out = subprocess.run([sys.executable, "-m", "services.hmi"], env={**base, **extra}, cwd=REPO,
                             capture_output=True, text=True, timeout=30)
        assert out.returncode == 2, (extra, out.stderr)
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and lines[0].startswith("config error:"), out.stderr


def test_unreachable_store_shows_no_next_tasks(hmi, probe, make_goal):
    h = hmi(HRC_MONGO_URL="mongodb://127.0.0.1:9", HRC_HMI_STORE_TIMEOUT_MS="200")
    probe.publish(h.goal_key(), make_goal("g", task_id="t1", recipe="r"), "executor_goal")
    wait_until(lambda: h.state()["store"] == "down", 10, what="store reported down")
    state = h.state()
    assert state["current"]["goal_id"] == "g" and state["next"] == []
    with httpx.Client(base_url=h.url, timeout=5) as c:
        assert c.get("/").status_code == 200 and c.get("/health").json()["status"] == "ok"
    time.sleep(0.1)
    assert h.proc.p.poll() is None
