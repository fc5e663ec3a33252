"""An in-process transport for services.runtime.bus.Bus: the fast state-machine tests run the
dispatcher, the task manager and executors in one process, on the real Bus code (its schemas
both ways, its worker threads, its error replies) without a Zenoh router.

    net = LocalNetwork()
    bus = net.bus(cfg, "dispatcher")    # a Bus whose session is this network's

Like Zenoh, a put reaches every subscriber whose key-expression matches (`*` one chunk, `**` any),
on the network's own delivery thread, in order; a query goes to the first matching queryable and
waits for its reply up to its timeout.
"""
from __future__ import annotations

import queue
import threading
from dataclasses import dataclass, field
from typing import Any, Callable

from services.runtime.bus import Bus


def matches(pattern: str, key: str) -> bool:
    """A key-expression (`*` one chunk, `**` any number) matching a concrete key."""
    return _match(pattern.split("/"), key.split("/"))


def _match(p: list[str], k: list[str]) -> bool:
    if not p:
        return not k
    if p[0] == "**":
        return any(_match(p[1:], k[i:]) for i in range(len(k) + 1))
    return bool(k) and p[0] in ("*", k[0]) and _match(p[1:], k[1:])


class _Bytes:
    def __init__(self, data: bytes):
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


@dataclass
class _Sample:
    key_expr: str
    payload: _Bytes


@dataclass
class _Reply:
    ok: _Sample | None = None
    err: _Sample | None = None


class _Query:
    def __init__(self, key: str, payload: bytes | None):
        self.key_expr = key
        self.payload = _Bytes(payload) if payload is not None else None
        self.replies: queue.Queue = queue.Queue()

    def reply(self, key: str, payload: bytes) -> None:
        self.replies.put(_Reply(ok=_Sample(str(key), _Bytes(payload))))

    def reply_err(self, payload: bytes) -> None:
        self.replies.put(_Reply(err=_Sample(self.key_expr, _Bytes(payload))))

    def drop(self) -> None:
        pass


@dataclass
class _Entity:
    table: list
    pattern: str
    callback: Callable[[Any], None] | None = None

    def undeclare(self) -> None:
        if self in self.table:
            self.table.remove(self)


@dataclass
class LocalNetwork:
    subscribers: list = field(default_factory=list)
    queryables: list = field(default_factory=list)
    tokens: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self._deliveries: queue.Queue = queue.Queue()
        threading.Thread(target=self._deliver, name="local-network", daemon=True).start()

    def bus(self, cfg, service: str) -> Bus:
        return Bus(cfg, service, session=_Session(self))

    def _deliver(self) -> None:
        while True:
            key, payload = self._deliveries.get()
            for sub in list(self.subscribers):
                if matches(sub.pattern, key):
                    sub.callback(_Sample(key, _Bytes(payload)))


class _Liveliness:
    def __init__(self, net: LocalNetwork):
        self.net = net

    def declare_token(self, key: str) -> _Entity:
        token = _Entity(self.net.tokens, key)
        self.net.tokens.append(token)
        return token

    def get(self, pattern: str, timeout: float = 1.0) -> list[_Reply]:
        return [_Reply(ok=_Sample(t.pattern, _Bytes(b""))) for t in list(self.net.tokens) if matches(pattern, t.pattern)]


class _Session:
    def __init__(self, net: LocalNetwork):
        self.net = net

    def put(self, key: str, payload: bytes, **_: Any) -> None:
        self.net._deliveries.put((key, payload))

    def declare_subscriber(self, pattern: str, callback) -> _Entity:
        sub = _Entity(self.net.subscribers, pattern, callback)
        self.net.subscribers.append(sub)
        return sub

    def declare_queryable(self, pattern: str, callback) -> _Entity:
        qable = _Entity(self.net.queryables, pattern, callback)
        self.net.queryables.append(qable)
        return qable

    def get(self, key: str, payload: bytes | None = None, timeout: float = 10.0) -> list[_Reply]:
        target = next((q for q in list(self.net.queryables) if matches(q.pattern, key)), None)
        if target is None:
            return []
        query = _Query(key, payload)
        target.callback(query)
        try:
            return [query.replies.get(timeout=timeout)]
        except queue.Empty:
            return [_Reply(err=_Sample(key, _Bytes(b"Timeout")))]

    def liveliness(self) -> _Liveliness:
        return _Liveliness(self.net)

    def close(self) -> None:
        pass
