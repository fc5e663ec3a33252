"""The HMI web service: the operator page, its JSON endpoints and live event stream,
and the executor protocol on the bus for the human agent."""
from __future__ import annotations

import asyncio
import logging
import threading
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import Depends, FastAPI, HTTPException, Request
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field, field_validator
from starlette.concurrency import run_in_threadpool

from services.runtime import bus as busmod
from services.runtime import contract
from services.runtime import store as st
from services.runtime.access import hmi_identity

from .auth import Auth, cookie_name, load_secret
from .config import HmiConfig
from .durable import StateFile
from .events import Broadcaster
from .executor import Conflict, HumanExecutor
from .nexttasks import NextTasksRefresher

log = logging.getLogger("hmi")

STATIC = Path(__file__).resolve().parent / "static"
TICK_S = 0.2
SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'; base-uri 'none'; "
                               "form-action 'self'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "X-Frame-Options": "DENY",
}


class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class LoginBody(_Body):
    pin: str = Field(..., min_length=1, max_length=256)


class DoneBody(_Body):
    goal_id: str = Field(..., min_length=1, max_length=512)


class ProblemBody(_Body):
    goal_id: str = Field(..., min_length=1, max_length=512)
    reason: str = Field(..., min_length=1, max_length=500)

    @field_validator("reason")
    @classmethod
    def _not_blank(cls, v: str) -> str:
        v = v.strip()
        if not v:
            raise ValueError("the reason must not be blank")
        return v


def data_paths(cfg: HmiConfig) -> tuple[Path, Path]:
    base = Path(cfg.data_dir) / "hmi"
    return base / f"{cfg.cell}-{cfg.hmi_agent}.json", base / "session.key"


