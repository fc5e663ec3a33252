"""One-call batch fit: task results -> task_durations and task_synergies documents."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from services.runtime.synergy_matrix import cell_model_synergies

from .cell_model import METHOD as ROBUST, cell_model_documents
from .durations import compute_durations, duration_arrays
from .rate import rate_documents
from .records import InvalidResultError, ResultTable, load_results
from .synergy import pair_counters, paper_regressions, synergy_documents, table_pairs

METHODS = ("paper", "bayes", "rate", ROBUST)


@dataclass
class FitResult:
    task_durations: list[dict[str, Any]]
    task_synergies: list[dict[str, Any]]
    skipped: list[InvalidResultError] = field(default_factory=list)
    cell_model: list[dict[str, Any]] | None = None  # method robust: one document per task

    def to_dict(self) -> dict[str, list[dict[str, Any]]]:
        out = {"task_durations": self.task_durations, "task_synergies": self.task_synergies}
        if self.cell_model is not None:
            out["cell_model"] = self.cell_model
        return out


def dhat_map(table: ResultTable, means: np.ndarray | None = None) -> dict[tuple[str, str], float]:
    """d̂ per (agent, task) with at least one successful execution."""
    means = duration_arrays(table)["mean"] if means is None else means
    return {table.task_key(c): float(m) for c, m in enumerate(means) if not np.isnan(m)}


def fit(results: ResultTable | Iterable[dict[str, Any]], method: str = "paper", *,
        outliers: bool = False, seed: int = 0, skip_invalid: bool = False,
        bayes_samples: int = 20000) -> FitResult:
    """Durations and synergies of a batch of task results.

    method: "paper" (least squares as the authors), "bayes" (posterior mean/std under the
    authors' prior), "rate" (progress-rate model, relative to working alone) or "robust" (the
    cell model: Bayesian rate model with a contamination likelihood, cell_model.py); with
    "robust", task_synergies are the cell model's and `cell_model` holds its documents.
    outliers: IsolationForest on each regression's target (paper, bayes) or on each execution's
    work at the first fit (rate, robust), flagged rows dropped, then fitted again.
    Raises InvalidResultError for a bad record (unless skip_invalid) and ValueError for a bad
    option.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")
    table = results if isinstance(results, ResultTable) else load_results(results, skip_invalid)
    arrays = duration_arrays(table)
    durations = compute_durations(table, arrays)
    pairs = table_pairs(table)
    counters = pair_counters(table, pairs)
    if method == ROBUST:
        model = cell_model_documents(table, pairs, counters, arrays, outliers=outliers, seed=seed)
        return FitResult(durations, cell_model_synergies(model), list(table.skipped), model)
    if method == "rate":
        synergies = rate_documents(table, pairs, counters, outliers=outliers, seed=seed)
    else:
        stats = paper_regressions(table, pairs, outliers=outliers, seed=seed)
        synergies = synergy_documents(stats, dhat_map(table, arrays["mean"]), counters, method=method, seed=seed,
                                      bayes_samples=bayes_samples)
    return FitResult(durations, synergies, list(table.skipped))
