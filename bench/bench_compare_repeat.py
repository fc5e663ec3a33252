"""Fresh `hrc experiment compare` runs one after the other, each on a new data folder and free
ports, as a new user runs it: how many succeed, and whether any service logged that the store
was unreachable (the stall of the flat-cost issue).

    .venv/bin/python bench/bench_compare_repeat.py [--repeats 10] [--runs 10] [--keep DIR]

Prints a line per run and a summary; exits 1 if a run failed or a log names the store unreachable.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import REPO, free_port

PATTERN = "store unreachable"


def one_run(base: Path, runs: int, learn_plans: int, timeout: float) -> tuple[int, float, dict[str, int], str]:
    env = {**os.environ, "HRC_DATA_DIR": str(base / "data"),
           "HRC_ZENOH_CONNECT": f"tcp/127.0.0.1:{free_port()}", "HRC_MONGO_URL": f"mongodb://127.0.0.1:{free_port()}",
           "HRC_API_PORT": str(free_port()), "HRC_HMI_PORT": str(free_port())}
    argv = [str(REPO / ".venv/bin/hrc"), "experiment", "compare", "--runs", str(runs), "--learn-plans",
            str(learn_plans), "--no-docs", "--out", str(base / "out")]
    t0 = time.monotonic()
    with open(base / "command.log", "wb") as out:
        try:
            rc = subprocess.run(argv, env=env, stdout=out, stderr=subprocess.STDOUT, timeout=timeout, cwd=REPO).returncode
        except subprocess.TimeoutExpired:
            rc = -1
    wall = time.monotonic() - t0
    hits = {}
    for log in sorted((base / "data" / "logs").glob("*.log")):
        n = log.read_text(errors="replace").count(PATTERN)
        if n:
            hits[log.stem] = n
    tail = (base / "command.log").read_text(errors="replace").strip().splitlines()
    return rc, wall, hits, tail[-1] if tail else ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--runs", type=int, default=10, help="runs of each plan per compare")
    ap.add_argument("--learn-plans", type=int, default=50)
    ap.add_argument("--timeout", type=float, default=1200, help="s per compare")
    ap.add_argument("--keep", type=Path, help="keep each run's data folder and logs here")
    args = ap.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="compare-repeat-"))
    failed = stalled = 0
    for i in range(args.repeats):
        base = root / f"run{i:02d}"
        shutil.rmtree(base, ignore_errors=True)
        base.mkdir(parents=True)
        rc, wall, hits, last = one_run(base, args.runs, args.learn_plans, args.timeout)
        failed += rc != 0
        stalled += bool(hits)
        print(f"run {i + 1:2d}: exit {rc:3d}, {wall:6.1f} s, '{PATTERN}' in logs: "
              f"{', '.join(f'{k} x{v}' for k, v in hits.items()) or 'none'}" + (f"  last line: {last}" if rc else ""),
              flush=True)
        if not args.keep:
            shutil.rmtree(base, ignore_errors=True)
    print(f"{args.repeats - failed} of {args.repeats} succeeded; {stalled} with '{PATTERN}' logged")
    if not args.keep:
        shutil.rmtree(root, ignore_errors=True)
    return 1 if failed or stalled else 0


if __name__ == "__main__":
    sys.exit(main())
