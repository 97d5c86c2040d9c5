"""`mission-sim`: the simulator's command line."""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from protocol.console import (
    BAD_INPUT,
    FAILED,
    directory_option,
    fail,
    figure_option,
    note,
    output_console,
    print_written,
    progress_console,
    run_app,
    task_progress,
    version_callback,
    write_figure,
)
from protocol.files import InputFileError, read_text
from protocol.jsonout import json_document
from protocol.scenario import Scenario, ScenarioError
from protocol.scenarios import load_named_scenario

if TYPE_CHECKING:
    from rich.console import Console
    from rich.text import Text

    from sim.montecarlo import Comparison, Formation, FormationStats, Study
    from sim.world import WorldStatus

app = typer.Typer(
    name="mission-sim",
    help="Simulate surface vessels, acoustic ranging and the AUV tracker, with no hardware.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _commands(
    _version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=version_callback("mission-sim"),
            is_eager=True,
            help="Print the version and exit.",
        ),
    ] = False,
) -> None:
    """Simulate surface vessels, acoustic ranging and the AUV tracker, with no hardware."""


def main() -> None:
    """Console-script entry point."""
    run_app(app)


ScenarioArgument = Annotated[
    str,
    typer.Argument(
        metavar="SCENARIO",
        help="Scenario TOML file, or a built-in name such as paper-multi or fleet-10x10 "
        "(`mission-planner scenarios` lists them all).",
    ),
]

# --- mission-sim run ----------------------------------------------------------------------------
# Exit codes: 0 success (also when stopped by Ctrl-C or SIGTERM), 1 a failure of the run itself (an
# endpoint or the zenoh session that cannot be opened), 2 bad input (a scenario or an option), with
# one line per problem on stderr.


def _parse_speed(value: str) -> float | None:
    """``--speed``: a positive factor over real time, or ``max`` (None: as fast as it goes)."""
    if value == "max":
        return None
    try:
        speed = float(value)
    except ValueError:
        speed = float("nan")
    if not speed > 0.0 or speed == float("inf"):
        raise typer.BadParameter(
            f"{value!r} is neither a positive number nor 'max'", param_hint="--speed"
        )
    return speed


def _parse_wait(value: str) -> tuple[float, str]:
    """``--wait-for S:KEYEXPR``: a sim time >= 0 and a zenoh key expression."""
    import zenoh

    at, _, key = value.partition(":")
    try:
        at_s = float(at)
    except ValueError:
        at_s = float("nan")
    if not (0.0 <= at_s < float("inf")) or not key:
        raise typer.BadParameter(
            f"{value!r} is not S:KEYEXPR (S sim seconds >= 0)", param_hint="--wait-for"
        )
    try:
        zenoh.KeyExpr(key)
    except zenoh.ZError as exc:
        raise typer.BadParameter(
            f"{key!r} is not a key expression: {exc}", param_hint="--wait-for"
        ) from None
    return at_s, key


def _status_line(status: WorldStatus, speed: float | None, waiting_for: str | None = None) -> Text:
    """One line: sim time, each vessel's mode (armed marked), mean EKF error, ranges."""
    from rich.text import Text  # rich loads only for a terminal (some 15 ms of start-up)

    pace = "max" if speed is None else f"x{speed:g}"
    if waiting_for is not None:
        pace += f", real time until {waiting_for}"
    vessels = "  ".join(
        f"{vessel} {mode}{' armed' if status.armed[vessel] else ''}"
        for vessel, mode in status.modes.items()
    )
    error = status.mean_error_m
    error_text = "no estimate yet" if error is None else f"mean error {error:.2f} m"
    return Text(
        f"t {status.time_s:9.1f} s ({pace})  {vessels}  |  {error_text}  |  ranges "
        f"{status.ranges_delivered} (lost {status.ranges_lost}, "
        f"rejected {status.ranges_rejected})"
        + (
            f"  |  re-initialised {status.tracks_reinitialised}"
            if status.tracks_reinitialised
            else ""
        )
    )


