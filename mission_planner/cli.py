"""`mission-planner`: the operator's command line.

Exit codes: 0 success, 1 a failure of the job itself (a vessel, a link, a daemon), 2 bad input
(a scenario, a file or an option), with one line per problem on stderr.
"""

from __future__ import annotations

import json
import sys
import uuid
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from protocol.scenario import ScenarioError, load_scenario

if TYPE_CHECKING:
    from mission_planner.formation import FormationResult
    from protocol.messages import FormationPlan

app = typer.Typer(
    name="mission-planner",
    help="Place surface vessels where acoustic ranging locates the AUVs best, and send them there.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

BAD_INPUT = 2


@app.callback()
def _root() -> None:
    """Place surface vessels where acoustic ranging locates the AUVs best, and send them there."""


class MethodChoice(StrEnum):
    """The formation methods (see mission_planner.formation.optimize)."""

    GLOBAL = "global"
    PAPER = "paper"


def fail(message: str, code: int = BAD_INPUT) -> typer.Exit:
    """Print ``message`` (one line per problem) on stderr; the Exit to raise with ``code``."""
    Console(stderr=True, highlight=False, soft_wrap=True).print(message, markup=False)
    return typer.Exit(code)


@app.command("plan")
def plan_command(
    scenario_path: Annotated[Path, typer.Argument(metavar="SCENARIO", help="Scenario TOML file.")],
    method: Annotated[
        MethodChoice | None,
        typer.Option("--method", help="Override the scenario's [planner] method."),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object on stdout, nothing else.")
    ] = False,
    plot: Annotated[
        Path | None, typer.Option("--plot", metavar="PNG", help="Draw the formation to a PNG.")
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
    """Compute the formation for a scenario: each vessel's slot, each target's CRLB, F."""
    from mission_planner.formation import FormationError
    from mission_planner.plan import formation_plan, plan_scenario, write_mission_files
    from protocol.geo import enu2geodetic

    try:
        scenario = load_scenario(scenario_path)
    except ScenarioError as exc:
        raise fail(str(exc)) from None
    for directory, option in ((qgc_dir, "--qgc-dir"), (wpl_dir, "--wpl-dir")):
        if directory is not None and directory.exists() and not directory.is_dir():
            raise fail(f"{option}: {directory} exists and is not a directory")
    try:
        result = plan_scenario(scenario, method=method.value if method else None)
    except FormationError as exc:
        raise fail(f"{scenario_path}: planner: {exc}") from None
    if not np.isfinite(result.objective):
        raise fail(
            f"{scenario_path}: planner.max_range: no formation found that observes every target "
            "from two or more directions (F = -inf)"
        )
    if result.method == "global" and not result.success:
        raise fail(
            f"{scenario_path}: planner.min_separation: no formation found that keeps the vessels "
            f"{scenario.planner.min_separation:g} m apart inside planner.area "
            f"(the best misses by {result.max_violation:.2f} m)"
        )

    datum = scenario.datum.geo()
    targets = np.array([[t.east, t.north] for t in scenario.targets])
    depth = np.array([t.depth for t in scenario.targets])
    vessel_ids = [v.id for v in scenario.vessels]
    plan = formation_plan(
        result,
        datum=datum,
        vessel_ids=vessel_ids,
        target_ids=[t.id for t in scenario.targets],
        targets=targets,
        depth_m=depth,
        plan_id=uuid.uuid4().hex[:12],
        time=0.0,
        reason="mission-planner plan",
    )
    starts = np.array([[v.east, v.north] for v in scenario.vessels])
    start_lat, start_lon = enu2geodetic(starts[:, 0], starts[:, 1], datum)
    homes = {
        vessel_id: (float(la), float(lo), 0.0)
        for vessel_id, la, lo in zip(vessel_ids, start_lat, start_lon, strict=True)
    }
    try:
        written = write_mission_files(
            plan,
            homes=homes,
            acceptance_radius_m=scenario.planner.acceptance_radius,
            loiter_radius_m=scenario.planner.loiter_radius,
            qgc_dir=qgc_dir,
            wpl_dir=wpl_dir,
        )
        if plot is not None:
            from mission_planner.plots import plot_formation

            plot_formation(
                plot,
                starts=starts,
                slots=result.slots,
                targets=targets,
                depth_m=depth,
                noise=scenario.noise.model(),
                vessel_ids=vessel_ids,
                target_ids=[t.id for t in scenario.targets],
                objective=result.objective,
                method=result.method,
                area=None if scenario.planner.area is None else np.array(scenario.planner.area),
                full_gaussian=scenario.planner.full_gaussian,
                max_range=scenario.planner.max_range,
            )
            written.append(plot)
    except OSError as exc:
        raise fail(f"cannot write output: {exc}") from None

    if as_json:
        document = plan.model_dump(mode="json", by_alias=True)
        document.update(
            elapsed_s=result.elapsed_s,
            success=result.success,
            max_violation=result.max_violation,
            message=result.message,
        )
        sys.stdout.write(json.dumps(document) + "\n")
        return
    _print_plan(plan, result, starts, written)


def _print_plan(
    plan: FormationPlan, result: FormationResult, starts: np.ndarray, written: list[Path]
) -> None:
    console = Console(highlight=False)
    slots = Table(title="Slots", title_justify="left")
    for column in ("vessel", "from (E, N) m", "slot (E, N) m", "lat", "lon", "travel m"):
        slots.add_column(column, justify="left" if column == "vessel" else "right")
    for slot, start in zip(plan.slots, starts, strict=True):
        slots.add_row(
            slot.vessel,
            f"{start[0]:.2f}, {start[1]:.2f}",
            f"{slot.east:.2f}, {slot.north:.2f}",
            f"{slot.lat:.7f}",
            f"{slot.lon:.7f}",
            f"{slot.travel:.1f}",
        )
    console.print(slots)
    bounds = Table(title="Targets", title_justify="left")
    for column in ("target", "(E, N, depth) m", "CRLB RMSE m"):
        bounds.add_column(column, justify="left" if column == "target" else "right")
    for target in plan.targets:
        crlb_text = "inf" if target.crlb_rmse is None else f"{target.crlb_rmse:.4f}"
        bounds.add_row(
            target.id, f"{target.east:.1f}, {target.north:.1f}, {target.depth:.1f}", crlb_text
        )
    console.print(bounds)

    def objective_text(value: float) -> str:
        return f"{value:.4f}" if np.isfinite(value) else "-inf"

    console.print(
        f"F = {objective_text(result.objective)} (from {objective_text(result.start_objective)} "
        f"at the start), criterion {result.criterion}, method {result.method}, "
        f"{result.n_starts} local solve(s), {result.elapsed_s:.3f} s"
    )
    if result.max_violation > 0.0:
        console.print(f"constraint violation: {result.max_violation:.3f} m")
    for path in written:
        console.print(f"wrote {path}")


def main() -> None:
    """Console-script entry point."""
    app()
