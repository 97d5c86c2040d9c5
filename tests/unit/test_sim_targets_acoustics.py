"""AUV motion (sim.targets) and acoustic ranging (sim.acoustics)."""

import numpy as np
import pytest
from scipy.stats import binom

from protocol.noise import NoiseModel, range_std
from protocol.scenario import Target
from sim.acoustics import AcousticChannel, ping, travel_time
from sim.targets import WaypointPath, positions, tracks_from_scenario, velocities

NOISE = NoiseModel(0.1, 0.05, 1.0)


def tracks():
    return tracks_from_scenario(
        [
            Target(id="static", east=1.0, north=2.0, depth=50.0),
            Target(id="drifting", east=0.0, north=0.0, depth=40.0, ve=0.3, vn=-0.4),
            Target(
                id="survey",
                east=0.0,
                north=0.0,
                depth=30.0,
                waypoints=[[30.0, 0.0], [30.0, 0.0], [30.0, 40.0]],
                speed=2.0,
            ),
        ]
    )


@pytest.mark.parametrize(
    ("t", "survey", "survey_velocity"),
    [
        (0.0, (0.0, 0.0), (2.0, 0.0)),
        (10.0, (20.0, 0.0), (2.0, 0.0)),
        (20.0, (30.0, 10.0), (0.0, 2.0)),
        (35.0, (30.0, 40.0), (0.0, 0.0)),
        (500.0, (30.0, 40.0), (0.0, 0.0)),
    ],
    ids=["start", "first-leg", "second-leg", "end", "long-after"],
)
def test_targets_move_as_the_scenario_says(t, survey, survey_velocity):
    motion = tracks()
    np.testing.assert_allclose(positions(motion, t), [[1, 2], [0.3 * t, -0.4 * t], survey])
    np.testing.assert_allclose(velocities(motion, t), [[0, 0], [0.3, -0.4], survey_velocity])


def test_positions_at_one_time_per_target_are_each_target_at_its_time():
    motion = tracks()
    times = np.array([3.0, 12.5, 21.0])
    expected = [positions(motion, t)[j] for j, t in enumerate(times)]
    np.testing.assert_array_equal(positions(motion, times), expected)


def test_a_path_drops_repeated_points():
    path = WaypointPath.through(np.array([[0, 0], [0, 0], [3, 4], [3, 4]]), 1.0)
    np.testing.assert_array_equal(path.points, [[0, 0], [3, 4]])
    np.testing.assert_array_equal(path.arc_length_m, [0.0, 5.0])


def test_travel_time_solves_the_moving_target_equation():
    rng = np.random.default_rng(4)
    vessels = rng.uniform(-300, 300, (5, 2))
    targets = rng.uniform(-300, 300, (4, 2))
    velocity = rng.uniform(-3, 3, (4, 2))
    depth = rng.uniform(10, 100, 4)
    tau = travel_time(vessels, targets, velocity, depth, 1500.0)
    reached = targets[None] + velocity[None] * tau[..., None]
    distance = np.sqrt(((vessels[:, None] - reached) ** 2).sum(-1) + depth**2)
    np.testing.assert_allclose(distance, 1500.0 * tau, rtol=1e-12)


def draws(shape, seed):
    rng = np.random.default_rng(seed)
    return rng.random((*shape, 2)), rng.standard_normal((*shape, 2))


def test_noise_free_ranges_are_the_true_ranges():
    vessels = np.array([[0.0, 0.0], [100.0, 0.0]])
    targets = np.array([[0.0, 40.0]])
    channel = AcousticChannel(NOISE)
    uniform, _ = draws((2, 1), 0)
    result = ping(
        vessels, targets, np.zeros((1, 2)), np.array([30.0]), channel, uniform, np.zeros((2, 1, 2))
    )
    np.testing.assert_allclose(result.range_m, [[50.0], [np.sqrt(100**2 + 40**2 + 30**2)]])
    assert result.received.all()
    np.testing.assert_allclose(result.std_m, range_std(result.range_m, NOISE))


def test_range_noise_has_the_range_dependent_std():
    n = 20000
    vessels = np.zeros((n, 2))
    targets = np.array([[0.0, 0.0], [200.0, 0.0]])
    depth = np.array([50.0, 50.0])
    channel = AcousticChannel(NOISE)
    uniform, normal = draws((n, 2), 1)
    result = ping(vessels, targets, np.zeros((2, 2)), depth, channel, uniform, normal)
    error = result.range_m - result.true_range_m
    expected = range_std(result.true_range_m[0], NOISE)
    np.testing.assert_allclose(error.std(axis=0), expected, rtol=0.03)
    assert np.all(np.abs(error.mean(axis=0)) < 4 * expected / np.sqrt(n))


def test_no_range_beyond_the_modem_range():
    vessels = np.array([[0.0, 0.0], [0.0, 500.0]])
    channel = AcousticChannel(NOISE, max_range_m=300.0)
    uniform, normal = draws((2, 1), 2)
    result = ping(
        vessels, np.zeros((1, 2)), np.zeros((1, 2)), np.array([50.0]), channel, uniform, normal
    )
    np.testing.assert_array_equal(result.received, [[True], [False]])


def test_dropouts_and_outliers_come_at_their_probabilities():
    n = 20000
    channel = AcousticChannel(NOISE, dropout=0.1, outlier_probability=0.05, outlier_std_m=20.0)
    uniform, normal = draws((n, 1), 3)
    result = ping(
        np.zeros((n, 2)),
        np.zeros((1, 2)),
        np.zeros((1, 2)),
        np.array([50.0]),
        channel,
        uniform,
        normal,
    )
    lost = int((~result.received).sum())
    low, high = binom.interval(0.999, n, 0.1)
    assert low <= lost <= high
    big = np.abs(result.range_m - result.true_range_m) > 6 * range_std(50.0, NOISE)
    outliers = int(big.sum())
    # an outlier error is N(0, 20^2 + s^2): about 94 % of them exceed 6 s = 1.65 m
    low, high = binom.interval(0.999, n, 0.05 * 0.935)
    assert low <= outliers <= high


def test_pairs_are_independent_of_each_other():
    rng = np.random.default_rng(5)
    vessels = rng.uniform(-100, 100, (3, 2))
    targets = rng.uniform(-100, 100, (4, 2))
    velocity = rng.uniform(-1, 1, (4, 2))
    depth = rng.uniform(20, 80, 4)
    channel = AcousticChannel(NOISE, dropout=0.2, outlier_probability=0.2)
    uniform, normal = draws((3, 4), 6)
    batch = ping(vessels, targets, velocity, depth, channel, uniform, normal)
    for i in range(3):
        for j in range(4):
            single = ping(
                vessels[i : i + 1],
                targets[j : j + 1],
                velocity[j : j + 1],
                depth[j : j + 1],
                channel,
                uniform[i : i + 1, j : j + 1],
                normal[i : i + 1, j : j + 1],
            )
            assert single.range_m[0, 0] == batch.range_m[i, j]
            assert single.received[0, 0] == batch.received[i, j]