@app.command("run")
def run_command(
    scenario_arg: ScenarioArgument,
    speed: Annotated[
        str,
        typer.Option(
            "--speed", metavar="K|max", help="Sim seconds per wall second, or max (lock step)."
        ),
    ] = "1",
    duration: Annotated[
        float | None,
        typer.Option("--duration", metavar="S", min=0.0, help="Stop after S sim seconds."),
    ] = None,
    seed: Annotated[
        int | None,
        typer.Option("--seed", min=0, max=2**32 - 1, help="Override the scenario's \\[sim] seed."),
    ] = None,
    connect: Annotated[
        list[str] | None,
        typer.Option(
            "--connect", metavar="ENDPOINT", help="Join a zenoh router or peer (repeatable)."
        ),
    ] = None,
    listen: Annotated[
        list[str] | None,
        typer.Option("--listen", metavar="ENDPOINT", help="Listen for zenoh peers (repeatable)."),
    ] = None,
    wait_for: Annotated[
        list[str] | None,
        typer.Option(
            "--wait-for",
            metavar="S:KEYEXPR",
            help="From sim time S keep to real time until a zenoh liveliness token matching "
            "KEYEXPR is alive, e.g. 60:auvloc/alive/planner/* (repeatable).",
        ),
    ] = None,
    zenoh_config_file: Annotated[
        Path | None,
        typer.Option(
            "--zenoh-config",
            metavar="FILE",
            help="zenoh JSON5 config (TLS, authentication, ...) under the scenario's \\[zenoh].",
        ),
    ] = None,
) -> None:
    """Run the simulator: vessels on their MAVLink endpoints, ranges and estimates on zenoh."""
    from sim.runner import RunOptions, SimRunError, Wakeup, simulate

    pace = _parse_speed(speed)
    waits = [_parse_wait(value) for value in wait_for or ()]
    try:
        _, scenario = load_named_scenario(scenario_arg)
    except ScenarioError as exc:
        raise fail(str(exc)) from None
    stop = threading.Event()
    wakeup = Wakeup()

    def on_signal(_signum: int, _frame: object) -> None:
        stop.set()
        wakeup.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    console = progress_console()
    try:
        with contextlib.ExitStack() as stack:
            stack.callback(wakeup.close)
            on_status = None
            if console is not None:  # a status line on a terminal; nothing in a pipe or a log
                from rich.live import Live

                live = stack.enter_context(Live(console=console, refresh_per_second=4))

                def on_status(status: WorldStatus, waiting_for: str | None) -> None:
                    live.update(_status_line(status, pace, waiting_for))

            simulate(
                scenario,
                RunOptions(speed=pace, duration_s=duration),
                stop=stop,
                wakeup=wakeup,
                seed=seed,
                listen=listen or (),
                connect=connect or (),
                zenoh_config_file=zenoh_config_file,
                waits=waits,
                on_status=on_status,
            )
    except SimRunError as exc:
        raise fail(str(exc), exc.code) from None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


# --- mission-sim montecarlo ---------------------------------------------------------------------

_NO_FILTER = "no filter started: the ranges never gave one unambiguous fix"
_UNDEFINED = {
    "objective": "F = -inf: these vessels' ranges do not fix every target (singular information)",
    "crlb_rmse": "no bound: these vessels' ranges do not fix the target (singular information)",
    **dict.fromkeys(
        (
            "mean_error",
            "sum_error",
            "rmse",
            "nees",
            "nis",
            "start_s_mean",
            "start_s_max",
            "rejected_fraction",
        ),
        _NO_FILTER,
    ),
    **dict.fromkeys(
        (
            "optimal_mean_error",
            "paper_mean_error",
            "random_average_error",
            "optimal_sum_error",
            "paper_sum_error",
            "random_average_sum_error",
        ),
        _NO_FILTER,
    ),
}
"""Why a --json value can be undefined (null): protocol.jsonout writes the reason beside it."""


class FormationSlot(BaseModel):
    """One vessel's place in a --formations entry, ENU metres (other keys are ignored)."""

    model_config = ConfigDict(extra="ignore", allow_inf_nan=False)

    vessel: str | None = None
    east: float
    north: float


