"""What `hrc experiment compare` reports, from a comparison's figures: per plan the predicted mean and
interval, the executed mean and std, the error and the coverage, and the name of the goal it ran."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from rich.console import Console

from services.hrc.experiment import MOSAIC_GOAL, Comparison, comparison_table, goal_name, write_comparison
from services.runtime.config import RuntimeConfig


def plan(mode: str, mean: float, interval: tuple[float, float] | None) -> dict:
    report = {"mode": mode, "predicted_makespan": mean - 1.0, "model": {"source": "cell_model", "results": 1200}}
    if interval:
        report["prediction"] = {"mean": mean, "interval": list(interval), "level": 0.9, "samples": 1000}
    return {"plan_id": f"p-{mode}", "tasks": [], "planner": report}


def test_report_and_chart_name_the_goal_and_give_interval_and_coverage(tmp_path):
    cmp = Comparison(plans={"baseline": plan("baseline", 90.0, (85.0, 95.0)), "synergy": plan("synergy", 70.0, (68.0, 72.0))},
                     recipes={"baseline": ["b0", "b1", "b2", "b3"], "synergy": ["s0", "s1", "s2", "s3"]},
                     executed={"baseline": [86.0, 90.0, 94.0, 96.0], "synergy": [69.0, 70.0, 71.0, 73.0]},
                     wall=10.0, goal="mosaic36")
    assert cmp.predicted("baseline") == 90.0 and cmp.interval("synergy") == (68.0, 72.0)
    assert cmp.coverage("baseline") == 0.75 and cmp.coverage("synergy") == 0.75
    assert cmp.error("synergy") == pytest.approx(70.0 / 70.75 - 1)
    cfg = RuntimeConfig.from_env({})
    write_comparison(tmp_path, cfg, cmp, 4, None, Console(file=open("/dev/null", "w")))
    summary = json.loads((tmp_path / "comparison.json").read_text())
    assert summary["goal"] == "mosaic36"
    assert summary["modes"]["baseline"]["coverage"] == 0.75
    assert summary["modes"]["baseline"]["predicted_interval"] == [85.0, 95.0]
    assert summary["modes"]["synergy"]["predicted_point"] == 69.0
    report = (tmp_path / "comparison.md").read_text()
    assert report.startswith("# Plan comparison: mosaic36, 4 runs")
    assert "| baseline | 90.00 | [85.00, 95.00] | 91.50 |" in report and "75 %" in report
    assert (tmp_path / "plan_comparison.png").read_bytes().startswith(b"\x89PNG")
    table = comparison_table(cmp)
    assert table.title.startswith("mosaic36")


def test_without_a_cell_model_the_point_prediction_and_no_interval():
    cmp = Comparison(plans={"baseline": plan("baseline", 90.0, None), "synergy": plan("synergy", 70.0, None)},
                     recipes={"baseline": ["b0"], "synergy": ["s0"]}, executed={"baseline": [88.0], "synergy": [71.0]},
                     wall=1.0)
    assert cmp.predicted("baseline") == 89.0 and cmp.interval("baseline") is None and cmp.coverage("baseline") is None


def test_goal_names():
    assert goal_name(MOSAIC_GOAL) == "mosaic-24"
    assert goal_name(Path("goals/mosaic36.yaml")) == "mosaic36"
