"""`hrc experiment learn --strategy designed` on a fresh stack it starts itself: designed plans go
through the dispatcher to the simulated cell like random ones, the cell model is followed plan by
plan, and the report carries the convergence table and chart."""
from __future__ import annotations

import os
import subprocess
import sys

from harness import free_port
from services.hrc.experiment import TASKS_PER_PLAN

HRC = [sys.executable, "-m", "services.hrc.main"]


def test_designed_learning_runs_on_the_live_stack(tmp_path):
    env = {**os.environ, "HRC_DATA_DIR": str(tmp_path / "hrc"), "HRC_MONGO_URL": f"mongodb://127.0.0.1:{free_port()}",
           "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}", "HRC_API_PORT": str(free_port()),
           "HRC_HMI_PORT": str(free_port()), "HRC_CELL": "designed"}
    r = subprocess.run(HRC + ["experiment", "learn", "--strategy", "designed", "--budget", "2", "--exit", "--out",
                              str(tmp_path / "out")], env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = " ".join(r.stdout.split())
    assert "designed plans: 2 run (stopped at the budget)" in out
    assert f"{2 * TASKS_PER_PLAN} results stored for 2 plans" in out
    report = (tmp_path / "out" / "report.md").read_text()
    assert "2 designed plans (seed 0, A-optimal)" in report and "## Convergence of the cell model" in report
    rows = [line for line in report.splitlines() if line.startswith("| 1 | ") or line.startswith("| 2 | ")]
    assert [row.split(" | ")[1] for row in rows] == [str(TASKS_PER_PLAN), str(2 * TASKS_PER_PLAN)]
    assert (tmp_path / "out" / "convergence.png").read_bytes().startswith(b"\x89PNG")


def test_bad_strategy_criterion_and_budget_are_one_readable_line():
    for args, needle in ((["--strategy", "clever"], "unknown strategy 'clever'"), (["--budget", "0"], "--budget"),
                         (["--strategy", "designed", "--criterion", "E"], "unknown criterion 'E'; expected A or D"),
                         (["--criterion", "D"], "--criterion applies to --strategy designed only")):
        r = subprocess.run(HRC + ["experiment", "learn", "--exit", *args], capture_output=True, text=True,
                           timeout=300)  # a hang guard: refused before any stack starts
        assert r.returncode == 2, r.stdout + r.stderr
        assert needle in r.stdout + r.stderr
        assert "Traceback" not in r.stdout + r.stderr