class FormationEntry(BaseModel):
    """One named formation of a --formations file (a `mission-planner plan --json` report with
    a ``name`` added is one: what else it holds is ignored)."""

    model_config = ConfigDict(extra="ignore", allow_inf_nan=False)

    name: str = Field(default="", pattern=r"^[A-Za-z0-9_.\-]*$", max_length=64)
    slots: list[FormationSlot] = Field(min_length=1)

    def positions(self) -> np.ndarray:
        """The slots' (east, north), shape (n, 2), metres."""
        return np.array([[slot.east, slot.north] for slot in self.slots])


class _StudyInputError(Exception):
    """An input the study cannot use (exit BAD_INPUT), its message naming the file and key."""


def _file_formations(path: Path) -> list[tuple[str, np.ndarray]]:
    """(name, positions) of every formation in a --formations JSON file (a list of formations)."""
    try:
        entries = TypeAdapter(list[FormationEntry]).validate_json(read_text(path))
    except InputFileError as exc:
        raise _StudyInputError(str(exc)) from None
    except ValidationError as exc:
        problems = "; ".join(
            f"{path}: [{']['.join(str(p) for p in error['loc'])}]: {error['msg']}"
            for error in exc.errors()
        )
        raise _StudyInputError(problems) from None
    if not entries:
        raise _StudyInputError(f"{path}: no formations in the list")
    names = [entry.name or f"formation-{index + 1}" for index, entry in enumerate(entries)]
    for index, name in enumerate(names):
        if names.index(name) != index:
            raise _StudyInputError(f"{path}: [{index}].name: duplicate name {name!r}")
    return [(name, entry.positions()) for name, entry in zip(names, entries, strict=True)]


def _out_of_range(stats: FormationStats, max_range_m: float | None) -> dict[str, str]:
    """Why each target that the formation's vessels never fix has no filter and no bound:
    {target id: reason}; none without a modem range (any formation fixes every target then)."""
    if max_range_m is None:
        return {}
    return {
        target.id: (
            f"no filter, no bound: {target.heard_by} of {len(stats.vessels_en)} vessels come "
            f"within max_range ({max_range_m:g} m) of {target.id}, and a fix needs 3 not on one line"
        )
        for target in stats.per_target
        if not np.isfinite(target.crlb_rmse)
    }


def _formation_reason(unfixed: dict[str, str], max_range_m: float | None) -> str:
    """Why a formation's numbers over its targets are undefined: the targets it never fixes."""
    return (
        f"no filter, no bound for {', '.join(unfixed)}: fewer than 3 vessels not on one line "
        f"come within max_range ({max_range_m:g} m) of it"
    )


def _with_reason(
    document: dict[str, Any], reason: str, keep: tuple[str, ...] = ()
) -> dict[str, Any]:
    """``document`` with each non-finite number (or list holding one), but those of ``keep``,
    null and ``reason`` beside it as ``{key}_reason`` (what protocol.jsonout writes)."""
    result: dict[str, Any] = {}
    for key, value in document.items():
        values = value if isinstance(value, list | tuple) else [value]
        undefined = [isinstance(v, float) and not np.isfinite(v) for v in values]
        if key in keep or not any(undefined):
            result[key] = value
            continue
        cleaned = [None if bad else v for v, bad in zip(values, undefined, strict=True)]
        result[key] = cleaned if isinstance(value, list | tuple) else cleaned[0]
        result[f"{key}_reason"] = reason
    return result


def _stats_json(stats: FormationStats, max_range_m: float | None) -> dict[str, Any]:
    unfixed = _out_of_range(stats, max_range_m)
    document = {
        "name": stats.name,
        "objective": stats.objective,
        "mean_error": stats.mean_error,
        "sum_error": stats.sum_error,
        "rmse": stats.rmse,
        "crlb_rmse": stats.crlb_rmse,
        "nees": stats.nees,
        "nees_bounds": list(stats.nees_bounds),
        "nis": stats.nis,
        "nis_bounds": list(stats.nis_bounds),
        "vessels": stats.vessels_en.tolist(),
        "elapsed_s": stats.elapsed_s,
        "per_target": [
            _with_reason(asdict(target), unfixed[target.id])
            if target.id in unfixed
            else asdict(target)
            for target in stats.per_target
        ],
    }
    if not unfixed:
        return document
    # F has its own reason (-inf: singular information), true with or without a range
    return _with_reason(document, _formation_reason(unfixed, max_range_m), keep=("objective",))


