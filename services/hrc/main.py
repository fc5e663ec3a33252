"""`hrc`: the command line of coworkcell (stack control, data exchange, offline tools)."""
from __future__ import annotations

import importlib
import os
import secrets
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from services.runtime.access import OPERATOR
from services.runtime.config import ConfigError, RuntimeConfig

app = typer.Typer(help="coworkcell: learn task durations and human-robot synergies, plan shared work.",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)
err = Console(stderr=True)


def fail(message: str, code: int = 2) -> None:
    print(f"error: {message}", file=sys.stderr)  # one line, never wrapped
    raise typer.Exit(code)


def config() -> RuntimeConfig:
    try:
        return RuntimeConfig.from_env()
    except ConfigError as exc:
        fail(str(exc))


def _mount_optional(module: str, name: str, help_text: str) -> None:
    """Sub-commands of a service's cli.py, mounted when that service is installed."""
    try:
        sub = importlib.import_module(module).app
    except ModuleNotFoundError as exc:
        if exc.name and module.startswith(exc.name):
            return
        raise
    app.add_typer(sub, name=name, help=help_text)


_mount_optional("services.statistics.cli", "stats", "Durations and synergies from task results (offline).")
_mount_optional("services.planner.cli", "plan", "Plan a goal and evaluate plans (offline).")
_mount_optional("sim.cli", "sim", "The simulated workcell: coupling table, renders, plan runs (offline).")


@app.command()
def router() -> None:
    """Run a Zenoh router (a Python session in router mode) on HRC_ZENOH_LISTEN, with
    user/password authentication and the access control of services.runtime.access."""
    import json

    import zenoh

    from services.runtime import access
    from services.runtime.log import setup_logging
    from services.runtime.service import stop_event

    from .stack import router_endpoint

    cfg = config()
    endpoint = router_endpoint(cfg)
    log = setup_logging("router", cfg.log_level)
    stop = stop_event()
    try:
        roster = access.Roster.of(cfg)
        dictionary = access.ensure_credentials(cfg.credentials_path, roster)
    except (ValueError, OSError) as exc:
        fail(f"cannot set up the bus credentials in {cfg.credentials_path}: {exc}")
    zc = zenoh.Config()
    for key, value in access.router_config(roster, [endpoint], str(dictionary.resolve())).items():
        zc.insert_json5(key, json.dumps(value))
    try:
        session = zenoh.open(zc)
    except zenoh.ZError as exc:
        fail(f"cannot open the router on {endpoint}: {exc}")
    with session:
        log.info("router listening", extra={"endpoint": endpoint, "credentials": str(cfg.credentials_path)})
        stop.wait()


def _stack(cfg: RuntimeConfig, names: tuple[str, ...], router: bool, docstore: bool, extra_env: dict[str, str],
           stop, component_env: dict[str, dict[str, str]] | None = None):
    """A supervisor for the stack, its children started; exits with a clear line if it cannot,
    raises Stopped (its children stopped) if a signal comes meanwhile. Every identity's bus
    credentials are made on first start (the router and the services read them from the
    credentials folder)."""
    from services.runtime import access
    from services.runtime.lifecycle import Stopped

    from . import stack
    from .supervisor import Supervisor, state_path

    if docstore and not stack.DOCSTORE_BIN.exists():
        fail(f"{stack.DOCSTORE_BIN} is missing: build it with `make docstore` (or pass --no-docstore)")
    try:
        access.ensure_credentials(cfg.credentials_path, access.Roster.of(cfg))
    except (ValueError, OSError) as exc:
        fail(f"cannot set up the bus credentials in {cfg.credentials_path}: {exc}")
    comps = stack.components(cfg, router, docstore, names, int(os.environ.get("HRC_HMI_PORT", "8080")))
    for c in comps:
        c.env.update(extra_env)
        c.env.update((component_env or {}).get(c.name, {}))
    data = Path(cfg.data_dir)
    sup = Supervisor(comps, data / "logs", state_path(data))
    # before the start, which a signal may interrupt
    err.print(f"stack starting: {', '.join(c.name for c in comps if not c.infra)} (logs in {data / 'logs'}, "
              f"bus credentials in {cfg.credentials_path})")
    try:
        sup.start(stop=stop)
    except Stopped:
        sup.stop()
        raise
    except RuntimeError as exc:
        sup.stop()
        fail(str(exc), 1)
    return sup


