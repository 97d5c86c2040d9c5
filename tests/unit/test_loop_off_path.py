"""The closed loop's path-following measure (mission_planner.loop.summary.off_path): each true
track sample against where the newest plan made by then put its vessel."""

import pytest

from mission_planner.loop.summary import DemoSummary, off_path
from protocol.messages import FormationPlan, PathPoint, SlotAssignment, VesselPath


def plan(time, points):
    """A horizon plan for asv1 made at ``time``: ``points`` as (t, east, north)."""
    path = VesselPath(
        vessel="asv1",
        points=[PathPoint(t=t, east=e, north=n, lat=0.0, lon=0.0) for t, e, n in points],
    )
    end = path.points[-1]
    return FormationPlan(
        plan_id=f"p{time:g}",
        time=time,
        mode="horizon",
        objective=1.0,
        method="horizon",
        slots=[
            SlotAssignment(
                vessel="asv1", east=end.east, north=end.north, lat=0.0, lon=0.0, travel=0.0
            )
        ],
        targets=[],
        paths=[path],
    )


def test_each_sample_is_measured_against_the_newest_plan_and_the_first_path_apart():
    plans = [
        plan(10.0, [(0.0, 0.0, 0.0), (10.0, 0.0, 20.0)]),  # north at 2 m/s, from rest
        plan(20.0, [(0.0, 0.0, 20.0), (10.0, 10.0, 20.0)]),  # then east at 1 m/s
    ]
    track = [
        (5.0, 0.0, 0.0),  # before any plan: not measured
        (15.0, 0.0, 4.0),  # the first path wants (0, 10): 6 m behind, from rest
        (20.0, 0.0, 20.0),  # on the second path's start
        (25.0, 5.0, 23.0),  # it wants (5, 20): 3 m off
        (40.0, 10.0, 20.0),  # past its end: held there
    ]
    result = off_path({"asv1": track, "asv2": track}, plans)
    assert result["asv1"] == pytest.approx({"mean": 1.0, "max": 3.0, "start_max": 6.0})
    assert set(result) == {"asv1"}  # asv2 has no path
    assert off_path({"asv1": track}, []) == {}  # static mode


@pytest.mark.parametrize(("mode", "keyed"), [("horizon", True), ("static", False)])
def test_the_demo_json_has_off_path_m_in_horizon_mode_only(mode, keyed):
    summary = DemoSummary(
        objective_before=2.4, objective_after=7.4, error_before=0.3, error_after=0.1,
        crlb_before=0.5, crlb_after=0.2, replans=1, uploads=3, elapsed_s=40.0, per_target={},
        formation_before={}, formation_after={}, slots={}, settled=True,
        window_before=(30.0, 60.0), window_after=(330.0, 360.0), mode=mode,
        off_path_m={"asv1": {"mean": 1.5, "max": 3.1}} if mode == "horizon" else {},
    )  # fmt: skip
    document = summary.to_json()
    assert ("off_path_m" in document) is keyed
    assert document["mode"] == mode
