"""Terminal views (rich) of plans and of the planner's status, shared by plan, replan, status
and watch."""

from __future__ import annotations

import math
from itertools import pairwise

from rich.console import Group
from rich.table import Table
from rich.text import Text

from protocol.messages import FormationPlan, PlannerStatus

__all__ = ["horizon_plan_view", "objective_text", "plan_view", "status_view"]


def objective_text(value: float | None) -> str:
    """F to four decimals, or -inf."""
    return "-inf" if value is None else f"{value:.4f}"


def _number(value: float | None, digits: int = 1) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def plan_view(
    plan: FormationPlan,
    starts: dict[str, tuple[float, float]] | None = None,
    *,
    note: str | None = None,
) -> Group:
    """The slots and targets of a plan, and its F; its reason, or ``note`` in its place."""
    slots = Table(title="Slots", title_justify="left")
    columns = ["vessel", *(["from (E, N) m"] if starts else []), "slot (E, N) m", "lat", "lon"]
    for column in [*columns, "travel m"]:
        slots.add_column(column, justify="left" if column == "vessel" else "right")
    for slot in plan.slots:
        start = (
            [] if not starts else [f"{starts[slot.vessel][0]:.2f}, {starts[slot.vessel][1]:.2f}"]
        )
        slots.add_row(
            slot.vessel,
            *start,
            f"{slot.east:.2f}, {slot.north:.2f}",
            f"{slot.lat:.7f}",
            f"{slot.lon:.7f}",
            f"{slot.travel:.1f}",
        )
    bounds = Table(title="Targets", title_justify="left")
    for column in ("target", "(E, N, depth) m", "CRLB RMSE m"):
        bounds.add_column(column, justify="left" if column == "target" else "right")
    for target in plan.targets:
        bounds.add_row(
            target.id,
            f"{target.east:.1f}, {target.north:.1f}, {target.depth:.1f}",
            "inf" if target.crlb_rmse is None else f"{target.crlb_rmse:.4f}",
        )
    summary = Text(
        f"plan {plan.plan_id}: F = {objective_text(plan.objective)} "
        f"(from {objective_text(plan.objective_before)}), criterion {plan.criterion}, "
        f"method {plan.method}" + (f", {note or plan.reason}" if note or plan.reason else "")
    )
    return Group(slots, bounds, summary)


def _bound(value: float | None) -> str:
    return "inf" if value is None or not math.isfinite(value) else f"{value:.3f}"


def horizon_plan_view(
    plan: FormationPlan,
    *,
    now: dict[str, tuple[float, float]] | None = None,
    static_rmse: dict[str, float] | None = None,
    static_label: str = "static formation",
    note: str | None = None,
) -> Group:
    """A horizon plan: each vessel's path (a row per step), its length and top leg speed, each
    target's PCRLB RMSE at the end of the horizon (beside ``static_rmse``, the static
    formation's, when given; ``now``: where each target is at the start), and Phi; its reason,
    or ``note`` in its place."""
    assert plan.paths is not None
    paths = Table(title="Paths (E, N) m", title_justify="left")
    paths.add_column("t s", justify="right")
    for path in plan.paths:
        paths.add_column(path.vessel, justify="right")
    for k, point in enumerate(plan.paths[0].points):
        paths.add_row(
            f"{point.t:.0f}",
            *(f"{p.points[k].east:.1f}, {p.points[k].north:.1f}" for p in plan.paths),
        )
    travel = Table(title="Vessels", title_justify="left")
    for column in ("vessel", "end lat", "end lon", "travel m", "top speed m/s"):
        travel.add_column(column, justify="left" if column == "vessel" else "right")
    for path, slot in zip(plan.paths, plan.slots, strict=True):
        speeds = [
            math.hypot(b.east - a.east, b.north - a.north) / (b.t - a.t)
            for a, b in pairwise(path.points)
        ]
        travel.add_row(
            path.vessel,
            f"{slot.lat:.7f}",
            f"{slot.lon:.7f}",
            f"{slot.travel:.1f}",
            f"{max(speeds, default=0.0):.2f}",
        )
    end_s = plan.paths[0].points[-1].t
    bounds = Table(title=f"Targets (E, N) m; PCRLB RMSE m at {end_s:.0f} s", title_justify="left")
    columns = ["target", *(["now"] if now else []), f"at {end_s:.0f} s", "PCRLB"]
    if static_rmse is not None:
        columns.append(static_label)
    for column in columns:
        bounds.add_column(column, justify="left" if column == "target" else "right")
    for target in plan.targets:
        row = [target.id]
        if now:
            row.append(f"{now[target.id][0]:.1f}, {now[target.id][1]:.1f}")
        row += [f"{target.east:.1f}, {target.north:.1f}", _bound(target.crlb_rmse)]
        if static_rmse is not None:
            row.append(_bound(static_rmse[target.id]))
        bounds.add_row(*row)
    summary = Text(
        f"plan {plan.plan_id}: Phi = {objective_text(plan.objective)} "
        f"(holding still: {objective_text(plan.objective_before)}), criterion {plan.criterion}, "
        f"horizon {end_s:.0f} s in {len(plan.paths[0].points) - 1} steps"
        + (f", {note or plan.reason}" if note or plan.reason else "")
    )
    return Group(paths, travel, bounds, summary)


