"""The validated bus on a real router: bad messages are rejected with a reason and an error
notice, bad queries get an error reply, and the service goes on serving. Each session is one
of the identities of services.runtime.access, allowed what it does here."""
from __future__ import annotations

import json
import queue
import time

import pytest
import zenoh

from services.runtime.bus import Bus, NoReply, RemoteError, RequestError
from services.runtime import schemas
from harness import wait_until

GOOD_CMD = {"recipe": "run-1", "command": "status"}


def test_subscriber_rejects_bad_messages_and_keeps_serving(cfg):
    got: queue.Queue = queue.Queue()
    with Bus(cfg, "planner") as svc, Bus(cfg, "dispatcher") as peer, Bus(cfg, "operator") as watcher:
        errors: queue.Queue = queue.Queue()
        watcher._session.declare_subscriber(peer.key("errors", "planner"), lambda s: errors.put(s.payload.to_bytes()))
        svc.subscribe(svc.key("plan", "*", "event"), "plan_event", lambda key, msg: got.put((key, msg)))
        ok = {"recipe": "run-1", "event": "started", "t": 1.0}
        key = peer.key("plan", "run-1", "event")
        wait_until(lambda: (peer.publish(key, ok), not got.empty())[1], 5, what="subscription up")
        time.sleep(0.3)
        while not got.empty():  # the probe may have been delivered more than once
            got.get()
        for bad in (b"not json", b"[1,2", b'{"recipe": 5}', json.dumps({**ok, "event": "exploded"}).encode(),
                    json.dumps({**ok, "unknown": 1}).encode(), b"\xff\xfe", b"x" * (2 << 20)):
            # Blocking, not the default drop: a 2 MiB put was sometimes dropped on a loaded machine.
            peer._session.put(key, bad, congestion_control=zenoh.CongestionControl.BLOCK)
        reasons = [json.loads(errors.get(timeout=5))["error"] for _ in range(7)]
        assert all(r["code"] == "invalid" and r["reason"] and r["key"] == key for r in reasons)
        assert any("not valid JSON" in r["reason"] for r in reasons)
        assert any("exceeds" in r["reason"] for r in reasons)
        peer.publish(key, {**ok, "event": "finished"})
        assert got.get(timeout=5)[1]["event"] == "finished"
        assert got.empty()


def test_queryable_answers_errors_and_keeps_serving(cfg):
    def handler(key, req):
        if req["recipe"] == "boom":
            raise RuntimeError("handler bug")
        if req["recipe"] == "missing":
            raise RequestError("not_found", "no such plan run")
        return {"recipe": req["recipe"], "accepted": True}

    with Bus(cfg, "dispatcher") as svc, Bus(cfg, "operator") as peer:
        svc.serve(svc.key("dispatcher", "command"), "plan_command", handler)
        key = peer.key("dispatcher", "command")
        wait_until(lambda: _answers(peer, key), 5, what="queryable up")
        for payload, code in [(b"{oops", "invalid"), (b'{"recipe": "r"}', "invalid"),
                              (json.dumps({"recipe": "r", "command": "explode"}).encode(), "invalid")]:
            reply = next(iter(peer._session.get(key, payload=payload, timeout=5)))
            assert reply.err is not None
            err = json.loads(reply.err.payload.to_bytes())
            schemas.validate("error_reply", err)
            assert err["error"]["code"] == code
        with pytest.raises(RemoteError) as exc:
            peer.request(key, {"recipe": "missing", "command": "status"})
        assert exc.value.code == "not_found"
        with pytest.raises(RemoteError) as exc:
            peer.request(key, {"recipe": "boom", "command": "status"})
        assert exc.value.code == "internal" and "handler bug" in exc.value.reason
        assert peer.request(key, GOOD_CMD) == {"recipe": "run-1", "accepted": True}


def _answers(bus, key):
    try:
        bus.request(key, GOOD_CMD, timeout=0.5)
        return True
    except NoReply:
        return False


def test_request_without_server_is_noreply(cfg):
    with Bus(cfg, "operator") as peer:
        with pytest.raises(NoReply):
            peer.request(peer.key("nobody", "here"), {}, timeout=0.3)


def test_liveliness_token_follows_the_session(cfg):
    with Bus(cfg, "operator") as watcher:
        with Bus(cfg, "planner") as a:
            a.declare_alive()
            wait_until(lambda: "planner" in watcher.alive_services(0.5), 5, what="token visible")
        wait_until(lambda: "planner" not in watcher.alive_services(0.5), 5, what="token gone after close")


def test_outgoing_messages_are_checked_too(cfg):
    with Bus(cfg, "dispatcher") as svc:
        with pytest.raises(schemas.SchemaError):
            svc.publish(svc.key("plan", "r", "event"), {"recipe": "r"}, "plan_event")
