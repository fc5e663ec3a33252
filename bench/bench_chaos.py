"""The chaos campaign of issue 17, both ways a user runs the experiment: `hrc experiment learn`
with its own stack (as `make run` starts it) and on a stack `hrc up` started. Each is one
`hrc chaos` run (free ports, its own data folder and cell); its table is printed and kept in
<out>/<stack>-<stamp>/chaos.md.

    .venv/bin/python bench/bench_chaos.py [--plans 200] [--fault-every 12] [--seed 1] [--stack own,up] [--out DIR]

Exits 1 if a run lost or duplicated a result, left a plan without a stated end, ended with
statistics unlike an offline fit, left a process behind, or injected fewer than --min-faults
faults or --min-kinds kinds.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from benchlib import REPO


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plans", type=int, default=200)
    ap.add_argument("--fault-every", type=float, default=12.0, help="mean s between faults")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--stack", default="own,up")
    ap.add_argument("--min-faults", type=int, default=100)
    ap.add_argument("--min-kinds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=REPO / "out" / "chaos")
    args = ap.parse_args()
    failed = False
    for stack in args.stack.split(","):
        t0 = time.monotonic()
        argv = [str(REPO / ".venv/bin/hrc"), "chaos", "--plans", str(args.plans), "--seed", str(args.seed),
                "--stack", stack, "--fault-every", str(args.fault_every), "--out", str(args.out)]
        print(f"== {' '.join(argv[1:])}", flush=True)
        rc = subprocess.run(argv, cwd=REPO, env={"COLUMNS": "160", **os.environ}).returncode
        runs = sorted(args.out.glob(f"{stack}-*/chaos.json"), key=lambda p: p.stat().st_mtime)
        summary = json.loads(runs[-1].read_text()) if runs else {}
        kinds = {f["kind"] for f in summary.get("faults", [])}
        enough = len(summary.get("faults", [])) >= args.min_faults and len(kinds) >= args.min_kinds
        print(f"== {stack}: exit {rc}, {len(summary.get('faults', []))} faults of {len(kinds)} kinds "
              f"({'enough' if enough else f'fewer than {args.min_faults} faults or {args.min_kinds} kinds'}), "
              f"{time.monotonic() - t0:.0f} s wall (machine load makes this vary)", flush=True)
        failed |= rc != 0 or not enough
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
