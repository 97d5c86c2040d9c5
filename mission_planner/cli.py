"""`mission-planner`: the operator's command line.

Exit codes: 0 success, 1 a failure of the job itself (a vessel, a link, a daemon), 2 bad input
(a scenario, a file or an option), with one line per problem on stderr.
"""

from __future__ import annotations

import contextlib
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import typer

from protocol.console import (
    FAILED,
    directory_option,
    fail,
    figure_option,
    note,
    output_console,
    print_written,
    run_app,
    seconds_option,
    version_callback,
    write_figure,
)
from protocol.jsonout import json_document
from protocol.scenario import ScenarioError
from protocol.scenarios import load_named_scenario
from protocol.vocabulary import Method, PlanMode

if TYPE_CHECKING:
    from mission_planner.loop import DemoRecorder, DemoSummary
    from mission_planner.plan import HorizonPlanRun, PlanRun
    from mission_planner.service.config import PlannerConfig

app = typer.Typer(
    name="mission-planner",
    help="Place surface vessels where acoustic ranging locates the AUVs best, and send them there.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

CONFIG_PACKAGE = "mission_planner.configs"


@app.callback()
def _root(
    _version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=version_callback("mission-planner"),
            is_eager=True,
            help="Print the version and exit.",
        ),
    ] = False,
) -> None:
    """Place surface vessels where acoustic ranging locates the AUVs best, and send them there."""


@app.command("plan")
def plan_command(
    scenario_arg: Annotated[
        str,
        typer.Argument(
            metavar="SCENARIO", help="Scenario TOML file, or a built-in name (see `scenarios`)."
        ),
    ],
    method: Annotated[
        Method | None,
        typer.Option("--method", help="Override the scenario's \\[planner] method."),
    ] = None,
    mode: Annotated[
        PlanMode | None,
        typer.Option("--mode", help="Plan in this mode instead of the scenario's."),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout, nothing else.")
    ] = False,
    plot: Annotated[
        Path | None,
        typer.Option(
            "--plot",
            metavar="FILE",
            callback=figure_option,
            help="Draw the formation to a PNG (or PDF, SVG, ... by its suffix).",
        ),
    ] = None,
    qgc_dir: Annotated[
        Path | None,
        typer.Option("--qgc-dir", metavar="DIR", help="Write one QGroundControl .plan per vessel."),
    ] = None,
    wpl_dir: Annotated[
        Path | None,
        typer.Option("--wpl-dir", metavar="DIR", help="Write one QGC WPL 110 file per vessel."),
    ] = None,
) -> None:
    """Compute the formation for a scenario, or in horizon mode the vessels' paths.

    Static: each vessel's slot, each target's CRLB, F. Horizon: each vessel's path and each
    target's PCRLB at the horizon's end.
    """
    from mission_planner.plan import HorizonPlanRun, PlanInputError, plan_command_run

    try:
        run = plan_command_run(
            scenario_arg,
            method=method,
            mode=mode,
            qgc_dir=qgc_dir,
            wpl_dir=wpl_dir,
            plot=plot,
        )
    except PlanInputError as exc:
        raise fail(str(exc)) from None
    if isinstance(run, HorizonPlanRun):
        if as_json:
            sys.stdout.write(json_document(_undefined_start(_horizon_document(run))) + "\n")
        else:
            _print_horizon(run)
        return
    if as_json:
        document = run.report().model_dump(mode="json", by_alias=True)
        sys.stdout.write(json_document(_undefined_start(document)) + "\n")
    else:
        _print_plan(run)
    for warning in (run.crowded, run.mirror):
        if warning is not None:
            note(warning)


def _undefined_start(document: dict) -> dict:
    """``objective_before``'s reason beside it where it is null (protocol.jsonout's rule)."""
    if document.get("objective_before") is None:
        document["objective_before_reason"] = (
            "the objective is -inf where the vessels start: a target is not seen from two "
            "directions there (vessels on one point, or out of planner.max_range)"
        )
    return document


def _horizon_document(run: HorizonPlanRun) -> dict:
    """`plan --json` in horizon mode: the plan (with ``paths``), each target's static PCRLB
    beside its own, the horizon and the tracker assumed, the static formation."""
    plan, result, static = run.plan, run.result, run.static
    document = plan.model_dump(mode="json", by_alias=True)
    for target, bound in zip(document["targets"], static.pcrlb_rmse[:, -1], strict=True):
        target["static_pcrlb_rmse"] = float(bound) if np.isfinite(bound) else None
    assert plan.paths is not None
    document.update(
        horizon_s=float(result.times_s[-1]),
        step_s=result.step_s,
        ranges_per_step=run.ranges_per_step,
        process_noise=run.process_noise,
        static={
            "held": static.slots is None,
            "slots": None
            if static.slots is None
            else [
                {"vessel": path.vessel, "east": float(e), "north": float(n)}
                for path, (e, n) in zip(plan.paths, static.slots, strict=True)
            ],
        },
        elapsed_s=result.elapsed_s,
        success=result.success,
        max_violation=result.max_violation,
        message=result.message,
    )
    return document


