"""Command line of the simulated cell (typer). Mounted by the `hrc` CLI as `hrc sim ...`; also
runs alone as `python -m sim ...`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

app = typer.Typer(help="Simulated ETFA workcell (pybullet): measurements and renders.", no_args_is_help=True)

_CONFIG = typer.Option(None, "--config", help="cell config YAML (default: the packaged sim/cell.yaml)")


def _fail(exc: Exception) -> None:
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(2)


@app.command()
def coupling(
    repetitions: int = typer.Option(20, "--repetitions", "-n", min=1, help="executions per condition"),
    seed: int = typer.Option(0, help="random seed (same seed, same table)"),
    config: Optional[Path] = _CONFIG,
) -> None:
    """Mean duration of each robot task with the human idle or starting pick_blue_box,
    place_blue_box_<human>, pick_white_box or place_white_box at the same time (a place after
    its pick, so the human holds the cube), and the slowdown ratios."""
    from .coupling import format_table, measure_coupling
    from .errors import SimError

    try:
        rows = measure_coupling(repetitions, seed, config)
    except (SimError, ValueError, RuntimeError) as exc:
        _fail(exc)
    typer.echo(format_table(rows))


@app.command()
def render(
    out: Path = typer.Argument(..., help="PNG file to write"),
    width: int = typer.Option(960, min=16, max=4096),
    height: int = typer.Option(600, min=16, max=4096),
    scene: str = typer.Option("midplan", help="midplan (both agents in the shared area) or home"),
    seed: int = typer.Option(0),
    config: Optional[Path] = _CONFIG,
) -> None:
    """Render the cell to a PNG with the CPU renderer (no GPU or display needed)."""
    from .cell import Cell
    from .errors import SimError
    from .plan import drive_to_conflict

    if scene not in ("midplan", "home"):
        _fail(ValueError(f"unknown scene {scene!r}; use midplan or home"))
    try:
        with Cell(config_path=config, seed=seed) as cell:
            if scene == "midplan":
                drive_to_conflict(cell)
            png = cell.render_png(width, height)
        out.write_bytes(png)
    except (SimError, ValueError, OSError) as exc:
        _fail(exc)
    typer.echo(f"wrote {out} ({len(png)} bytes)")


@app.command("run-plan")
def run_plan_cmd(
    seed: int = typer.Option(0),
    as_json: bool = typer.Option(False, "--json", help="one JSON task event per line"),
    config: Optional[Path] = _CONFIG,
) -> None:
    """Execute the mosaic-24 plan (robot 4 orange + 2 blue, human 4 white + 2 blue) and list the
    task events."""
    from .cell import Cell
    from .errors import SimError
    from .plan import mosaic24_plan, run_plan

    try:
        with Cell(config_path=config, seed=seed) as cell:
            events = run_plan(cell, mosaic24_plan(cell))
            makespan = cell.sim_time
    except (SimError, ValueError) as exc:
        _fail(exc)
    for ev in events:
        if as_json:
            typer.echo(json.dumps(ev.as_dict()))
        else:
            typer.echo(f"{ev.t_start:8.2f} {ev.t_end:8.2f} {ev.duration:6.2f} s  {ev.agent:<16} {ev.task:<32} "
                       f"outcome={ev.outcome} {ev.slot or ''}")
    if not as_json:
        typer.echo(f"makespan {makespan:.2f} s")


@app.command()
def tasks(config: Optional[Path] = _CONFIG) -> None:
    """Print the task catalogue (authors' task-properties shape) as JSON."""
    from .config import load_config
    from .errors import SimError

    try:
        cfg = load_config(config)
    except SimError as exc:
        _fail(exc)
    from .tasks import build_catalogue

    specs = build_catalogue(cfg.robot.name, cfg.human.name)
    typer.echo(json.dumps([s.to_properties() for s in specs.values()], indent=2))


@app.command("experiment-check")
def experiment_check_cmd(
    plans: int = typer.Option(20, "--plans", min=1,
                              help="random plans to execute (10 is too few on some seeds, see sim/experiment.py)"),
    seed: int = typer.Option(0, help="random seed (plans and durations)"),
    method: str = typer.Option("paper", help="synergy estimator: paper, bayes or rate"),
    out: Optional[Path] = typer.Option(None, "--out", help="also write the task results (JSON array) here"),
    config: Optional[Path] = _CONFIG,
) -> None:
    """The paper's experiment: random plans (robot 4 orange + 2 blue, human 4 white + 2 blue pick/place
    pairs in random order), synergies fitted with the statistics library, and the Fig. 5 check
    (robot s > 1 while the human picks/places blue, <= 1.05 while it handles white). Exit 1 if the
    check fails."""
    from .errors import SimError
    from .experiment import experiment_check, format_report

    if method not in ("paper", "bayes", "rate"):
        _fail(ValueError(f"unknown method {method!r}; use paper, bayes or rate"))
    try:
        rep = experiment_check(plans, seed, method, config)
        if out is not None:
            out.write_text(json.dumps(rep.results, indent=1))
    except (SimError, ValueError, RuntimeError, OSError) as exc:
        _fail(exc)
    typer.echo(format_report(rep))
    if not rep.passed:
        raise typer.Exit(1)


if __name__ == "__main__":
    app()
