"""The contract in code (services/runtime/contract.py) is complete, agrees with the access table
and the schemas, and schemas/KEYS.md is the table it generates."""
from __future__ import annotations

import pytest

from harness import REPO
from services.runtime import access, contract, schemas


def test_keys_md_is_the_generated_table():
    text = (REPO / "schemas" / "KEYS.md").read_text()
    assert contract.keys_table() in text, "schemas/KEYS.md is stale: paste `python -m services.runtime.contract`"


def test_every_door_has_its_schemas_a_sender_and_a_receiver():
    known = set(schemas.names())
    for door in contract.DOORS:
        for name in (door.schema, door.reply):
            assert name is None or name in known, f"{door.template}: no schema {name}"
        sends = contract.users(door, contract._SENDS[door.kind])
        receives = contract.users(door, contract._RECEIVES[door.kind])
        assert sends and receives, f"{door.template}: granted to nobody ({sends} -> {receives})"
        assert door.kind != contract.QUERY or door.reply, f"{door.template}: a query without a reply schema"


def test_every_grant_is_a_door():
    shapes = {contract._shape(d.template) for d in contract.DOORS}
    for identity, table in [*access.GRANTS.items(), ("everyone", access.EVERYONE)]:
        for verb, key in table:
            assert contract._shape(key) in shapes, f"{identity} may {verb} {key}, which is no door of the contract"


def test_door_keys():
    assert contract.TASK_REQUEST.key("c1", agent="ur5") == "hrc/c1/task/ur5/request"
    assert contract.TASK_REQUEST.key("c1") == "hrc/c1/task/*/request"
    assert contract.STATISTICS_UPDATED.key("*") == "hrc/*/statistics/updated"
    with pytest.raises(TypeError, match="no field"):
        contract.TASK_REQUEST.key("c1", recipe="r")
