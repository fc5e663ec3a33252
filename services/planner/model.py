"""The learned duration model the planner uses: expected durations d̂ and synergies s.

Inputs are collection documents (mongoexport files or store query results):

* durations: ``{agent, name, expected_duration, ...}`` -> d̂(agent, name);
* synergies: ``{agent, agent_skill, concurrent_agent, concurrent_skill, synergy}`` (the authors' field
  ``dynamic_risk`` is accepted) = how much ``agent``'s task ``agent_skill`` stretches while
  ``concurrent_agent`` does ``concurrent_skill``.

Planning semantics (the "rate" reading of eq. 7/12, used by both the evaluator and the solver):
while another agent runs task j, task i progresses at rate 1/s_ij; while no other agent works it
progresses at rate 1. Task i ends when its progress reaches d̂_i. Equivalently its duration is

    d_i = d̂_i + Σ_j (1 - 1/s_ij) · o_ij            (o_ij = absolute overlap time with task j)

which is linear in the overlaps, and equals eq. 7, d_i = d̂_i Σ_j s_ij δ_ij + d̂_i δ_idle, when δ is the
fraction of the task's *progress* made alongside j (not of its wall time).

A pair with no synergy document (never seen together) or a null synergy plans as s = 1 (no effect).
Synergies below ``MIN_SYNERGY`` (least squares can give one negative value on the authors' data)
are raised to it, and the change is recorded in ``CellModel.warnings``.

Two sources (``CellModel.source``, from ``info``):

* ``cell_model`` (the default, ``from_cell_model``): the statistics' cell model (method robust),
  whose nominal duration is the duration when working alone and whose s is relative to it, exactly
  the law above. It also carries the posterior (``TaskPosterior``), from which ``prediction.py``
  gives a plan's mean makespan and an interval for one run.
* ``paper`` (``from_documents``): task_durations and task_synergies as the authors compute them.
  Planned with the rate law this is an approximation: d̂ is the mean over all the contexts the
  task was seen in (slowdowns included) and s is relative to that mean, so the law counts the
  average slowdown once in d̂ and again through s, while s < 1 (a task faster than its own average,
  e.g. the robot while the human works far away) reads as a speed-up that does not exist.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from services.runtime.collections.cell_model import unpack_floats
from services.runtime.extjson import ExtJsonError, read_documents

from .errors import PlanningError

MIN_SYNERGY = 0.1
SYNERGY_FIELDS = ("synergy", "dynamic_risk")

SynergyKey = tuple[str, str, str, str]  # (agent, agent_skill, concurrent_agent, concurrent_skill)


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or value is None:
        return None
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _quantiles(values: Any, shape: tuple[int, ...], what: str, agent: str, name: str) -> np.ndarray:
    """Residual quantiles (s: a list, or pack_floats' string) as an array of `shape`, each last-axis row
    increasing."""
    try:
        q = (unpack_floats(values) if isinstance(values, str) else np.asarray(values, dtype=float)).reshape(shape)
    except (TypeError, ValueError):
        raise PlanningError(f"cell model ({agent}, {name}): {what} must hold one number per residual_offsets and "
                            "quantile of residuals") from None
    if not np.isfinite(q).all() or (np.diff(q, axis=-1) < 0).any():
        raise PlanningError(f"cell model ({agent}, {name}): {what} must be increasing quantiles")
    return q


def _context_residuals(doc: Mapping[str, Any], syn: list[Mapping[str, Any]], agent: str, name: str
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The document's residual_offsets, residuals, residuals_alone and its synergies'
    residuals_by_offset as (columns, offsets, quantiles); None for a document without them (a fit of
    before they were kept: the prediction draws the narrow noise instead)."""
    overall = doc.get("residuals")
    if not overall:
        return None
    overall = _quantiles(overall, (-1,), "residuals", agent, name)
    try:
        grid = np.asarray(doc.get("residual_offsets") or [], dtype=float)
        valid = grid.ndim == 1 and np.isfinite(grid).all() and (np.diff(grid) > 0).all() and bool(grid.size or not syn)
    except (TypeError, ValueError):
        valid = False
    if not valid:
        raise PlanningError(f"cell model ({agent}, {name}): residual_offsets must be increasing numbers")
    alone = _quantiles(doc.get("residuals_alone"), overall.shape, "residuals_alone", agent, name)
    by_offset = np.empty((len(syn), grid.size, overall.size))
    for c, x in enumerate(syn):
        by_offset[c] = _quantiles(x.get("residuals_by_offset"), by_offset.shape[1:], "residuals_by_offset", agent, name)
    return grid, overall, alone, by_offset


@dataclass
class TaskPosterior:
    """One task's posterior from the cell model: (log W, log s_1..p) ~ N(mean, cov) jointly; one
    execution's work is W plus a residual drawn from the quantiles of the learning rows' residuals in
    its context (`residual_quantiles`); without them (an older document) W + N(0, spread²) and the
    time the others cost it varies by loss_cv."""

    columns: list[tuple[str, str]]   # (concurrent agent, concurrent task) of each s, in order
    mean: np.ndarray                 # log W, then per column its s (or its four phase pairs' s), in log
    cov: np.ndarray
    spread: float = 0.0
    loss_cv: float = 0.0
    residual_offsets: np.ndarray | None = None      # s: the other task's start minus this one's
    residuals: np.ndarray | None = None             # quantiles of all the rows' residuals (s)
    residuals_alone: np.ndarray | None = None       # of their time while the others are idle
    residuals_by_offset: np.ndarray | None = None   # (columns, offsets, quantiles): beside that task there

    def residual_quantiles(self, beside: list[tuple[int, float, float]], unknown: float = 0.0
                           ) -> tuple[np.ndarray, np.ndarray]:
        """The contexts of one execution as (quantiles (k, levels), weights (k,), summing to 1), given
        what runs beside it: (column, offset of that task's start from this one's, fraction of this
        one's time they overlap) per concurrent task the model has a column for, and the fraction
        beside tasks it has none for (`unknown`: all the rows' residuals); the rest of its time is
        alone."""
        assert self.residuals is not None and self.residuals_by_offset is not None
        grid = self.residual_offsets
        rows, weights = [], []
        for col, offset, fraction in beside:   # linear between the two offsets around it, the end one beyond
            x = min(max(offset, grid[0]), grid[-1])
            i = int(np.clip(np.searchsorted(grid, x), 1, grid.size - 1)) if grid.size > 1 else 0
            t = (x - grid[i - 1]) / (grid[i] - grid[i - 1]) if grid.size > 1 else 1.0
            table = self.residuals_by_offset[col]
            rows.append((1.0 - t) * table[i - 1] + t * table[i])
            weights.append(fraction)
        rows += [self.residuals, self.residuals_alone]
        weights += [unknown, max(0.0, 1.0 - sum(weights) - unknown)]
        w = np.asarray(weights)   # sums to 1 or more: alone takes what the others leave
        return np.asarray(rows), w / w.sum()


@dataclass
class CellModel:
    durations: dict[tuple[str, str], float]
    synergies: dict[SynergyKey, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    phases: dict[SynergyKey, tuple[float, float, float, float]] = field(default_factory=dict)  # s by phase pair
    phase_split: dict[tuple[str, str], float] = field(default_factory=dict)  # s from a task's start to its 2nd phase
    expected: dict[tuple[str, str], float] = field(default_factory=dict)  # the paper's d̂ beside a cell model
    posterior: dict[tuple[str, str], TaskPosterior] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)  # what the plan report says of the model: source, results

    @classmethod
    def from_documents(cls, duration_docs: Iterable[Mapping[str, Any]],
                       synergy_docs: Iterable[Mapping[str, Any]] = ()) -> "CellModel":
        durations: dict[tuple[str, str], float] = {}
        for k, doc in enumerate(duration_docs):
            agent, name = doc.get("agent"), doc.get("name")
            if not isinstance(agent, str) or not isinstance(name, str) or not agent or not name:
                raise PlanningError(f"durations document {k}: needs string 'agent' and 'name'")
            d = _number(doc.get("expected_duration"))
            if d is None or d <= 0:
                raise PlanningError(f"durations ({agent}, {name}): expected_duration must be a positive number, "
                                    f"got {doc.get('expected_duration')!r}")
            if (agent, name) in durations:
                raise PlanningError(f"durations ({agent}, {name}): defined twice")
            durations[(agent, name)] = d
        synergies: dict[SynergyKey, float] = {}
        warnings: list[str] = []
        for k, doc in enumerate(synergy_docs):
            key = tuple(doc.get(f) for f in ("agent", "agent_skill", "concurrent_agent", "concurrent_skill"))
            if not all(isinstance(x, str) and x for x in key):
                raise PlanningError(f"synergies document {k}: needs string agent, agent_skill, "
                                    f"concurrent_agent, concurrent_skill")
            if key[0] == key[2]:
                raise PlanningError(f"synergies document {k}: agent and concurrent_agent are both {key[0]!r}")
            present = [f for f in SYNERGY_FIELDS if f in doc]
            if not present:
                raise PlanningError(f"synergies {key}: no 'synergy' (or 'dynamic_risk') field")
            raw = doc[present[0]]
            if raw is None:  # a pair without a coefficient: no effect for planning
                continue
            s = _number(raw)
            if s is None:
                raise PlanningError(f"synergies {key}: synergy must be a number or null, got {raw!r}")
            if key in synergies:
                raise PlanningError(f"synergies {key}: defined twice")
            if s < MIN_SYNERGY:
                warnings.append(f"synergy {key} = {s:.3f} raised to {MIN_SYNERGY} for planning")
                s = MIN_SYNERGY
            synergies[key] = s  # type: ignore[index]
        return cls(durations=durations, synergies=synergies, warnings=warnings)

    @classmethod
    def from_files(cls, durations_path: str | Path, synergies_path: str | Path | None = None) -> "CellModel":
        try:
            dur = read_documents(durations_path)
            syn = read_documents(synergies_path) if synergies_path is not None else []
        except ExtJsonError as exc:
            raise PlanningError(str(exc)) from None
        if not dur:
            raise PlanningError(f"{durations_path}: no duration documents")
        return cls.from_documents(dur, syn)

    @classmethod
    def from_cell_model(cls, docs: Iterable[Mapping[str, Any]],
                        duration_docs: Iterable[Mapping[str, Any]] = ()) -> "CellModel":
        """From cell_model documents (schemas/cell_model.schema.json); tasks without a nominal
        duration (no successful execution yet) are left out. duration_docs (task_durations, optional)
        give d̂ for plans that ignore coupling (``coupling_blind``)."""
        durations: dict[tuple[str, str], float] = {}
        synergy_docs: list[dict[str, Any]] = []
        posterior: dict[tuple[str, str], TaskPosterior] = {}
        phases: dict[SynergyKey, tuple[float, float, float, float]] = {}
        split: dict[tuple[str, str], float] = {}
        results = 0
        for k, doc in enumerate(docs):
            agent, name = doc.get("agent"), doc.get("name")
            if not isinstance(agent, str) or not isinstance(name, str) or not agent or not name:
                raise PlanningError(f"cell model document {k}: needs string 'agent' and 'name'")
            results = max(results, int(doc.get("results") or 0))
            w = _number(doc.get("nominal"))
            if w is None:
                continue
            if w <= 0:
                raise PlanningError(f"cell model ({agent}, {name}): nominal must be positive, got {w!r}")
            durations[(agent, name)] = w
            syn = doc.get("synergies") or []
            h = _number(doc.get("phase_split"))
            with_phases = h is not None and all(isinstance(x.get("phases"), list) and len(x["phases"]) == 4 for x in syn)
            if with_phases:
                split[(agent, name)] = h
                for x in syn:
                    cells = [_number(v) for v in x["phases"]]
                    if any(v is None or v <= 0 for v in cells):
                        raise PlanningError(f"cell model ({agent}, {name}): phases must be positive numbers")
                    phases[(agent, name, x.get("concurrent_agent"), x.get("concurrent_skill"))] = \
                        tuple(max(MIN_SYNERGY, v) for v in cells)
            synergy_docs += [{"agent": agent, "agent_skill": name, "concurrent_agent": s.get("concurrent_agent"),
                              "concurrent_skill": s.get("concurrent_skill"), "synergy": s.get("synergy")} for s in syn]
            post = doc.get("posterior")
            if isinstance(post, Mapping):
                try:
                    mean = np.asarray(post.get("mean"), dtype=float)
                    cov = np.asarray(post.get("cov"), dtype=float)
                except (TypeError, ValueError):
                    raise PlanningError(f"cell model ({agent}, {name}): posterior mean and cov must be numbers") from None
                per = 4 if with_phases else 1
                if mean.shape != (per * len(syn) + 1,) or cov.shape != (mean.size ** 2,) or not np.isfinite(cov).all():
                    raise PlanningError(f"cell model ({agent}, {name}): posterior does not match its synergies")
                cov = cov.reshape(mean.size, mean.size)
                context = _context_residuals(doc, syn, agent, name)
                grid, overall, alone, by_offset = context if context is not None else (None,) * 4
                posterior[(agent, name)] = TaskPosterior(
                    columns=[(s["concurrent_agent"], s["concurrent_skill"]) for s in syn], mean=mean, cov=cov,
                    spread=float(doc.get("spread") or 0.0), loss_cv=float(doc.get("loss_cv") or 0.0),
                    residual_offsets=grid, residuals=overall, residuals_alone=alone, residuals_by_offset=by_offset)
        if not durations:
            raise PlanningError("the cell model has no task with a nominal duration yet")
        model = cls.from_documents([{"agent": a, "name": n, "expected_duration": d} for (a, n), d in durations.items()],
                                   synergy_docs)
        model.posterior, model.phases, model.phase_split = posterior, phases, split
        for d in duration_docs:
            value = _number(d.get("expected_duration"))
            if value is not None and value > 0 and isinstance(d.get("agent"), str) and isinstance(d.get("name"), str):
                model.expected[(d["agent"], d["name"])] = value
        model.info = {"source": "cell_model", "results": results}
        return model

    @classmethod
    def from_cell_model_file(cls, path: str | Path) -> "CellModel":
        """A cell_model export (JSON array or lines) or the output of `hrc stats fit --method robust`."""
        import json

        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except OSError as exc:
            raise PlanningError(f"{path}: {exc.strerror or exc}") from None
        except ValueError:
            data = None
        if isinstance(data, dict):
            if not isinstance(data.get("cell_model"), list):
                raise PlanningError(f"{path}: no 'cell_model' list (fit with `hrc stats fit --method robust`)")
            return cls.from_cell_model(data["cell_model"], data.get("task_durations") or ())
        try:
            return cls.from_cell_model(read_documents(path))
        except ExtJsonError as exc:
            raise PlanningError(str(exc)) from None

    def without_synergies(self) -> "CellModel":
        return CellModel(durations=dict(self.durations), synergies={}, warnings=list(self.warnings),
                         info=dict(self.info))

    def coupling_blind(self) -> "CellModel":
        """What a plan that ignores coupling goes by: d̂ (the mean over all contexts) where known, else the
        durations; synergies are kept for the not-neighbouring pairs (they do not enter the durations)."""
        if not self.expected:
            return self
        return CellModel(durations={k: self.expected.get(k, d) for k, d in self.durations.items()},
                         synergies=dict(self.synergies), warnings=list(self.warnings), info=dict(self.info))

    def phases_of(self, agent: str, name: str, other_agent: str, other_name: str) -> tuple[float, float, float, float]:
        """s by phase pair (this task before/after its split x the other's), its s in all four without phases."""
        cells = self.phases.get((agent, name, other_agent, other_name))
        return cells if cells is not None else (self.synergy(agent, name, other_agent, other_name),) * 4

    @property
    def source(self) -> str:
        return self.info.get("source", "paper")

    def expected_duration(self, agent: str, name: str) -> float | None:
        return self.durations.get((agent, name))

    def synergy(self, agent: str, name: str, other_agent: str, other_name: str) -> float:
        """s: stretch of ``agent``'s ``name`` while ``other_agent`` does ``other_name`` (1.0 if unknown)."""
        return self.synergies.get((agent, name, other_agent, other_name), 1.0)

    def slowdown(self, agent: str, name: str, other_agent: str, other_name: str) -> float:
        """1 - 1/s: extra seconds of ``name`` per second of overlap with ``other_name``."""
        return 1.0 - 1.0 / self.synergy(agent, name, other_agent, other_name)


def not_neighbouring_pairs(model: CellModel, threshold: float = 1.2) -> list[tuple[str, str]]:
    """Task-name pairs whose synergy (either direction) reaches ``threshold``: pairs to keep apart."""
    pairs = set()
    for (a, name, b, other), s in model.synergies.items():
        if s >= threshold:
            pairs.add(tuple(sorted((name, other))))
    return sorted(pairs)  # type: ignore[arg-type]