def _inside(value: float, bounds: tuple[float, float]) -> Text:
    """The value, red when it is outside its 95 % bounds; "-" when undefined."""
    from rich.text import Text

    if np.isnan(value):
        return Text("-")
    return Text(f"{value:.3f}", style="" if bounds[0] <= value <= bounds[1] else "red")


def _number(value: float, digits: int) -> str:
    """``value`` to ``digits`` decimals; "-" when undefined (a target no filter tracked)."""
    return "-" if np.isnan(value) else f"{value:.{digits}f}"


def _print_table(
    console: Console,
    results: list[FormationStats],
    comparison: Comparison | None,
    elapsed_s: float,
    max_range_m: float | None,
) -> None:
    from rich.table import Table

    table = Table(title="Monte Carlo EKF study (errors in metres; NEES: 2-dof position)")
    table.add_column("formation", no_wrap=True, min_width=max(len(s.name) for s in results))
    columns = ("F", "mean error", "summed", "final RMSE", "CRLB", "RMSE / CRLB", "NEES", "NIS")
    for column in columns:
        table.add_column(column, justify="right")
    for stats in results:
        table.add_row(
            stats.name,
            _number(stats.objective, 4),
            _number(stats.mean_error, 4),
            _number(stats.sum_error, 4),
            _number(stats.rmse, 4),
            _number(stats.crlb_rmse, 4),
            _number(stats.rmse / stats.crlb_rmse, 3),
            _inside(stats.nees, stats.nees_bounds),
            _inside(stats.nis, stats.nis_bounds),
        )
    console.print(table)
    for stats in results:
        for reason in _out_of_range(stats, max_range_m).values():
            console.print(f"{stats.name}: {reason}")
    first = results[0]
    console.print(
        f"NEES 95 % bounds {first.nees_bounds[0]:.3f}-{first.nees_bounds[1]:.3f}, "
        f"NIS {first.nis_bounds[0]:.3f}-{first.nis_bounds[1]:.3f}; {elapsed_s:.1f} s in all"
    )
    if comparison is not None:
        paper = (
            ""
            if comparison.paper_mean_error is None
            else f", paper {comparison.paper_mean_error:.4f} m"
        )
        paper_sum = (
            ""
            if comparison.paper_sum_error is None
            else f", paper {comparison.paper_sum_error:.4f} m"
        )
        console.print(
            f"mean error: optimal {comparison.optimal_mean_error:.4f} m{paper}, "
            f"random average {comparison.random_average_error:.4f} m; the optimal formation beats "
            f"{comparison.optimal_beats} of {comparison.random_count} random formations"
        )
        console.print(
            f"summed over the targets: optimal {comparison.optimal_sum_error:.4f} m{paper_sum}, "
            f"random average {comparison.random_average_sum_error:.4f} m"
        )


def _formations(
    scenario_path: Path,
    scenario: Scenario,
    study: Study,
    formations_file: Path | None,
    random_count: int,
) -> list[Formation]:
    """The planner's optimal and paper-method formations (or the file's), then the random ones."""
    from sim.montecarlo import Formation, random_formations
    from sim.planner_call import PlannerInputError, planner_formation

    if formations_file is None:
        if len(scenario.vessels) < 3:  # before the planner is asked for a formation of them
            raise _StudyInputError(
                f"{scenario_path}: vessels: a study of static formations needs at least 3 "
                f"vessels, got {len(scenario.vessels)}: the ranges of fewer, held still, leave "
                "every target a mirror image (--policies studies vessels that move)"
            )
        named = [("optimal", planner_formation(scenario_path, "global"))]
        try:
            named.append(("paper", planner_formation(scenario_path, "paper")))
        except PlannerInputError as exc:  # the paper's ascent cannot start or keep the area
            note(f"montecarlo: no paper-method formation, studied without it: {exc}")
    else:
        named = _file_formations(formations_file)
    formations = []
    for name, positions in named:
        try:
            formations.append(Formation(name, positions))
        except ValueError as exc:
            source = "the planner's" if formations_file is None else str(formations_file)
            raise _StudyInputError(f"{source}: {exc}") from None
    return formations + random_formations(
        random_count,
        len(scenario.vessels),
        study,
        area=scenario.area_polygon,
        rng=study.generator("formations"),
    )


