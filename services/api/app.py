"""The REST API: the collections, the synergy matrix, and requests to the other services.
create_app composes the routers (routers/); /docs and /redoc are served from files in the
fastapi-offline package, so they work on a cell network without internet."""
from __future__ import annotations

import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from fastapi_offline import FastAPIOffline
from starlette.concurrency import run_in_threadpool

from services.runtime import bus as busmod
from services.runtime import contract
from services.runtime import store as st
from services.runtime.collections import cell_model, task_synergies

from .config import ApiConfig
from .dependencies import ApiState
from .models import Error
from .routers import ROUTERS
from .synergy_cache import SynergyCache

log = logging.getLogger("api")

# The docs pages may load only what this API serves: ReDoc's bundle asks cdn.redoc.ly for its logo
# (an <img> that hides itself when refused), and a cell network has no internet anyway.
DOCS_CSP = ("default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; "
            "img-src 'self' data:; worker-src 'self' blob:; connect-src 'self'")
DOCS_PAGES = ("/docs", "/redoc")
ERRORS = {400: "bad request", 401: "write token missing or wrong", 404: "not found", 409: "conflict",
          413: "body too large", 422: "invalid input", 502: "a service failed", 503: "store or service unreachable"}


def create_app(cfg: ApiConfig, with_bus: bool = True) -> FastAPI:
    store = st.Store(cfg)
    state = ApiState(cfg, store, SynergyCache(lambda cell: task_synergies.find(store, cell), cfg.api_cache_ttl),
                     SynergyCache(lambda cell: cell_model.find(store, cell), cfg.api_cache_ttl))

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        # The store may come up after us; indexes are created by whoever reaches it first.
        try:
            await run_in_threadpool(store.ensure_indexes)
        except st.StoreUnavailable:
            log.warning("store not reachable at start; serving anyway", extra={"url": cfg.mongo_where})
        state.bus = busmod.Bus(cfg, "api", wait=30.0) if with_bus else None
        if state.bus:
            state.bus.subscribe(contract.STATISTICS_UPDATED, state.statistics_updated, cell="*")
            state.bus.declare_alive()
        log.info("ready", extra={"port": cfg.api_port, "cell": cfg.cell})
        try:
            yield
        finally:
            if state.bus:
                state.bus.close()
            store.close()

    app = FastAPIOffline(title="coworkcell API", version="0.1.0", lifespan=lifespan,
                         description="Task properties, task results, learned durations and synergies of a "
                                     "human-robot cell; plans and plan runs.",
                         responses={code: {"description": why, "model": Error} for code, why in ERRORS.items()})
    app.state.api = state
    for router in ROUTERS:
        app.include_router(router)

    @app.middleware("http")
    async def limit_body(request: Request, call_next):
        length = request.headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > cfg.api_max_body):
            return JSONResponse({"detail": f"request body over {cfg.api_max_body} bytes"}, status_code=413)
        return await call_next(request)

    @app.middleware("http")
    async def docs_sources(request: Request, call_next):
        response = await call_next(request)
        if request.url.path in DOCS_PAGES:
            response.headers["Content-Security-Policy"] = DOCS_CSP
        return response

    @app.exception_handler(st.StoreUnavailable)
    async def store_down(request: Request, exc: Exception):
        return JSONResponse({"detail": "document store unreachable; retry later"}, status_code=503)

    return app
