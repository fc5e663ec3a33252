"""`hrc import` / `hrc export` against the real docstore: idempotent, round-trips, clear errors."""
from __future__ import annotations

import json
import os
import subprocess
import sys

from services.runtime import extjson
from services.runtime.config import RuntimeConfig
from services.runtime.store import Store
from harness import SAFETY_AREAS

COMPARED = ("task_properties", "task_results", "task_durations", "task_synergies")


def hrc(env, *args):
    return subprocess.run([sys.executable, "-m", "services.hrc.main", *args], env={**os.environ, **env},
                          capture_output=True, text=True, timeout=120)


def strip(doc):
    return {k: v for k, v in doc.items() if k not in ("_id", "cell")}


def test_import_twice_stores_once_and_export_round_trips(stack_env, cfg, tmp_path):
    assert hrc(stack_env, "import", str(SAFETY_AREAS)).returncode == 0
    second = hrc(stack_env, "import", str(SAFETY_AREAS))
    assert second.returncode == 0
    with Store(cfg) as store:
        assert store.count("task_results") == 1224
        assert store.count("task_durations") == 8 and store.count("task_synergies") == 32
        assert store.count("task_properties") == 9
        syn = store.find("task_synergies", {"agent_skill": "pick_blue_box", "concurrent_skill": "pick_orange_box"})
        assert syn[0]["synergy"] == 0.9382437467575073 and "dynamic_risk" not in syn[0]
    assert hrc(stack_env, "export", "--out", str(tmp_path / "a")).returncode == 0
    # into a fresh database, and out again: the same documents
    other = {**stack_env, "HRC_MONGO_DB": stack_env["HRC_MONGO_DB"] + "b"}
    assert hrc(other, "import", str(tmp_path / "a")).returncode == 0
    assert hrc(other, "export", "--out", str(tmp_path / "b")).returncode == 0
    for coll in COMPARED:
        a = [strip(d) for d in extjson.read_documents(tmp_path / "a" / f"{coll}.json")]
        b = [strip(d) for d in extjson.read_documents(tmp_path / "b" / f"{coll}.json")]
        assert a == b and a, coll
    exported = {d["idempotency_key"]: d for d in extjson.read_documents(tmp_path / "a" / "task_results.json")}
    for orig in extjson.read_documents(SAFETY_AREAS / "task_results.json"):
        mine = exported[f"import:{orig['_id']}"]
        assert {k: mine[k] for k in orig if k != "_id"} == {k: v for k, v in orig.items() if k != "_id"}


def test_import_errors_are_one_readable_line(stack_env, tmp_path):
    bad = tmp_path / "task_results.json"
    bad.write_text(json.dumps([{"name": "x", "agent": "a", "outcome": 1, "recipe": "r", "t_start": 1, "t_end": 2},
                               {"name": "y", "agent": "a", "outcome": "maybe", "recipe": "r", "t_start": 1, "t_end": 2}]))
    r = hrc(stack_env, "import", str(bad))
    assert r.returncode == 2 and "record 1" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = hrc(stack_env, "import", str(tmp_path / "nope.json"))
    assert r.returncode == 2 and "no such file" in r.stderr
    junk = tmp_path / "junk.json"
    junk.write_text("{{{")
    r = hrc(stack_env, "import", str(junk), "--collection", "task_results")
    assert r.returncode == 2 and "extended JSON" in r.stderr
    r = hrc(stack_env, "import", str(junk))
    assert r.returncode == 2 and "--collection" in r.stderr
    r = hrc(stack_env, "import", str(bad), "--skip-invalid")
    assert r.returncode == 0
    with Store(RuntimeConfig.from_env(stack_env)) as store:
        assert store.count("task_results") == 1  # nothing of the failed import was written
    r = hrc({**stack_env, "HRC_MONGO_URL": "mongodb://127.0.0.1:1"}, "import", str(bad), "--skip-invalid")
    assert r.returncode == 1 and "unreachable" in r.stderr
