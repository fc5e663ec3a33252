from __future__ import annotations

from fastapi.responses import JSONResponse

from services.runtime import store as st

from ..dependencies import Router, State
from ..models import Health

router = Router(tags=["service"])


@router.get("/health", responses={503: {"model": Health, "description": "the document store is down"}})
def health(state: State) -> Health:
    try:
        state.store.ping()
        return Health(status="ok", store="up", cell=state.cfg.cell)
    except st.StoreUnavailable:
        return JSONResponse({"status": "degraded", "store": "down", "cell": state.cfg.cell}, status_code=503)
