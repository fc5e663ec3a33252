"""The REST API: the collections, the synergy matrix, and requests to the statistics service."""
from __future__ import annotations

import hmac
import uuid
import logging
from contextlib import asynccontextmanager
import base64
import threading
import time
from typing import Any, Literal, Optional

from fastapi import Body, Depends, FastAPI, HTTPException, Path, Query, Request
from fastapi.responses import JSONResponse, Response
from starlette.concurrency import run_in_threadpool

from services.runtime import bus as busmod
from services.runtime import schemas
from services.runtime import store as st
from services.runtime.extjson import to_plain
from services.runtime.synergy_matrix import synergy_matrix

from .config import ApiConfig

log = logging.getLogger("api")


# FastAPI must get a fresh Query per parameter: a shared one is renamed after the first use.
def Cell():  # noqa: N802
    return Query(None, pattern=r"^[A-Za-z0-9_-]{1,64}$", description="cell id (default: the service's HRC_CELL)")


def Name():  # noqa: N802
    return Query(None, min_length=1, max_length=128)


class SynergyCache:
    """A cell's synergy documents, read once and kept until the statistics service announces a
    change: the matrix is read far more often than it changes, and a document-store query per
    request does not scale. After `ttl` (an announcement may be lost) the copy is refreshed in
    the background while requests keep getting the previous one, so no request waits for it."""

    def __init__(self, store: st.Store, ttl: float):
        self.store, self.ttl = store, ttl
        self._docs: dict[str, tuple[float, list[dict[str, Any]]]] = {}
        self._refreshing: set[str] = set()
        self._lock = threading.Lock()
        self._load_lock = threading.Lock()

    def _load(self, cell: str) -> list[dict[str, Any]]:
        t = time.monotonic()
        docs = self.store.find(st.TASK_SYNERGIES, cell=cell,
                               sort=[("agent", 1), ("agent_skill", 1), ("concurrent_agent", 1), ("concurrent_skill", 1)])
        with self._lock:
            self._docs[cell] = (t, docs)
            self._refreshing.discard(cell)
        return docs

    def _refresh(self, cell: str) -> None:
        try:
            self._load(cell)
        except Exception:  # the store is down: keep serving what we have, try again later
            with self._lock:
                self._refreshing.discard(cell)

    def get(self, cell: str) -> list[dict[str, Any]]:
        with self._lock:
            hit = self._docs.get(cell)
            stale = hit is not None and time.monotonic() - hit[0] >= self.ttl
            if stale and cell not in self._refreshing:
                self._refreshing.add(cell)
                threading.Thread(target=self._refresh, args=(cell,), daemon=True).start()
        if hit is not None:
            return hit[1]
        with self._load_lock:  # one first load per cell, not one per waiting request
            with self._lock:
                hit = self._docs.get(cell)
            return hit[1] if hit else self._load(cell)

    def invalidate(self, cell: str) -> None:
        with self._lock:
            self._docs.pop(cell, None)