def create_app(cfg: HmiConfig) -> FastAPI:
    state_path, key_path = data_paths(cfg)
    cookie = cookie_name(cfg.hmi_agent)
    broadcaster = Broadcaster()
    auth = Auth(cfg.hmi_pin, load_secret(key_path), cfg.hmi_session_hours * 3600, cfg.hmi_login_attempts)
    store = st.Store(cfg, timeout_ms=cfg.hmi_store_timeout_ms)
    executor = HumanExecutor(cfg, StateFile(state_path))
    refresher = NextTasksRefresher(executor, store, cfg.hmi_refresh_s)
    executor.on_view = broadcaster.notify
    executor.on_change = lambda: (broadcaster.notify(), refresher.poke())

    stop_timer = threading.Event()

    def timer() -> None:
        while not stop_timer.wait(TICK_S):
            try:
                executor.tick()
            except Exception:
                log.exception("timer tick failed")

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        broadcaster.bind(asyncio.get_running_loop())
        bus = busmod.Bus(cfg, hmi_identity(cfg.hmi_agent), wait=30.0)  # the router may be restarting, as for every service
        app.state.bus = bus

        me = cfg.hmi_agent
        bus.subscribe(contract.HMI_EVENT, executor.on_hmi_event, agent=me)
        bus.subscribe(contract.PLAN_EVENT, refresher.poke)
        if executor.simulation:
            bus.subscribe(contract.SIM_PROGRESS, executor.on_sim_progress, agent=me)
            bus.subscribe(contract.SIM_RESULT, executor.on_sim_result, agent=me)
        executor.attach(bus)
        refresher.start()
        ticker = threading.Thread(target=timer, name="hmi-timer", daemon=True)
        ticker.start()
        bus.declare_alive()
        log.info("ready", extra={"port": cfg.hmi_port, "cell": cfg.cell, "agent": cfg.hmi_agent,
                                 "mode": cfg.hmi_mode, "state_file": str(state_path)})
        try:
            yield
        finally:
            broadcaster.close()
            stop_timer.set()
            refresher.stop()
            ticker.join(timeout=2)
            bus.close()
            store.close()

    app = FastAPI(title="coworkcell HMI", version="0.1.0", lifespan=lifespan,
                  description=f"Operator page and executor of the human agent {cfg.hmi_agent!r}.")
    app.state.broadcaster = broadcaster
    app.state.executor = executor

    @app.middleware("http")
    async def guard(request: Request, call_next):
        length = request.headers.get("content-length")
        if length is not None and not length.isdigit():
            return JSONResponse({"detail": "Content-Length is not a number"}, status_code=400)
        if length is not None and int(length) > cfg.hmi_max_body:
            return JSONResponse({"detail": f"request body over {cfg.hmi_max_body} bytes"}, status_code=413)
        response = await call_next(request)
        for name, value in SECURITY_HEADERS.items():
            response.headers.setdefault(name, value)
        if request.url.path.startswith("/api/") or request.url.path == "/events":
            response.headers.setdefault("Cache-Control", "no-store")
        return response

    def client_of(request: Request) -> str:
        return request.client.host if request.client else "?"

    def operator(request: Request) -> None:
        if not auth.authorized(request.cookies.get(cookie), request.headers.get("authorization")):
            raise HTTPException(401, "operator PIN required: log in at / or send `Authorization: Bearer <token>`")

    @app.get("/health", tags=["service"])
    def health() -> dict[str, Any]:
        return {"status": "ok", "agent": cfg.hmi_agent, "cell": cfg.cell, "mode": cfg.hmi_mode}

    @app.get("/", include_in_schema=False)
    def page() -> FileResponse:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.post("/api/login", tags=["operator"])
    async def login(body: LoginBody, request: Request) -> JSONResponse:
        """Exchange the PIN for a session (HttpOnly cookie, and the same token in the body
        for `Authorization: Bearer`)."""
        client = client_of(request)
        if not auth.required:
            return JSONResponse({"token": None, "expires": None, "auth_required": False})
        wait = auth.retry_after(client)
        if wait:
            raise HTTPException(429, f"too many wrong PINs; try again in {int(wait) + 1} s",
                                headers={"Retry-After": str(int(wait) + 1)})
        if not auth.pin_ok(body.pin):
            auth.failed(client)
            await asyncio.sleep(0.3)  # slows guessing without blocking other requests
            raise HTTPException(401, "wrong PIN")
        auth.succeeded(client)
        token, expires = auth.issue()
        response = JSONResponse({"token": token, "expires": expires, "auth_required": True})
        response.set_cookie(cookie, token, max_age=int(cfg.hmi_session_hours * 3600), httponly=True,
                            samesite="strict", secure=request.url.scheme == "https", path="/")
        return response

    @app.post("/api/logout", tags=["operator"])
    def logout() -> Response:
        response = JSONResponse({"logged_out": True})
        response.delete_cookie(cookie, path="/", httponly=True, samesite="strict")
        return response

    @app.get("/api/state", tags=["operator"], dependencies=[Depends(operator)])
    def state() -> dict[str, Any]:
        """Current task, next tasks, last finished task and the server's clock."""
        return executor.snapshot()

    def end(action, *args) -> dict[str, Any]:
        try:
            return {"result": action(*args)}
        except Conflict as exc:
            raise HTTPException(409, str(exc)) from None

    @app.post("/api/done", tags=["operator"], dependencies=[Depends(operator)])
    async def done(body: DoneBody) -> dict[str, Any]:
        """The operator finished the current task (outcome 1, t_end now)."""
        return await run_in_threadpool(end, executor.done, body.goal_id)

    @app.post("/api/problem", tags=["operator"], dependencies=[Depends(operator)])
    async def problem(body: ProblemBody) -> dict[str, Any]:
        """The operator could not finish the current task (outcome 0 with the reason)."""
        return await run_in_threadpool(end, executor.problem, body.goal_id, body.reason)

    @app.get("/events", tags=["operator"], dependencies=[Depends(operator)])
    def events() -> StreamingResponse:
        """Server-sent events: `state` (the /api/state document) on every change."""
        return StreamingResponse(broadcaster.stream(executor.snapshot), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    return app
