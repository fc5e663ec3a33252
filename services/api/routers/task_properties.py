from __future__ import annotations

from typing import Annotated, Optional

from fastapi import HTTPException, Path, Query

from services.runtime.collections import task_properties
from services.runtime.extjson import to_plain

from ..dependencies import WRITER, Cell, NameFilter, Router, Store, found
from ..models import TaskProperties, TaskPropertiesBody

router = Router(prefix="/task-properties", tags=["task properties"])
TaskName = Annotated[str, Path(description="task name")]


@router.get("")
def list_properties(store: Store, cell: Cell, agent: NameFilter = None,
                    type: Annotated[Optional[str], Query(max_length=64)] = None) -> list[TaskProperties]:
    return [to_plain(d) for d in task_properties.find(store, cell, agent=agent, type=type)]


@router.get("/{name}")
def get_property(name: TaskName, store: Store, cell: Cell) -> TaskProperties:
    return to_plain(found(task_properties.get(store, name, cell), f"task named {name!r}", cell))


@router.post("", status_code=201, dependencies=WRITER)
def create_property(body: TaskPropertiesBody, store: Store, cell: Cell) -> TaskProperties:
    doc = body.document("task_properties")
    if task_properties.exists(store, doc["name"], cell):
        raise HTTPException(409, f"task {doc['name']!r} exists; use PUT /task-properties/{doc['name']} to replace it")
    task_properties.put(store, doc, cell)
    return get_property(doc["name"], store, cell)


@router.put("/{name}", dependencies=WRITER)
def replace_property(name: TaskName, body: TaskPropertiesBody, store: Store, cell: Cell) -> TaskProperties:
    doc = body.document("task_properties")
    if doc["name"] != name:
        raise HTTPException(422, f"body name {doc['name']!r} differs from the path's {name!r}")
    task_properties.put(store, doc, cell)
    return get_property(name, store, cell)


@router.delete("/{name}", status_code=204, dependencies=WRITER)
def delete_property(name: TaskName, store: Store, cell: Cell) -> None:
    if not task_properties.delete(store, name, cell):
        raise HTTPException(404, f"no task named {name!r} in cell {cell!r}")
