"""The validated bus on a real router: bad messages are rejected with a reason and an error
notice, bad queries get an error reply, and the service goes on serving. Each session is one
of the identities of services.runtime.access, allowed what it does here."""
from __future__ import annotations

import json
import queue
import time

import pytest
import zenoh

from services.runtime.bus import Bus, BusError, NoReply, RemoteError, RequestError
from services.runtime import contract, schemas
from harness import wait_until

PLAN = contract.DISPATCHER_PLAN
GOOD_PLAN = {"recipe": "run-1", "tasks": [{"id": "t1", "name": "pick", "agent": "ur5"}]}


def test_subscriber_rejects_bad_messages_and_keeps_serving(cfg):
    got: queue.Queue = queue.Queue()
    with Bus(cfg, "planner") as svc, Bus(cfg, "dispatcher") as peer, Bus(cfg, "operator") as watcher:
        errors: queue.Queue = queue.Queue()
        watcher._session.declare_subscriber(contract.ERRORS.key(cfg.cell, service="planner"),
                                            lambda s: errors.put(s.payload.to_bytes()))
        svc.subscribe(contract.PLAN_EVENT, lambda key, msg: got.put((key, msg)))
        ok = {"recipe": "run-1", "event": "started", "t": 1.0}
        key = contract.PLAN_EVENT.key(cfg.cell, recipe="run-1")
        wait_until(lambda: (peer.publish(contract.PLAN_EVENT, ok, recipe="run-1"), not got.empty())[1], 5,
                   what="subscription up")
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
        peer.publish(contract.PLAN_EVENT, {**ok, "event": "finished"}, recipe="run-1")
        assert got.get(timeout=5)[1]["event"] == "finished"
        assert got.empty()


def test_queryable_answers_errors_and_keeps_serving(cfg):
    def handler(key, req):
        if req["recipe"] == "boom":
            raise RuntimeError("handler bug")
        if req["recipe"] == "missing":
            raise RequestError("not_found", "no such plan run")
        if req["recipe"] == "sloppy":
            return {"recipe": "sloppy", "accepted": "yes"}
        return {"recipe": req["recipe"], "accepted": True}

    with Bus(cfg, "dispatcher") as svc, Bus(cfg, "operator") as peer:
        svc.serve(PLAN, handler)
        key = PLAN.key(cfg.cell)
        wait_until(lambda: _answers(peer), 5, what="queryable up")
        for payload, code in [(b"{oops", "invalid"), (b'{"recipe": "r"}', "invalid"),
                              (json.dumps({**GOOD_PLAN, "tasks": "many"}).encode(), "invalid")]:
            reply = next(iter(peer._session.get(key, payload=payload, timeout=5)))
            assert reply.err is not None
            err = json.loads(reply.err.payload.to_bytes())
            schemas.validate("error_reply", err)
            assert err["error"]["code"] == code
        with pytest.raises(RemoteError) as exc:
            peer.request(PLAN, {**GOOD_PLAN, "recipe": "missing"})
        assert exc.value.code == "not_found"
        with pytest.raises(RemoteError) as exc:
            peer.request(PLAN, {**GOOD_PLAN, "recipe": "boom"})
        assert exc.value.code == "internal" and "handler bug" in exc.value.reason
        with pytest.raises(BusError, match="outside its contract"):  # replies are checked by the caller
            peer.request(PLAN, {**GOOD_PLAN, "recipe": "sloppy"})
        with pytest.raises(schemas.SchemaError):  # and requests before they are sent
            peer.request(PLAN, {"recipe": "r"})
        assert peer.request(PLAN, GOOD_PLAN) == {"recipe": "run-1", "accepted": True}


def _answers(bus):
    try:
        bus.request(PLAN, GOOD_PLAN, timeout=0.5)
        return True
    except NoReply:
        return False


def test_request_without_server_is_noreply(cfg):
    with Bus(cfg, "operator") as peer:
        with pytest.raises(NoReply):
            peer.request(contract.DISPATCHER_PLAN, GOOD_PLAN, timeout=0.3)
        t0 = time.monotonic()
        with pytest.raises(NoReply, match="nobody answered"):  # at once, not after the timeout
            peer.request(contract.DISPATCHER_PLAN, GOOD_PLAN, timeout=30)
        assert time.monotonic() - t0 < 15


def test_liveliness_token_follows_the_session(cfg):
    with Bus(cfg, "operator") as watcher:
        with Bus(cfg, "planner") as a:
            a.declare_alive()
            wait_until(lambda: "planner" in watcher.alive_services(0.5), 5, what="token visible")
        wait_until(lambda: "planner" not in watcher.alive_services(0.5), 5, what="token gone after close")


def test_outgoing_messages_are_checked_too(cfg):
    with Bus(cfg, "dispatcher") as svc:
        with pytest.raises(schemas.SchemaError):
            svc.publish(contract.PLAN_EVENT, {"recipe": "r"}, recipe="r")
