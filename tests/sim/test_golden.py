"""The cell behaves as recorded: task events and sampled poses of fixed scenarios equal those
recorded from the cell before its split into modules (tests/support/cell_golden.py says how)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from support.cell_golden import record

GOLDEN = Path(__file__).with_name("golden_cell.json")


def _differences(want, got, path="", out=None):
    out = [] if out is None else out
    if isinstance(want, dict) and isinstance(got, dict):
        if want.keys() != got.keys():
            out.append(f"{path}: keys {sorted(want)} != {sorted(got)}")
        for k in want.keys() & got.keys():
            _differences(want[k], got[k], f"{path}/{k}", out)
    elif isinstance(want, list) and isinstance(got, list):
        if len(want) != len(got):
            out.append(f"{path}: {len(want)} items recorded, {len(got)} now")
        for i, (w, g) in enumerate(zip(want, got)):
            _differences(w, g, f"{path}[{i}]", out)
    elif isinstance(want, float) and isinstance(got, (int, float)) and not isinstance(got, bool):
        if not math.isclose(want, got, rel_tol=0.0, abs_tol=1e-9):
            out.append(f"{path}: recorded {want!r}, now {got!r}")
    elif want != got:
        out.append(f"{path}: recorded {want!r}, now {got!r}")
    return out


def test_cell_matches_the_recorded_scenarios():
    want = json.loads(GOLDEN.read_text())
    got = json.loads(json.dumps(record()))  # tuples as lists, as recorded
    diffs = _differences(want, got)
    assert not diffs, f"{len(diffs)} differences, first: " + "; ".join(diffs[:5])