def _wait_alive(cfg: RuntimeConfig, names, stop, timeout: float = 60.0) -> None:
    """Until every service's liveliness token is there (run it under work_until_stopped, whose
    thread restarts a child that dies meanwhile)."""
    from services.runtime.bus import Bus
    from services.runtime.lifecycle import check

    deadline = time.monotonic() + timeout
    with Bus(cfg, OPERATOR, wait=timeout, stop=stop) as bus:
        while True:
            check(stop)
            missing = set(names) - bus.alive_services(0.5)
            if not missing:
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"not alive after {timeout:g} s: {', '.join(sorted(missing))}")


@app.command()
def up(
    router: bool = typer.Option(True, help="start a local Zenoh router"),
    docstore: bool = typer.Option(True, help="start the embedded docstore (FerretDB); off to use HRC_MONGO_URL as is"),
    services: Optional[str] = typer.Option(None, help="comma-separated subset of services to run"),
    import_path: Optional[Path] = typer.Option(None, "--import", help="once the stack is up, import this mongoexport file or folder"),
) -> None:
    """Start the whole stack as child processes; restart any that dies; Ctrl-C stops all."""
    from services.runtime.lifecycle import Stopped, work_until_stopped
    from services.runtime.log import setup_logging
    from services.runtime.service import stop_event

    from . import stack

    cfg = config()
    names = tuple(stack.SERVICES if services is None else [s for s in services.split(",") if s])
    unknown = [n for n in names if n not in stack.SERVICES]
    if unknown:
        fail(f"unknown service(s): {', '.join(unknown)}; known: {', '.join(stack.SERVICES)}")
    docs = _import_files(import_path) if import_path is not None else None  # a bad file: before any child
    setup_logging("supervisor", cfg.log_level)
    pins = {}
    if "hmi" in names and not os.environ.get("HRC_HMI_PIN") and os.environ.get("HRC_HMI_MODE", "operator") == "operator":
        pins = _hmi_pins(cfg)
    stop = stop_event()
    try:
        sup = _stack(cfg, names, router, docstore, {}, stop,
                     {identity: {"HRC_HMI_PIN": pin} for identity, pin in pins.items()})
    except Stopped:
        return
    try:
        if docs is not None:
            work_until_stopped(stop, lambda: _import_when_up(cfg, docs, stop), sup)
        err.print("Ctrl-C stops the stack")
        sup.run(stop)
    except Stopped:
        pass  # the usual end of `hrc up`
    except (RuntimeError, ValueError) as exc:  # a store that never came
        sup.stop()
        fail(str(exc), 1)
    sup.stop()


def _import_files(path: Path, collection: str | None = None, skip_invalid: bool = False):
    """The documents of a mongoexport file or folder, every file read and validated before any
    store or stack is touched (exit 2 with one line if one is unusable)."""
    from services.runtime.extjson import ExtJsonError

    from .exchange import ImportError_, load_import

    try:
        return load_import(path, collection, skip_invalid)
    except (ImportError_, ExtJsonError) as exc:
        fail(str(exc))


def _hmi_pins(cfg: RuntimeConfig) -> dict[str, str]:
    """Each HMI's operator PIN (one per human), made on first start in the credentials folder
    and shown here; HRC_HMI_PIN sets one PIN for all instead."""
    from services.runtime import access

    from .stack import alive_names

    base = int(os.environ.get("HRC_HMI_PORT", "8080"))
    pins = {}
    for i, identity in enumerate(alive_names(cfg, ("hmi",))):
        path = cfg.credentials_path / f"{identity}.pin"
        pins[identity] = access.read_secret(path) or f"{secrets.randbelow(10**6):06d}"
        access.write_secret(path, pins[identity])
        err.print(f"HMI of {identity.removeprefix('hmi-')}: http://127.0.0.1:{base + i}/ PIN {pins[identity]} "
                  f"(in {path}; set HRC_HMI_PIN to choose one)")
    return pins


def _import_when_up(cfg: RuntimeConfig, loaded, stop) -> None:
    from services.runtime.lifecycle import check
    from services.runtime.store import Store

    from .exchange import write_import

    with Store(cfg) as store:
        deadline = time.monotonic() + 30
        while True:
            check(stop)
            try:
                store.ensure_indexes()
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"store at {cfg.mongo_where} not reachable for the import")
                stop.wait(0.2)
        for r in write_import(store, loaded, cfg.cell):
            err.print(f"imported {r.collection}: {r.new} new, {r.present} already present")
    err.print(f"REST API: http://127.0.0.1:{os.environ.get('HRC_API_PORT', '8000')}/docs, "
              f"HMI: http://127.0.0.1:{os.environ.get('HRC_HMI_PORT', '8080')}/")


