"""How to talk to each service: one client per service, over the doors of the contract
(services/runtime/contract.py). The command line, the API, the planner, the experiment
commands, the benchmarks and the tests use these; no key is built anywhere else."""
from .cell import CellClient
from .dispatcher import TERMINAL, DispatcherClient, RunFailed
from .planner import PlannerClient
from .statistics import StatisticsClient

__all__ = ["CellClient", "DispatcherClient", "PlannerClient", "RunFailed", "StatisticsClient", "TERMINAL"]
