from __future__ import annotations

from pydantic import Field

from services.runtime.config import RuntimeConfig


class StatisticsConfig(RuntimeConfig):
    statistics_method: str = Field("paper", pattern="^(paper|bayes|rate|robust)$",
                                   description="method kept current as results arrive (a recompute request changes it)")
    statistics_outliers: bool = False
    statistics_write_interval: float = Field(0.5, ge=0, description="s at most over which a burst of results is "
                                                                   "coalesced into one write")
    statistics_reconcile: float = Field(10.0, ge=0, description="s between checks of the cell's result counter "
                                                               "(results stored by the API or `hrc import`, which "
                                                               "are not announced, or announcements lost in a "
                                                               "router outage); a check reads one document")
    statistics_schedule: float = Field(0.0, ge=0, description="s between full recomputes from the store (0: off)")
    statistics_cell_model: bool = Field(True, description="keep the cell model (method robust, collection "
                                                          "cell_model) current from every stored result")
    statistics_cell_model_interval: float = Field(2.0, ge=0, description="s at least between two refits of the "
                                                                         "cell model while results stream in (a "
                                                                         "result after a quiet spell is fitted at once)")