def _stack_running(cfg: RuntimeConfig) -> bool:
    """Whether a stack runs: a live supervisor (`hrc up`, or an experiment's own stack) keeps the
    state file of this data folder, even while a fault has some of its services restarting, or
    every service of a stack is alive on the configured router."""
    import zenoh

    from services.runtime.bus import Bus

    from . import stack
    from .supervisor import live_supervisor, state_path

    if live_supervisor(state_path(cfg.data_dir)) is not None:
        return True
    try:
        with Bus(cfg, OPERATOR) as bus:
            return set(stack.alive_names(cfg)) <= bus.alive_services(1.0)
    except zenoh.ZError:  # no router: no stack yet
        return False


def _simulated_stack(cfg: RuntimeConfig, stop):
    """A new stack whose HMI forwards human tasks to the simulated human, returned once every
    service is alive; stopped again if that fails or a signal comes meanwhile."""
    from services.runtime.lifecycle import work_until_stopped

    from . import stack

    sup = _stack(cfg, stack.SERVICES, True, True, {"HRC_HMI_MODE": "simulation", "HRC_HMI_PIN": ""}, stop)
    try:
        work_until_stopped(stop, lambda: _wait_alive(cfg, stack.alive_names(cfg), stop), sup)
    except BaseException as exc:
        sup.stop()
        if isinstance(exc, RuntimeError) and not isinstance(exc, typer.Exit):
            fail(str(exc), 1)
        raise
    return sup


@contextmanager
def _experiment_stack():
    """What both experiment commands run in: the config, quiet logging, the stop signal, a
    console and the simulated stack (the running one, else a new one, stopped at the end); a
    failed run ends with one readable line. Their work runs under work_until_stopped, so the
    stack's children are restarted while it runs and a signal stops everything from any phase."""
    from services.runtime.bus import BusError, RemoteError
    from services.runtime.lifecycle import Stopped
    from services.runtime.log import setup_logging
    from services.runtime.service import stop_event

    cfg = config()
    setup_logging("experiment", "WARNING")
    stop = stop_event()
    console = Console()
    own = not _stack_running(cfg)
    if not own:
        console.print("using the running stack (its HMI must be in simulation mode)")
    sup = stopped = None
    try:
        sup = _simulated_stack(cfg, stop) if own else None
        yield cfg, console, stop, sup
    except Stopped as exc:
        stopped = exc
    except typer.Exit:  # already said (a click Exit is a RuntimeError too)
        raise
    except RemoteError as exc:
        fail(exc.reason, 1)
    except (BusError, RuntimeError, ValueError) as exc:
        fail(str(exc), 1)
    finally:
        if sup:
            sup.stop()
    if stopped is not None:
        stopped.wait_for_worker()
        print(f"error: {stopped} before the end: "
              + ("the stack it started is stopped" if own else "the running stack goes on; a plan run it started "
                 "may still be running (see GET /plan-runs)"), file=sys.stderr)
        raise typer.Exit(stopped.exit_code)


experiment_app = typer.Typer(help="The paper's experiment on the live stack.", no_args_is_help=True)
app.add_typer(experiment_app, name="experiment")