def _print_horizon(run: HorizonPlanRun) -> None:
    from mission_planner.plan import PLAN_POSITION_STD_M, PLAN_VELOCITY_STD_M_S
    from mission_planner.views import horizon_plan_view

    plan, result, static = run.plan, run.result, run.static
    assert plan.paths is not None
    vessel_ids = [path.vessel for path in plan.paths]
    console = output_console()
    console.print(
        horizon_plan_view(
            plan,
            now={
                target.id: (float(track[0, 0]), float(track[0, 1]))
                for target, track in zip(plan.targets, result.target_tracks, strict=True)
            },
            static_rmse={
                target.id: float(bound)
                for target, bound in zip(plan.targets, static.pcrlb_rmse[:, -1], strict=True)
            },
            static_label="static" if static.slots is not None else "held in place",
            note=f"{'solved' if result.success else 'solver stopped: ' + result.message}, "
            f"{result.n_iterations} iterations, {result.elapsed_s:.3f} s",
        )
    )
    if static.slots is None:
        console.print("static: one vessel has no static formation; it holds its place")
    else:
        console.print(
            "static: the formation of static mode, driven to at top speed and held: "
            + ", ".join(
                f"{v} {e:.1f}, {n:.1f}" for v, (e, n) in zip(vessel_ids, static.slots, strict=True)
            )
        )
    console.print(
        f"tracker: q = {run.process_noise:g} m^2/s^3, {run.ranges_per_step:g} ranges per vessel "
        f"and target per step; the targets taken as known now to {PLAN_POSITION_STD_M:g} m and "
        f"{PLAN_VELOCITY_STD_M_S:g} m/s (1 sigma per axis)"
    )
    if result.max_violation >= 1e-3:  # a millimetre: the solver's own feasibility tolerance
        console.print(f"constraint violation: {result.max_violation:.3f} m")
    print_written(console, run.written)


def _print_plan(run: PlanRun) -> None:
    from mission_planner.views import plan_view

    plan, result = run.plan, run.result
    console = output_console()
    console.print(
        plan_view(
            plan,
            {slot.vessel: tuple(start) for slot, start in zip(plan.slots, run.starts, strict=True)},
            note=f"{result.n_starts} local solve(s), {result.elapsed_s:.3f} s",
        )
    )
    if result.max_violation >= 1e-3:  # a millimetre: the solver's own feasibility tolerance
        console.print(f"constraint violation: {result.max_violation:.3f} m")
    print_written(console, run.written)


