from __future__ import annotations

from pydantic import Field

from services.runtime.config import RuntimeConfig


class TaskManagerConfig(RuntimeConfig):
    tm_properties_refresh: float = Field(5.0, gt=0, description="s between reloads of the task properties")
    tm_outbox_retry: float = Field(0.5, gt=0, description="s between attempts to store journaled results while the store is down")
