"""`mission-sim`: the simulator's command line."""

from __future__ import annotations

import contextlib
import signal
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.console import Console
from rich.live import Live
from rich.text import Text

from protocol.scenario import ScenarioError, load_scenario

if TYPE_CHECKING:
    from sim.world import WorldStatus

app = typer.Typer(
    name="mission-sim",
    help="Simulate surface vessels, acoustic ranging and the AUV tracker, with no hardware.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _commands() -> None:
    """Simulate surface vessels, acoustic ranging and the AUV tracker, with no hardware."""


def main() -> None:
    """Console-script entry point."""
    app()


# --- mission-sim run ----------------------------------------------------------------------------
# Exit codes: 0 success (also when stopped by Ctrl-C or SIGTERM), 1 a failure of the run itself (an
# endpoint or the zenoh session that cannot be opened), 2 bad input (a scenario or an option), with
# one line per problem on stderr.

RUN_BAD_INPUT = 2
RUN_FAILED = 1


def _fail(message: str, code: int = RUN_BAD_INPUT) -> typer.Exit:
    """Print ``message`` (one line per problem) on stderr; the Exit to raise with ``code``."""
    Console(stderr=True, highlight=False, soft_wrap=True).print(message, markup=False)
    return typer.Exit(code)


def _parse_speed(value: str) -> float | None:
    """``--speed``: a positive factor over real time, or ``max`` (None: as fast as it goes)."""
    if value == "max":
        return None
    try:
        speed = float(value)
    except ValueError:
        speed = float("nan")
    if not speed > 0.0 or speed == float("inf"):
        raise typer.BadParameter(f"{value!r} is neither a positive number nor 'max'")
    return speed


def _status_line(status: WorldStatus, speed: float | None) -> Text:
    """One line: sim time, each vessel's mode (armed marked), mean EKF error, ranges."""
    pace = "max" if speed is None else f"x{speed:g}"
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
    )


@app.command("run")
def run_command(
    scenario_path: Annotated[Path, typer.Argument(metavar="SCENARIO", help="Scenario TOML file.")],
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
        int | None, typer.Option("--seed", min=0, help="Override the scenario's [sim] seed.")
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
) -> None:
    """Run the simulator: vessels on their MAVLink endpoints, ranges and estimates on zenoh."""
    import zenoh

    from protocol import keys
    from protocol.zenoh_config import DEFAULT_ENDPOINT, zenoh_config
    from sim.runner import RunOptions, Wakeup, ZenohPublisher, open_links, run_world
    from sim.world import World

    pace = _parse_speed(speed)
    try:
        scenario = load_scenario(scenario_path)
    except ScenarioError as exc:
        raise _fail(str(exc)) from None
    mode = scenario.zenoh.mode
    connect_endpoints = connect or scenario.zenoh.connect
    listen_endpoints = listen or scenario.zenoh.listen
    if mode == "peer" and not listen_endpoints and not connect_endpoints:
        listen_endpoints = [DEFAULT_ENDPOINT]  # the embedded session the other tools connect to
    if mode == "client" and not connect_endpoints:
        connect_endpoints = [DEFAULT_ENDPOINT]
    try:
        conf = zenoh_config(mode=mode, listen=listen_endpoints, connect=connect_endpoints)
    except ValueError as exc:
        raise _fail(f"--listen/--connect: {exc}") from None
    world = World(scenario, seed=seed)
    namespace = scenario.zenoh.namespace
    stop = threading.Event()
    wakeup = Wakeup()

    def on_signal(_signum: int, _frame: object) -> None:
        stop.set()
        wakeup.set()

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    console = Console(stderr=True)
    try:
        with contextlib.ExitStack() as stack:
            stack.callback(wakeup.close)
            try:
                session = stack.enter_context(zenoh.open(conf))
            except zenoh.ZError as exc:
                reason = str(exc).split(" at /")[0]  # zenoh appends its Rust source location
                raise _fail(f"zenoh: cannot open a {mode} session: {reason}", RUN_FAILED) from None
            stack.enter_context(
                session.liveliness().declare_token(keys.alive(namespace, "sim", "mission-sim"))
            )
            try:
                links = open_links(
                    scenario,
                    session,
                    wakeup,
                    opened=lambda link: stack.callback(link.close),
                )
            except OSError as exc:
                raise _fail(str(exc), RUN_FAILED) from None
            live = stack.enter_context(Live(console=console, refresh_per_second=4))
            run_world(
                world,
                links,
                ZenohPublisher(session, namespace, world),
                RunOptions(speed=pace, duration_s=duration),
                stop=stop,
                wakeup=wakeup,
                on_status=lambda status: live.update(_status_line(status, pace)),
            )
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
