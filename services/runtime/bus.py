"""Zenoh bus: one session per service, JSON messages through the doors of the contract
(services/runtime/contract.py), validated against schemas/ both ways.

Zenoh callbacks only enqueue (never block, never call Zenoh from inside them); one worker
thread per subscription or queryable parses, validates and runs the handler, so a slow or
failing handler never stalls the Zenoh runtime and a bad message never kills the service.
"""
from __future__ import annotations

import json
import logging
import queue
import threading
import time
from typing import Any, Callable

import zenoh

from . import access, contract, schemas
from .config import RuntimeConfig
from .contract import Door

log = logging.getLogger("bus")

MAX_PAYLOAD = 1 << 20  # bytes; larger messages are refused with an error


class BusError(RuntimeError):
    """A request that got no usable answer."""


class RemoteError(BusError):
    """The peer answered with an error reply."""

    def __init__(self, code: str, reason: str):
        super().__init__(f"{code}: {reason}")
        self.code = code
        self.reason = reason


class NoReply(BusError):
    pass


class RequestError(Exception):
    """Raised by a query handler to answer with an error reply instead of a result."""

    def __init__(self, code: str, reason: str):
        super().__init__(reason)
        self.code = code
        self.reason = reason


def zenoh_config(cfg: RuntimeConfig, identity: str = "") -> zenoh.Config:
    """A session's configuration; a client or peer authenticates as `identity` when it has a
    password (HRC_ZENOH_PASSWORD, else its file in the credentials folder)."""
    zc = zenoh.Config()
    zc.insert_json5("mode", json.dumps(cfg.zenoh_mode))
    zc.insert_json5("scouting/multicast/enabled", "false")
    zc.insert_json5("scouting/gossip/enabled", "false" if cfg.zenoh_mode == "client" else "true")
    connect = cfg.endpoints(cfg.zenoh_connect)
    listen = cfg.endpoints(cfg.zenoh_listen)
    if cfg.zenoh_mode == "router":
        connect = [e for e in connect if e not in listen]
    if connect:
        zc.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        zc.insert_json5("listen/endpoints", json.dumps(listen))
    auth = access.client_auth(cfg.credentials_path, identity, cfg.zenoh_password) if identity else None
    if auth and cfg.zenoh_mode != "router":
        zc.insert_json5("transport/auth/usrpwd", json.dumps(auth))
    return zc


def error_doc(code: str, reason: str, key: str = "") -> dict[str, Any]:
    return {"error": {"code": code, "reason": reason[:2000], "key": key}}


def _encode(message: Any) -> bytes:
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()


