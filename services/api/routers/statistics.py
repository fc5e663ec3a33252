from __future__ import annotations

from typing import Annotated, Literal, Optional

from fastapi import Body, HTTPException, Query

from services.runtime.collections import task_durations
from services.runtime.extjson import to_plain
from services.runtime.synergy_matrix import cell_model_synergies, synergy_matrix

from ..dependencies import WRITER, Cell, Forward, NameFilter, Router, State, Store
from ..models import CellModel, RecomputeReply, RecomputeRequest, SynergyMatrix, TaskDuration, TaskSynergy

router = Router(tags=["statistics"])
AgentName = Annotated[str, Query(min_length=1, max_length=128)]


@router.get("/task-durations")
def list_durations(store: Store, cell: Cell, agent: NameFilter = None, name: NameFilter = None) -> list[TaskDuration]:
    return [to_plain(d) for d in task_durations.find(store, cell, agent=agent, name=name)]


def _synergies(state: State, cell: str, **want: Optional[str]) -> list[dict]:
    return [d for d in state.synergies.get(cell) if all(v is None or d.get(k) == v for k, v in want.items())]


@router.get("/task-synergies")
def list_synergies(state: State, cell: Cell, agent: NameFilter = None, concurrent_agent: NameFilter = None,
                   agent_skill: NameFilter = None, concurrent_skill: NameFilter = None) -> list[TaskSynergy]:
    return [to_plain(d) for d in _synergies(state, cell, agent=agent, concurrent_agent=concurrent_agent,
                                            agent_skill=agent_skill, concurrent_skill=concurrent_skill)]


@router.get("/synergy-matrix")
def get_synergy_matrix(
    state: State, cell: Cell, agent: AgentName, concurrent_agent: AgentName,
    method: Annotated[Literal["paper", "robust"], Query(
        description="paper: task_synergies (the authors' method, s relative to the task's mean over all contexts); "
                    "robust: the cell model (s relative to working alone, what the planner uses)")] = "paper",
) -> SynergyMatrix:
    """How much each task of `agent` (rows) stretches while `concurrent_agent` does each of
    its tasks (cols); null where the pair was never seen together."""
    if agent == concurrent_agent:
        raise HTTPException(400, "agent and concurrent_agent must differ")
    if method == "robust":
        docs = [d for d in cell_model_synergies(state.cell_model.get(cell))
                if d["agent"] == agent and d["concurrent_agent"] == concurrent_agent]
    else:
        docs = _synergies(state, cell, agent=agent, concurrent_agent=concurrent_agent)
    if not docs:
        raise HTTPException(404, f"no {method} synergies for agent {agent!r} with {concurrent_agent!r} in cell {cell!r}")
    return {**synergy_matrix(docs, agent, concurrent_agent), "method": method}


@router.get("/cell-model")
def get_cell_model(state: State, cell: Cell, agent: NameFilter = None, name: NameFilter = None) -> CellModel:
    """The cell model the planner plans with (schema cell_model, one document per task): nominal duration
    when working alone with its posterior std, the spread of one execution, and per task of the other
    agents the synergy s relative to working alone with its posterior std; kept current by the statistics
    service from every stored result."""
    docs = [d for d in state.cell_model.get(cell)
            if (agent is None or d["agent"] == agent) and (name is None or d["name"] == name)]
    if not docs:
        what = " ".join(f"{k} {v!r}" for k, v in (("agent", agent), ("task", name)) if v is not None)
        raise HTTPException(404, f"no cell model{' for ' + what if what else ''} in cell {cell!r} yet")
    return {"cell": cell, "method": docs[0].get("method"),
            "results": max(int(d.get("results") or 0) for d in docs),
            "updated": max(float(d.get("updated") or 0) for d in docs), "tasks": [to_plain(d) for d in docs]}


@router.post("/statistics/recompute", dependencies=WRITER)
def recompute(state: State, services: Forward,
              request: Annotated[Optional[RecomputeRequest], Body()] = None) -> RecomputeReply:
    """Recompute durations and synergies now (synchronously) with the chosen method."""
    body = request.sent() if request else {}
    return services.ask("statistics", lambda client: client.recompute(body, state.cfg.statistics_timeout))
