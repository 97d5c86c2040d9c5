"""Surface-vessel kinematics and guidance (sim.vessel)."""

import numpy as np
import pytest

from sim.vessel import (
    GuidanceKind,
    VesselLimits,
    VesselStates,
    bearing_deg,
    ground_velocity,
    steer,
    step,
)

DT = 0.25


def one(east=0.0, north=0.0, heading=0.0, speed=0.0):
    return VesselStates(np.array([east]), np.array([north]), np.array([heading]), np.array([speed]))


def limits(n=1, speed=2.0, accel=0.5, turn=30.0):
    return VesselLimits(np.full(n, speed), np.full(n, accel), np.full(n, turn))


def drive(states, kind, target, radius, lims, current, seconds, dt=DT):
    """Run guidance and kinematics together, the vessel steering by its true position."""
    history = []
    for _ in range(round(seconds / dt)):
        heading, speed = steer(
            states.east,
            states.north,
            states.heading_deg,
            np.full(states.east.size, kind),
            np.full(states.east.size, target[0]),
            np.full(states.east.size, target[1]),
            np.full(states.east.size, radius),
            lims.max_speed,
            lims.max_accel,
        )
        states = step(states, heading, speed, lims, current, dt)
        history.append(states)
    return states, history


@pytest.mark.parametrize(
    ("start", "desired", "expected"),
    [(0.0, 90.0, 7.5), (0.0, 270.0, 352.5), (350.0, 10.0, 357.5), (10.0, 12.0, 12.0)],
    ids=["right", "left-short-way", "across-north", "within-one-step"],
)
def test_heading_turns_the_short_way_at_no_more_than_the_turn_rate(start, desired, expected):
    moved = step(one(heading=start), np.array([desired]), np.array([0.0]), limits(), (0, 0), DT)
    assert moved.heading_deg[0] == pytest.approx(expected)


def test_speed_changes_at_no_more_than_the_acceleration_and_stays_below_the_maximum():
    states = one()
    speeds = []
    for _ in range(40):
        states = step(states, np.array([0.0]), np.array([5.0]), limits(), (0, 0), DT)
        speeds.append(states.speed[0])
    assert np.all(np.diff([0.0, *speeds]) <= 0.5 * DT + 1e-12)
    assert max(speeds) == pytest.approx(2.0)
    assert states.north[0] > 0 and states.east[0] == pytest.approx(0.0, abs=1e-9)


def test_a_stopped_boat_drifts_with_the_current():
    states = one(east=5.0, north=-3.0)
    for _ in range(400):
        states = step(states, np.array([0.0]), np.array([0.0]), limits(), (0.1, -0.05), DT)
    assert states.east[0] == pytest.approx(5.0 + 0.1 * 100.0)
    assert states.north[0] == pytest.approx(-3.0 - 0.05 * 100.0)


def test_ground_velocity_is_own_velocity_plus_current():
    states = one(heading=90.0, speed=1.5)
    np.testing.assert_allclose(ground_velocity(states, (0.2, 0.1)), [[1.7, 0.1]], atol=1e-12)


@pytest.mark.parametrize(
    ("to", "expected"), [((0, 1), 0.0), ((1, 0), 90.0), ((0, -1), 180.0), ((-1, 0), 270.0)]
)
def test_bearing_is_clockwise_from_north(to, expected):
    assert bearing_deg(0.0, 0.0, *to) == pytest.approx(expected)


def test_goto_stop_arrives_and_stops_at_the_point():
    final, history = drive(
        one(heading=200.0), GuidanceKind.GOTO_STOP, (30.0, 40.0), 0.0, limits(), (0, 0), 80.0
    )
    assert np.hypot(final.east[0] - 30.0, final.north[0] - 40.0) < 0.5
    assert final.speed[0] < 0.1
    assert max(s.speed[0] for s in history) == pytest.approx(2.0)


def test_goto_keeps_cruise_speed_through_the_point():
    _, history = drive(one(), GuidanceKind.GOTO, (0.0, 20.0), 0.0, limits(), (0, 0), 12.0)
    passing = [s.speed[0] for s in history if abs(s.north[0] - 20.0) < 1.0]
    assert passing and min(passing) == pytest.approx(2.0)


def test_loiter_drifts_inside_the_radius_and_drives_back_against_the_current():
    radius = 5.0
    _, history = drive(one(), GuidanceKind.LOITER, (0.0, 0.0), radius, limits(), (0.2, 0.1), 600.0)
    distance = np.array([np.hypot(s.east[0], s.north[0]) for s in history])
    speed = np.array([s.speed[0] for s in history])
    inside = distance[:-1] < radius
    assert inside.mean() > 0.02 and not inside.all()
    # No thrust inside the radius (the speed through the water only decays), ...
    assert np.all(speed[1:][inside] <= speed[:-1][inside] + 1e-12)
    # ... and outside it the boat holds against the current near the edge.
    assert distance[-400:].max() < radius + 1.0


def test_stop_does_not_drive():
    heading, speed = steer(
        np.zeros(1),
        np.zeros(1),
        np.array([45.0]),
        np.array([GuidanceKind.STOP]),
        np.array([100.0]),
        np.array([0.0]),
        np.zeros(1),
        np.full(1, 2.0),
        np.full(1, 0.5),
    )
    assert (heading[0], speed[0]) == (45.0, 0.0)


def test_the_array_form_equals_one_vessel_at_a_time():
    rng = np.random.default_rng(3)
    n = 7
    states = VesselStates(
        rng.uniform(-50, 50, n),
        rng.uniform(-50, 50, n),
        rng.uniform(0, 360, n),
        rng.uniform(0, 2, n),
    )
    lims = VesselLimits(rng.uniform(1, 3, n), rng.uniform(0.2, 1, n), rng.uniform(10, 60, n))
    kind = rng.integers(0, 4, n)
    target = rng.uniform(-50, 50, (n, 2))
    radius = rng.uniform(1, 10, n)
    heading, speed = steer(
        states.east,
        states.north,
        states.heading_deg,
        kind,
        *target.T,
        radius,
        lims.max_speed,
        lims.max_accel,
    )
    batch = step(states, heading, speed, lims, (0.1, 0.2), DT)
    for i in range(n):
        single = VesselStates(
            *(np.array([getattr(states, f)[i]]) for f in ("east", "north", "heading_deg", "speed"))
        )
        single_limits = VesselLimits(
            *(np.array([getattr(lims, f)[i]]) for f in ("max_speed", "max_accel", "max_turn_rate"))
        )
        h, s = steer(
            single.east,
            single.north,
            single.heading_deg,
            kind[i : i + 1],
            target[i : i + 1, 0],
            target[i : i + 1, 1],
            radius[i : i + 1],
            single_limits.max_speed,
            single_limits.max_accel,
        )
        moved = step(single, h, s, single_limits, (0.1, 0.2), DT)
        for field in ("east", "north", "heading_deg", "speed"):
            assert getattr(moved, field)[0] == pytest.approx(getattr(batch, field)[i], abs=1e-12)
