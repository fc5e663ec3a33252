"""The statistics service: keeps task_durations and task_synergies current as results are
stored (incremental normal equations), recomputes on request, and renders charts.

Results arrive on hrc/<cell>/results/stored; a result is counted once by its idempotency key.
Incremental updates serve `paper` and `bayes` without outlier removal; for `rate` or with
outlier removal each change triggers a (coalesced) batch refit of the results held in memory.

The service holds the fields it fits of every result of its cell in memory, so nothing it does
per result, per chart or per check reads the results collection. Reading them all (a scan of the
collection on the embedded store, streamed) happens at start, on an explicit recompute, and when
the cell's result counter shows results it never heard of (an announcement lost).

The cell model (method robust, collection `cell_model`, what the planner plans with) is refitted
from those results, warm-started from the last fit, after a change but at most once per
HRC_STATISTICS_CELL_MODEL_INTERVAL while results stream in (a refit costs far more CPU than the
incremental update, and shares the machine with the cell); only the documents that changed are written.
At start, on a recompute request and whenever the results have grown by half since the last such fit,
it is fitted from scratch.
"""
from __future__ import annotations

import base64
import logging
import random
import threading
import time
from typing import Any

from services.runtime import clock, contract
from services.runtime import store as st
from services.runtime.bus import Bus, RequestError
from services.runtime.collections import cell_model as stored_cell_model, task_durations, task_results, task_synergies
from services.runtime.synergy_matrix import cell_model_synergies

from . import IncrementalFit, InvalidResultError, ResultTable, fit
from .cell_model import METHOD as ROBUST, cell_model_documents, fit_tasks
from .durations import duration_arrays
from .synergy import pair_counters, table_pairs

log = logging.getLogger("statistics")
COLD_REFIT_GROWTH = 1.5   # the cell model is refitted from scratch when the results have grown this much

CHART_TYPES = {"png": "image/png", "svg": "image/svg+xml"}
FIT_FIELDS = ("name", "agent", "outcome", "recipe", "t_start", "t_end")
RESULT_FIELDS = ("_id", "idempotency_key", *FIT_FIELDS)
QUIET = 0.1  # s without a new result that ends a burst (see _coalesce)