def _run_with_progress(
    study: Study, formations: list[Formation], workers: int
) -> list[FormationStats]:
    """Every formation, on ``workers`` processes, with a progress bar on stderr when it is a
    terminal."""
    from sim.montecarlo import run_formations

    progress = task_progress()
    with progress:
        task = progress.add_task(
            f"{len(formations)} formations x {study.runs} runs", total=len(formations)
        )
        return run_formations(
            study,
            formations,
            workers=workers,
            progress=lambda fraction: progress.advance(task, fraction),
        )


@app.command("montecarlo")
def montecarlo(
    scenario_arg: ScenarioArgument,
    runs: Annotated[int, typer.Option(min=1, help="Monte Carlo runs per formation.")] = 200,
    duration: Annotated[
        float, typer.Option(help="Seconds of ranging per run: pings every sim.ping_interval.")
    ] = 1000.0,
    random_count: Annotated[
        int | None,
        typer.Option(
            "--random-formations", min=0, help="Random formations to compare (default 10)."
        ),
    ] = None,
    seed: Annotated[
        int,
        typer.Option(min=0, max=2**32 - 1, help="Seed of the noise and the random formations."),
    ] = 0,
    formations_file: Annotated[
        Path | None,
        typer.Option(
            "--formations",
            help="JSON list of named formations ({name, slots: [{east, north}]}) to run instead "
            "of the planner's optimal and paper-method formations.",
        ),
    ] = None,
    workers: Annotated[
        int,
        typer.Option(
            min=0,
            help="Worker processes sharing the runs; 0: one per core. The numbers do not "
            "depend on it.",
        ),
    ] = 0,
    policies: Annotated[
        str | None,
        typer.Option(
            metavar="static,replan,horizon",
            help="Run the policy study instead: fleets that move as each policy commands "
            "(the planner: `mission-planner solver`, started on loopback).",
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    plot: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE",
            callback=figure_option,
            help="Write the figures to this PNG (or PDF, SVG, ... by its suffix).",
        ),
    ] = None,
) -> None:
    """The paper's Section 5 study: EKF error, CRLB, NEES and NIS of static formations; or,
    with --policies, of fleets that move as a planning policy commands.

    Optimal and paper formations: `mission-planner plan --json`; random ones: in planner.area.
    """
    started = time.perf_counter()
    if not math.isfinite(duration):
        raise fail(f"--duration: {duration!r} is not a number of sim seconds")
    if policies is not None:
        if formations_file is not None or random_count is not None:
            raise fail(
                "--policies runs the policy study: --formations and --random-formations are "
                "for the formation study"
            )
        _policy_study(scenario_arg, policies, runs, duration, seed, as_json, plot, started)
        return
    # The formation study's modules only here: `mission-sim run` starts without them.
    from sim.montecarlo import NEES_DOF, compare, study_from_scenario
    from sim.planner_call import PlannerInputError

    random_count = 10 if random_count is None else random_count
    try:
        scenario_path, scenario = load_named_scenario(scenario_arg)
        study = study_from_scenario(
            scenario, runs=runs, duration_s=duration, seed=seed, source=str(scenario_path)
        )
        formations = _formations(scenario_path, scenario, study, formations_file, random_count)
    except (ScenarioError, _StudyInputError, PlannerInputError) as exc:
        raise fail(str(exc)) from None
    except ValueError as exc:
        raise fail(f"montecarlo: {exc}") from None
    except RuntimeError as exc:  # the planner failed
        raise fail(str(exc), FAILED) from None
    results = _run_with_progress(study, formations, workers or -1)
    comparison = compare(results)
    elapsed_s = time.perf_counter() - started
    if as_json:
        document: dict[str, Any] = {
            "runs": runs,
            "duration": duration,
            "seed": seed,
            "nees_dof": NEES_DOF,
            "max_range": study.max_range_m,
            "formations": [_stats_json(stats, study.max_range_m) for stats in results],
            "elapsed_s": elapsed_s,
        }
        if comparison is not None:
            document["comparison"] = _with_reasons(asdict(comparison))
        typer.echo(json_document(document, _UNDEFINED))
    else:
        _print_table(output_console(), results, comparison, elapsed_s, study.max_range_m)
    if plot is not None:  # after the results: a figure that fails loses none of them
        from sim.montecarlo_plot import plot_study  # matplotlib is slow to import: only when asked

        write_figure(lambda: plot_study(results, plot), plot)
        if not as_json:
            print_written(output_console(), [plot])


