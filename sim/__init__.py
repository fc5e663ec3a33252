"""pybullet simulation of the ETFA human-robot workcell (UR5e on a linear axis + kinematic human).

Entry point: `Cell` (see sim/cell.py); geometry and behaviour in sim/cell.yaml."""

from .cell import Cell
from .config import DEFAULT_CONFIG_PATH, CellConfig, load_config
from .errors import (
    ConfigError,
    NoFreeSlotError,
    NothingToWaitForError,
    RenderUnavailableError,
    SimError,
    TaskNotAllowedError,
    UndeterminedAgentError,
    UnknownAgentError,
    UnknownTaskError,
)
from .safety import ZONE_GREEN, ZONE_ORANGE, ZONE_RED
from .tasks import STATUS_BUSY, STATUS_IDLE, STATUS_UNDETERMINED, TaskEvent, TaskHandle, TaskSpec

__all__ = [
    "Cell", "TaskEvent", "TaskHandle", "TaskSpec", "CellConfig", "load_config", "DEFAULT_CONFIG_PATH",
    "SimError", "ConfigError", "UnknownAgentError", "UnknownTaskError", "TaskNotAllowedError",
    "NoFreeSlotError", "UndeterminedAgentError", "NothingToWaitForError", "RenderUnavailableError",
    "ZONE_GREEN", "ZONE_ORANGE", "ZONE_RED", "STATUS_BUSY", "STATUS_IDLE", "STATUS_UNDETERMINED",
]
