"""Pictures rendered by other services: the statistics' charts and the simulated cell."""
from __future__ import annotations

import base64
from typing import Annotated, Literal, Optional

from fastapi import Query
from fastapi.responses import Response

from ..dependencies import Forward, NameFilter, Router

router = Router()


def _picture(reply: dict) -> Response:
    return Response(base64.b64decode(reply["data"]), media_type=reply["content_type"])


@router.get("/charts/{kind}.{fmt}", tags=["statistics"],
            responses={200: {"content": {"image/png": {}, "image/svg+xml": {}}}}, response_class=Response)
def chart(kind: Literal["durations", "synergy-heatmap", "synergy-bars", "timeline", "convergence"],
          fmt: Literal["png", "svg"], services: Forward, agent: NameFilter = None, concurrent_agent: NameFilter = None,
          recipe: Annotated[Optional[str], Query(min_length=1, max_length=256)] = None,
          reference: Annotated[Optional[str], Query(min_length=1, max_length=256)] = None) -> Response:
    """Duration box plots (Fig. 4), synergy heatmap of `agent` (Fig. 5), synergy bars (Fig. 6),
    the timeline of one plan run (`recipe`), or the convergence of the learning campaigns (the cell
    model's max and median std_err and its error against the `reference` campaign, by default the
    longest, against executions)."""
    req = {"kind": kind.replace("-", "_"), "format": fmt}
    req.update({k: v for k, v in {"agent": agent, "concurrent_agent": concurrent_agent, "recipe": recipe,
                                  "reference": reference}.items() if v is not None})
    # the convergence refits the cell model a dozen times per campaign
    wait = 300.0 if kind == "convergence" else 60.0
    return _picture(services.ask("statistics", lambda client: client.chart(req, wait)))


@router.get("/cell.png", tags=["cell"], responses={200: {"content": {"image/png": {}}}}, response_class=Response)
def cell_picture(services: Forward, width: Annotated[int, Query(ge=64, le=1920)] = 960,
                 height: Annotated[int, Query(ge=64, le=1080)] = 600) -> Response:
    """The simulated cell as it is now (robot, human, cubes, safety zone)."""
    return _picture(services.ask("executor", lambda client: client.render(width, height, 30.0)))