@experiment_app.command("learn")
def experiment_learn(
    plans: int = typer.Option(50, min=1, max=100000, help="random plans to execute"),
    seed: int = typer.Option(0, help="seed of the random plans"),
    out: Path = typer.Option(Path("out/experiment"), help="folder for collections, charts and report.md"),
    serve: bool = typer.Option(True, "--serve/--exit", help="keep the REST API and the HMI serving afterwards"),
    method: str = typer.Option("paper", help="statistics method: paper, bayes, rate or robust"),
    strategy: str = typer.Option("random", help="learning plans: random (the authors') or designed (each plan the "
                                 "most informative for the cell model after the plans before it, by --criterion)"),
    budget: Optional[int] = typer.Option(None, min=1, max=100000, help="most plans to run (default: --plans)"),
    target_stderr: Optional[float] = typer.Option(None, "--target-stderr", min=0.0, help="stop once every synergy "
                                                  "coefficient's std_err (cell model) is at most this"),
    criterion: Optional[str] = typer.Option(None, help="designed plans only: A (default; the least summed posterior "
                                            "variance of the coefficients) or D (the least log det of each task's "
                                            "posterior covariance: every coefficient's relative precision alike)"),
) -> None:
    """Run ETFA plans (random or designed) in the simulated cell, learn durations and synergies, report them."""
    from services.runtime.bus import Bus
    from services.runtime.lifecycle import work_until_stopped
    from services.runtime.store import Store
    from services.statistics import FIG5_FINDING

    from . import experiment as exp

    if method not in ("paper", "bayes", "rate", "robust"):
        fail(f"unknown method {method!r}; expected paper, bayes, rate or robust")
    try:
        exp.check_campaign(strategy, criterion or "A")
    except ValueError as exc:
        fail(str(exc))
    if criterion is not None and strategy != "designed":
        fail("--criterion applies to --strategy designed only (random plans are not chosen)")
    plans = budget or plans
    t_start = time.monotonic()
    with _experiment_stack() as (cfg, console, stop, sup):
        def campaign():
            with Bus(cfg, OPERATOR, wait=30, stop=stop) as bus, Store(cfg) as store:
                camp = exp.run_campaign(cfg, bus, store, plans, seed, console, method, strategy=strategy,
                                        target_stderr=target_stderr, criterion=criterion or "A", stop=stop)
                console.print(exp.durations_table(camp.durations))
                console.print(exp.matrix_table(camp.synergies, exp.ROBOT, exp.HUMAN))
                console.print(exp.matrix_table(camp.synergies, exp.HUMAN, exp.ROBOT))
                return camp, exp.write_outputs(out, cfg, bus, store, camp, plans, seed, stop)

        camp, problems = work_until_stopped(stop, campaign, sup)
        if camp.curve:
            last = camp.curve[-1]
            console.print(f"{camp.strategy} plans: {len(camp.recipes)} run (stopped at the {camp.stopped}); cell model "
                          f"max std_err {exp.fmt_value(last['max_std_err'])}, median {exp.fmt_value(last['median_std_err'])}, "
                          f"{last['unknown']} coefficients not seen yet"
                          + (f"; plan choice {max(camp.choice_seconds):.2f} s at most" if camp.choice_seconds else ""))
        plans = len(camp.recipes)
        console.print(f"{camp.results} results stored for {plans} plans ({exp.ended_summary(camp)}); "
                      f"campaign {camp.wall:.1f} s, total {time.monotonic() - t_start:.1f} s wall")
        console.print(f"paper finding ({FIG5_FINDING}): "
                      + ("reproduced" if not problems else "NOT reproduced: " + "; ".join(problems)))
        console.print(f"report: {out / 'report.md'}")
        if serve and sup:
            console.print(f"REST API: http://127.0.0.1:{os.environ.get('HRC_API_PORT', '8000')}/synergy-matrix"
                          f"?agent={exp.ROBOT}&concurrent_agent={exp.HUMAN}  HMI: "
                          f"http://127.0.0.1:{os.environ.get('HRC_HMI_PORT', '8080')}/  (Ctrl-C stops)")
            sup.run(stop)


