"""`hrc experiment` uses a running stack whose supervisor is alive, even while a fault has some
of its services down (it must not start a second stack on the same ports), and starts its own
when the state file is stale."""
from __future__ import annotations

import json
import os
import subprocess
import sys

from services.hrc.supervisor import live_supervisor


def _state(path, pid):
    path.write_text(json.dumps({"supervisor": pid, "components": {}}))
    return path


def test_a_live_supervisor_is_found_and_a_stale_or_broken_state_file_is_not(tmp_path):
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        assert live_supervisor(_state(tmp_path / "live.json", other.pid)) == other.pid
    finally:
        other.kill()
        other.wait()
    assert live_supervisor(_state(tmp_path / "stale.json", other.pid)) is None  # it is gone
    assert live_supervisor(_state(tmp_path / "mine.json", os.getpid())) is None  # our own stack
    (tmp_path / "broken.json").write_text("{not json")
    assert live_supervisor(tmp_path / "broken.json") is None
    assert live_supervisor(tmp_path / "missing.json") is None
