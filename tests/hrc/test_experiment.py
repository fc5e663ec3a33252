"""`hrc experiment learn` on a fresh stack it starts itself: plans through the simulated cell,
every result stored once, outputs written, and the offline fit of the export equal to what
the statistics service stored."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from harness import free_port
from services.hrc.experiment import TASKS_PER_PLAN
from services.runtime import extjson

PLANS = 3


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("experiment")
    env = {**os.environ, "HRC_DATA_DIR": str(tmp / "hrc"), "HRC_MONGO_URL": f"mongodb://127.0.0.1:{free_port()}",
           "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}", "HRC_API_PORT": str(free_port()),
           "HRC_HMI_PORT": str(free_port()), "HRC_CELL": "exp"}
    hrc = [sys.executable, "-m", "services.hrc.main"]
    r = subprocess.run(hrc + ["experiment", "learn", "--plans", str(PLANS), "--exit", "--seed", "7", "--out",
                              str(tmp / "out")], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    # the campaign's stack is gone; bring up only the docstore to read what it stored
    ds = subprocess.Popen(hrc + ["up", "--services", "", "--no-router"], env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        from harness import wait_port
        wait_port(int(env["HRC_MONGO_URL"].rsplit(":", 1)[1]), ds)
        ex = subprocess.run(hrc + ["export", "--out", str(tmp / "export")], env=env, capture_output=True, text=True,
                            timeout=120)
        assert ex.returncode == 0, ex.stderr
    finally:
        ds.terminate()
        ds.wait(10)
    return tmp, r.stdout


def test_every_result_stored_once_and_outputs_written(campaign):
    tmp, stdout = campaign
    assert f"{PLANS * TASKS_PER_PLAN} results stored for {PLANS} plans" in " ".join(stdout.split())
    results = extjson.read_documents(tmp / "export" / "task_results.json")
    assert len(results) == PLANS * TASKS_PER_PLAN
    assert len({r["idempotency_key"] for r in results}) == len(results)
    assert len({r["recipe"] for r in results}) == PLANS
    for name in ("task_durations.json", "task_synergies.json", "report.md", "durations.png",
                 "synergy_heatmap_ur5_on_guide.png", "synergy_bars.png", "timeline_first_plan.png"):
        assert (tmp / "out" / name).stat().st_size > 0, name
    assert "synergy_heatmap_ur5_on_guide.png" in (tmp / "out" / "report.md").read_text()


def test_offline_fit_of_the_export_equals_the_service(campaign):
    tmp, _ = campaign
    r = subprocess.run([sys.executable, "-m", "services.hrc.main", "stats", "fit", str(tmp / "export" / "task_results.json")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    offline = json.loads(r.stdout)
    stored = {"task_durations": extjson.read_documents(tmp / "out" / "task_durations.json"),
              "task_synergies": extjson.read_documents(tmp / "out" / "task_synergies.json")}
    keys = {"task_durations": ("agent", "name"),
            "task_synergies": ("agent", "agent_skill", "concurrent_agent", "concurrent_skill")}
    for coll, key in keys.items():
        a = {tuple(d[k] for k in key): d for d in offline[coll]}
        b = {tuple(d[k] for k in key): d for d in stored[coll]}
        assert a.keys() == b.keys() and a, coll
        for k, doc in a.items():
            for field, value in doc.items():
                if isinstance(value, float):
                    # The service fits incrementally, `hrc stats fit` in one batch: they round
                    # differently, by up to ~1e-8 on a pair the fit barely determines.
                    assert b[k][field] == pytest.approx(value, rel=1e-7, abs=1e-12), (coll, k, field)
                else:
                    assert b[k][field] == value, (coll, k, field)
