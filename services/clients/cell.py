"""The simulated cell as its callers use it (the API): render. It and the executor are the
only code that knows its door."""
from __future__ import annotations

from typing import Any

from services.runtime import contract
from services.runtime.bus import Bus


class CellClient:
    def __init__(self, bus: Bus, cell: str | None = None):
        self.bus, self.cell = bus, cell  # cell: another cell than the bus's (the API serves any)

    def render(self, width: int, height: int, timeout: float | None = None) -> dict[str, Any]:
        """A picture of the cell as it is now: {content_type, data (base64 PNG)}."""
        return self.bus.request(contract.CELL_RENDER, {"width": width, "height": height}, timeout, cell=self.cell)