scenarios_app = typer.Typer(
    help="The built-in scenarios and planner configs: list them, or write one out.",
    no_args_is_help=False,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(scenarios_app, name="scenarios")


@scenarios_app.callback(invoke_without_command=True)
def scenarios_command(context: typer.Context) -> None:
    """List the built-in scenarios and planner configs (every command takes their names)."""
    if context.invoked_subcommand is not None:
        return
    from rich.table import Table

    from protocol.scenarios import builtin_files

    table = Table(title="Built-in scenarios", title_justify="left")
    for column in ("name", "vessels", "targets", "about"):
        table.add_column(column, justify="right" if column in ("vessels", "targets") else "left")
    for builtin in builtin_files():
        _, scenario = load_named_scenario(builtin.path)
        table.add_row(
            builtin.name, str(len(scenario.vessels)), str(len(scenario.targets)), builtin.summary
        )
    configs = Table(title="Built-in planner configs (serve --config NAME)", title_justify="left")
    for column in ("name", "about"):
        configs.add_column(column)
    for builtin in builtin_files(CONFIG_PACKAGE):
        configs.add_row(builtin.name, builtin.summary)
    console = output_console()
    console.print(table)
    console.print(configs)
    console.print("mission-planner scenarios export NAME DIR writes one out to start from.")


@scenarios_app.command("export")
def scenarios_export_command(
    name: Annotated[str, typer.Argument(metavar="NAME", help="A built-in scenario or config.")],
    directory: Annotated[
        Path, typer.Argument(metavar="DIR", help="Where to write NAME.toml (made if missing).")
    ],
) -> None:
    """Write a built-in scenario or planner config to DIR/NAME.toml, never over an existing file."""
    from protocol.scenarios import builtin_files

    builtins = {b.name: b for b in builtin_files() + builtin_files(CONFIG_PACKAGE)}
    builtin = builtins.get(name.removesuffix(".toml"))
    if builtin is None:
        raise fail(f"{name}: not a built-in scenario or config ({', '.join(builtins)})")
    target = directory / builtin.path.name
    if target.exists():
        raise fail(f"{target}: exists already; remove it or choose another directory")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        target.write_text(builtin.path.read_text(encoding="utf-8"), encoding="utf-8")
    except OSError as exc:
        raise fail(f"cannot write {target}: {exc.strerror or exc}") from None
    note(f"wrote {target}")


ConnectOption = Annotated[
    list[str] | None,
    typer.Option(
        "--connect", metavar="ENDPOINT", help="zenoh endpoint to connect to (repeatable)."
    ),
]
ListenOption = Annotated[
    list[str] | None,
    typer.Option("--listen", metavar="ENDPOINT", help="zenoh endpoint to listen on (repeatable)."),
]
NamespaceOption = Annotated[
    str, typer.Option("--namespace", help="Key namespace prefix of the deployment.")
]
ZenohConfigOption = Annotated[
    Path | None,
    typer.Option(
        "--zenoh-config",
        metavar="FILE",
        help="zenoh JSON5 config file (TLS, user/password, ...); the other options lie over it.",
    ),
]


@contextlib.contextmanager
def _operator_session(
    connect: list[str] | None, listen: list[str] | None, zenoh_config_file: Path | None
):
    from mission_planner.service.bus import BusError, open_session

    # A client reaches the daemon through whatever peer or router it connects to; with --listen
    # it becomes a peer that the daemon can reach directly.
    with contextlib.ExitStack() as stack:
        try:
            session = stack.enter_context(
                open_session(
                    mode="peer" if listen else None,
                    listen=listen or (),
                    connect=connect or (),
                    config_file=zenoh_config_file,
                )
            )
        except ValueError as exc:  # a bad --zenoh-config file or endpoint, and only that
            raise fail(f"zenoh: {exc}") from None
        except BusError as exc:
            raise fail(str(exc), FAILED) from None
        try:
            yield session
        except BusError as exc:
            raise fail(str(exc), FAILED) from None


@app.command("serve")
def serve_command(
    config_arg: Annotated[
        str,
        typer.Option(
            "--config",
            metavar="FILE|NAME",
            help="Planner config TOML file, or a built-in name (see `scenarios`).",
        ),
    ],
    connect: ConnectOption = None,
    listen: ListenOption = None,
    log_format: Annotated[
        str | None, typer.Option("--log-format", help="text (default) or json lines.")
    ] = None,
    zenoh_config_file: ZenohConfigOption = None,
) -> None:
    """Run the planner daemon: watch the estimates and the vessels, re-place the fleet."""
    import signal
    import threading

    import zenoh

    from mission_planner.service.config import ConfigError
    from mission_planner.service.serve import DaemonError, configure_logging, serve
    from protocol.zenoh_config import ZenohConfigError, zenoh_reason

    try:
        config = _load_config(config_arg)
    except ConfigError as exc:
        raise fail(str(exc)) from None
    if log_format not in (None, "text", "json"):
        raise fail(f"--log-format: {log_format!r} is not text or json")
    configure_logging(log_format or config.log.format, config.log.level)
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    try:
        serve(config, stop, listen=listen, connect=connect, zenoh_config_file=zenoh_config_file)
    except ZenohConfigError as exc:
        raise fail(f"zenoh: {exc}") from None
    except DaemonError as exc:
        raise fail(f"mission-planner serve: {exc}", exc.code) from None
    except zenoh.ZError as exc:  # an endpoint taken, no router to connect to
        raise fail(
            f"mission-planner serve: cannot open its zenoh session: {zenoh_reason(exc)}", FAILED
        ) from None
    except (OSError, ValueError) as exc:
        raise fail(f"mission-planner serve: {exc}", FAILED) from None


def _load_config(value: str) -> PlannerConfig:
    """A --config argument: a file, or a built-in config whose relative paths (the plan log) are
    taken from the current directory rather than from inside the installed package."""
    from mission_planner.service.config import ConfigError, load_config, parse_config
    from protocol.scenario import read_toml
    from protocol.scenarios import builtin_files, resolve_builtin

    path = resolve_builtin(value, CONFIG_PACKAGE)
    if path == Path(value):
        if not path.exists():
            names = ", ".join(builtin.name for builtin in builtin_files(CONFIG_PACKAGE))
            raise ConfigError(value, [("(file)", f"no such file, nor a built-in config ({names})")])
        return load_config(path)
    return parse_config(read_toml(path, ConfigError), source=str(path), base=Path.cwd())


@app.command("router")
def router_command(
    zenoh_config_file: Annotated[
        Path,
        typer.Option(
            "--zenoh-config",
            metavar="FILE",
            help="zenoh JSON5 router config: TLS, users, access control (configs/secure/).",
        ),
    ],
    listen: ListenOption = None,
) -> None:
    """A zenoh router (zenohd's job, for hosts without it) until SIGTERM or Ctrl-C."""
    import signal
    import threading

    import zenoh

    from protocol.zenoh_config import (
        ZenohConfigError,
        session_endpoints,
        zenoh_config,
        zenoh_reason,
    )

    try:
        conf = zenoh_config(mode="router", listen=listen or (), config_file=zenoh_config_file)
    except ZenohConfigError as exc:
        raise fail(f"zenoh: {exc}") from None
    endpoints = session_endpoints(conf)[1]
    if not endpoints:
        raise fail(f"{zenoh_config_file}: a router must listen: give listen endpoints or --listen")
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise fail(
            f"cannot open the router on {', '.join(endpoints)}: {zenoh_reason(exc)}", FAILED
        ) from None
    with session:
        note(f"router up on {', '.join(endpoints)}")
        while not stop.wait(0.5):
            pass


@app.command("solver")
def solver_command(
    connect: ConnectOption = None,
    listen: ListenOption = None,
    namespace: NamespaceOption = "auvloc",
    workers: Annotated[
        int | None,
        typer.Option(min=1, help="Worker processes for a request's cases (default: the cores)."),
    ] = None,
    log_format: Annotated[
        str, typer.Option("--log-format", help="text (default) or json lines.")
    ] = "text",
    zenoh_config_file: ZenohConfigOption = None,
) -> None:
    """Answer {ns}/planner/solve (stateless, batched) until SIGTERM or Ctrl-C."""
    import signal
    import threading
    from concurrent.futures.process import BrokenProcessPool

    from mission_planner.service.serve import configure_logging
    from mission_planner.service.solve import Solver, serve_solver
    from protocol.keys import KeyExprError, planner_solve

    if log_format not in ("text", "json"):
        raise fail(f"--log-format: {log_format!r} is not text or json")
    try:
        planner_solve(namespace)
    except KeyExprError as exc:
        raise fail(f"--namespace: {exc}") from None
    configure_logging(log_format, "info")
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    try:
        with (
            Solver(workers) as solver,
            _operator_session(connect, listen, zenoh_config_file) as session,
        ):
            serve_solver(session, namespace, solver, stop)
    except BrokenProcessPool:  # killed from outside (the OOM killer): nothing left to answer with
        raise fail("a worker process of the solver died; the solver stopped", FAILED) from None


@app.command("status")
def status_command(
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the status as one JSON object.")
    ] = False,
    connect: ConnectOption = None,
    listen: ListenOption = None,
    namespace: NamespaceOption = "auvloc",
    timeout: Annotated[
        float,
        typer.Option("--timeout", callback=seconds_option, help="Seconds to wait for the daemon."),
    ] = 3.0,
    zenoh_config_file: ZenohConfigOption = None,
) -> None:
    """Ask the planner daemon for vessels, targets, the current plan and rejected input."""
    from mission_planner.service.bus import BusError, ask_status
    from mission_planner.views import status_view

    with _operator_session(connect, listen, zenoh_config_file) as session:
        try:
            status = ask_status(session, namespace, timeout_s=timeout)
        except BusError as exc:
            raise fail(str(exc), FAILED) from None
    if as_json:
        sys.stdout.write(status.model_dump_json(by_alias=True) + "\n")
        return
    output_console().print(status_view(status))


