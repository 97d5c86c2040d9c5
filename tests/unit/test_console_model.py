"""The console's model: ellipses, distances, plan kinds, and what a page is sent when."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mission_planner.console.model import (
    ConsoleModel,
    distance_to_path,
    ellipse_axes,
    plan_kind,
)
from protocol.messages import (
    FormationPlan,
    PathPoint,
    PlannerStatus,
    SlotAssignment,
    TargetBound,
    TargetEstimate,
    TargetStatus,
    TargetTruth,
    VesselPath,
    VesselStatus,
)


@given(
    st.floats(0.01, 100.0),
    st.floats(0.01, 100.0),
    st.floats(-np.pi, np.pi),
)
def test_ellipse_axes_are_the_eigen_decomposition(major_std, minor_std, angle):
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    covariance = rotation @ np.diag([major_std**2, minor_std**2]) @ rotation.T
    major, minor, angle_deg = ellipse_axes(covariance)
    values, vectors = np.linalg.eigh(covariance)
    assert major == pytest.approx(np.sqrt(values[1]), rel=1e-9)
    assert minor == pytest.approx(np.sqrt(values[0]), rel=1e-6, abs=1e-9)
    if not np.isclose(values[0], values[1], rtol=1e-6):
        direction = np.array([np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))])
        assert abs(direction @ vectors[:, 1]) == pytest.approx(1.0, abs=1e-6)


def test_ellipse_axes_are_vectorised_over_targets():
    covariances = np.array([[[4.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 9.0]]])
    np.testing.assert_allclose(ellipse_axes(covariances), [[2.0, 1.0, 0.0], [3.0, 1.0, 90.0]])


@pytest.mark.parametrize(
    ("point", "path", "expected"),
    [
        ((3.0, 4.0), [(0.0, 0.0)], 5.0),
        ((5.0, 2.0), [(0.0, 0.0), (10.0, 0.0)], 2.0),
        ((-3.0, 4.0), [(0.0, 0.0), (10.0, 0.0)], 5.0),
        ((10.0, 7.0), [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)], 0.0),
    ],
    ids=["point", "beside a leg", "before the start", "on the second leg"],
)
def test_distance_to_path(point, path, expected):
    assert distance_to_path(point, path) == pytest.approx(expected)


@pytest.mark.parametrize(
    ("reason", "kind"),
    [
        ("first plan", "first"),
        ("operator: console", "operator"),
        ("operator: console (dry run)", "operator"),
        ("drift: F can gain 0.412, 0.300 more than after the plan (> 0.1)", "drift"),
        ("fleet changed: lost asv2", "vessel lost"),
        ("fleet changed: back asv2", "vessel back"),
        ("fleet changed: lost asv1; back asv2", "vessel lost"),
        ("period: 600 s since the last plan", "period"),
        ("mission-planner plan", "other"),
    ],
)
def test_plan_kind(reason, kind):
    assert plan_kind(reason) == kind


def status(*, east=0.0, plan=None, objective_now=2.0, crlb_now=0.5, online="online"):
    return PlannerStatus(
        time=0.0,
        state="planning" if plan else "waiting",
        objective_now=objective_now,
        datum=(47.0, 8.0),
        area=[(-100.0, -100.0), (100.0, -100.0), (100.0, 100.0)],
        vessels=[
            VesselStatus(
                vessel="asv1",
                online=online,
                mode="AUTO",
                east=east,
                north=-50.0,
                heading=90.0,
                slot_east=None if plan is None else plan.slots[0].east,
                slot_north=None if plan is None else plan.slots[0].north,
                distance_to_slot=3.0,
                mission="to slot",
            )
        ],
        targets=[
            TargetStatus(
                target="auv1", age_s=0.4, east=1.0, north=2.0, crlb_rmse=0.7, crlb_rmse_now=crlb_now
            )
        ],
        plan=plan,
        replans=0 if plan is None else 1,
    )


def plan(plan_id="p1", reason="first plan", path=None, time_s=0.0):
    paths = None
    if path is not None:
        points = [
            PathPoint(t=10.0 * k, east=e, north=n, lat=47, lon=8) for k, (e, n) in enumerate(path)
        ]
        paths = [VesselPath(vessel="asv1", points=points)]
    return FormationPlan(
        plan_id=plan_id,
        time=time_s,
        objective=7.0,
        objective_before=2.0,
        method="global",
        reason=reason,
        mode="static" if path is None else "horizon",
        paths=paths,
        slots=[
            SlotAssignment(vessel="asv1", east=10.0, north=10.0, lat=47.0, lon=8.0, travel=60.0)
        ],
        targets=[TargetBound(id="auv1", east=1.0, north=2.0, depth=50.0, crlb_rmse=0.7)],
    )


def estimate(time_s, east=1.0, covariance=((4.0, 0.0), (0.0, 1.0))):
    return TargetEstimate(
        target="auv1", time=time_s, east=east, north=2.0, depth=50.0, covariance=covariance
    )


def test_a_first_frame_holds_everything_and_later_frames_only_what_is_new():
    clock = iter(range(1000, 2000)).__next__
    model = ConsoleModel(clock=lambda: float(clock()))
    model.fold_status(status(east=0.0))
    model.fold_estimate(estimate(1.0))
    first = model.frame(0)
    assert first.reset
    assert [v.id for v in first.vessels] == ["asv1"]
    assert first.vessels[0].heading == 90.0
    assert first.targets[0].ellipse == (2.0, 1.0, 0.0)
    assert first.targets[0].crlb_now == 0.5
    assert first.tracks == {"vessel/asv1": [(0.0, -50.0)], "target/auv1": [(1.0, 2.0)]}
    assert first.datum == (47.0, 8.0)

    model.fold_status(status(east=5.0, plan=plan()))
    later = model.frame(first.version)
    assert not later.reset
    assert later.tracks == {"vessel/asv1": [(5.0, -50.0)]}  # the target has not moved
    assert [p.plan_id for p in later.plans] == ["p1"]
    assert later.vessels[0].slot == (10.0, 10.0)
    assert len(later.metrics) == 1
    assert later.metrics[0][1:] == (2.0, 7.0, 0.5)
    nothing_new = model.frame(later.version)
    assert nothing_new.tracks == {} and nothing_new.plans == [] and nothing_new.metrics == []
    assert nothing_new.vessels == later.vessels  # the state is always whole


def test_the_planner_view_says_what_the_policy_waits_for():
    model = ConsoleModel(clock=lambda: 1000.0)
    waiting = status(plan=plan()).model_copy(update={"policy": "waiting for estimates of auv1"})
    model.fold_status(waiting)
    assert model.frame(0).planner.policy == "waiting for estimates of auv1"


def test_a_plan_heard_twice_is_one_entry_of_the_history():
    model = ConsoleModel()
    model.fold_plan(plan("p1"))
    model.fold_status(status(plan=plan("p1")))
    model.fold_plan(plan("p2", "fleet changed: lost asv2"))
    entries = model.frame(0).plans
    assert [(p.plan_id, p.kind) for p in entries] == [("p1", "first"), ("p2", "vessel lost")]


def test_a_shifts_plans_are_each_one_entry_and_what_the_console_holds_stays_bounded():
    # A horizon daemon plans every 10 s: 2 880 plans in an 8-hour shift, each heard twice.
    model = ConsoleModel(plan_entries=200)
    for index in range(2880):
        model.fold_plan(plan(f"p{index}", "period"))
        model.fold_status(status(plan=plan(f"p{index}", "period")))
    entries = model.frame(0).plans
    assert [p.plan_id for p in entries] == [f"p{index}" for index in range(2680, 2880)]
    # nothing else kept grows with the plans
    assert sum(len(v) for v in vars(model).values() if isinstance(v, set | dict)) < 100


def test_a_plan_heard_only_in_the_status_is_marked_made_before_it():
    # The report's third console (L2): it joined at 02:39:12 with the status whose plan was the
    # daemon's of 02:37:02, then heard a drift replan published on its own.
    joined = 1_700_015_952.0  # 02:39:12 UTC
    model = ConsoleModel(clock=lambda: joined)
    model.fold_status(
        status(plan=plan("b0ea", "fleet changed: back asv1", time_s=2970.0)), received=joined
    )
    drift = plan("c1d2", "drift: F can gain 0.412", time_s=3610.0)
    model.fold_plan(drift, received=joined + 130.0)
    model.fold_status(status(plan=drift), received=joined + 131.0)
    assert [(p.plan_id, p.received, p.with_status, p.time) for p in model.frame(0).plans] == [
        ("b0ea", joined, True, 2970.0),
        ("c1d2", joined + 130.0, False, 3610.0),
    ]


def test_tracks_keep_points_apart_and_at_most_their_capacity():
    model = ConsoleModel(track_points=5, track_spacing_m=1.0)
    for step in range(20):
        model.fold_estimate(estimate(float(step), east=0.4 * step))
    track = model.frame(0).tracks["target/auv1"]
    assert len(track) == 5
    assert all(np.diff([p[0] for p in track]) >= 1.0 - 1e-9)
    assert track[-1][0] == pytest.approx(7.2)


def test_an_older_estimate_does_not_replace_a_newer_one():
    model = ConsoleModel()
    model.fold_estimate(estimate(5.0, east=3.0))
    model.fold_estimate(estimate(4.0, east=-3.0))
    assert model.frame(0).targets[0].east == 3.0


def test_the_estimates_of_a_restarted_source_are_taken_from_the_second_on():
    # The explorer's run: the simulator restarted after 12362 s, and the map kept the old run's
    # AUVs for as long as that run had lasted, 215-304 m from the truth, while the daemon
    # planned around the new ones.
    model = ConsoleModel()
    model.fold_estimate(estimate(12362.4, east=99.97))
    model.fold_estimate(estimate(12358.0, east=-9.0))  # out of order, by less than RESTART_S
    model.fold_estimate(estimate(22.6, east=0.0))  # one alone could be a stray
    assert model.frame(0).targets[0].east == 99.97
    model.fold_estimate(estimate(23.6, east=1.5))
    assert model.frame(0).targets[0].east == 1.5
    assert model.frame(0).targets[0].estimate_time == 23.6
    model.fold_estimate(estimate(24.6, east=3.0))
    assert model.frame(0).targets[0].east == 3.0


def test_a_restarted_sources_track_is_broken_where_it_restarted():
    # The line the map drew from where the old run left auv1 to where the new one began.
    model = ConsoleModel()
    model.fold_estimate(estimate(12361.4, east=99.0))
    model.fold_estimate(estimate(12362.4, east=99.97))
    seen = model.version
    model.fold_estimate(estimate(22.6, east=0.0))
    model.fold_estimate(estimate(23.6, east=1.5))
    model.fold_estimate(estimate(24.6, east=3.0))
    assert model.frame(0).tracks["target/auv1"] == [
        (99.0, 2.0),
        (99.97, 2.0),
        None,
        (1.5, 2.0),
        (3.0, 2.0),
    ]
    assert model.frame(seen).tracks["target/auv1"] == [None, (1.5, 2.0), (3.0, 2.0)]


def test_the_truths_track_is_broken_where_the_simulator_restarted():
    model = ConsoleModel()
    for time_s, east in ((12361.4, 99.0), (12362.4, 99.97), (12358.0, 98.0), (22.6, 0.0)):
        model.fold_truth(TargetTruth(target="auv1", time=time_s, east=east, north=2.0, depth=50.0))
    # 4.4 s back is not a restart (RESTART_S): joined; 12340 s back is
    assert model.frame(0).tracks["truth-target/auv1"] == [
        (99.0, 2.0),
        (99.97, 2.0),
        (98.0, 2.0),
        None,
        (0.0, 2.0),
    ]


def test_f_and_crlb_are_kept_for_the_history_window_only():
    now = [0.0]
    model = ConsoleModel(history_s=60.0, clock=lambda: now[0])
    for second in range(0, 200, 10):
        now[0] = float(second)
        model.fold_status(status())
    times = [row[0] for row in model.frame(0).metrics]
    assert times[0] >= 190.0 - 60.0 and times[-1] == 190.0


def test_a_path_is_drawn_and_measured_against():
    path = [(0.0, -50.0), (0.0, 0.0), (10.0, 10.0)]
    model = ConsoleModel()
    model.fold_status(status(east=3.0, plan=plan(path=path)))
    vessel = model.frame(0).vessels[0]
    assert vessel.path == path
    assert vessel.distance == pytest.approx(3.0)  # to the path, not to the slot 60 m away


def test_truth_is_kept_apart_from_the_estimates():
    model = ConsoleModel()
    model.fold_truth(TargetTruth(target="auv1", time=1.0, east=1.5, north=2.5, depth=50.0))
    frame = model.frame(0)
    assert [(t.id, t.east) for t in frame.truth_targets] == [("auv1", 1.5)]
    assert frame.targets == []
    assert "truth-target/auv1" in frame.tracks
