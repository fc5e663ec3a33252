"""`hrc experiment compare` on a fresh stack it starts itself: it learns synergies first (the store has
none), plans mosaic-24 in both modes with the planner service, runs both plans in the simulated cell
and writes the figures and the chart."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys

from harness import REPO, free_port


def test_compare_learns_plans_runs_and_reports(tmp_path):
    env = {**os.environ, "HRC_DATA_DIR": str(tmp_path / "hrc"), "HRC_MONGO_URL": f"mongodb://127.0.0.1:{free_port()}",
           "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}", "HRC_API_PORT": str(free_port()),
           "HRC_HMI_PORT": str(free_port()), "HRC_CELL": "cmp"}
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "services.hrc.main", "experiment", "compare", "--runs", "1",
                        "--learn-plans", "2", "--time-limit", "1", "--out", str(out), "--no-docs",
                        "--model", "cell_model"],
                       env=env, capture_output=True, text=True, timeout=400, cwd=REPO)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    text = " ".join(r.stdout.split())
    assert "learning them from 2 random plans" in text
    m = re.search(r"synergy / baseline executed makespan: ([\d.]+) \(predicted: ([\d.]+)\)", text)
    assert m, text[-2000:]
    summary = json.loads((out / "comparison.json").read_text())
    assert abs(summary["executed_ratio"] - float(m.group(1))) <= 6e-4
    assert abs(summary["predicted_ratio"] - float(m.group(2))) <= 6e-4
    assert summary["goal"] == "mosaic-24"
    for mode in ("baseline", "synergy"):
        s = summary["modes"][mode]
        assert len(s["executed"]) == 1 and 20 < s["executed"][0] < 300 and s["plan_id"].startswith("p-")
        # planned with the cell model the statistics service learned: a mean and an interval for one run
        assert s["model"]["source"] == "cell_model" and s["model"]["results"] == 48
        lo, hi = s["predicted_interval"]
        assert lo < s["predicted_mean"] < hi and s["coverage"] in (0.0, 1.0)
        plan = json.loads((out / f"plan_{mode}.json").read_text())
        assert plan["planner"]["mode"] == mode and len(plan["tasks"]) == 24
    ratio = summary["modes"]["synergy"]["executed_mean"] / summary["modes"]["baseline"]["executed_mean"]
    assert abs(ratio - summary["executed_ratio"]) < 1e-3
    assert (out / "plan_comparison.png").read_bytes().startswith(b"\x89PNG")
    report = (out / "comparison.md").read_text()
    assert "plan_comparison.png" in report and "mosaic-24" in report and "coverage" in report
    print(text[text.index("synergy / baseline"):][:200])
