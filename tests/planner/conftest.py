"""Fixtures for the planner tests: the authors' data (shared folder next to the repo) and small models."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

from planner.planner_service_lib import stack  # noqa: F401  (the planner service's stack, a pytest fixture)
from services.planner import CellModel, load_goal, load_task_properties


def shared_data_dir() -> Path:
    env = os.environ.get("HRC_SHARED_DIR")
    base = Path(env) if env else Path(__file__).resolve().parents[2] / ".." / "shared"
    return (base / "data" / "safety_areas").resolve()


@pytest.fixture(scope="session")
def data_dir() -> Path:
    d = shared_data_dir()
    if not (d / "task_goal_mosaic24.yaml").is_file():
        pytest.fail(f"authors' data not found in {d} (set HRC_SHARED_DIR to the shared folder)")
    return d


@pytest.fixture(scope="session")
def properties(data_dir):
    return load_task_properties(data_dir / "task_properties.json")


@pytest.fixture(scope="session")
def mosaic_goal(data_dir, properties):
    return load_goal(data_dir / "task_goal_mosaic24.yaml", properties)


@pytest.fixture(scope="session")
def authors_model(data_dir):
    return CellModel.from_files(data_dir / "task_durations.json", data_dir / "task_synergies.json")