def create_app(cfg: ApiConfig, with_bus: bool = True) -> FastAPI:
    store = st.Store(cfg)
    synergy_cache = SynergyCache(store, cfg.api_cache_ttl)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        # The store may come up after us; indexes are created by whoever reaches it first.
        try:
            await run_in_threadpool(store.ensure_indexes)
        except st.StoreUnavailable:
            log.warning("store not reachable at start; serving anyway", extra={"url": cfg.mongo_where})
        bus = busmod.Bus(cfg, "api", wait=30.0) if with_bus else None
        app.state.bus = bus
        if bus:
            bus.subscribe("hrc/*/statistics/updated", "statistics_updated",
                          lambda key, msg: synergy_cache.invalidate(key.split("/")[1]))
            bus.declare_alive()
        log.info("ready", extra={"port": cfg.api_port, "cell": cfg.cell})
        try:
            yield
        finally:
            if bus:
                bus.close()
            store.close()

    error = {"content": {"application/json": {"schema": {
        "type": "object", "required": ["detail"], "properties": {"detail": {}}}}}}
    app = FastAPI(title="coworkcell API", version="0.1.0", lifespan=lifespan,
                  description="Task properties, task results, learned durations and synergies of a human-robot cell.",
                  responses={code: {"description": why, **error} for code, why in (
                      (400, "bad request"), (401, "write token missing or wrong"), (404, "not found"),
                      (409, "conflict"), (413, "body too large"), (422, "invalid input"), (502, "a service failed"),
                      (503, "store or service unreachable"))})

    @app.middleware("http")
    async def limit_body(request: Request, call_next):
        length = request.headers.get("content-length")
        if length is not None and (not length.isdigit() or int(length) > cfg.api_max_body):
            return JSONResponse({"detail": f"request body over {cfg.api_max_body} bytes"}, status_code=413)
        return await call_next(request)

    @app.exception_handler(st.StoreUnavailable)
    async def store_down(request: Request, exc: Exception):
        return JSONResponse({"detail": "document store unreachable; retry later"}, status_code=503)

    def writer(request: Request) -> None:
        if not cfg.api_token:
            return
        given = request.headers.get("authorization", "")
        if not hmac.compare_digest(given.encode(), f"Bearer {cfg.api_token}".encode()):
            raise HTTPException(401, "write endpoints need `Authorization: Bearer <HRC_API_TOKEN>`")

    def cell_of(cell: Optional[str]) -> str:
        return cell or cfg.cell

    def checked(schema: str, doc: Any, where: str = "body") -> dict[str, Any]:
        if not isinstance(doc, dict):
            raise HTTPException(422, f"{where}: expected a JSON object")
        try:
            schemas.validate(schema, doc)
        except schemas.SchemaError as exc:
            raise HTTPException(422, f"{where}: {exc.reason}") from None
        return doc

    def plain(docs: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [to_plain(d) for d in docs]

    @app.get("/health", tags=["service"])
    def health() -> dict[str, Any]:
        try:
            store.ping()
            return {"status": "ok", "store": "up", "cell": cfg.cell}
        except st.StoreUnavailable:
            return JSONResponse({"status": "degraded", "store": "down", "cell": cfg.cell}, status_code=503)

    # -- task properties -------------------------------------------------------
    @app.get("/task-properties", tags=["task properties"])
    def list_properties(cell: Optional[str] = Cell(), agent: Optional[str] = Name(),
                        type: Optional[str] = Query(None, max_length=64)) -> list[dict[str, Any]]:
        filt = {k: v for k, v in {"agent": agent, "type": type}.items() if v is not None}
        return plain(store.find(st.TASK_PROPERTIES, filt, cell_of(cell), sort=[("name", 1)]))

    @app.get("/task-properties/{name}", tags=["task properties"])
    def get_property(name: str, cell: Optional[str] = Cell()) -> dict[str, Any]:
        doc = store.get(st.TASK_PROPERTIES, name, cell=cell_of(cell))
        if doc is None:
            raise HTTPException(404, f"no task named {name!r} in cell {cell_of(cell)!r}")
        return to_plain(doc)

    @app.post("/task-properties", status_code=201, tags=["task properties"], dependencies=[Depends(writer)])
    def create_property(doc: dict[str, Any] = Body(...), cell: Optional[str] = Cell()) -> dict[str, Any]:
        doc = checked("task_properties", {k: v for k, v in doc.items() if k != "cell"})
        if store.get(st.TASK_PROPERTIES, doc["name"], cell=cell_of(cell), projection={"_id": 1}):
            raise HTTPException(409, f"task {doc['name']!r} exists; use PUT /task-properties/{doc['name']} to replace it")
        store.upsert(st.TASK_PROPERTIES, doc, cell_of(cell))
        return get_property(doc["name"], cell)

    @app.put("/task-properties/{name}", tags=["task properties"], dependencies=[Depends(writer)])
    def replace_property(name: str, doc: dict[str, Any] = Body(...), cell: Optional[str] = Cell()) -> dict[str, Any]:
        doc = checked("task_properties", {k: v for k, v in doc.items() if k != "cell"})
        if doc["name"] != name:
            raise HTTPException(422, f"body name {doc['name']!r} differs from the path's {name!r}")
        store.upsert(st.TASK_PROPERTIES, doc, cell_of(cell))
        return get_property(name, cell)

    @app.delete("/task-properties/{name}", status_code=204, tags=["task properties"], dependencies=[Depends(writer)])
    def delete_property(name: str, cell: Optional[str] = Cell()) -> None:
        if not store.delete(st.TASK_PROPERTIES, name, cell=cell_of(cell)):
            raise HTTPException(404, f"no task named {name!r} in cell {cell_of(cell)!r}")

    # -- task results ----------------------------------------------------------
    @app.get("/task-results", tags=["task results"])
    def list_results(
        cell: Optional[str] = Cell(), agent: Optional[str] = Name(), name: Optional[str] = Name(),
        recipe: Optional[str] = Query(None, min_length=1, max_length=256),
        outcome: Optional[int] = Query(None, ge=0, le=1, description="1 success, 0 failure"),
        t_from: Optional[float] = Query(None, ge=0, description="t_start >= t_from (epoch s)"),
        t_to: Optional[float] = Query(None, ge=0, description="t_start < t_to (epoch s)"),
        limit: int = Query(100, ge=1, le=1000), offset: int = Query(0, ge=0, le=10_000_000),
        after: Optional[str] = Query(None, min_length=1, max_length=600,
                                     description="the `next` of the previous page: results after it, in _id order"),
    ) -> dict[str, Any]:
        """Stored results, filtered. Pages in `_id` order with `after` (the previous page's `next`;
        no skipping over earlier pages), or in time order with `offset`. On the embedded store
        any filter reads the whole collection; `total` without a filter is the cell's counter."""
        if t_from is not None and t_to is not None and t_to < t_from:
            raise HTTPException(400, "t_to must not be before t_from")
        filt: dict[str, Any] = {k: v for k, v in {"agent": agent, "name": name, "recipe": recipe,
                                                  "outcome": outcome}.items() if v is not None}
        if t_from is not None or t_to is not None:
            filt["t_start"] = {k: v for k, v in (("$gte", t_from), ("$lt", t_to)) if v is not None}
        total = store.count(st.TASK_RESULTS, filt, cell_of(cell)) if filt else store.result_count(cell_of(cell))
        if after is not None:
            items = store.find(st.TASK_RESULTS, {**filt, "_id": {"$gt": after}}, cell_of(cell), sort=[("_id", 1)],
                               limit=limit)
        else:
            items = store.find(st.TASK_RESULTS, filt, cell_of(cell), sort=[("t_start", 1), ("_id", 1)],
                               skip=offset, limit=limit)
        page = {"total": total, "limit": limit, "offset": offset, "items": plain(items)}
        if after is not None or len(items) == limit:
            page["next"] = items[-1]["_id"] if len(items) == limit else None
        return page

    @app.post("/task-results", tags=["task results"], dependencies=[Depends(writer)])
    def add_results(docs: list[Any] = Body(..., max_length=10000), cell: Optional[str] = Cell()) -> dict[str, Any]:
        """Store results in bulk. Each is validated; a result whose idempotency key (or, for
        imports, _id/content) is already stored is reported as a duplicate, not stored again.
        Like imported ones, they reach the statistics by its reconcile pass: only the task
        manager announces stored results on the bus (services.runtime.access)."""
        valid = []
        for i, d in enumerate(docs):
            d = checked("task_result", d, f"item {i}")
            if d["t_end"] < d["t_start"]:
                raise HTTPException(422, f"item {i}: t_end is before t_start")
            valid.append({k: v for k, v in d.items() if k != "cell"})
        inserted, duplicates = store.insert_results(valid, cell_of(cell))
        return {"inserted": len(inserted), "duplicates": duplicates}

    # -- learned statistics -----------------------------------------------------
    @app.get("/task-durations", tags=["statistics"])
    def list_durations(cell: Optional[str] = Cell(), agent: Optional[str] = Name(),
                       name: Optional[str] = Name()) -> list[dict[str, Any]]:
        filt = {k: v for k, v in {"agent": agent, "name": name}.items() if v is not None}
        return plain(store.find(st.TASK_DURATIONS, filt, cell_of(cell), sort=[("agent", 1), ("name", 1)]))

    def synergy_docs(cell, agent, concurrent_agent, agent_skill=None, concurrent_skill=None):
        want = {"agent": agent, "concurrent_agent": concurrent_agent, "agent_skill": agent_skill,
                "concurrent_skill": concurrent_skill}
        return [d for d in synergy_cache.get(cell_of(cell))
                if all(v is None or d.get(k) == v for k, v in want.items())]

    @app.get("/task-synergies", tags=["statistics"])
    def list_synergies(cell: Optional[str] = Cell(), agent: Optional[str] = Name(), concurrent_agent: Optional[str] = Name(),
                       agent_skill: Optional[str] = Name(), concurrent_skill: Optional[str] = Name()) -> list[dict[str, Any]]:
        return plain(synergy_docs(cell, agent, concurrent_agent, agent_skill, concurrent_skill))

    @app.get("/synergy-matrix", tags=["statistics"])
    def get_synergy_matrix(agent: str = Query(..., min_length=1, max_length=128),
                           concurrent_agent: str = Query(..., min_length=1, max_length=128),
                           cell: Optional[str] = Cell()) -> dict[str, Any]:
        """How much each task of `agent` (rows) stretches while `concurrent_agent` does each of
        its tasks (cols); null where the pair was never seen together."""
        if agent == concurrent_agent:
            raise HTTPException(400, "agent and concurrent_agent must differ")
        docs = synergy_docs(cell, agent, concurrent_agent)
        if not docs:
            raise HTTPException(404, f"no synergies for agent {agent!r} with {concurrent_agent!r} in cell {cell_of(cell)!r}")
        return synergy_matrix(docs, agent, concurrent_agent)

    @app.post("/statistics/recompute", tags=["statistics"], dependencies=[Depends(writer)])
    def recompute(request: dict[str, Any] = Body(default_factory=dict)) -> dict[str, Any]:
        """Recompute durations and synergies now (synchronously) with the chosen method."""
        return ask(f"hrc/{cfg.cell}/statistics/recompute", "statistics_request", request, cfg.statistics_timeout,
                   "statistics")

    # -- charts (rendered by the statistics service) --------------------------------------
    @app.get("/charts/{kind}.{fmt}", tags=["statistics"],
             responses={200: {"content": {"image/png": {}, "image/svg+xml": {}}}})
    def chart(kind: Literal["durations", "synergy-heatmap", "synergy-bars", "timeline"],
              fmt: Literal["png", "svg"], agent: Optional[str] = Name(), concurrent_agent: Optional[str] = Name(),
              recipe: Optional[str] = Query(None, min_length=1, max_length=256)) -> Response:
        """Duration box plots (Fig. 4), synergy heatmap of `agent` (Fig. 5), synergy bars (Fig. 6),
        or the timeline of one plan run (`recipe`)."""
        req = {"kind": kind.replace("-", "_"), "format": fmt}
        req.update({k: v for k, v in {"agent": agent, "concurrent_agent": concurrent_agent, "recipe": recipe}.items()
                    if v is not None})
        reply = ask(f"hrc/{cfg.cell}/statistics/chart", "statistics_chart_request", req, 60.0, "statistics")
        return Response(base64.b64decode(reply["data"]), media_type=reply["content_type"])

    @app.get("/cell.png", tags=["cell"], responses={200: {"content": {"image/png": {}}}})
    def cell_picture(width: int = Query(960, ge=64, le=1920), height: int = Query(600, ge=64, le=1080)) -> Response:
        """The simulated cell as it is now (robot, human, cubes, safety zone)."""
        reply = ask(f"hrc/{cfg.cell}/executor/render", "cell_render_request", {"width": width, "height": height},
                    30.0, "executor")
        return Response(base64.b64decode(reply["data"]), media_type=reply["content_type"])

    # -- plan runs (executed by the dispatcher) ----------------------------------------------
    @app.post("/plan-runs", status_code=202, tags=["plan runs"], dependencies=[Depends(writer)])
    def submit_plan(plan: dict[str, Any] = Body(...)) -> dict[str, Any]:
        """Hand a plan to the dispatcher; it is checked (tasks, agents, precedence) before it runs."""
        return ask(f"hrc/{cfg.cell}/dispatcher/plan", "plan", plan, 30.0, "dispatcher")

    @app.get("/plan-runs", tags=["plan runs"])
    def list_plan_runs(cell: Optional[str] = Cell(),
                       status: Optional[Literal["running", "finished", "aborted", "cancelled"]] = Query(None),
                       limit: int = Query(100, ge=1, le=1000), offset: int = Query(0, ge=0, le=10_000_000)) -> list[dict[str, Any]]:
        filt = {"status": status} if status else {}
        docs = store.find(st.PLAN_RUNS, filt, cell_of(cell), sort=[("t_start", -1)], skip=offset, limit=limit,
                          projection={"plan": 0})
        return plain(docs)

    @app.get("/plan-runs/{recipe}", tags=["plan runs"])
    def get_plan_run(recipe: str, cell: Optional[str] = Cell()) -> dict[str, Any]:
        doc = store.get(st.PLAN_RUNS, recipe, cell=cell_of(cell))
        if doc is None:
            raise HTTPException(404, f"no plan run {recipe!r} in cell {cell_of(cell)!r}")
        return to_plain(doc)

    @app.post("/plan-runs/{recipe}/cancel", tags=["plan runs"], dependencies=[Depends(writer)])
    def cancel_plan_run(recipe: str) -> dict[str, Any]:
        return ask(f"hrc/{cfg.cell}/dispatcher/command", "plan_command", {"recipe": recipe, "command": "cancel"},
                   10.0, "dispatcher")

    # -- plans (computed by the planner service, run by the dispatcher) -----------------------
    def plan_id_path():  # a fresh Path per endpoint (see Cell)
        return Path(..., min_length=1, max_length=128, pattern=r"^[A-Za-z0-9_.:-]+$", description="plan id")

    @app.post("/plans", status_code=201, tags=["plans"], dependencies=[Depends(writer)])
    def create_plan(request: dict[str, Any] = Body(..., examples=[{"goal": {"tasks": [
            {"id": "pick_blue_box_1", "name": "pick_blue_box"},
            {"id": "place_blue_box_1", "name": ["place_blue_box_ur5_on_guide", "place_blue_box_human_right_arm"],
             "precedence": ["pick_blue_box_1"]}]}, "mode": "synergy", "time_limit": 5}])) -> dict[str, Any]:
        """Plan a goal with the cell's learned durations and synergies. Body: `goal` (our JSON goal, or the
        authors' goal YAML as a string), `mode` (baseline, synergy, not-neighbouring), `time_limit` (s).
        The plan is stored; dispatch it with `POST /plans/{plan_id}/dispatch`."""
        checked("planner_solve_request", request)
        limit = float(request.get("time_limit", 120.0))
        return ask(f"hrc/{cfg.cell}/planner/solve", "planner_solve_request", request, limit + 30.0, "planner")

    @app.get("/plans/{plan_id}", tags=["plans"])
    def get_plan(plan_id: str = plan_id_path(), cell: Optional[str] = Cell()) -> dict[str, Any]:
        doc = store.get(st.PLANS, plan_id, cell=cell_of(cell))
        if doc is None:
            raise HTTPException(404, f"no plan {plan_id!r} in cell {cell_of(cell)!r}")
        return to_plain(doc)

    @app.post("/plans/{plan_id}/dispatch", status_code=202, tags=["plans"], dependencies=[Depends(writer)])
    def dispatch_plan(plan_id: str = plan_id_path(), options: dict[str, Any] = Body(default_factory=dict)) -> dict[str, Any]:
        """Run a stored plan: it goes to the dispatcher as a new plan run (a fresh recipe unless the body
        names one: `{"recipe": ...}`; `{"replan": false}` keeps the planner from re-planning it)."""
        if not isinstance(options, dict):
            raise HTTPException(422, "body: expected a JSON object")
        unknown = sorted(set(options) - {"recipe", "replan", "policy"})
        if unknown:
            raise HTTPException(422, f"body: unknown field(s) {', '.join(unknown)}; allowed: recipe, replan, policy")
        if "replan" in options and not isinstance(options["replan"], bool):
            raise HTTPException(422, "body: replan must be true or false")
        doc = store.get(st.PLANS, plan_id)
        if doc is None:
            raise HTTPException(404, f"no plan {plan_id!r} in cell {cfg.cell!r}")
        doc = to_plain(doc)
        plan = {k: doc[k] for k in ("tasks", "planner", "policy") if k in doc}
        plan.update(recipe=options.get("recipe") or f"{plan_id}.r{uuid.uuid4().hex[:8]}", cell=cfg.cell, plan_id=plan_id)
        if "policy" in options:
            plan["policy"] = options["policy"]
        if "replan" in options:
            plan["planner"] = {**(plan.get("planner") or {}), "replan": options["replan"]}
        return ask(f"hrc/{cfg.cell}/dispatcher/plan", "plan", plan, 30.0, "dispatcher")

    def ask(key: str, schema: str, request: dict[str, Any], timeout: float, who: str) -> dict[str, Any]:
        """A query to another service (key relative to hrc/<cell>/ or absolute), its error reply
        turned into the matching HTTP status."""
        checked(schema, request)
        bus = app.state.bus
        if bus is None:
            raise HTTPException(503, "no bus in this API instance")
        try:
            return bus.request(key, request, timeout=timeout)
        except busmod.NoReply:
            raise HTTPException(503, f"the {who} service did not answer; is it running?") from None
        except busmod.RemoteError as exc:
            status = {"invalid": 422, "not_found": 404, "conflict": 409, "unavailable": 503}.get(exc.code, 502)
            raise HTTPException(status, f"{who}: {exc.reason}") from None

    return app
