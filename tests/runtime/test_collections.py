"""Each collection's writes and queries live in its module (services/runtime/collections); the
services, the simulation and the benchmarks call those modules, never the store with a
collection's name."""
from __future__ import annotations

import ast

import pytest

from harness import REPO
from services.runtime import schemas, store as st
from services.runtime.collections import EXCHANGED, SCHEMAS

COLLECTIONS = set(st.NATURAL_KEYS) | {st.CELL_STATE}
CONSTANTS = {name for name in dir(st) if name.isupper() and isinstance(getattr(st, name), str) and getattr(st, name) in COLLECTIONS}
OWNERS = ("services/runtime/store.py", "services/runtime/collections/")
STORE_METHODS = {"find", "get", "upsert", "scan", "count", "delete", "insert_new", "replace_by_id", "replace_all",
                 "journaled", "get_collection"}


def _names_a_collection(node: ast.AST) -> bool:
    if isinstance(node, ast.Constant):
        return node.value in COLLECTIONS
    if isinstance(node, ast.Attribute):  # st.TASK_RESULTS, or a collection module's NAME
        return node.attr in CONSTANTS or node.attr == "NAME"
    return isinstance(node, ast.Name) and node.id in CONSTANTS


def _is_store(node: ast.AST) -> bool:
    return ast.unparse(node).split(".")[-1] in ("store", "db")


def _direct_query(node: ast.AST) -> bool:
    """store.<method>(<collection>, ...) or store[<collection>] / db[<collection>]."""
    if isinstance(node, ast.Call):
        return (isinstance(node.func, ast.Attribute) and node.func.attr in STORE_METHODS and bool(node.args)
                and _is_store(node.func.value) and _names_a_collection(node.args[0]))
    if isinstance(node, ast.Subscript):
        return _is_store(node.value) and _names_a_collection(node.slice)
    return False


def test_no_collection_is_queried_or_written_outside_its_module():
    found = []
    for folder in ("services", "sim", "bench"):
        for path in sorted((REPO / folder).rglob("*.py")):
            rel = path.relative_to(REPO).as_posix()
            if rel.startswith(OWNERS):
                continue
            found += [f"{rel}:{n.lineno}" for n in ast.walk(ast.parse(path.read_text())) if _direct_query(n)]
    assert not found, f"collections used outside their modules: {found}"


def test_every_collection_has_its_module_and_schema():
    assert {m.NAME for m in EXCHANGED} == set(st.NATURAL_KEYS)
    known = set(schemas.names())
    assert all(name in known for name in SCHEMAS.values())


@pytest.mark.parametrize("probe, direct", [
    ("x = self.store.find(st.TASK_RESULTS)", True), ("store['plan_runs'].find_one({})", True),
    ("store.upsert(TASK_PROPERTIES, doc)", True), ("store.db[st.CELL_STATE].find_one({})", True),
    ("store.get('task_results', key)", True), ("task_results.get(store, key)", False),
    ("store.upsert(task_durations.NAME, doc, cell)", True),
    ("curve[k]['plans']", False), ("body.document('task_properties')", False), ("data.get('cell_model')", False)])
def test_the_check_tells_a_direct_query(probe, direct):
    assert any(_direct_query(n) for n in ast.walk(ast.parse(probe))) is direct
