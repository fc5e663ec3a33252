"""`hrc stats …`: offline durations and synergies from a mongoexport of task results."""
from __future__ import annotations

import json
import re
import sys
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from services.runtime.extjson import ExtJsonError, read_documents

from .records import InvalidResultError

app = typer.Typer(help="Task durations and synergy coefficients from task results.",
                  no_args_is_help=True, add_completion=False)


class Method(str, Enum):
    paper = "paper"
    bayes = "bayes"
    rate = "rate"
    robust = "robust"


METHOD_HELP = ("paper (the authors' least squares) | bayes (their posterior) | rate (s relative to working "
               "alone) | robust (the cell model: rate with priors and a likelihood that copes with gross "
               "outliers; also prints the cell_model documents)")


@app.callback()
def _group() -> None:
    """Task durations and synergy coefficients from task results."""


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def _load(results: Path, skip_invalid: bool):
    from .records import load_results

    try:
        docs = read_documents(results)
    except ExtJsonError as exc:
        _fail(str(exc).splitlines()[0])
    try:
        table = load_results(docs, skip_invalid=skip_invalid)
    except InvalidResultError as exc:
        _fail(f"{results}: {exc}")
    if table.skipped:
        first = table.skipped[0]
        typer.echo(f"skipped {len(table.skipped)} invalid record(s) of {len(docs)} "
                   f"(first: {first})", err=True)
    return docs, table


@app.command()
def fit(
    results: Path = typer.Argument(..., help="Task results: mongoexport JSON array or JSON lines."),
    method: Method = typer.Option(Method.paper, "--method", help=METHOD_HELP),
    outliers: bool = typer.Option(False, "--outliers/--no-outliers",
                                  help="Drop what IsolationForest flags (the authors' rule), then fit: on the "
                                       "regression target (paper, bayes) or on each execution's work at a first fit "
                                       "(rate, robust). robust needs no such step (its contamination likelihood "
                                       "discounts gross outliers by itself); it takes the option for comparison."),
    out: Optional[Path] = typer.Option(None, "--out", help="Write the JSON here instead of stdout."),
    skip_invalid: bool = typer.Option(False, "--skip-invalid",
                                      help="Drop invalid records (count reported on stderr)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the outlier forest and the bayes sampler."),
) -> None:
    """Fit durations and synergies; print {"task_durations": [...], "task_synergies": [...]}
    (and "cell_model": [...] with --method robust)."""
    from .estimate import fit as fit_results

    _, table = _load(results, skip_invalid)
    try:
        result = fit_results(table, method.value, outliers=outliers, seed=seed)
        text = json.dumps(result.to_dict(), indent=2, allow_nan=False) + "\n"
    except ValueError as exc:
        _fail(str(exc))
    if out is None:
        sys.stdout.write(text)
        return
    try:
        out.write_text(text, encoding="utf-8")
    except OSError as exc:
        _fail(f"{out}: {exc.strerror or exc}")


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "recipe"


@app.command()
def charts(
    results: Path = typer.Argument(..., help="Task results: mongoexport JSON array or JSON lines."),
    out_dir: Path = typer.Option(Path("charts"), "--out-dir", help="Folder for the images."),
    method: Method = typer.Option(Method.paper, "--method", help=METHOD_HELP),
    recipe: Optional[list[str]] = typer.Option(None, "--recipe",
                                               help="Recipe(s) to draw a timeline of (default: the first)."),
    fmt: str = typer.Option("png", "--format", help="png or svg"),
    skip_invalid: bool = typer.Option(False, "--skip-invalid"),
) -> None:
    """Write durations.<fmt>, synergy_heatmap_<agent>.<fmt>, synergy_bars.<fmt> and
    timeline_<recipe>.<fmt>."""
    from . import charts as ch
    from .estimate import fit as fit_results

    if fmt not in ch.FORMATS:
        _fail(f"unsupported format {fmt!r}; expected png or svg")
    _, table = _load(results, skip_invalid)
    if len(table) == 0:
        _fail(f"{results}: no task results")
    try:
        synergies = fit_results(table, method.value).task_synergies
        out_dir.mkdir(parents=True, exist_ok=True)
        written = []

        def save(name: str, data: bytes) -> None:
            path = out_dir / f"{name}.{fmt}"
            path.write_bytes(data)
            written.append(path)

        save("durations", ch.durations_chart(table, fmt))
        if synergies:
            for agent in sorted({d["agent"] for d in synergies}):
                others = sorted({d["concurrent_agent"] for d in synergies if d["agent"] == agent})
                for other in others:
                    suffix = agent if len(others) == 1 else f"{agent}__{other}"
                    title = f"Synergy of {agent} tasks while {other} works ({method.value} fit)"
                    save(f"synergy_heatmap_{_slug(suffix)}",
                         ch.synergy_heatmap(synergies, agent, other, fmt=fmt, title=title))
            save("synergy_bars", ch.synergy_bars(synergies, fmt, title=f"Synergy coefficients ± std err "
                                                                       f"({method.value} fit)"))
        for rec in recipe or table.recipes[:1]:
            save(f"timeline_{_slug(rec)}", ch.timeline_chart(table, rec, fmt))
    except (ValueError, OSError) as exc:
        _fail(str(exc))
    for path in written:
        typer.echo(str(path))
