"""Planner commands, mounted by the lead as ``hrc plan``:

    hrc plan solve GOAL [--mode baseline|synergy|not-neighbouring] [--time-limit S] [--out plan.json]
                   [--properties FILE (--cell-model FILE | --durations FILE [--synergies FILE])]
                   [--model cell_model|paper] [--dispatch [--no-replan]]
    hrc plan evaluate PLAN (--cell-model FILE | --durations FILE [--synergies FILE]) [--goal GOAL --properties FILE]

GOAL: the authors' goal YAML or our JSON goal, or the name of a goal shipped in services/planner/goals
(``mosaic24``). PLAN: our JSON plan or the authors' solution YAML. Model files are mongoexport exports
(JSON array or JSON lines); --cell-model also takes the output of ``hrc stats fit --method robust``, and
gives a predicted mean makespan and 90 % interval besides the point prediction. Without model files (and
--properties) ``solve`` reads the cell's model from the store (HRC_MONGO_URL, HRC_MONGO_DB, HRC_CELL:
the cell model, or the paper's collections with --model paper) and stores the plan in ``plans``;
``--dispatch`` then runs it on the stack (the dispatcher, over Zenoh) until it ends and prints the
executed makespan from the dispatcher's record of the run. Errors exit with status 2 and one line on stderr.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from .errors import PlanningError
from .evaluator import evaluate_plan
from .goal import Goal, load_goal, load_task_properties
from .model import CellModel
from .plan import load_plan
from .storage import DEFAULT_MODEL
from .prediction import predict
from .solver import MODES, solve_goal

GOALS_DIR = Path(__file__).resolve().parent / "goals"


def builtin_goal(name: str) -> Path | None:
    """A goal shipped with the planner (services/planner/goals/<name>.yaml), by name."""
    path = GOALS_DIR / f"{name}.yaml"
    return path if name and "/" not in name and path.is_file() else None

app = typer.Typer(help="Plan shared human-robot work and predict plan makespans.", no_args_is_help=True,
                  add_completion=False, pretty_exceptions_enable=False)


def _fail(message: str) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(2)


def _need(path: Optional[Path], option: str, why: str) -> Path:
    if path is None:
        _fail(f"{option} FILE is required {why}")
    if not path.is_file():
        _fail(f"{option}: no such file: {path}")
    return path


def _load_model(durations: Optional[Path], synergies: Optional[Path], synergies_required: bool,
                cell_model: Optional[Path] = None) -> CellModel:
    if cell_model is not None:
        if durations is not None or synergies is not None:
            _fail("--cell-model replaces --durations/--synergies: give one or the other")
        return CellModel.from_cell_model_file(_need(cell_model, "--cell-model", ""))
    d = _need(durations, "--durations", "(expected durations per agent and task, or --cell-model; give no "
                                        "model file at all to read the store)")
    s = _need(synergies, "--synergies", "for this mode") if synergies_required or synergies is not None else None
    return CellModel.from_files(d, s)


@app.command("solve")
def solve(
    goal: Path = typer.Argument(..., help="goal file (the authors' YAML or our JSON goal) or a shipped goal name: mosaic24"),
    mode: str = typer.Option("synergy", "--mode", help="baseline | synergy | not-neighbouring"),
    time_limit: float = typer.Option(5.0, "--time-limit", help="seconds for the whole solve"),
    durations: Optional[Path] = typer.Option(None, "--durations", help="task durations export (default: the store)"),
    synergies: Optional[Path] = typer.Option(None, "--synergies", help="task synergies export (default: the store)"),
    cell_model: Optional[Path] = typer.Option(None, "--cell-model",
                                              help="cell model export or `hrc stats fit --method robust` output "
                                                   "(instead of --durations/--synergies)"),
    model_source: str = typer.Option(DEFAULT_MODEL, "--model",
                                     help="from the store: cell_model or paper (task_durations and "
                                          "task_synergies, planned with the rate law: an approximation)"),
    properties: Optional[Path] = typer.Option(None, "--properties", help="task properties export (default: the store)"),
    out: Optional[Path] = typer.Option(None, "--out", help="write the plan JSON here (default: stdout)"),
    avoid: list[str] = typer.Option([], "--avoid", help="not-neighbouring pair NAME_OR_ID,NAME_OR_ID (repeatable)"),
    avoid_threshold: float = typer.Option(1.2, "--avoid-threshold",
                                          help="without --avoid/goal pairs: keep apart pairs with synergy >= this"),
    time_unit: float = typer.Option(0.1, "--time-unit", help="solver time unit in seconds"),
    workers: int = typer.Option(2, "--workers", help="CP-SAT worker threads"),
    seed: int = typer.Option(0, "--seed", help="random seed (CP-SAT and the sequence search)"),
    cell: str = typer.Option("cell1", "--cell", envvar="HRC_CELL", help="cell id written into the plan"),
    recipe: Optional[str] = typer.Option(None, "--recipe", help="plan run id (default: generated)"),
    dispatch: bool = typer.Option(False, "--dispatch", help="run the plan on the stack and wait until it ends"),
    replan: bool = typer.Option(True, "--replan/--no-replan", help="let the planner service re-plan the run"),
    run_timeout: float = typer.Option(900.0, "--run-timeout", help="with --dispatch: seconds to wait for the run"),
    explore_fraction: Optional[float] = typer.Option(
        None, "--explore", help="explore for the cell model: the most informative plan near the planned one whose "
        "predicted makespan is at most (1 + this) times its, e.g. 0.03 (the summary says what it costs and brings)"),
) -> None:
    """Plan GOAL and print (or --out) the plan JSON; a one-line summary goes to stderr."""
    try:
        if explore_fraction is not None and not 0 <= explore_fraction <= 1:
            _fail(f"--explore must be a fraction between 0 and 1, not {explore_fraction:g}")
        if mode not in MODES:
            _fail(f"--mode must be one of {', '.join(MODES)}, not {mode!r}")
        if not goal.is_file():
            shipped = builtin_goal(str(goal))
            if shipped is None:
                _fail(f"goal file not found: {goal} (shipped goals: "
                      f"{', '.join(sorted(p.stem for p in GOALS_DIR.glob('*.yaml')))})")
            goal = shipped
        if not (time_limit > 0):
            _fail("time limit must be a positive number of seconds")
        pairs = None
        if avoid:
            pairs = []
            for item in avoid:
                parts = [p.strip() for p in item.split(",")]
                if len(parts) != 2 or not all(parts):
                    _fail(f"--avoid expects NAME_A,NAME_B, got {item!r}")
                pairs.append((parts[0], parts[1]))
        # Either every input from files (offline) or every input from the store.
        from_store = durations is None and synergies is None and cell_model is None and properties is None
        store = None
        cfg = None
        if from_store or dispatch:
            cfg, store = _open_store()
        try:
            if from_store:
                props = _store_properties(store)
                goal_obj = load_goal(goal, props)
                model = _store_model(store, model_source)
                if mode == "synergy" and not model.synergies:
                    typer.echo("warning: the store has no synergies for this cell: the synergy plan ignores "
                               "coupling (learn them with `hrc experiment learn`)", err=True)
            else:
                props = load_task_properties(_need(properties, "--properties",
                                                   "(who may do each task) when the model comes from files"))
                goal_obj = load_goal(goal, props)
                needs_synergies = mode == "synergy" or (mode == "not-neighbouring" and pairs is None
                                                        and not goal_obj.not_neighbouring)
                model = _load_model(durations, synergies, needs_synergies and cell_model is None, cell_model)
            if cfg is not None:
                cell = cfg.cell
            plan = solve_goal(goal_obj, model, mode, time_limit=time_limit, time_unit=time_unit, num_workers=workers,
                              seed=seed, avoid_pairs=pairs, avoid_threshold=avoid_threshold, cell=cell, recipe=recipe)
            if explore_fraction is not None:
                from .exploration import explore
                from .prediction import DEFAULT_SAMPLES

                plan = explore(goal_obj, model, plan, explore_fraction, seed=seed, samples=DEFAULT_SAMPLES)
            plan_id = None
            if store is not None and (from_store or dispatch):
                plan_id = _store_plan(store, plan, goal_obj, replan)
            doc = plan.to_dict()
            if plan_id:
                doc["plan_id"] = plan_id
            if out is not None:
                try:
                    out.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
                except OSError as exc:
                    _fail(f"cannot write {out}: {exc.strerror or exc}")
            elif not dispatch:
                typer.echo(json.dumps(doc, indent=2))
            p = plan.planner
            typer.echo(f"{p['mode']}: predicted makespan {p['predicted_makespan']:.2f} s{_interval(p.get('prediction'))}, "
                       f"{p['status']}, objective {p['objective']:.2f} s, bound {p['bound']:.2f} s, "
                       f"gap {100 * p['gap']:.1f} %, {p['solve_time']:.2f} s" + (f", wrote {out}" if out else "")
                       + (f", stored as plan {plan_id}" if plan_id else ""), err=True)
            if "exploration" in p:
                x = p["exploration"]
                typer.echo(f"exploration (at most +{100 * x['max_increase']:g} %): predicted makespan "
                           f"{100 * x['makespan_increase']:+.2f} % over the production plan's {x['production_makespan']:.2f} s, "
                           f"expected information {x['information']:.3f} nats (production plan: "
                           f"{x['production_information']:.3f}), {x['candidates']} candidates within the bound", err=True)
            for w in model.warnings:
                typer.echo(f"warning: {w}", err=True)
            if dispatch:
                _dispatch(cfg, store, doc, run_timeout)
        finally:
            if store is not None:
                store.close()
    except PlanningError as exc:
        _fail(str(exc))


def _interval(prediction: dict | None) -> str:
    if not prediction:
        return ""
    lo, hi = prediction["interval"]
    return f" (mean {prediction['mean']:.2f} s, {100 * prediction['level']:.0f} % of runs in [{lo:.2f}, {hi:.2f}] s)"


def _open_store():
    from services.runtime.config import ConfigError, RuntimeConfig
    from services.runtime.store import Store

    try:
        cfg = RuntimeConfig.from_env()
    except ConfigError as exc:
        _fail(str(exc))
    return cfg, Store(cfg)


def _unreachable(store, exc: Exception) -> None:
    detail = (str(exc).splitlines() or [type(exc).__name__])[0].split(" (configured timeouts")[0][:160]
    _fail(f"store unreachable at {store.cfg.mongo_where}: {detail}")


def _store_properties(store):
    from services.runtime.store import StoreUnavailable

    from .storage import load_properties

    try:
        return load_properties(store)
    except StoreUnavailable as exc:
        _unreachable(store, exc)


def _store_model(store, source: str = DEFAULT_MODEL) -> CellModel:
    from services.runtime.store import StoreUnavailable

    from .storage import load_model

    try:
        return load_model(store, source=source)
    except StoreUnavailable as exc:
        _unreachable(store, exc)


def _store_plan(store, plan, goal_obj: Goal, replan: bool) -> str:
    import uuid

    from services.runtime import clock
    from services.runtime import store as st
    from services.runtime.collections import plans

    plan_id = "p-" + uuid.uuid4().hex[:12]
    plan.planner.update(goal=goal_obj.to_dict(), replan=replan, created=clock.now(), plan_id=plan_id)
    try:
        plans.put(store, plans.document(plan.to_dict(), plan_id))
    except st.StoreUnavailable as exc:
        _unreachable(store, exc)
    return plan_id


def _dispatch(cfg, store, doc: dict, run_timeout: float) -> None:
    """Submit the plan, follow it until it ends, print the executed makespan."""
    import threading

    import zenoh

    from services.clients import DispatcherClient
    from services.runtime.access import OPERATOR
    from services.runtime.bus import Bus, BusError, RemoteError
    from services.runtime.lifecycle import Stopped, work_until_stopped
    from services.runtime.collections.plan_runs import executed_makespan
    from services.runtime.service import stop_event

    recipe = doc["recipe"]
    replans: list[dict] = []

    def on_event(ev: dict) -> None:
        if ev["event"] == "replanned":
            replans.append(ev)
            typer.echo(f"re-planned ({len(replans)})", err=True)

    def follow() -> tuple[dict, dict]:
        with Bus(cfg, OPERATOR) as bus:
            dispatcher = DispatcherClient(bus, watch=True)
            try:
                reply = dispatcher.submit(doc)
            except RemoteError as exc:
                _fail(f"the dispatcher refused the plan: {exc.reason}")
            except BusError as exc:
                _fail(f"no dispatcher answered ({exc}); is the stack running (hrc up)?")
            if not reply.get("accepted"):
                _fail(f"the dispatcher did not accept plan run {recipe}: {reply}")
            submitted.set()
            typer.echo(f"dispatched as plan run {recipe}", err=True)
            try:
                end = dispatcher.follow(recipe, run_timeout, on_event, stop)
            except TimeoutError as exc:
                _fail(str(exc))
            try:
                return end, dispatcher.status(recipe)
            except BusError as exc:
                _fail(f"plan run {recipe} {end['status']}, but the dispatcher did not tell its times: {exc}")

    # SIGTERM, SIGINT or SIGHUP end the command at once; the plan run goes on in the cell.
    stop, submitted = stop_event(), threading.Event()
    try:
        end, run = work_until_stopped(stop, follow)
    except zenoh.ZError as exc:
        _fail(f"no Zenoh router at {cfg.zenoh_connect}: {exc}")
    except Stopped as exc:
        exc.wait_for_worker()
        typer.echo(f"error: {exc}: " + (f"no longer following plan run {recipe}, which goes on in the cell "
                                        f"(cancel it with POST /plan-runs/{recipe}/cancel)" if submitted.is_set()
                                        else "the plan was not dispatched"), err=True)
        raise typer.Exit(exc.exit_code)
    n_replans = int((run.get("plan", {}).get("planner") or {}).get("replans", 0))
    makespan, n = executed_makespan(run)
    if end["status"] != "finished":
        _fail(f"plan run {recipe} {end['status']}: {end['reason']}")
    predicted = doc["planner"]["predicted_makespan"]
    typer.echo(f"executed makespan {makespan:.2f} s (predicted {predicted:.2f} s), {n} results, "
               f"{n_replans} re-plans, plan run {recipe}")


@app.command("evaluate")
def evaluate(
    plan: Path = typer.Argument(..., help="our JSON plan or the authors' solution YAML"),
    durations: Optional[Path] = typer.Option(None, "--durations", help="task durations export"),
    synergies: Optional[Path] = typer.Option(None, "--synergies",
                                             help="task synergies export (omit: no coupling)"),
    cell_model: Optional[Path] = typer.Option(None, "--cell-model",
                                              help="cell model export or `hrc stats fit --method robust` output "
                                                   "(instead of --durations/--synergies): also the mean and 90 % "
                                                   "interval of one run"),
    samples: int = typer.Option(1000, "--samples", min=10, max=100000, help="Monte Carlo runs (with --cell-model)"),
    goal: Optional[Path] = typer.Option(None, "--goal", help="goal of an authors' solution (names, precedences)"),
    properties: Optional[Path] = typer.Option(None, "--properties", help="task properties export (with --goal)"),
    hold_to_planned: bool = typer.Option(False, "--hold-to-planned", help="no task starts before its planned start"),
    as_json: bool = typer.Option(False, "--json", help="print the predicted schedule as JSON"),
) -> None:
    """Predict PLAN's makespan under the learned model (ASAP execution, coupled durations)."""
    try:
        if not plan.is_file():
            _fail(f"plan file not found: {plan}")
        model = _load_model(durations, synergies, False, cell_model)
        goal_obj: Goal | None = None
        if goal is not None:
            if not goal.is_file():
                _fail(f"goal file not found: {goal}")
            goal_obj = load_goal(goal, load_task_properties(_need(properties, "--properties", "with --goal")))
        p = load_plan(plan, goal=goal_obj, model=model)
        ev = evaluate_plan(p, model, hold_to_planned=hold_to_planned)
        prediction = None if hold_to_planned else predict(p, model, samples=samples)
        if as_json:
            typer.echo(json.dumps({"predicted_makespan": round(ev.makespan, 4),
                                   **({"prediction": prediction.to_dict()} if prediction else {}),
                                   "tasks": [{"id": t.id, "agent": t.agent, "name": t.name,
                                              "t_start": round(ev.t_start[t.id], 4),
                                              "t_end": round(ev.t_end[t.id], 4)} for t in p.tasks]}, indent=2))
        else:
            typer.echo(f"predicted makespan: {ev.makespan:.3f} s{_interval(prediction.to_dict() if prediction else None)}")
            ends = [t.t_end_planned for t in p.tasks]
            if any(ends):  # the plan's own schedule (the authors' solutions carry their planner's times)
                typer.echo(f"  planned in the file: {max(ends) - min(t.t_start_planned for t in p.tasks):.3f} s")
            ends: dict[str, float] = {}
            for t in p.tasks:
                ends[t.agent] = max(ends.get(t.agent, 0.0), ev.t_end[t.id])
            for agent, busy in sorted(ev.agent_busy(p).items()):
                typer.echo(f"  {agent}: busy {busy:.3f} s, done at {ends[agent]:.3f} s")
    except PlanningError as exc:
        _fail(str(exc))


def main() -> None:  # pragma: no cover - convenience for `python -m services.planner.cli`
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
