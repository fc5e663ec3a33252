"""What the routes depend on: the store, the caches, the cell a request is about, the
write token, and the bus to the services a request is forwarded to (FastAPI dependencies)."""
from __future__ import annotations

import hmac
from dataclasses import dataclass
from typing import Annotated, Any, Callable, Optional

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from services.clients import CellClient, DispatcherClient, PlannerClient, StatisticsClient
from services.runtime import bus as busmod
from services.runtime import schemas
from services.runtime import store as st

from .config import ApiConfig
from .models import COMMON
from .synergy_cache import SynergyCache


@dataclass
class ApiState:
    """Held by the app (app.state.api) for its lifetime; the bus is opened by the lifespan."""
    cfg: ApiConfig
    store: st.Store
    synergies: SynergyCache
    cell_model: SynergyCache
    bus: Optional[busmod.Bus] = None

    def statistics_updated(self, key: str, msg: dict[str, Any]) -> None:
        """hrc/<cell>/statistics/updated: that cell's synergies and cell model are read again."""
        cell = key.split("/")[1]
        self.synergies.invalidate(cell)
        self.cell_model.invalidate(cell)


def api_state(request: Request) -> ApiState:
    return request.app.state.api


def _store(state: Annotated[ApiState, Depends(api_state)]) -> st.Store:
    return state.store


def _cell(state: Annotated[ApiState, Depends(api_state)],
          cell: Annotated[Optional[str], Query(pattern=COMMON["cell"]["pattern"],
                                               description="cell id (default: the service's HRC_CELL)")] = None) -> str:
    return cell or state.cfg.cell


Store = Annotated[st.Store, Depends(_store)]
Cell = Annotated[str, Depends(_cell)]  # every route reads `?cell=` through this, and acts on that cell only
State = Annotated[ApiState, Depends(api_state)]
NameFilter = Annotated[Optional[str], Query(min_length=1, max_length=128)]  # agent or task to filter by

_bearer = HTTPBearer(auto_error=False, description="HRC_API_TOKEN; needed by write endpoints when it is set")


def _writer(state: State, credentials: Annotated[Optional[HTTPAuthorizationCredentials], Depends(_bearer)]) -> None:
    token = state.cfg.api_token
    if not token:
        return
    given = credentials.credentials if credentials and credentials.scheme.lower() == "bearer" else ""
    if not hmac.compare_digest(given.encode(), token.encode()):
        raise HTTPException(401, "write endpoints need `Authorization: Bearer <HRC_API_TOKEN>`")


WRITER = [Depends(_writer)]


class Router(APIRouter):
    """Responses show what is stored: a field the document lacks is left out, not filled with
    its model's default."""

    def add_api_route(self, path: str, endpoint: Any, **kwargs: Any) -> None:
        kwargs["response_model_exclude_unset"] = True
        super().add_api_route(path, endpoint, **kwargs)


# A dispatcher, planner or statistics error reply as the matching HTTP status.
_REMOTE_STATUS = {"invalid": 422, "not_found": 404, "conflict": 409, "unavailable": 503}
_CLIENTS = {"dispatcher": DispatcherClient, "planner": PlannerClient, "statistics": StatisticsClient,
            "executor": CellClient}


class Services:
    """The other services of the request's cell, through their clients (services/clients): an
    invalid request becomes a 422 and an error reply the matching HTTP status."""

    def __init__(self, bus: Optional[busmod.Bus], cell: str):
        self.bus, self.cell = bus, cell

    def ask(self, who: str, call: Callable[[Any], dict[str, Any]]) -> dict[str, Any]:
        """call(the client of service `who` for this cell)."""
        if self.bus is None:
            raise HTTPException(503, "no bus in this API instance")
        try:
            return call(_CLIENTS[who](self.bus, cell=self.cell))
        except schemas.SchemaError as exc:
            raise HTTPException(422, f"body: {exc.reason}") from None
        except busmod.NoReply:
            if not self.bus.alive_services(1.0, cell=self.cell):  # the API's own cell always has the API
                raise HTTPException(404, f"no cell {self.cell!r} on the bus: none of its services runs") from None
            raise HTTPException(503, f"the {who} service did not answer; is it running?") from None
        except busmod.RemoteError as exc:
            raise HTTPException(_REMOTE_STATUS.get(exc.code, 502), f"{who}: {exc.reason}") from None
        except busmod.BusError as exc:
            raise HTTPException(502, f"{who}: {exc}") from None


def _services(state: State, cell: Cell) -> Services:
    return Services(state.bus, cell)


Forward = Annotated[Services, Depends(_services)]


def found(doc: Optional[dict[str, Any]], what: str, cell: str) -> dict[str, Any]:
    """The document, or a 404 naming what is missing where."""
    if doc is None:
        raise HTTPException(404, f"no {what} in cell {cell!r}")
    return doc