def status_view(status: PlannerStatus) -> Group:
    """Vessels, targets, the current plan and rejected input; under a horizon plan each vessel's
    place on its path now and how far it is off it, instead of a slot."""
    plan = status.plan
    horizon = plan is not None and plan.mode == "horizon"
    vessels = Table(title=f"Vessels (planner {status.state})", title_justify="left")
    place, off = ("path now (E, N) m", "off path m") if horizon else ("slot (E, N) m", "to slot m")
    numbers = ("position (E, N) m", place, off)
    for column in ("vessel", "link", "mode", *numbers, "mission", "last error"):
        vessels.add_column(column, justify="right" if column in numbers else "left")
    for vessel in status.vessels:
        position = "-" if vessel.east is None else f"{vessel.east:.1f}, {vessel.north:.1f}"
        if horizon:
            east, north, distance = vessel.path_east, vessel.path_north, vessel.off_path_m
        else:
            east, north, distance = vessel.slot_east, vessel.slot_north, vessel.distance_to_slot
        link = vessel.online
        if vessel.rejected_frames:  # frames dropped for their signature: a key that differs?
            link += f", {vessel.rejected_frames} frames rejected"
        vessels.add_row(
            vessel.vessel,
            link,
            vessel.mode or "-",
            position,
            "-" if east is None or north is None else f"{east:.1f}, {north:.1f}",
            _number(distance),
            vessel.mission,
            vessel.last_error or "",
        )
    targets = Table(title="Targets", title_justify="left")
    for column in ("target", "estimate (E, N) m", "age s", "CRLB RMSE m"):
        targets.add_column(column, justify="left" if column == "target" else "right")
    for target in status.targets:
        estimate = "-" if target.east is None else f"{target.east:.1f}, {target.north:.1f}"
        targets.add_row(
            target.target, estimate, _number(target.age_s), _number(target.crlb_rmse, 3)
        )
    plan_line = (
        "no plan yet"
        if plan is None
        else f"plan {plan.plan_id}: {'Phi' if horizon else 'F'} = "
        f"{objective_text(plan.objective)}, {plan.reason}"
    )
    if status.objective_now is not None:
        # F of the present positions: the static criterion, which a path's Phi is not
        plan_line += (
            f"; {'static F' if horizon else 'F'} now {objective_text(status.objective_now)}"
        )
    causes = ", ".join(
        f"{cause} {count}" for cause, count in sorted(status.rejected.by_cause.items())
    )
    if status.policy is not None and not status.paused:
        plan_line += f"\npolicy: {status.policy}"
    return Group(
        vessels,
        targets,
        Text(plan_line),
        Text(
            f"replans {status.replans}, uploads {status.uploads}, rejected input "
            f"{status.rejected.total}" + (f" ({causes})" if causes else "")
        ),
    )
