from __future__ import annotations

from typing import Annotated, Optional

from fastapi import Body, HTTPException, Query

from services.runtime import store as st
from services.runtime.extjson import to_plain
from services.runtime.synergy_matrix import synergy_matrix

from ..dependencies import WRITER, Cell, Forward, NameFilter, Router, State, Store
from ..models import RecomputeReply, RecomputeRequest, SynergyMatrix, TaskDuration, TaskSynergy

router = Router(tags=["statistics"])
AgentName = Annotated[str, Query(min_length=1, max_length=128)]


@router.get("/task-durations")
def list_durations(store: Store, cell: Cell, agent: NameFilter = None, name: NameFilter = None) -> list[TaskDuration]:
    filt = {k: v for k, v in {"agent": agent, "name": name}.items() if v is not None}
    return [to_plain(d) for d in store.find(st.TASK_DURATIONS, filt, cell, sort=[("agent", 1), ("name", 1)])]


def _synergies(state: State, cell: str, **want: Optional[str]) -> list[dict]:
    return [d for d in state.synergies.get(cell) if all(v is None or d.get(k) == v for k, v in want.items())]


@router.get("/task-synergies")
def list_synergies(state: State, cell: Cell, agent: NameFilter = None, concurrent_agent: NameFilter = None,
                   agent_skill: NameFilter = None, concurrent_skill: NameFilter = None) -> list[TaskSynergy]:
    return [to_plain(d) for d in _synergies(state, cell, agent=agent, concurrent_agent=concurrent_agent,
                                            agent_skill=agent_skill, concurrent_skill=concurrent_skill)]


@router.get("/synergy-matrix")
def get_synergy_matrix(state: State, cell: Cell, agent: AgentName, concurrent_agent: AgentName) -> SynergyMatrix:
    """How much each task of `agent` (rows) stretches while `concurrent_agent` does each of
    its tasks (cols); null where the pair was never seen together."""
    if agent == concurrent_agent:
        raise HTTPException(400, "agent and concurrent_agent must differ")
    docs = _synergies(state, cell, agent=agent, concurrent_agent=concurrent_agent)
    if not docs:
        raise HTTPException(404, f"no synergies for agent {agent!r} with {concurrent_agent!r} in cell {cell!r}")
    return synergy_matrix(docs, agent, concurrent_agent)


@router.post("/statistics/recompute", dependencies=WRITER)
def recompute(state: State, services: Forward,
              request: Annotated[Optional[RecomputeRequest], Body()] = None) -> RecomputeReply:
    """Recompute durations and synergies now (synchronously) with the chosen method."""
    return services.ask("statistics/recompute", "statistics_request", request.sent() if request else {}, state.cfg.statistics_timeout,
                        "statistics")
