"""The contract: every schema is valid draft 2020-12, every example message in the test-suite
validates, every message schema has an example, and the authors' exports validate unchanged."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from jsonschema import Draft202012Validator

from services.runtime import extjson, schemas

from harness import REPO, SAFETY_AREAS

EXAMPLES = sorted((REPO / "tests" / "examples").glob("*.json"))


def test_every_schema_is_valid_2020_12():
    files = sorted((REPO / "schemas").glob("*.schema.json"))
    assert len(files) == len(schemas.names()) >= 20
    for f in files:
        doc = json.loads(f.read_text())
        assert doc["$schema"] == "https://json-schema.org/draft/2020-12/schema", f.name
        Draft202012Validator.check_schema(doc)


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_validates(path: Path):
    schemas.validate(path.name.split(".")[0], json.loads(path.read_text()))


def test_every_schema_has_an_example():
    covered = {p.name.split(".")[0] for p in EXAMPLES}
    assert set(schemas.names()) - {"common"} <= covered


def test_keys_table_names_every_message_schema():
    keys = (REPO / "schemas" / "KEYS.md").read_text()
    for name in schemas.names():
        if name not in {"common", "task_properties", "task_duration", "task_synergy", "plan_run"}:
            assert f"`{name}`" in keys, name


@pytest.mark.parametrize("file,schema", [("task_results.json", "task_result"), ("task_properties.json", "task_properties"),
                                         ("task_durations.json", "task_duration"), ("task_synergies.json", "task_synergy")])
def test_authors_exports_validate(file, schema):
    docs = extjson.read_documents(SAFETY_AREAS / file)
    assert docs
    for d in docs:
        schemas.validate(schema, extjson.to_plain(d))


@pytest.mark.parametrize("schema,bad,where", [
    ("task_result", {"name": "x", "agent": "a", "outcome": 2, "recipe": "r", "t_start": 1, "t_end": 2}, "outcome"),
    ("task_result", {"name": "x", "agent": "a", "outcome": 1, "recipe": "r", "t_start": "soon", "t_end": 2}, "t_start"),
    ("task_request", {"recipe": "r", "task_id": "t", "name": "n", "agent": "a"}, "attempt"),
    ("plan", {"recipe": "r", "tasks": []}, "tasks"),
    ("plan", {"recipe": "r", "tasks": [{"id": "a b", "name": "n", "agent": "x"}]}, "tasks/0/id"),
    ("executor_result", {"goal_id": "g", "outcome": 1, "t_start": 1, "t_end": 2, "extra": 1}, "extra"),
])
def test_invalid_messages_are_refused_with_the_field_named(schema, bad, where):
    with pytest.raises(schemas.SchemaError) as exc:
        schemas.validate(schema, bad)
    assert where.split("/")[0] in str(exc.value)


def test_parse_refuses_non_json_and_oversize():
    with pytest.raises(schemas.SchemaError, match="not valid JSON"):
        schemas.parse("plan_command", b"\xff{not json")
    with pytest.raises(schemas.SchemaError, match="exceeds"):
        schemas.parse("plan_command", b"x" * 100, max_bytes=10)