@experiment_app.command("compare")
def experiment_compare(
    runs: int = typer.Option(30, min=1, max=10000, help="executions of each plan"),
    time_limit: float = typer.Option(5.0, min=0.1, max=600, help="planner time limit per plan, s"),
    goal: Optional[Path] = typer.Option(None, help="goal file (default: the shipped mosaic-24 goal)"),
    learn_plans: int = typer.Option(50, min=1, max=100000, help="random plans to learn synergies from, if the store has none"),
    seed: int = typer.Option(0, help="seed of the learning plans and of the planner"),
    replan: bool = typer.Option(False, "--replan/--no-replan", help="let the planner re-plan the runs online"),
    out: Path = typer.Option(Path("out/compare"), help="folder for comparison.md/.json and plan_comparison.png"),
    docs: bool = typer.Option(True, "--docs/--no-docs", help="also write the chart to docs/plan_comparison.png"),
    model: str = typer.Option("cell_model", help="what the planner plans with: cell_model (predicted mean "
                                                 "and 90 % interval) or paper (the authors' durations and synergies)"),
) -> None:
    """Baseline against synergy plans of a goal, each executed RUNS times (alternately) in the simulated cell."""
    from services.planner.errors import PlanningError
    from services.runtime.bus import Bus
    from services.runtime.collections import task_synergies
    from services.runtime.config import REPO_ROOT
    from services.runtime.lifecycle import work_until_stopped
    from services.runtime.store import Store

    from . import experiment as exp

    if model not in ("cell_model", "paper"):
        fail(f"unknown model {model!r}; expected cell_model or paper")
    goal_path = goal or exp.MOSAIC_GOAL
    try:
        goal_text = exp.read_compare_goal(goal_path)
    except PlanningError as exc:
        fail(str(exc))
    t_start = time.monotonic()
    with _experiment_stack() as (cfg, console, stop, sup):
        def comparison():
            with Bus(cfg, OPERATOR, wait=30, stop=stop) as bus, Store(cfg) as store:
                if not exp.retrying(stop, "reading the synergies", lambda: task_synergies.count(store)):
                    console.print(f"no synergies in the store for cell {cfg.cell}: learning them from "
                                  f"{learn_plans} random plans")
                    camp = exp.run_campaign(cfg, bus, store, learn_plans, seed, console, stop=stop)
                    console.print(f"learned {len(camp.durations)} durations and {len(camp.synergies)} synergies "
                                  f"from {camp.results} results ({exp.ended_summary(camp)})")
                return exp.run_comparison(cfg, bus, store, runs, time_limit, console, goal_text, replan=replan,
                                          seed=seed, goal=exp.goal_name(goal_path), model=model, stop=stop)

        cmp = work_until_stopped(stop, comparison, sup)
        console.print(exp.comparison_table(cmp))
        console.print(f"synergy / baseline executed makespan: {cmp.executed_ratio:.3f} "
                      f"(predicted: {cmp.predicted_ratio:.3f}); {runs} runs each, "
                      f"{cmp.wall:.1f} s of runs, total {time.monotonic() - t_start:.1f} s wall")
        exp.write_comparison(out, cfg, cmp, runs, REPO_ROOT / "docs" / "plan_comparison.png" if docs else None,
                             console)
        console.print(f"report: {out / 'comparison.md'}, chart: {out / 'plan_comparison.png'}")


@app.command()
def chaos(
    plans: int = typer.Option(200, min=1, max=100000, help="random plans the campaign executes"),
    seed: int = typer.Option(1, help="seed of the plans and of the fault injector"),
    stack: str = typer.Option("own", help="own: `hrc experiment learn` with its own stack (as `make run`); "
                                          "up: on a stack `hrc up` started"),
    fault_every: float = typer.Option(12.0, min=0.2, help="mean seconds between two faults"),
    faults: Optional[str] = typer.Option(None, help="comma-separated fault kinds to inject (default: all of kill, "
                                                     "kill_several, store_pause, router_restart, clock_jump, delay)"),
    out: Path = typer.Option(Path("out/chaos"), help="folder for the run's data, logs, chaos.md and chaos.json"),
) -> None:
    """A learning campaign on the live simulated stack while seeded faults hit it at random times; then
    the table: faults by kind, plans finished or aborted and why, results lost or duplicated, statistics
    against an offline fit. Exit 0 only if nothing was lost or duplicated and every check held."""
    from services.runtime.lifecycle import Stopped
    from services.runtime.service import stop_event

    from . import chaos as ch
    from . import stack as stack_module

    kinds = ch.FAULT_KINDS if faults is None else tuple(k for k in faults.split(",") if k)
    unknown = [k for k in kinds if k not in ch.FAULT_KINDS]
    if unknown or not kinds:
        fail(f"unknown fault kind(s): {', '.join(unknown) or '(none given)'}; known: {', '.join(ch.FAULT_KINDS)}")
    if stack not in ("own", "up"):
        fail(f"--stack must be own or up, not {stack!r}")
    if not stack_module.DOCSTORE_BIN.exists():
        fail(f"{stack_module.DOCSTORE_BIN} is missing: build it with `make docstore`")
    stop = stop_event()
    console = Console()
    try:
        run = ch.run_chaos(plans, seed, stack, fault_every, out, stop, console.print, kinds)
    except Stopped as exc:
        fail(f"{exc}: the campaign and its stack are stopped", exc.exit_code)
    except RuntimeError as exc:
        fail(str(exc), 1)
    print("\n".join(ch.report_lines(run)) + f"\nreport: {run.out / 'chaos.md'}")  # markdown, as written
    raise typer.Exit(0 if run.passed else 1)