class Bus:
    """A service's Zenoh session. Use as a context manager so the session is always closed."""

    def __init__(self, cfg: RuntimeConfig, service: str, wait: float = 0.0, stop: threading.Event | None = None,
                 session: Any = None):
        """The session authenticates as HRC_ZENOH_USER, else as `service` (its identity on the
        bus, services.runtime.access). wait: seconds to keep trying while no router answers (a
        service starting beside its router); 0 fails at once with zenoh.ZError, as does `stop`
        being set meanwhile (a service told to stop while it waits). `session`: an open session
        to use instead of Zenoh's (the in-process transport of the fast tests)."""
        self.cfg = cfg
        self.service = service
        self.identity = cfg.zenoh_user or service
        self._session = session
        deadline = time.monotonic() + wait
        while session is None:
            try:
                self._session = zenoh.open(zenoh_config(cfg, self.identity))
                break
            except zenoh.ZError as exc:
                if time.monotonic() >= deadline or (stop or threading.Event()).wait(0.2):
                    # A router refusing the credentials looks just like no router at all.
                    raise zenoh.ZError(f"{str(exc).split('  at ')[0]} (or the router refused identity "
                                       f"{self.identity!r}: password from HRC_ZENOH_PASSWORD or "
                                       f"{access.password_file(cfg.credentials_path, self.identity)})") from None
        schemas.names()  # compiles every validator now, not while a service's first message waits (~10 ms)
        self._entities: list[Any] = []
        self._queues: list[queue.Queue] = []
        self._threads: list[threading.Thread] = []
        self._closed = False

    # -- lifecycle -----------------------------------------------------------
    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception:  # already gone with the session; nothing to release
                pass
        for q in self._queues:
            q.put(None)
        for t in self._threads:
            t.join(timeout=2)
        self._session.close()

    # -- publish / subscribe (through the doors of services/runtime/contract.py) ----------
    def publish(self, door: Door, message: Any, **fields: str) -> None:
        if door.schema:
            schemas.validate(door.schema, message)
        self._session.put(door.key(self.cfg.cell, **fields), _encode(message))

    def subscribe(self, door: Door, handler: Callable[[str, Any], None],
                  deliver: Callable[[Callable[[Any], None], Any], None] | None = None,
                  cell: str | None = None, **fields: str) -> None:
        """Call handler(key, message) for each valid message on door (a field not given, or
        cell="*", matches any); reject others with a logged reason and an error message on
        hrc/<cell>/errors/<service>. The subscription's own worker thread does this, or, with
        `deliver`, the caller's: deliver(work, item) must only enqueue work(item) for a thread of
        its own (a service with one engine thread saves a thread hand-off per message)."""
        def work(item: tuple[str, bytes]) -> None:
            key, payload = item
            try:
                message = schemas.parse(door.schema, payload, MAX_PAYLOAD)
            except schemas.SchemaError as exc:
                self.reject(key, exc.reason)
                return
            handler(key, message)

        key_expr = door.key(cell or self.cfg.cell, **fields)
        if deliver is not None:
            self._entities.append(self._session.declare_subscriber(
                key_expr, lambda s: deliver(work, (str(s.key_expr), s.payload.to_bytes()))))
            return
        q: queue.Queue = queue.Queue()
        self._entities.append(self._session.declare_subscriber(
            key_expr, lambda s: q.put((str(s.key_expr), s.payload.to_bytes()))))
        self._worker(q, work, f"sub:{key_expr}")

    def reject(self, key: str, reason: str) -> None:
        log.warning("rejected message", extra={"key": key, "reason": reason})
        try:
            self._session.put(contract.ERRORS.key(self.cfg.cell, service=self.service),
                              _encode(error_doc("invalid", reason, key)))
        except zenoh.ZError:
            pass  # session closing; the rejection is logged

    # -- queries -------------------------------------------------------------
    def serve(self, door: Door, handler: Callable[[str, Any], Any], **fields: str) -> None:
        """Answer queries: handler(key, request) returns the reply document; RequestError
        or an invalid request gives an error reply; the queryable keeps serving."""
        q: queue.Queue = queue.Queue()
        key_expr = door.key(self.cfg.cell, **fields)
        qable = self._session.declare_queryable(key_expr, q.put)
        self._entities.append(qable)

        def work(query: zenoh.Query) -> None:
            key = str(query.key_expr)
            try:
                raw = query.payload.to_bytes() if query.payload is not None else b"{}"
                request = schemas.parse(door.schema, raw, MAX_PAYLOAD)
                reply = handler(key, request)
                query.reply(query.key_expr, _encode(reply))
            except schemas.SchemaError as exc:
                log.warning("rejected query", extra={"key": key, "reason": exc.reason})
                query.reply_err(_encode(error_doc("invalid", exc.reason, key)))
            except RequestError as exc:
                query.reply_err(_encode(error_doc(exc.code, exc.reason, key)))
            except Exception as exc:
                log.exception("query handler failed", extra={"key": key})
                query.reply_err(_encode(error_doc("internal", f"{type(exc).__name__}: {exc}", key)))
            finally:
                query.drop()

        self._worker(q, work, f"query:{key_expr}")

    def request(self, door: Door, message: Any, timeout: float | None = None, cell: str | None = None,
                **fields: str) -> Any:
        """Send a query (validated) to this bus's cell (or `cell`) and return the first reply,
        validated against the door's reply schema; RemoteError on an error reply, NoReply when
        nobody answers within timeout (the door's unless given), BusError on a reply that breaks
        the contract."""
        timeout = door.timeout if timeout is None else timeout
        schemas.validate(door.schema, message)
        key = door.key(cell or self.cfg.cell, **fields)
        t0 = time.monotonic()
        replies = self._session.get(key, payload=_encode(message), timeout=timeout)
        for reply in replies:
            if reply.ok is not None:
                try:
                    return schemas.parse(door.reply, reply.ok.payload.to_bytes(), MAX_PAYLOAD)
                except schemas.SchemaError as exc:
                    raise BusError(f"{key} answered outside its contract: {exc.reason}") from None
            raw = reply.err.payload.to_bytes()
            try:
                err = json.loads(raw)["error"]
            except (ValueError, KeyError, TypeError):
                if raw == b"Timeout":  # Zenoh's own reply when the queryable did not answer in time
                    raise NoReply(f"{key} did not answer within {timeout:g} s") from None
                raise RemoteError("error", raw.decode(errors="replace")) from None
            raise RemoteError(err.get("code", "error"), err.get("reason", ""))
        # Also when the query ended early: nobody serves the key, or its server went away meanwhile.
        raise NoReply(f"no reply from {key}: nobody answered ({time.monotonic() - t0:.1f} s of a {timeout:g} s wait)")

    # -- liveliness ----------------------------------------------------------
    def declare_alive(self) -> None:
        self._entities.append(self._session.liveliness().declare_token(
            contract.ALIVE.key(self.cfg.cell, service=self.service)))

    def alive_services(self, timeout: float = 1.0, cell: str | None = None) -> set[str]:
        """The services of this bus's cell (or of `cell`) that are up."""
        found = set()
        for reply in self._session.liveliness().get(contract.ALIVE.key(cell or self.cfg.cell), timeout=timeout):
            if reply.ok is not None:
                found.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
        return found

    # -- internals -----------------------------------------------------------
    def _worker(self, q: queue.Queue, work: Callable[[Any], None], name: str) -> None:
        def loop() -> None:
            while (item := q.get()) is not None:
                try:
                    work(item)
                except Exception:
                    log.exception("handler failed", extra={"worker": name})

        t = threading.Thread(target=loop, name=name, daemon=True)
        t.start()
        self._queues.append(q)
        self._threads.append(t)