@app.command("replan")
def replan_command(
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the new plan as one JSON object.")
    ] = False,
    reason: Annotated[
        str, typer.Option("--reason", help="Why, for the plan log.")
    ] = "operator request",
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Plan, but upload nothing.")] = False,
    connect: ConnectOption = None,
    listen: ListenOption = None,
    namespace: NamespaceOption = "auvloc",
    timeout: Annotated[
        float,
        typer.Option("--timeout", callback=seconds_option, help="Seconds to wait for the plan."),
    ] = 30.0,
    zenoh_config_file: ZenohConfigOption = None,
) -> None:
    """Ask the planner daemon to replan now and print the new formation."""
    from pydantic import ValidationError

    from mission_planner.service.bus import BusError, ask_replan
    from mission_planner.views import horizon_plan_view, plan_view
    from protocol.messages import ReplanRequest

    try:
        request = ReplanRequest(reason=reason, dry_run=dry_run)
    except ValidationError as exc:
        raise fail(f"--reason: {exc.errors()[0]['msg']}") from None
    with _operator_session(connect, listen, zenoh_config_file) as session:
        try:
            plan = ask_replan(session, namespace, request, timeout_s=timeout)
        except BusError as exc:
            raise fail(str(exc), FAILED) from None
    if as_json:
        sys.stdout.write(plan.model_dump_json(by_alias=True) + "\n")
        return
    # a horizon plan's number is Phi of its paths, as `plan` shows it, not a formation's F
    output_console().print(horizon_plan_view(plan) if plan.paths is not None else plan_view(plan))


