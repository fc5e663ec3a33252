"""The OpenAPI document of the REST API (built in process, no router or store needed): every
write endpoint documents its request body, every JSON answer its response body, and each
request model says what its contract schema says."""
from __future__ import annotations

import json

import pytest

from services.api import models
from services.api.app import create_app
from services.api.config import ApiConfig
from services.runtime import schemas

WRITES = {"post", "put", "patch", "delete"}
# Writes whose path names everything they act on: no body to document.
BODILESS = {("delete", "/task-properties/{name}"), ("post", "/plan-runs/{recipe}/cancel")}


@pytest.fixture(scope="module")
def spec() -> dict:
    return create_app(ApiConfig(), with_bus=False).openapi()


def resolve(spec: dict, schema: dict) -> dict:
    """The object schema a body stands for: $ref followed, `Optional` and arrays unwrapped."""
    while True:
        if "$ref" in schema:
            schema = spec["components"]["schemas"][schema["$ref"].rsplit("/", 1)[-1]]
        elif "anyOf" in schema:
            schema = next(s for s in schema["anyOf"] if s.get("type") != "null")
        elif schema.get("type") == "array":
            schema = schema["items"]
        else:
            return schema


def operations(spec: dict):
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            yield method, path, op


def test_every_write_endpoint_has_a_request_schema(spec):
    writes = [(m, p, op) for m, p, op in operations(spec) if m in WRITES]
    assert len(writes) == 9  # 7 with a body, BODILESS
    for method, path, op in writes:
        if (method, path) in BODILESS:
            assert "requestBody" not in op, (method, path)
            continue
        body = op.get("requestBody", {}).get("content", {}).get("application/json", {}).get("schema")
        assert body, f"{method} {path}: no request body schema"
        obj = resolve(spec, body)
        assert obj.get("type") == "object" and obj.get("properties"), f"{method} {path}: a free-form body {obj}"
        assert obj.get("additionalProperties") is False, f"{method} {path}: unknown fields not refused"


def test_every_json_answer_has_a_response_schema(spec):
    for method, path, op in operations(spec):
        for status, response in op["responses"].items():
            content = response.get("content", {})
            if "application/json" in content:
                schema = resolve(spec, content["application/json"]["schema"])
                assert schema.get("properties"), f"{method} {path} {status}: response body not described"
            else:
                assert status == "204" or "image/png" in content, (method, path, status)


@pytest.mark.parametrize("model, schema", [
    (models.TaskPropertiesBody, "task_properties"), (models.TaskResultBody, "task_result"),
    (models.RecomputeRequest, "statistics_request"), (models.SolveRequest, "planner_solve_request"),
    (models.PlanBody, "plan"), (models.PlanTask, "plan#task"), (models.Policy, "plan#policy"),
])
def test_request_models_say_what_the_contract_says(model, schema):
    name, _, part = schema.partition("#")
    contract = json.loads((schemas.SCHEMAS_DIR / f"{name}.schema.json").read_text(encoding="utf-8"))
    if part:  # plan#task: the plan's task definition, plan#policy: its policy property
        contract = contract["$defs"][part] if part in contract.get("$defs", {}) else contract["properties"][part]
    ours = model.model_json_schema(by_alias=True)
    assert set(ours["properties"]) == set(contract["properties"]), schema
    assert set(ours.get("required", [])) == set(contract.get("required", [])), schema
    for field, theirs in contract["properties"].items():
        if "enum" in theirs:
            mine = ours["properties"][field]
            mine = next((s for s in mine.get("anyOf", [mine]) if "enum" in s or "const" in s), mine)
            assert set(mine.get("enum", [mine.get("const")])) == set(theirs["enum"]), (schema, field)
