from __future__ import annotations

import time

from pydantic import Field

from services.runtime.config import RuntimeConfig


class ExecutorConfig(RuntimeConfig):
    executor_robot: str = Field("ur5_on_guide", description="the robot agent served on executor/<robot>/…")
    executor_human: str = Field("human_right_arm",
                                description="the simulated human served on sim/<human>/… ('' for none)")
    sim_seed: int = 0
    sim_epoch: float = Field(default_factory=time.time, description="epoch of sim time 0 in result stamps")
    sim_config: str = Field("", description="cell geometry file (default sim/cell.yaml)")
    sim_speed: float = Field(0.0, ge=0, description="sim seconds per wall second (0: as fast as the CPU allows)")
    sim_decide_timeout: float = Field(10.0, gt=0, description="wall s to wait for a decision about an agent "
                                                             "whose task ended before taking it as idle")