def _control(
    control: str,
    reason: str,
    connect: list[str] | None,
    listen: list[str] | None,
    zenoh_config_file: Path | None,
    namespace: str,
    timeout: float,
    as_json: bool,
) -> None:
    """Ask the daemon to pause, resume or hold, and print its reply; exit 1 if a vessel did not
    hold."""
    from pydantic import ValidationError

    from mission_planner.service.bus import BusError, ask_control
    from protocol.messages import ControlRequest

    try:
        request = ControlRequest(reason=reason)
    except ValidationError as exc:
        raise fail(f"--reason: {exc.errors()[0]['msg']}") from None
    with _operator_session(connect, listen, zenoh_config_file) as session:
        try:
            reply = ask_control(session, namespace, control, request, timeout_s=timeout)
        except BusError as exc:
            raise fail(str(exc), FAILED) from None
    if as_json:
        sys.stdout.write(reply.model_dump_json(by_alias=True) + "\n")
    else:
        console = output_console()
        console.print(f"planner {'paused' if reply.paused else 'planning'}")
        for vessel, result in sorted(reply.vessels.items()):
            console.print(f"{vessel}: {'HOLD' if result == 'ok' else result}")
    if any(result != "ok" for result in reply.vessels.values()):
        raise typer.Exit(FAILED)


ReasonOption = Annotated[str, typer.Option("--reason", help="Why, for the daemon's log.")]
JsonReplyOption = Annotated[
    bool, typer.Option("--json", help="Print the daemon's reply as one JSON object.")
]
ControlTimeoutOption = Annotated[
    float,
    typer.Option("--timeout", callback=seconds_option, help="Seconds to wait for the daemon."),
]


@app.command("pause")
def pause_command(
    reason: ReasonOption = "operator",
    as_json: JsonReplyOption = False,
    connect: ConnectOption = None,
    listen: ListenOption = None,
    namespace: NamespaceOption = "auvloc",
    timeout: ControlTimeoutOption = 5.0,
    zenoh_config_file: ZenohConfigOption = None,
) -> None:
    """Pause planning: no replans, no uploads; every vessel keeps the mission it has."""
    _control("pause", reason, connect, listen, zenoh_config_file, namespace, timeout, as_json)


@app.command("resume")
def resume_command(
    reason: ReasonOption = "operator",
    as_json: JsonReplyOption = False,
    connect: ConnectOption = None,
    listen: ListenOption = None,
    namespace: NamespaceOption = "auvloc",
    timeout: ControlTimeoutOption = 5.0,
    zenoh_config_file: ZenohConfigOption = None,
) -> None:
    """Resume planning after pause or hold; held vessels are started on their missions again."""
    _control("resume", reason, connect, listen, zenoh_config_file, namespace, timeout, as_json)


@app.command("hold")
def hold_command(
    reason: ReasonOption = "operator",
    as_json: JsonReplyOption = False,
    connect: ConnectOption = None,
    listen: ListenOption = None,
    namespace: NamespaceOption = "auvloc",
    timeout: ControlTimeoutOption = 15.0,
    zenoh_config_file: ZenohConfigOption = None,
) -> None:
    """Every vessel to HOLD, and planning paused until `resume`; exit 1 if a vessel did not."""
    _control("hold", reason, connect, listen, zenoh_config_file, namespace, timeout, as_json)


@app.command("watch")
def watch_command(
    connect: ConnectOption = None,
    listen: ListenOption = None,
    namespace: NamespaceOption = "auvloc",
    duration: Annotated[
        float | None,
        typer.Option("--duration", callback=seconds_option, help="Stop after this many seconds."),
    ] = None,
    interval: Annotated[
        float, typer.Option("--interval", callback=seconds_option, help="Seconds between updates.")
    ] = 1.0,
    zenoh_config_file: ZenohConfigOption = None,
) -> None:
    """A live view of the planner's status (Ctrl-C to leave); in a pipe or a log, each status
    as it comes, under the time it was asked."""
    import time

    from rich.console import RenderableType
    from rich.live import Live
    from rich.text import Text

    from mission_planner.service.bus import BusError, ask_status
    from mission_planner.views import status_view

    console = output_console()
    deadline = None if duration is None else time.monotonic() + duration
    answered = False
    problem: str | None = None
    # rich's Live draws in place on a terminal; elsewhere it prints only its last frame at exit
    live = (
        Live(Text("waiting for the planner..."), console=console, refresh_per_second=4)
        if console.is_terminal
        else None
    )

    def show(view: RenderableType) -> None:
        if live is not None:
            live.update(view)
            return
        console.print(time.strftime("%H:%M:%S"))
        console.print(view)
        console.file.flush()

    with (
        _operator_session(connect, listen, zenoh_config_file) as session,
        live or contextlib.nullcontext(),
    ):
        try:
            while deadline is None or time.monotonic() < deadline:
                try:
                    show(status_view(ask_status(session, namespace, timeout_s=max(interval, 1.0))))
                    answered = True
                except BusError as exc:
                    problem = str(exc)
                    if live is not None:
                        live.update(Text(problem))
                time.sleep(interval)
        except KeyboardInterrupt:
            pass
        if not answered and live is not None:  # the reason goes to stderr, as elsewhere
            live.update(Text(""))
    if not answered and problem is not None:
        raise fail(problem, FAILED)


