"""The statistics service as its callers use it (the API, the command line, the experiment
commands): recompute and chart. It and the service are the only code that knows its doors."""
from __future__ import annotations

from typing import Any

from services.runtime import contract
from services.runtime.bus import Bus


class StatisticsClient:
    def __init__(self, bus: Bus, cell: str | None = None):
        self.bus, self.cell = bus, cell  # cell: another cell than the bus's (the API serves any)

    def recompute(self, request: dict[str, Any] | None = None, timeout: float | None = None) -> dict[str, Any]:
        """Refit from the stored results (statistics_request: method, outliers, …)."""
        return self.bus.request(contract.STATISTICS_RECOMPUTE, request or {}, timeout, cell=self.cell)

    def chart(self, request: dict[str, Any], timeout: float | None = None) -> dict[str, Any]:
        """A chart: {content_type, data (base64)}."""
        return self.bus.request(contract.STATISTICS_CHART, request, timeout, cell=self.cell)
