"""A campaign run into a log file (not a terminal) still says how far it is: rich shows no live
bar there, so a plain line comes every twentieth of the way and at the end."""
from __future__ import annotations

import io

from rich.console import Console
from rich.progress import Progress, TextColumn

from services.hrc.experiment import LOG_LINES, advance


def _run(total: int, terminal: bool) -> list[str]:
    out = io.StringIO()
    console = Console(file=out, force_terminal=terminal, width=120)
    with Progress(TextColumn("{task.description}"), console=console, transient=True) as progress:
        bar = progress.add_task("plans", total=total, stored="")
        for k in range(total):
            advance(progress, bar, stored=f"results stored: {24 * (k + 1)}")
    return [line for line in out.getvalue().splitlines() if line.startswith("plans ")]


def test_a_log_gets_a_line_now_and_then_and_at_the_end():
    lines = _run(200, terminal=False)
    assert len(lines) == LOG_LINES
    assert lines[0].startswith("plans 10/200") and lines[-1].startswith("plans 200/200")
    assert lines[-1].endswith("results stored: 4800")
    assert len(_run(7, terminal=False)) == 7  # fewer steps than lines: one each


def test_a_terminal_gets_the_live_bar_only():
    assert not [line for line in _run(50, terminal=True) if "results stored" in line]
