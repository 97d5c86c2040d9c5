"""What the commands print holds text from outside: shown as it is, never read as rich markup.

A path the user gave and a plan's reason (an operator's words, from the bus) are printed
inside the commands' tables and lines; rich would take "[old]" for a style tag and drop it,
and fail on "[/x]" after the work was done.
"""

from __future__ import annotations

from typer.testing import CliRunner

from mission_planner.cli import app
from mission_planner.views import plan_view, status_view
from protocol.console import output_console
from protocol.messages import FormationPlan, PlannerStatus, SlotAssignment, VesselStatus
from protocol.scenarios import scenario_dir

OUTSIDE_TEXT = "survey [old] then [/x] [bold]"


def printed(renderable) -> str:
    console = output_console()
    with console.capture() as capture:
        console.print(renderable)
    return capture.get()


def one_vessel_plan(plan_id: str, **fields) -> FormationPlan:
    """A plan of asv1 alone, as the views are given it (``fields``: objective, mode, reason)."""
    return FormationPlan(
        plan_id=plan_id,
        time=1.0,
        method="global",
        slots=[SlotAssignment(vessel="asv1", east=1.0, north=2.0, lat=47.0, lon=8.0, travel=3.0)],
        targets=[],
        **fields,
    )


def test_the_written_files_are_named_as_they_are_on_disk(tmp_path):
    qgc_dir = tmp_path / "run [old]" / "[/x]"
    result = CliRunner().invoke(
        app, ["plan", str(scenario_dir() / "paper-multi.toml"), "--qgc-dir", str(qgc_dir)]
    )
    assert result.exit_code == 0, result.output
    wrote = [line.removeprefix("wrote ") for line in result.stdout.splitlines() if "wrote" in line]
    assert sorted(wrote) == sorted(str(path) for path in qgc_dir.glob("*.plan"))
    assert len(wrote) == 3


def test_text_from_the_bus_is_printed_as_it_came():
    # a line as the hold command prints a vessel's result from the daemon's reply
    assert printed(f"asv1: {OUTSIDE_TEXT}").strip() == f"asv1: {OUTSIDE_TEXT}"
    plan = one_vessel_plan("p1", objective=7.3, reason=f"operator: {OUTSIDE_TEXT}")
    assert OUTSIDE_TEXT in " ".join(printed(plan_view(plan)).split())
    status = PlannerStatus(time=2.0, state="planning", plan=plan)
    assert OUTSIDE_TEXT in " ".join(printed(status_view(status)).split())


def test_a_horizon_plans_phi_is_not_shown_as_f():
    # the paths' Phi (481) beside the static F of the present positions (7.3) read as "F"
    plan = one_vessel_plan("p2", objective=481.2, mode="horizon", reason="period")
    status = PlannerStatus(
        time=2.0, state="planning", mode="horizon", plan=plan, objective_now=7.29
    )
    assert "plan p2: Phi = 481.2000, period; static F now 7.2900" in printed(status_view(status))


def test_status_under_a_horizon_plan_shows_each_vessels_place_on_its_path_and_how_far_off():
    vessel = VesselStatus(
        vessel="asv1",
        online="online",
        mode="GUIDED",
        east=10.0,
        north=20.0,
        slot_east=400.0,
        slot_north=500.0,
        distance_to_slot=632.5,
        path_east=13.0,
        path_north=24.0,
        off_path_m=5.0,
        mission="following",
    )
    plan = one_vessel_plan("p3", objective=481.2, mode="horizon")
    horizon = printed(
        status_view(PlannerStatus(time=2.0, state="planning", vessels=[vessel], plan=plan))
    )
    assert "off path m" in horizon and "13.0, 24.0" in horizon and "5.0" in horizon
    assert "to slot" not in horizon and "632.5" not in horizon
    static = printed(status_view(PlannerStatus(time=2.0, state="planning", vessels=[vessel])))
    assert "to slot m" in static and "400.0, 500.0" in static and "632.5" in static


def test_status_prints_the_policys_last_decision_unless_paused():
    waiting = "waiting for estimates of auv2"
    status = PlannerStatus(time=2.0, state="planning", policy=waiting)
    assert f"policy: {waiting}" in printed(status_view(status))
    paused = status.model_copy(update={"state": "paused", "paused": True})
    assert "policy:" not in printed(status_view(paused))