@app.command("console")
def console_command(
    connect: ConnectOption = None,
    listen: ListenOption = None,
    namespace: NamespaceOption = "auvloc",
    http: Annotated[
        str,
        typer.Option(
            "--http", metavar="HOST:PORT", help="Where the web page is served (port 0: any free)."
        ),
    ] = "127.0.0.1:8080",
    token_file: Annotated[
        Path | None,
        typer.Option(
            "--token-file",
            metavar="FILE",
            help="Access token (first line); required for any address but the loopback.",
        ),
    ] = None,
    open_browser: Annotated[
        bool, typer.Option("--open", help="Open the page in the default browser.")
    ] = False,
    zenoh_config_file: ZenohConfigOption = None,
) -> None:
    """The operator console: a live map of the fleet in the browser, with re-place, pause, hold."""
    import webbrowser

    from mission_planner.console import ConsoleError, parse_http, read_token, serve_console
    from mission_planner.service.serve import configure_logging

    configure_logging("text", "info")
    try:
        address = parse_http(http)
        token = None if token_file is None else read_token(token_file)
    except ConsoleError as exc:
        raise fail(str(exc)) from None

    def ready(url: str) -> None:
        note(f"console at {url} (Ctrl-C to stop)")
        if open_browser:
            webbrowser.open(url)

    try:
        serve_console(
            address,
            token=token,
            connect=connect or (),
            listen=listen or (),
            zenoh_config_file=zenoh_config_file,
            namespace=namespace,
            on_ready=ready,
        )
    except ConsoleError as exc:
        raise fail(str(exc), exc.code) from None


@app.command("upload")
def upload_command(
    to: Annotated[
        str,
        typer.Option(
            "--to",
            metavar="CONNECTION",
            help="udpin:HOST:PORT, udpout:HOST:PORT, udp:HOST:PORT, udpbcast:HOST:PORT, "
            "tcp:HOST:PORT, tcpin:HOST:PORT, a serial device (/dev/ttyUSB0[,BAUD]), or "
            "zenoh:PREFIX or zenoh:PREFIX@ENDPOINT (MAVLink over zenoh under "
            "PREFIX/mavlink_raw: zenoh:auvloc/vessels/asv1 for the simulator's asv1).",
        ),
    ],
    plan: Annotated[
        Path | None, typer.Option("--plan", metavar="FILE.plan", help="QGroundControl plan.")
    ] = None,
    wpl: Annotated[
        Path | None, typer.Option("--wpl", metavar="FILE", help="QGC WPL 110 waypoint file.")
    ] = None,
    sysid: Annotated[
        int, typer.Option("--sysid", min=1, max=254, help="The vessel's MAVLink system id.")
    ] = 1,
    compid: Annotated[
        int, typer.Option("--compid", min=1, max=255, help="Its autopilot's component id.")
    ] = 1,
    start: Annotated[
        bool, typer.Option("--start", help="Then run it from its first item.")
    ] = False,
    arm: Annotated[
        bool,
        typer.Option("--arm", help="With --start: arm the vessel first if it is disarmed."),
    ] = False,
    verify: Annotated[
        bool, typer.Option("--verify", help="Then download it back and compare.")
    ] = False,
    timeout: Annotated[
        float,
        typer.Option("--timeout", min=0.0, help="Seconds to wait for the vessel's heartbeat."),
    ] = 5.0,
    signing_key: Annotated[
        Path | None,
        typer.Option("--signing-key", metavar="FILE", help="File with the 32-byte signing key."),
    ] = None,
    zenoh_config_file: ZenohConfigOption = None,
) -> None:
    """Upload one mission file to one vessel; exit 0 once the vessel accepted it."""
    from mission_planner.upload import UploadError, upload_mission_file

    try:
        summary = upload_mission_file(
            to,
            plan=plan,
            wpl=wpl,
            sysid=sysid,
            compid=compid,
            start=start,
            arm=arm,
            verify=verify,
            heartbeat_timeout_s=timeout,
            signing_key=signing_key,
            zenoh_config_file=zenoh_config_file,
        )
    except UploadError as exc:
        raise fail(str(exc), exc.code) from None
    note(summary)


