"""Synergy matrix of one (agent, concurrent_agent) pair from task_synergies documents: the
shape the REST API serves, the charts draw and the experiment prints."""
from __future__ import annotations

from typing import Any, Iterable, Sequence


def synergy_value(doc: dict[str, Any]) -> float | None:
    """`synergy`, or the authors' field name `dynamic_risk`."""
    value = doc.get("synergy", doc.get("dynamic_risk"))
    return None if value is None else float(value)


def synergy_matrix(docs: Iterable[dict[str, Any]], agent: str, concurrent_agent: str, *,
                   rows: Sequence[str] | None = None, cols: Sequence[str] | None = None
                   ) -> dict[str, Any]:
    """{agent, concurrent_agent, rows, cols, synergy, std_err, counter} with
    synergy[r][c] = how much task rows[r] of `agent` stretches while `concurrent_agent` does
    cols[c]; None where there is no coefficient (never seen together). rows/cols default to
    the tasks present in docs, sorted; pass the known task lists to show unseen pairs too."""
    cells: dict[tuple[str, str], dict[str, Any]] = {}
    for d in docs:
        if d.get("agent") == agent and d.get("concurrent_agent") == concurrent_agent:
            cells[(d["agent_skill"], d["concurrent_skill"])] = d
    row_names = list(rows) if rows is not None else sorted({r for r, _ in cells})
    col_names = list(cols) if cols is not None else sorted({c for _, c in cells})

    def grid(field: str) -> list[list[Any]]:
        out = []
        for r in row_names:
            line = []
            for c in col_names:
                d = cells.get((r, c))
                if d is None:
                    line.append(None)
                elif field == "synergy":
                    line.append(synergy_value(d))
                else:
                    line.append(d.get(field))
            out.append(line)
        return out

    return {"agent": agent, "concurrent_agent": concurrent_agent, "rows": row_names,
            "cols": col_names, "synergy": grid("synergy"), "std_err": grid("std_err"),
            "counter": grid("counter")}


def agent_pairs(docs: Iterable[dict[str, Any]]) -> list[tuple[str, str]]:
    """Ordered (agent, concurrent_agent) pairs that have at least one coefficient."""
    return sorted({(d["agent"], d["concurrent_agent"]) for d in docs})


def cell_model_synergies(cell_model: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """The synergies of cell_model documents (one per task, each with its `synergies` list) in the
    task_synergies shape, sorted like the collection."""
    out = []
    for d in cell_model:
        for s in d.get("synergies") or []:
            out.append({"agent": d["agent"], "agent_skill": d["name"], "concurrent_agent": s["concurrent_agent"],
                        "concurrent_skill": s["concurrent_skill"], "synergy": s["synergy"], "std_err": s.get("std_err"),
                        "counter": s["counter"], "success_rate": s.get("success_rate")})
    out.sort(key=lambda d: (d["agent"], d["concurrent_agent"], d["agent_skill"], d["concurrent_skill"]))
    return out
