from __future__ import annotations

from typing import Annotated, Optional

from fastapi import HTTPException, Path, Query

from services.runtime import store as st
from services.runtime.extjson import to_plain

from ..dependencies import WRITER, Cell, NameFilter, Router, Store, found
from ..models import TaskProperties, TaskPropertiesBody

router = Router(prefix="/task-properties", tags=["task properties"])
TaskName = Annotated[str, Path(description="task name")]


@router.get("")
def list_properties(store: Store, cell: Cell, agent: NameFilter = None,
                    type: Annotated[Optional[str], Query(max_length=64)] = None) -> list[TaskProperties]:
    filt = {k: v for k, v in {"agent": agent, "type": type}.items() if v is not None}
    return [to_plain(d) for d in store.find(st.TASK_PROPERTIES, filt, cell, sort=[("name", 1)])]


@router.get("/{name}")
def get_property(name: TaskName, store: Store, cell: Cell) -> TaskProperties:
    return to_plain(found(store.get(st.TASK_PROPERTIES, name, cell=cell), f"task named {name!r}", cell))


@router.post("", status_code=201, dependencies=WRITER)
def create_property(body: TaskPropertiesBody, store: Store, cell: Cell) -> TaskProperties:
    doc = body.document("task_properties")
    if store.get(st.TASK_PROPERTIES, doc["name"], cell=cell, projection={"_id": 1}):
        raise HTTPException(409, f"task {doc['name']!r} exists; use PUT /task-properties/{doc['name']} to replace it")
    store.upsert(st.TASK_PROPERTIES, doc, cell)
    return get_property(doc["name"], store, cell)


@router.put("/{name}", dependencies=WRITER)
def replace_property(name: TaskName, body: TaskPropertiesBody, store: Store, cell: Cell) -> TaskProperties:
    doc = body.document("task_properties")
    if doc["name"] != name:
        raise HTTPException(422, f"body name {doc['name']!r} differs from the path's {name!r}")
    store.upsert(st.TASK_PROPERTIES, doc, cell)
    return get_property(name, store, cell)


@router.delete("/{name}", status_code=204, dependencies=WRITER)
def delete_property(name: TaskName, store: Store, cell: Cell) -> None:
    if not store.delete(st.TASK_PROPERTIES, name, cell=cell):
        raise HTTPException(404, f"no task named {name!r} in cell {cell!r}")
