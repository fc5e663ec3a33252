from __future__ import annotations

from pydantic import Field

from services.runtime.config import RuntimeConfig


class TaskManagerConfig(RuntimeConfig):
    tm_properties_refresh: float = Field(5.0, gt=0, description="s between reloads of the task properties")
    tm_outbox_retry: float = Field(0.5, gt=0, description="s between attempts to store journaled results while the store is down")
    tm_store_interval: float = Field(0.02, ge=0, description="s at least between two store writes of results "
                                                             "(what arrives meanwhile joins the next batch)")