@app.command()
def status(
    expect: Optional[str] = typer.Option(None, help="comma-separated services that must be alive (default: all of `hrc up`)"),
    timeout: float = typer.Option(1.5, help="seconds to wait for liveliness replies"),
) -> None:
    """List each service and whether its liveliness token is present; exit 0 only if all are alive."""
    import zenoh

    from services.runtime.bus import Bus

    from .stack import alive_names

    cfg = config()
    wanted = [s for s in (expect.split(",") if expect else alive_names(cfg)) if s]
    try:
        with Bus(cfg, OPERATOR) as bus:
            alive = bus.alive_services(timeout)
    except zenoh.ZError as exc:
        fail(f"no Zenoh router at {cfg.zenoh_connect}: {exc}", 1)
    table = Table(title=f"cell {cfg.cell}")
    table.add_column("service")
    table.add_column("alive")
    for name in sorted(set(wanted) | alive):
        table.add_row(name, "[green]yes[/green]" if name in alive else "[red]no[/red]")
    Console().print(table)
    missing = [s for s in wanted if s not in alive]
    raise typer.Exit(1 if missing else 0)


@app.command("import")
def import_(
    path: Path = typer.Argument(..., help="a mongoexport file or a folder of <collection>.json files"),
    collection: Optional[str] = typer.Option(None, help="collection of a single file, if its name does not say"),
    skip_invalid: bool = typer.Option(False, "--skip-invalid", help="drop records that fail their schema"),
) -> None:
    """Load mongoexport files (extended JSON) into the store, idempotently."""
    from services.runtime.store import Store, StoreUnavailable

    from .exchange import write_import

    cfg = config()
    loaded = _import_files(path, collection, skip_invalid)
    with Store(cfg) as store:
        try:
            store.ensure_indexes()
            reports = write_import(store, loaded, cfg.cell)
        except StoreUnavailable as exc:
            fail(f"store unreachable at {cfg.mongo_where}: {str(exc).splitlines()[0]}", 1)
    table = Table(title=f"import into cell {cfg.cell}")
    for col in ("collection", "read", "new", "already present", "skipped"):
        table.add_column(col)
    for r in reports:
        table.add_row(r.collection, str(r.read), str(r.new), str(r.present), str(r.skipped))
    Console().print(table)


@app.command()
def export(
    out: Path = typer.Option(Path("export"), "--out", help="folder to write <collection>.json files into"),
    collection: Optional[list[str]] = typer.Option(None, help="only these collections"),
) -> None:
    """Write the cell's collections as mongoexport JSON arrays."""
    from services.runtime.store import Store, StoreUnavailable

    from .exchange import COLLECTION_SCHEMAS, export_cell

    cfg = config()
    bad = [c for c in collection or [] if c not in COLLECTION_SCHEMAS]
    if bad:
        fail(f"unknown collection(s): {', '.join(bad)}; known: {', '.join(COLLECTION_SCHEMAS)}")
    with Store(cfg) as store:
        try:
            counts = export_cell(store, out, cfg.cell, collection)
        except StoreUnavailable as exc:
            fail(f"store unreachable at {cfg.mongo_where}: {str(exc).splitlines()[0]}", 1)
    for coll, n in counts.items():
        print(f"{out / (coll + '.json')}: {n} documents")


credentials_app = typer.Typer(help="Credentials of the bus and of a compose deployment.", no_args_is_help=True)
app.add_typer(credentials_app, name="credentials")


@credentials_app.command("compose")
def credentials_compose(
    out: Path = typer.Option(Path("/secrets"), help="where the credentials container mounts the volumes"),
) -> None:
    """Make what compose.yaml's containers need on first start (passwords, token, PIN, the
    router's configuration), one volume each; values from the environment (.env) win."""
    from services.runtime import access

    from .credentials import compose_credentials

    cfg = config()
    try:
        lines = compose_credentials(out, dict(os.environ), access.Roster.of(cfg))
    except (OSError, ValueError) as exc:
        fail(f"cannot write the credentials under {out}: {exc}", 1)
    print("\n".join(lines))


def main() -> None:
    app()


if __name__ == "__main__":
    main()
