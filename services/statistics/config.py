from __future__ import annotations

from pydantic import Field

from services.runtime.config import RuntimeConfig


class StatisticsConfig(RuntimeConfig):
    statistics_method: str = Field("paper", pattern="^(paper|bayes|rate)$",
                                   description="method kept current as results arrive (a recompute request changes it)")
    statistics_outliers: bool = False
    statistics_write_interval: float = Field(0.5, ge=0, description="s over which collection writes are coalesced")
    statistics_reconcile: float = Field(10.0, ge=0, description="s between checks of the cell's result counter "
                                                               "(results stored by the API or `hrc import`, which "
                                                               "are not announced, or announcements lost in a "
                                                               "router outage); a check reads one document")
    statistics_schedule: float = Field(0.0, ge=0, description="s between full recomputes from the store (0: off)")