@app.command("demo")
def demo_command(
    scenario_arg: Annotated[
        str,
        typer.Option(
            "--scenario",
            metavar="FILE|NAME",
            help="Scenario TOML file, or a built-in name (see `scenarios`).",
        ),
    ] = "paper-multi",
    speed: Annotated[
        str, typer.Option("--speed", metavar="K", help="Sim speed-up: a number, or max.")
    ] = "10",
    duration: Annotated[
        float, typer.Option("--duration", metavar="S", help="Sim seconds to run.")
    ] = 360.0,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the summary as one JSON object.")
    ] = False,
    plot: Annotated[
        Path | None,
        typer.Option(
            "--plot",
            metavar="FILE",
            callback=figure_option,
            help="Draw the run to a PNG (or PDF, SVG, ... by its suffix).",
        ),
    ] = None,
    work_dir: Annotated[
        Path | None,
        typer.Option(
            "--work-dir",
            metavar="DIR",
            callback=directory_option,
            help="Keep the run's files and logs here.",
        ),
    ] = None,
    mode: Annotated[
        PlanMode | None,
        typer.Option("--mode", help="Plan in this mode instead of the scenario's."),
    ] = None,
    console: Annotated[
        bool,
        typer.Option("--console", help="Run the operator console beside it; print its URL."),
    ] = False,
) -> None:
    """The closed loop: simulator and planner daemon as separate processes on loopback."""
    import signal
    import socket
    import tempfile

    from mission_planner.loop import DemoError, DemoInputError, run_demo
    from mission_planner.loop.processes import free_port
    from mission_planner.loop.run import HORIZON_MAX_SPEED, simulator_speed

    # SIGTERM ends the demo as Ctrl-C does: its children (simulator, daemon, console) stopped.
    signal.signal(signal.SIGTERM, signal.default_int_handler)

    try:
        scenario_path, scenario = load_named_scenario(scenario_arg)
    except ScenarioError as exc:
        raise fail(str(exc)) from None
    if mode is not None:
        planner = scenario.planner.model_copy(update={"mode": mode})
        scenario = scenario.model_copy(update={"planner": planner})
    if len(scenario.vessels) < 2 and scenario.planner.mode != "horizon":
        raise fail(
            f"{scenario_path}: vessels: the demo's planner places a static formation, which needs "
            'at least 2 vessels (one can be planned in [planner] mode = "horizon")'
        )
    if len(scenario.vessels) == 1 and scenario.ekf.launch_std is None:
        raise fail(
            f"{scenario_path}: ekf.launch_std: the ranges of one vessel from where it waits never "
            "fix a position, so the tracker would publish no estimate to plan for: give the AUVs' "
            "launch fix (`launch_std = 5.0` under [ekf], metres), as single-beacon does"
        )
    if speed != "max":
        try:
            if not 0.0 < float(speed) < math.inf:  # a NaN too
                raise ValueError
        except ValueError:
            raise fail(f"--speed: {speed!r} is not a positive number or max") from None
    if not math.isfinite(duration):
        raise fail(f"--duration: {duration!r} is not a number of sim seconds")
    if simulator_speed(speed, scenario.planner.mode) != speed:
        note(
            f"horizon mode: --speed max runs the simulator at {HORIZON_MAX_SPEED:g}x, the fastest "
            "the daemon keeps its paths at (it plans and streams them in wall time)"
        )
    with contextlib.ExitStack() as stack:
        directory = work_dir or Path(stack.enter_context(tempfile.TemporaryDirectory()))
        console_port = None
        if console:
            console_port = _console_port(free_port(socket.SOCK_STREAM))
        progress = _DemoProgress(stack)
        try:
            run = run_demo(
                scenario,
                directory,
                speed=speed,
                duration_s=duration,
                on_progress=progress,
                console_port=console_port,
                on_console=lambda url: progress.note(f"console at {url}"),
            )
        except DemoInputError as exc:
            raise fail(f"mission-planner demo: {exc}") from None
        except DemoError as exc:
            raise fail(f"mission-planner demo: {exc}", FAILED) from None
        finally:
            progress.stop()
    summary, recorder = run.summary, run.recorder
    if as_json:
        sys.stdout.write(json_document(summary.to_json(), summary.undefined_reasons()) + "\n")
    else:
        _print_demo(summary)
    if plot is None:  # the figure after the summary: one that fails loses nothing of the run
        return
    from mission_planner.plots import plot_demo

    write_figure(
        lambda: plot_demo(
            plot,
            tracks=recorder.tracks,
            targets={t: recorder.truth[t][1:] for t in recorder.target_ids},
            estimates=recorder.ellipses,
            slots=summary.slots,
            area=None if scenario.planner.area is None else np.array(scenario.planner.area),
            title=(
                f"Closed loop: F {_number(summary.objective_before)} -> "
                f"{_number(summary.objective_after)}, EKF error {_number(summary.error_before)} "
                f"-> {_number(summary.error_after)} m"
            ),
        ),
        plot,
    )
    if not as_json:
        print_written(output_console(), [plot])


