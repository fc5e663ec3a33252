"""Statistics library: task durations and synergy coefficients from task results.

Batch:        fit(results, method="paper"|"bayes"|"rate", outliers=False) -> FitResult
Incremental:  IncrementalFit().add(result); .durations(); .synergies("paper"|"bayes")
Matrix:       synergy_matrix(synergy_docs, agent, concurrent_agent)
Fig. 5:       fig5_violations(robot_matrix): the paper's finding, checked
Synthetic:    random_cell(...), simulate(cell, n_recipes) (rate-process ground truth)
Charts:       services.statistics.charts (matplotlib, imported on demand)
No database or bus access here: the service wires this library to the store and to Zenoh.
"""
from .durations import compute_durations
from .estimate import METHODS, FitResult, fit
from .fig5 import FIG5_FINDING, WHITE_LIMIT, fig5_violations
from .incremental import IncrementalFit
from services.runtime.synergy_matrix import agent_pairs, synergy_matrix, synergy_value
from .records import PSEUDO_TASKS, InvalidResultError, ResultTable, check_result, load_results
from .synthetic import SyntheticCell, random_cell, simulate

__all__ = [
    "FIG5_FINDING", "METHODS", "WHITE_LIMIT", "FitResult", "IncrementalFit", "InvalidResultError", "PSEUDO_TASKS", "ResultTable",
    "SyntheticCell", "agent_pairs", "check_result", "compute_durations", "fig5_violations", "fit", "load_results",
    "random_cell", "simulate", "synergy_matrix", "synergy_value",
]