def _with_reasons(comparison: dict[str, Any]) -> dict[str, Any]:
    """The comparison with a reason beside each null (protocol.jsonout's rule for numbers)."""
    reasons = {
        key: "no formation named paper among those studied (a --formations file without one, "
        "or a paper method that could not plan: said on stderr)"
        for key in ("paper_mean_error", "paper_sum_error")
        if comparison.get(key) is None
    }
    return {**comparison, **{f"{key}_reason": why for key, why in reasons.items()}}


def _policy_study(
    scenario_arg: str,
    policies_arg: str,
    runs: int,
    duration: float,
    seed: int,
    as_json: bool,
    plot: Path | None,
    started: float,
) -> None:
    """`montecarlo --policies`: sim/policy_cli.py."""
    from sim.policy_cli import (
        parse_policies,
        policies_json,
        print_policies,
        run_policies,
        write_plot,
    )
    from sim.policy_study import PolicyStudy
    from sim.solver_client import SolverError

    try:
        chosen = parse_policies(policies_arg)
        _, scenario = load_named_scenario(scenario_arg)
        study = PolicyStudy(scenario, runs=runs, duration_s=duration, seed=seed)
    except ScenarioError as exc:
        raise fail(str(exc)) from None
    except ValueError as exc:
        raise fail(f"montecarlo: {exc}") from None
    try:
        results = run_policies(study, chosen)
    except SolverError as exc:
        raise fail(f"montecarlo: {exc}", FAILED) from None
    except KeyboardInterrupt:
        raise fail(
            "montecarlo: interrupted; the solver is stopped, nothing was written", FAILED
        ) from None
    elapsed_s = time.perf_counter() - started
    if as_json:
        typer.echo(policies_json(study, results, elapsed_s))
    else:
        print_policies(output_console(), results, elapsed_s)
    if plot is not None:
        write_figure(lambda: write_plot(study, results, plot), plot)
        if not as_json:
            print_written(output_console(), [plot])


# --- mission-sim sweep: sim/sweep_cli.py --------------------------------------------------------


@app.command("sweep")
def sweep(
    sweep_path: Annotated[
        Path,
        typer.Argument(
            metavar="SWEEP.toml", help="Sweep file: base scenario, \\[axes], \\[study]."
        ),
    ],
    scheduler: Annotated[
        str | None,
        typer.Option(
            metavar="ADDRESS",
            help="An existing Dask scheduler, tcp://HOST:8786 (default: a local cluster).",
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(min=1, help="Worker processes of the local cluster (default: the cores)."),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            metavar="FILE.parquet", help="The results table (default: SWEEP.parquet beside it)."
        ),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Complete an existing results file.")
    ] = False,
    plot: Annotated[
        Path | None,
        typer.Option(
            metavar="DIR",
            callback=directory_option,
            help="Write metric-against-axis plots and heat maps here.",
        ),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Run the Monte Carlo study on every cell of a grid of scenarios, on a Dask cluster."""
    from sim.sweep_cli import SweepError, print_summary, run_sweep

    try:
        summary, code = run_sweep(
            sweep_path, scheduler=scheduler, workers=workers, out=out, resume=resume, plot_dir=plot
        )
    except SweepError as exc:
        raise fail(str(exc), BAD_INPUT if exc.bad_input else FAILED) from None
    if as_json:
        typer.echo(json_document(summary))
    else:
        print_summary(output_console(), summary)
    raise typer.Exit(code)