def _number(value: float | None) -> str:
    """A figure's number to 3 decimals, or "n/a" where the run could not measure it."""
    return "n/a" if value is None else f"{value:.3f}"


def _console_port(fallback: int) -> int:
    """The console's default port 8080 if it is free, else ``fallback``."""
    import socket

    with socket.socket() as probe:
        try:
            probe.bind(("127.0.0.1", 8080))
        except OSError:
            return fallback
    return 8080


class _DemoProgress:
    """A live status line on stderr (sim time, vessels, estimate errors) where progress is shown
    (protocol.console); nothing in a pipe or a log."""

    def __init__(self, stack: contextlib.ExitStack) -> None:
        from rich.live import Live
        from rich.text import Text

        from protocol.console import progress_console

        self._text = Text
        console = progress_console()
        self._live = None
        if console is not None:
            self._live = stack.enter_context(
                Live(Text("starting the simulator..."), console=console, refresh_per_second=4)
            )

    def __call__(self, recorder: DemoRecorder) -> None:
        if self._live is None:
            return
        errors = recorder.mean_error(recorder.time_s - 5.0, recorder.time_s)
        vessels = "  ".join(f"{v} {recorder.modes.get(v, '-')}" for v in recorder.vessel_ids)
        error_text = "  ".join(f"{t} {e:.2f} m" for t, e in sorted(errors.items()))
        plan = f"  plans {len(recorder.plans)}" if recorder.plans else "  (planner not started)"
        self._live.update(
            self._text(f"t {recorder.time_s:6.0f} s  {vessels}  |  {error_text}{plan}")
        )

    def note(self, message: str) -> None:
        """``message`` on stderr, above the status line if there is one."""
        if self._live is None:
            note(message)
        else:
            self._live.console.print(message, markup=False, highlight=False, soft_wrap=True)

    def stop(self) -> None:
        if self._live is not None:
            self._live.stop()


def _print_demo(summary: DemoSummary) -> None:
    from rich.table import Table

    console = output_console()
    table = Table(title="Formation", title_justify="left")
    for column in ("vessel", "before (E, N) m", "slot (E, N) m", "after (E, N) m"):
        table.add_column(column, justify="left" if column == "vessel" else "right")
    for vessel, before in summary.formation_before.items():
        slot = summary.slots.get(vessel)
        after = summary.formation_after[vessel]
        table.add_row(
            vessel,
            f"{before[0]:.1f}, {before[1]:.1f}",
            "-" if slot is None else f"{slot[0]:.1f}, {slot[1]:.1f}",
            f"{after[0]:.1f}, {after[1]:.1f}",
        )
    console.print(table)
    targets = Table(title="Targets", title_justify="left")
    for column in ("target", "EKF error before m", "after m", "CRLB before m", "after m"):
        targets.add_column(column, justify="left" if column == "target" else "right")
    for target, values in summary.per_target.items():
        targets.add_row(
            target,
            f"{values['error_before']:.3f}",
            f"{values['error_after']:.3f}",
            f"{values['crlb_before']:.3f}",
            f"{values['crlb_after']:.3f}",
        )
    console.print(targets)
    settled = ""  # a vessel on a path has no slot to settle on
    if summary.mode == "static":
        settled = "settled on its slots; " if summary.settled else "NOT settled; "
    console.print(
        f"F {summary.objective_before:.4f} -> {summary.objective_after:.4f}; mean EKF error "
        f"{summary.error_before:.3f} -> {summary.error_after:.3f} m; CRLB per round of pings "
        f"{summary.crlb_before:.3f} -> {summary.crlb_after:.3f} m; {summary.replans} plan(s), "
        f"{summary.uploads} upload(s); {settled}{summary.elapsed_s:.0f} s"
    )
    start, end = summary.window_before[1], summary.window_after[1]
    console.print(
        f"{summary.mode} mode, {start:g}-{end:g} s: mean EKF error {summary.run_error:.3f} m, "
        f"largest {summary.run_max_error:.3f} m"
    )
    for vessel, off in summary.off_path_m.items():
        console.print(
            f"{vessel} off its path: mean {off['mean']:.1f} m, largest {off['max']:.1f} m "
            f"(on the first path, from rest: {off['start_max']:.1f} m)"
        )


def main() -> None:
    """Console-script entry point."""
    run_app(app)
