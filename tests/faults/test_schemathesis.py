"""schemathesis against the REST API's own OpenAPI document, on a live API process with the
reference data: no 5xx, status codes and bodies as documented."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from harness import SAFETY_AREAS, free_port, wait_port


def test_schemathesis_finds_no_server_error(start, stack_env, tmp_path):
    port = free_port()
    env = {**stack_env, "HRC_API_PORT": str(port), "HRC_API_TOKEN": "fuzz-token"}
    subprocess.run([sys.executable, "-m", "services.hrc.main", "import", str(SAFETY_AREAS)],
                   env={**os.environ, **env}, check=True, capture_output=True, timeout=60)
    from services.hrc.stack import SERVICES
    for name in [s for s in SERVICES if s not in ("api", "hmi")]:  # what the API forwards to
        start([sys.executable, "-m", f"services.{name}"], env, name)
    api = start([sys.executable, "-m", "services.api"], env, "api")
    wait_port(port, api.p)
    from services.runtime.bus import Bus
    from services.runtime.config import RuntimeConfig
    from harness import wait_until
    with Bus(RuntimeConfig.from_env(stack_env), "operator") as bus:
        wait_until(lambda: set(SERVICES) - {"hmi"} <= bus.alive_services(0.5), 40,
                   what="services alive")
    st = Path(sys.executable).with_name("schemathesis")
    r = subprocess.run([str(st), "run", f"http://127.0.0.1:{port}/openapi.json",
                        "--checks", "not_a_server_error,status_code_conformance,content_type_conformance,"
                                    "response_schema_conformance",
                        "--phases", "examples,fuzzing", "--max-examples", "25", "--workers", "2",
                        "--header", "Authorization: Bearer fuzz-token", "--seed", "1", "--no-color"],
                       capture_output=True, text=True, timeout=600, env={**os.environ, "SCHEMATHESIS_HOOKS": ""},
                       cwd=tmp_path)  # its report folder goes there, not into the repo
    out = r.stdout + r.stderr
    summary = [line for line in out.splitlines() if re.search(r"test cases|passed|failed|errors?", line, re.I)]
    print("\n".join(summary[-12:]))
    assert r.returncode == 0, out[-6000:]