class StatisticsService:
    def __init__(self, cfg, bus: Bus, store: st.Store):
        self.cfg, self.bus, self.store = cfg, bus, store
        self.method, self.outliers = cfg.statistics_method, cfg.statistics_outliers
        self._lock = threading.RLock()
        self._inc = IncrementalFit()
        self._seen: dict[str, dict[str, Any]] = {}  # idempotency key -> the result's FIT_FIELDS
        self._model_fits: dict = {}  # (agent, task) -> the last cell-model fit (warm start)
        self._model_fitted_at = -float("inf")  # monotonic time of the last cell-model refit
        self._model_results = 0                # results it saw
        self._model_cold_results = 0           # results of the last fit from scratch
        self._during_rebuild: list[dict[str, Any]] | None = None  # results announced while rebuilding
        self._written: dict[str, dict[tuple, dict[str, Any]]] = {}  # what the last write left in the store
        self._write_lock = threading.Lock()  # the writer loop and a recompute request both write
        self._dirty = threading.Event()
        self._stop = threading.Event()
        self._writer = threading.Thread(target=self._write_loop, name="writer", daemon=True)
        self._convergence: tuple[tuple, dict[str, Any]] | None = None  # (results counted, reference), curves

    @property
    def incremental(self) -> bool:
        return self.method in ("paper", "bayes") and not self.outliers

    def start(self) -> None:
        b = self.bus
        b.subscribe(contract.RESULTS_STORED, lambda k, m: self.on_result(m["result"]))
        b.serve(contract.STATISTICS_RECOMPUTE, lambda k, r: self.recompute(r))
        b.serve(contract.STATISTICS_CHART, lambda k, r: self.chart(r))
        threading.Thread(target=self._rebuild_when_store_up, name="rebuild", daemon=True).start()
        self._writer.start()

    def stop(self) -> None:
        self._stop.set()
        self._dirty.set()
        self._writer.join(timeout=3)

    # -- state --------------------------------------------------------------------
    def _results(self) -> list[dict[str, Any]]:
        """Every result of the cell, in time order, from memory."""
        with self._lock:
            docs = list(self._seen.values())
        return sorted(docs, key=lambda d: d["t_start"])

    def _rebuild_when_store_up(self) -> None:
        while not self._stop.is_set():
            try:
                self.rebuild()
                return
            except st.StoreUnavailable:
                log.warning("store unreachable; statistics will be rebuilt when it is back")
                self._stop.wait(1.0)

    def rebuild(self) -> int:
        """Incremental state from every stored result of the cell (a streamed scan: at start, on
        recompute, after a lost announcement). Results announced meanwhile are kept aside and
        added after, so none is missed."""
        with self._lock:
            self._during_rebuild = []
        try:
            inc, seen = IncrementalFit(), {}
            for d in task_results.scan(self.store, RESULT_FIELDS):
                self._add(inc, seen, d)
        except BaseException:
            with self._lock:
                self._during_rebuild = None
            raise
        with self._lock:
            for d in self._during_rebuild:
                self._add(inc, seen, d)
            self._inc, self._seen, self._during_rebuild = inc, seen, None
        self._dirty.set()
        return len(seen)

    def _add(self, inc: IncrementalFit, seen: dict[str, dict[str, Any]], doc: dict[str, Any]) -> bool:
        key = doc.get("idempotency_key") or str(doc.get("_id"))
        if key in seen:
            return False
        fields = {k: doc.get(k) for k in FIT_FIELDS}
        try:
            inc.add(fields)
        except InvalidResultError as exc:
            log.warning("result skipped", extra={"key": key, "reason": exc.reason})
            return False
        seen[key] = fields
        return True

    def on_result(self, doc: dict[str, Any]) -> None:
        with self._lock:
            if self._during_rebuild is not None:
                self._during_rebuild.append(doc)
                return
            if not self._add(self._inc, self._seen, doc):
                return
        self._dirty.set()

    # -- writing the collections ----------------------------------------------------------
    def _cell_model(self, force: bool = False) -> list[dict[str, Any]] | None:
        """The cell model of every result counted so far (warm-started from the last fit); None when it
        is off, there are no results, or the last refit was too recent (a later write is then scheduled)."""
        with self._lock:
            results = list(self._seen.values())
        n = len(results)
        if not n or not (self.cfg.statistics_cell_model or self.method == ROBUST):
            return None
        wait = self._model_fitted_at + self.cfg.statistics_cell_model_interval - time.monotonic()
        if not force and wait > 0:
            if n != self._model_results:
                timer = threading.Timer(wait, self._dirty.set)
                timer.daemon = True
                timer.start()
            return None
        self._model_fitted_at, self._model_results = time.monotonic(), n
        table = ResultTable.from_arrays(*([r[k] for r in results] for k in ("agent", "name", "recipe", "t_start", "t_end")),
                                        [bool(r["outcome"]) for r in results])
        pairs = table_pairs(table)
        outliers = self.outliers and self.method == ROBUST
        # warm from the last fit, but from scratch once the results have grown by COLD_REFIT_GROWTH since the
        # last such fit: a warm refit follows the mode it started in (amortised: a geometric series of fits)
        cold = not self._model_fits or n >= COLD_REFIT_GROWTH * self._model_cold_results
        fits = fit_tasks(table, pairs, outliers=outliers, warm={} if cold else self._model_fits)
        if cold:
            self._model_cold_results = n
        self._model_fits = {table.task_key(c): f for c, f in fits.items()}
        docs = cell_model_documents(table, pairs, pair_counters(table, pairs), duration_arrays(table),
                                    outliers=outliers, fits=fits)
        now = clock.now()
        return [{**d, "results": n, "updated": now} for d in docs]

    def _compute(self, model: list[dict[str, Any]] | None) -> tuple[list[dict], list[dict], int]:
        if self.method == ROBUST and model is not None:
            with self._lock:
                return self._inc.durations(), cell_model_synergies(model), len(self._seen)
        if self.incremental:
            with self._lock:
                return self._inc.durations(), self._inc.synergies(self.method), len(self._seen)
        docs = self._results()
        res = fit(docs, self.method, outliers=self.outliers, skip_invalid=True)
        return res.task_durations, res.task_synergies, len(docs)

    def _write(self, force: bool = False) -> dict[str, Any]:
        with self._write_lock:
            return self._write_locked(force)

    def _write_locked(self, force: bool = False) -> dict[str, Any]:
        t0 = time.perf_counter()
        model = self._cell_model(force or self.method == ROBUST)  # robust task_synergies are the cell model's
        durations, synergies, n = self._compute(model)
        written = [(task_durations, durations), (task_synergies, synergies)]
        if model is not None:
            written.append((stored_cell_model, model))
        try:
            for coll, docs in written:
                self._written[coll.NAME] = coll.replace_all(self.store, docs, previous=self._written.get(coll.NAME))
        except st.StoreUnavailable:
            self._written.clear()  # unknown what reached the store: compare with it in full next time
            raise
        self.bus.publish(contract.STATISTICS_UPDATED, {"method": self.method, "results": n, "t": clock.now()})
        reply = {"method": self.method, "outliers": self.outliers, "results": n, "durations": len(durations),
                 "synergies": len(synergies), "elapsed": round(time.perf_counter() - t0, 4)}
        if model is not None:
            reply["cell_model"] = len(model)
        return reply

    def _coalesce(self) -> None:
        """Wait out a burst of results (a task manager's batch arrives within milliseconds): until
        none came for QUIET s, at most `statistics_write_interval` s. A result after a quiet spell
        is in the store's statistics a QUIET later, not a whole interval later."""
        deadline = time.monotonic() + self.cfg.statistics_write_interval
        while True:
            with self._lock:
                counted = len(self._seen)
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self._stop.wait(min(QUIET, remaining)):
                return
            with self._lock:
                if len(self._seen) == counted:
                    return

    def _write_loop(self) -> None:
        last_full = last_check = time.monotonic()
        behind: int | None = None  # stored results at the last check, when more than were counted
        # A random offset keeps the cells of one process from checking all at once.
        check_every = self.cfg.statistics_reconcile * random.uniform(0.75, 1.25)
        while not self._stop.is_set():
            periods = [p for p in (self.cfg.statistics_schedule, self.cfg.statistics_reconcile) if p]
            self._dirty.wait(min(periods) if periods else None)
            if self._stop.is_set():
                return
            self._coalesce()
            now = time.monotonic()
            try:
                if self.cfg.statistics_schedule and now - last_full >= self.cfg.statistics_schedule:
                    last_full = now
                    self.rebuild()
                elif self.cfg.statistics_reconcile and now - last_check >= check_every:
                    last_check, check_every = now, self.cfg.statistics_reconcile
                    with self._lock:
                        counted = len(self._seen)
                    stored = task_results.count(self.store)  # the cell's counter: no count of the collection
                    # Results stored a moment ago may still be on their way here: only results that
                    # were stored one whole period ago and are still not counted (an announcement
                    # lost) mean a rebuild. The counter never runs ahead of the store (it can fall
                    # short, see task_results.insert), so a rebuild always catches up with it.
                    if behind is not None and counted < behind:
                        log.info("stored results not announced here; rebuilding",
                                 extra={"stored": stored, "counted": counted})
                        self.rebuild()
                        behind = None
                    else:
                        behind = stored if stored > counted else None
                if not self._dirty.is_set():
                    continue
                self._dirty.clear()
                with self._lock:
                    learned = len(self._seen)
                if learned:  # never replace imported statistics with an empty fit
                    self._write()
            except st.StoreUnavailable:
                log.warning("store unreachable; statistics will be written when it is back")
                self._dirty.set()
                self._stop.wait(1.0)

    # -- queries -----------------------------------------------------------------------------
    def recompute(self, req: dict[str, Any]) -> dict[str, Any]:
        method, outliers = req.get("method", "paper"), req.get("outliers", False)
        try:
            self.rebuild()
            with self._lock:
                self.method, self.outliers = method, outliers
                self._model_fits = {}  # so the refit below is from scratch (see _cell_model)
            self._written.clear()  # a recompute on request compares with the store in full
            return self._write(force=True)
        except st.StoreUnavailable:
            raise RequestError("unavailable", "document store unreachable") from None

    def chart(self, req: dict[str, Any]) -> dict[str, Any]:
        from . import charts  # matplotlib is loaded on the first chart only

        kind, fmt = req["kind"], req.get("format", "png")
        try:
            if kind == "convergence":
                from .convergence import convergence

                with self._lock:
                    key = (len(self._seen), req.get("reference"))
                if self._convergence is None or self._convergence[0] != key:  # a dozen refits per campaign
                    results = self._results()
                    if not results:
                        raise RequestError("not_found", "no task results in this cell yet")
                    self._convergence = (key, convergence(results, req.get("reference")))
                data = charts.convergence_chart(self._convergence[1], fmt)
            elif kind in ("durations", "timeline"):
                results = self._results()
                if not results:
                    raise RequestError("not_found", "no task results in this cell yet")
                if kind == "durations":
                    data = charts.durations_chart(results, fmt)
                else:
                    if "recipe" not in req:
                        raise RequestError("invalid", "a timeline needs `recipe`")
                    data = charts.timeline_chart(results, req["recipe"], fmt)
            else:
                docs = task_synergies.find(self.store)
                if not docs:
                    raise RequestError("not_found", "no synergies in this cell yet")
                if kind == "synergy_bars":
                    data = charts.synergy_bars(docs, fmt)
                else:
                    if "agent" not in req:
                        raise RequestError("invalid", "a heatmap needs `agent`")
                    data = charts.synergy_heatmap(docs, req["agent"], req.get("concurrent_agent"), fmt=fmt)
        except ValueError as exc:  # unknown recipe, agent without coefficients
            raise RequestError("not_found", str(exc)) from None
        except st.StoreUnavailable:
            raise RequestError("unavailable", "document store unreachable") from None
        return {"content_type": CHART_TYPES[fmt], "data": base64.b64encode(data).decode()}
