"""The range-only EKF: its pure functions, its classes, and its consistency over Monte Carlo runs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from protocol.noise import NoiseModel, range_std
from sim.ekf import (
    CLOSED_FORM_MAX_DOF,
    DEFAULT_LOST_AFTER_S,
    DEFAULT_START_BUFFER_SIZE,
    START_PROBABILITY,
    BatchedRangeEkf,
    RangeEkf,
    RefusalStreak,
    can_multilaterate,
    chi2_quantile,
    gate_threshold,
    mirror_ambiguity,
    multilaterate,
    pack,
    predict,
    predict_packed,
    process_noise_matrix,
    range_jacobian,
    range_update,
    reinitialise,
    transition_packed,
)

NOISE = NoiseModel(0.1, 0.05, 1.0)
DEPTH_M = 50.0
TRIANGLE = np.array([[-2.18, -67.65], [50.46, 34.82], [52.13, -33.19]])


def random_covariance(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    root = rng.normal(size=(*shape, 4, 4))
    return root @ np.swapaxes(root, -1, -2) + 0.1 * np.eye(4)


def transition(dt: float) -> np.ndarray:
    F = np.eye(4)
    F[0, 2] = F[1, 3] = dt
    return F


def slant_ranges(vessels: np.ndarray, target: np.ndarray, depth_m: float) -> np.ndarray:
    return np.sqrt(np.sum((target - vessels) ** 2, axis=-1) + depth_m**2)


@pytest.mark.parametrize(("dt", "q"), [(1.0, 1e-4), (0.25, 2.0), (3.0, 0.0)], ids=str)
def test_process_noise_is_the_white_acceleration_block_per_axis(dt: float, q: float) -> None:
    Q = process_noise_matrix(dt, q)
    block = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    for axis in (0, 1):
        index = np.ix_([axis, axis + 2], [axis, axis + 2])
        np.testing.assert_allclose(Q[index], block, rtol=1e-15)
    np.testing.assert_array_equal(Q[np.ix_([0, 2], [1, 3])], 0.0)


def test_predict_is_f_x_and_f_p_f_plus_q_over_a_batch() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(5, 3, 4))
    P = random_covariance(rng, (5, 3))
    dt = rng.uniform(0.0, 4.0, size=(5, 3))
    x_new, P_new = predict(x, P, dt, 0.3)
    for index in np.ndindex(5, 3):
        F = transition(dt[index])
        np.testing.assert_allclose(x_new[index], F @ x[index], rtol=1e-14)
        expected = F @ P[index] @ F.T + process_noise_matrix(dt[index], 0.3)
        np.testing.assert_allclose(P_new[index], expected, rtol=1e-13, atol=1e-14)


def test_the_predict_as_one_affine_map_per_filter_is_the_predict() -> None:
    rng = np.random.default_rng(2)
    state = pack(rng.normal(size=(6, 4)), random_covariance(rng, (6,)))
    dt = np.array([0.0, 0.001, 0.25, 1.0, 3.0, 40.0])
    M, c = transition_packed(dt, 0.3)
    predicted = np.einsum("nij,jn->in", M, state) + c.T
    np.testing.assert_allclose(predicted, predict_packed(state, dt, 0.3), rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(predicted[:, 0], state[:, 0])  # dt = 0: unchanged, exactly


def test_predict_refuses_to_go_backwards() -> None:
    with pytest.raises(ValueError, match="dt_s must be >= 0"):
        predict(np.zeros(4), np.eye(4), -1.0, 0.0)


def test_range_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(2)
    x = rng.uniform(-80.0, 80.0, size=(20, 4))
    vessel = rng.uniform(-80.0, 80.0, size=(20, 2))
    h, H = range_jacobian(x, vessel, DEPTH_M)
    np.testing.assert_allclose(h, slant_ranges(vessel, x[:, :2], DEPTH_M), rtol=1e-15)
    step = 1e-6
    for k in range(4):
        dx = np.zeros(4)
        dx[k] = step
        numeric = (range_jacobian(x + dx, vessel, DEPTH_M)[0] - h) / step
        np.testing.assert_allclose(H[:, k], numeric, atol=1e-6)


def test_range_update_equals_the_textbook_kalman_update() -> None:
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-30.0, 30.0, (6, 2)), rng.normal(0.0, 0.3, (6, 2))], axis=1)
    P = random_covariance(rng, (6,)) * 0.05
    vessel = rng.uniform(-60.0, 60.0, size=(6, 2))
    z = slant_ranges(vessel, x[:, :2], DEPTH_M) + rng.normal(0.0, 0.05, size=6)
    x_new, P_new, nis, accepted = range_update(
        x, P, vessel, DEPTH_M, z, NOISE, gate_probability=1.0
    )
    assert accepted.all()
    for n in range(6):
        h, H = range_jacobian(x[n], vessel[n], DEPTH_M)
        R = range_std(h, NOISE) ** 2
        S = H @ P[n] @ H + R
        K = P[n] @ H / S
        np.testing.assert_allclose(x_new[n], x[n] + K * (z[n] - h), rtol=1e-13)
        np.testing.assert_allclose(P_new[n], P[n] - np.outer(K, K) * S, rtol=1e-9, atol=1e-13)
        assert nis[n] == pytest.approx((z[n] - h) ** 2 / S, rel=1e-13)


def test_covariance_stays_symmetric_and_positive_definite_over_many_updates() -> None:
    rng = np.random.default_rng(4)
    target = np.array([5.0, -3.0])
    x, P = np.array([6.0, -2.0, 0.0, 0.0]), np.diag([4.0, 4.0, 0.25, 0.25])
    for step in range(3000):
        x, P = predict(x, P, 1.0 / 3.0, 0.0)
        vessel = TRIANGLE[step % 3]
        z = slant_ranges(vessel, target, DEPTH_M)
        z += range_std(z, NOISE) * rng.standard_normal()
        x, P, _, _ = range_update(x, P, vessel, DEPTH_M, z, NOISE)
    np.testing.assert_array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0.0


@pytest.mark.parametrize("dof", [1, 2, 3, 62, 400, 1200], ids=str)
def test_chi2_quantile_is_scipy_stats_chi2_ppf_to_the_last_bit(dof: int) -> None:
    probability = np.concatenate(([0.0, 1e-12, 0.025, 0.975, 0.999, 1.0], np.linspace(0, 1, 101)))
    np.testing.assert_array_equal(chi2_quantile(probability, dof), chi2.ppf(probability, dof))
    assert chi2_quantile(0.999, 400) == chi2.ppf(0.999, 400)


def test_the_closed_form_chi2_quantile_of_the_filters_is_scipy_stats_chi2_ppf_to_rounding() -> None:
    """Integer dof up to 100, probabilities from 1/2 to 1: what the gates and start tests ask."""
    probability = np.array([0.5, 0.6, 0.9, 0.975, 0.999, 0.9999, 1.0 - 1e-9, 1.0 - 1e-15, 1.0])
    dof = np.arange(1, CLOSED_FORM_MAX_DOF + 1)[:, None]
    np.testing.assert_allclose(
        chi2_quantile(probability, dof), chi2.ppf(probability, dof), rtol=1e-13
    )


def test_gate_rejects_an_outlier_and_leaves_the_filter_alone() -> None:
    x, P = np.array([0.0, 0.0, 0.0, 0.0]), np.diag([0.01, 0.01, 1e-4, 1e-4])
    vessel = TRIANGLE[0]
    true_range = slant_ranges(vessel, x[:2], DEPTH_M)
    outlier = true_range + 20.0 * range_std(true_range, NOISE)
    x_new, P_new, nis, accepted = range_update(x, P, vessel, DEPTH_M, outlier, NOISE)
    assert not accepted
    assert nis > gate_threshold(0.999)
    np.testing.assert_array_equal(x_new, x)
    np.testing.assert_array_equal(P_new, P)
    _, _, _, forced = range_update(x, P, vessel, DEPTH_M, outlier, NOISE, gate_probability=1.0)
    assert forced


def test_a_nan_range_is_no_measurement() -> None:
    x, P = np.zeros(4), np.eye(4)
    x_new, P_new, _, accepted = range_update(x, P, TRIANGLE[1], DEPTH_M, np.nan, NOISE)
    assert not accepted
    np.testing.assert_array_equal(x_new, x)
    np.testing.assert_array_equal(P_new, P)


def test_pure_functions_leave_their_inputs_alone() -> None:
    rng = np.random.default_rng(5)
    x, P = rng.normal(size=(3, 4)), random_covariance(rng, (3,))
    x_before, P_before = x.copy(), P.copy()
    predict(x, P, 2.0, 0.1)
    range_update(x, P, TRIANGLE[0], DEPTH_M, np.full(3, 70.0), NOISE)
    np.testing.assert_array_equal(x, x_before)
    np.testing.assert_array_equal(P, P_before)


@pytest.mark.parametrize(
    ("positions", "expected"),
    [
        (TRIANGLE, True),
        (TRIANGLE[:2], False),
        (np.array([[0.0, 0.0], [10.0, 10.0], [20.0, 20.0], [35.0, 35.0]]), False),
        (np.array([[0.0, 0.0], [0.0, 0.0], [30.0, 0.0]]), False),
        (np.array([[0.0, 0.0], [30.0, 0.0], [60.0, 0.5]]), True),
    ],
    ids=["triangle", "two", "collinear", "repeated", "nearly-collinear"],
)
def test_can_multilaterate(positions: np.ndarray, expected: bool) -> None:
    assert can_multilaterate(positions) is expected


@pytest.mark.parametrize(
    ("vessels", "target"),
    [
        (TRIANGLE, np.array([-20.0, -20.0])),
        (TRIANGLE, np.array([140.0, 90.0])),
        (np.array([[0.0, 0.0], [40.0, 0.0], [80.0, 2.0]]), np.array([30.0, 25.0])),
        (np.array([[0.0, 0.0], [40.0, 0.0], [80.0, 2.0]]), np.array([30.0, -25.0])),
        (
            np.array([[-50.0, 0.0], [50.0, 0.0], [0.0, 50.0], [0.0, -50.0], [30.0, 30.0]]),
            np.zeros(2),
        ),
    ],
    ids=["inside", "outside", "near-line-north", "near-line-south", "five"],
)
def test_multilaterate_recovers_the_position_and_its_crlb_from_exact_ranges(
    vessels: np.ndarray, target: np.ndarray
) -> None:
    position, covariance = multilaterate(
        vessels, slant_ranges(vessels, target, DEPTH_M), DEPTH_M, NOISE
    )
    np.testing.assert_allclose(position, target, atol=1e-8)
    r = slant_ranges(vessels, target, DEPTH_M)
    g = (target - vessels) / r[:, None]
    fim = (g / range_std(r, NOISE)[:, None] ** 2).T @ g
    np.testing.assert_allclose(covariance, np.linalg.inv(fim), rtol=1e-8)


def test_multilaterate_covariance_matches_the_spread_of_noisy_fixes() -> None:
    rng = np.random.default_rng(6)
    target = np.array([10.0, -15.0])
    r = slant_ranges(TRIANGLE, target, DEPTH_M)
    ranges = r + range_std(r, NOISE) * rng.standard_normal((4000, 3))
    positions, covariances = multilaterate(TRIANGLE, ranges, DEPTH_M, NOISE)
    assert positions.shape == (4000, 2)
    assert covariances.shape == (4000, 2, 2)
    spread = np.cov((positions - target).T)
    np.testing.assert_allclose(
        spread, covariances.mean(axis=0), rtol=0.1, atol=0.01 * np.trace(spread)
    )
    single, single_covariance = multilaterate(TRIANGLE, ranges[17], DEPTH_M, NOISE)
    np.testing.assert_allclose(single, positions[17], rtol=1e-12)
    np.testing.assert_allclose(single_covariance, covariances[17], rtol=1e-12)


@pytest.mark.parametrize(
    ("positions", "match"),
    [
        (TRIANGLE[:2], "at least 3 vessel positions"),
        (np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]]), "not all on one line"),
    ],
    ids=["two", "collinear"],
)
def test_multilaterate_refuses_an_ambiguous_geometry(positions: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        multilaterate(positions, np.full(len(positions), 60.0), DEPTH_M, NOISE)


AMBIGUOUS = np.array([[21.1, 43.2], [-115.9, 103.7], [-137.3, 122.8]])
"""A random formation of the paper's example whose first fix of (5, 25) is often its mirror image."""


def test_mirror_ambiguity_is_large_for_a_spread_formation_and_grows_with_every_round() -> None:
    target = np.array([-20.0, -20.0])
    exact = slant_ranges(TRIANGLE, target, DEPTH_M)
    assert mirror_ambiguity(TRIANGLE, exact, DEPTH_M, NOISE) > 100.0 * chi2.ppf(
        START_PROBABILITY, 1
    )
    target = np.array([5.0, 25.0])
    one_round = mirror_ambiguity(
        AMBIGUOUS, slant_ranges(AMBIGUOUS, target, DEPTH_M), DEPTH_M, NOISE
    )
    assert 0.0 < one_round < chi2.ppf(START_PROBABILITY, 1)
    repeated = np.tile(AMBIGUOUS, (5, 1))
    five_rounds = mirror_ambiguity(
        repeated, slant_ranges(repeated, target, DEPTH_M), DEPTH_M, NOISE
    )
    assert five_rounds == pytest.approx(5.0 * one_round, rel=1e-6)


def run_static(
    vessels: np.ndarray, target: np.ndarray, rounds: int, **settings: float
) -> tuple[BatchedRangeEkf, list[np.ndarray]]:
    """200 filters of a static target; returns the filter and which had started after each round."""
    rng = np.random.default_rng(11)
    ekf = BatchedRangeEkf(DEPTH_M, NOISE, batch_shape=(200,), process_noise=0.0, **settings)
    r = slant_ranges(vessels, target, DEPTH_M)
    started = []
    for step in range(rounds):
        for vessel, ranges in zip(vessels, r, strict=True):
            ekf.update(
                float(step), vessel, ranges + range_std(ranges, NOISE) * rng.standard_normal(200)
            )
        started.append(ekf.started.copy())
    return ekf, started


def test_the_start_waits_out_the_mirror_image() -> None:
    target = np.array([5.0, 25.0])
    ekf, started = run_static(AMBIGUOUS, target, 40)
    assert 0 < started[0].sum() < 200
    assert ekf.initialised
    assert np.linalg.norm(ekf.x[:, :2] - target, axis=-1).max() < 1.0
    hasty, _ = run_static(AMBIGUOUS, target, 40, start_buffer_size=3)  # full at once: no waiting
    assert np.sum(np.linalg.norm(hasty.x[:, :2] - target, axis=-1) > 5.0) > 10


def test_a_filter_starts_from_the_ranges_it_heard_and_not_before_three_vessels() -> None:
    """Three filters hear vessels 0-2, vessels 0, 2 and 3, vessels 0 and 1 (NaN: a vessel out
    of modem range): each fits the ranges it heard, as soon as they fix it; the third never."""
    vessels = np.vstack([TRIANGLE, [[-90.0, 40.0]]])
    target = np.array([10.0, -15.0])
    heard = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 0], [0, 1, 0]], dtype=bool)  # (vessel, filter)
    r = slant_ranges(vessels, target, DEPTH_M)
    z = r + range_std(r, NOISE) * np.random.default_rng(13).standard_normal(4)
    ekf = BatchedRangeEkf(DEPTH_M, NOISE, batch_shape=(3,), process_noise=0.0)
    starts = []
    for vessel, ranges, hears in zip(vessels, z, heard, strict=True):
        ekf.update(0.0, vessel, np.where(hears, ranges, np.nan))
        starts.append(ekf.started.tolist())
    assert starts == [[False] * 3, [False] * 3, [True, False, False], [True, True, False]]
    for f, heard_by in ((0, [0, 1, 2]), (1, [0, 2, 3])):
        fix, covariance = multilaterate(vessels[heard_by], z[heard_by], DEPTH_M, NOISE)
        np.testing.assert_allclose(ekf.x[f, :2], fix, rtol=1e-12)
        np.testing.assert_allclose(ekf.P[f, :2, :2], covariance, rtol=1e-9)
    assert np.isnan(ekf.x[2]).all()
    for step in range(1, 2 * DEFAULT_START_BUFFER_SIZE):  # a full buffer starts no such filter
        for vessel, ranges, hears in zip(vessels[:2], z[:2], heard[:2], strict=True):
            ekf.update(float(step), vessel, np.where(hears, ranges, np.nan))
    assert not ekf.started[2]


def test_an_outlier_among_the_first_ranges_holds_the_start_until_the_buffer_is_full() -> None:
    rng = np.random.default_rng(12)
    target = np.array([10.0, -15.0])
    ekf = RangeEkf(DEPTH_M, NOISE, process_noise=0.0, start_buffer_size=12)
    r = slant_ranges(TRIANGLE, target, DEPTH_M)
    for count in range(300):
        z = r[count % 3] + range_std(r[count % 3], NOISE) * rng.standard_normal()
        if count == 0:
            z += 20.0 * range_std(r[0], NOISE)
        ekf.update(float(count // 3), TRIANGLE[count % 3], float(z))
        if count < 12:
            assert ekf.initialised is (count == 11)
    assert np.linalg.norm(ekf.estimate()[0][:2] - target) < 0.3


def circling_vessel(step: int) -> np.ndarray:
    """One vessel on a circle of 60 m around the origin, 12 degrees per ping."""
    angle = np.radians(12.0 * step)
    return 60.0 * np.array([np.cos(angle), np.sin(angle)])


def starts(positions: np.ndarray, ranges: np.ndarray) -> bool:
    """The start rule of BatchedRangeEkf (buffer not full), written out for one filter."""
    if not can_multilaterate(positions):
        return False
    fix, _ = multilaterate(positions, ranges, DEPTH_M, NOISE)
    residual = ranges - slant_ranges(positions, fix, DEPTH_M)
    cost = np.sum(residual**2 / range_std(ranges, NOISE) ** 2)
    consistent = cost <= chi2.ppf(START_PROBABILITY, len(ranges) - 2)
    ambiguity = mirror_ambiguity(positions, ranges, DEPTH_M, NOISE)
    return bool(consistent and ambiguity >= chi2.ppf(START_PROBABILITY, 1))


def test_class_agrees_with_the_pure_functions_at_every_step() -> None:
    """filterpy's check: the stateful filter and the pure functions, step by step, are one filter."""
    rng = np.random.default_rng(7)
    target = np.array([3.0, -4.0])
    ekf = RangeEkf(
        DEPTH_M, NOISE, process_noise=1e-3, gate_probability=0.99, initial_velocity_std=0.3
    )
    buffered: list[tuple[np.ndarray, float]] = []
    x = P = None
    time_s = 0.0
    for step in range(200):
        time_s = 0.5 * step
        vessel = circling_vessel(step)
        z = float(slant_ranges(vessel, target, DEPTH_M) + 0.2 * rng.standard_normal())
        if step % 37 == 36:
            z += 15.0  # an outlier now and then, for the gate
        accepted = ekf.update(time_s, vessel, z)
        if x is None:
            buffered.append((vessel, z))
            if starts(np.array([p for p, _ in buffered]), np.array([r for _, r in buffered])):
                fix, covariance = multilaterate(
                    np.array([p for p, _ in buffered]),
                    np.array([r for _, r in buffered]),
                    DEPTH_M,
                    NOISE,
                )
                x = np.concatenate([fix, [0.0, 0.0]])
                P = np.zeros((4, 4))
                P[:2, :2] = covariance
                P[2:, 2:] = 0.3**2 * np.eye(2)
                last_time = time_s
            assert accepted
            assert ekf.initialised is (x is not None)
            continue
        x, P = predict(x, P, time_s - last_time, 1e-3)
        last_time = time_s
        x, P, nis, expected = range_update(x, P, vessel, DEPTH_M, z, NOISE, gate_probability=0.99)
        assert accepted == bool(expected)
        x_ekf, P_ekf = ekf.estimate()
        np.testing.assert_allclose(x_ekf, x, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(P_ekf, P, rtol=1e-14, atol=1e-16)
        assert ekf.nis == pytest.approx(float(nis), rel=1e-14)
        assert ekf.time_s == time_s
    assert 3 <= len(buffered) < DEFAULT_START_BUFFER_SIZE
    assert np.linalg.norm(ekf.estimate()[0][:2] - target) < 0.5


@pytest.mark.parametrize(
    ("vessels", "targets"),
    [
        (TRIANGLE, np.array([[-20.0, -20.0], [10.0, -15.0]])),
        (AMBIGUOUS, np.array([[5.0, 25.0], [-20.0, -20.0]])),
    ],
    ids=["triangle", "ambiguous-start"],
)
def test_batched_filter_equals_the_single_filter_run_by_run(
    vessels: np.ndarray, targets: np.ndarray
) -> None:
    rng = np.random.default_rng(8)
    runs = 8
    depths = np.array([50.0, 35.0])
    settings = {"process_noise": 1e-4, "gate_probability": 0.999, "initial_velocity_std": 0.5}
    batch = BatchedRangeEkf(depths, NOISE, batch_shape=(runs, 2), **settings)
    singles = [[RangeEkf(depths[j], NOISE, **settings) for j in range(2)] for _ in range(runs)]
    mixed_gates = mixed_starts = 0
    for step in range(300):
        vessel = vessels[step % 3]
        r = np.sqrt(np.sum((targets - vessel) ** 2, axis=-1) + depths**2)
        z = r + range_std(r, NOISE) * rng.standard_normal((runs, 2))
        z[rng.random((runs, 2)) < 0.02] += 10.0  # outliers in some runs only
        accepted = batch.update(float(step // 3), vessel, z)
        mixed_gates += bool(accepted.any() and not accepted.all())
        mixed_starts += bool(batch.started.any() and not batch.started.all())
        x_batch, P_batch = batch.estimate()
        for run, j in np.ndindex(runs, 2):
            single = singles[run][j]
            assert single.update(float(step // 3), vessel, float(z[run, j])) == accepted[run, j]
            assert single.initialised == batch.started[run, j]
            if single.initialised:
                x, P = single.estimate()
                np.testing.assert_allclose(x_batch[run, j], x, rtol=1e-9, atol=1e-9)
                np.testing.assert_allclose(P_batch[run, j], P, rtol=1e-9, atol=1e-15)
            else:
                assert np.isnan(x_batch[run, j]).all()
    assert batch.initialised
    assert mixed_gates > 0  # the gate rejected a range in some runs and not in others
    if vessels is AMBIGUOUS:
        assert mixed_starts > 0  # some filters waited out their mirror ambiguity longer than others


def test_the_filter_refuses_ranges_out_of_time_order_and_has_no_estimate_before_its_start() -> None:
    ekf = RangeEkf(DEPTH_M, NOISE)
    ekf.update(10.0, TRIANGLE[0], 70.0)
    with pytest.raises(RuntimeError, match="has not started"):
        ekf.estimate()
    with pytest.raises(ValueError, match="older than the filter's time"):
        ekf.update(9.0, TRIANGLE[1], 70.0)


def nees_bounds(runs: int, dof: int) -> np.ndarray:
    """The 95 % two-sided chi-square bounds of the NEES averaged over ``runs`` runs."""
    return chi2.ppf([0.025, 0.975], runs * dof) / runs


def test_nees_and_nis_are_inside_their_bounds_when_the_truth_follows_the_filter_model() -> None:
    """A target driven by the filter's own white acceleration: 4-dof NEES, 1-dof NIS (Bar-Shalom 5.4)."""
    rng = np.random.default_rng(9)
    runs, q, velocity_std, steps = 200, 1e-3, 0.2, 300
    ekf = BatchedRangeEkf(
        DEPTH_M, NOISE, batch_shape=(runs,), process_noise=q, initial_velocity_std=velocity_std
    )
    truth = np.zeros((runs, 4))
    truth[:, :2] = [10.0, -15.0]
    truth[:, 2:] = velocity_std * rng.standard_normal((runs, 2))
    Q_root = np.linalg.cholesky(process_noise_matrix(1.0, q))
    nees, nis = [], []
    for step in range(steps):
        if step:
            truth = truth @ transition(1.0).T + rng.standard_normal((runs, 4)) @ Q_root.T
        for vessel in TRIANGLE:
            r = slant_ranges(vessel, truth[:, :2], DEPTH_M)
            tracking = ekf.initialised
            ekf.update(float(step), vessel, r + range_std(r, NOISE) * rng.standard_normal(runs))
            if tracking:
                nis.append(ekf.nis.mean())
        if ekf.initialised:
            error = ekf.x - truth
            nees.append(np.einsum("ri,rij,rj->r", error, np.linalg.inv(ekf.P), error).mean())
    assert len(nees) > steps - 5  # every filter started within the first rounds
    nees_low, nees_high = nees_bounds(runs, 4)
    assert nees_low < np.mean(nees) < nees_high
    inside = np.mean((nees_low < np.array(nees)) & (np.array(nees) < nees_high))
    assert inside > 0.9
    nis_low, nis_high = nees_bounds(runs, 1)
    assert nis_low < np.mean(nis) < nis_high


def test_position_nees_is_inside_its_bounds_for_a_static_target_without_process_noise() -> None:
    """The Monte Carlo study's case: static AUVs, q = 0, 2-dof position NEES at every time."""
    rng = np.random.default_rng(10)
    runs, steps = 200, 300
    targets = np.array([[-20.0, -20.0], [10.0, -15.0], [5.0, 25.0]])
    ekf = BatchedRangeEkf(DEPTH_M, NOISE, batch_shape=(runs, 3), process_noise=0.0)
    r = np.sqrt(np.sum((targets[None] - TRIANGLE[:, None]) ** 2, axis=-1) + DEPTH_M**2)
    nees = []
    for step in range(steps):
        for vessel, ranges in zip(TRIANGLE, r, strict=True):
            ekf.update(
                float(step),
                vessel,
                ranges + range_std(ranges, NOISE) * rng.standard_normal((runs, 3)),
            )
        if ekf.initialised:
            error = ekf.x[..., :2] - targets
            P_position = ekf.P[..., :2, :2]
            nees.append(
                np.einsum("rmi,rmij,rmj->m", error, np.linalg.inv(P_position), error) / runs
            )
    assert len(nees) > steps - 5
    low, high = nees_bounds(runs, 2)
    nees = np.array(nees)
    # With q = 0 the errors are nearly frozen in time, so NEES at successive times are strongly
    # correlated: the time average is tested, against the bounds of one N-run average (conservative).
    assert np.all((low < nees.mean(axis=0)) & (nees.mean(axis=0) < high))


def test_a_streak_of_refused_ranges_is_a_lost_track_and_an_outlier_is_not() -> None:
    yes, no = np.array([True]), np.array([False])
    streak = RefusalStreak.none((1,))
    streak = streak.after(10.0, yes, no).after(10.5, yes, yes).after(11.0, yes, yes)
    assert streak.since_s[0] == 10.0 and streak.taken[0] == 2
    streak = streak.after(11.5, yes, yes)
    assert np.isnan(streak.since_s[0])  # an outlier, and the next three ranges taken: over
    for t in np.arange(20.0, 25.0, 1.0 / 3.0):  # three vessels; the one across the error taken
        streak = streak.after(t, yes, np.array([round(3 * t) % 3 == 2]))
    assert streak.since_s[0] == 20.0 and not streak.lost(24.9)[0]
    assert streak.lost(25.0, lost_after_s=DEFAULT_LOST_AFTER_S)[0]
    assert streak.after(25.0, no, no).refused[0] == streak.refused[0]  # nothing heard
    assert not streak.ended(yes).lost(25.0)[0]
    # A single refused range, however old, is no lost track.
    assert not RefusalStreak.none((1,)).after(0.0, yes, no).lost(100.0)[0]


def test_reinitialise_from_one_round_of_three_vessels_starts_at_the_truth() -> None:
    truth = np.array([12.0, -7.0])
    ranges = slant_ranges(TRIANGLE, truth, DEPTH_M)
    lost_x = np.array([80.0, 40.0, 1.5, 0.0])
    x, P = reinitialise(
        lost_x, 0.01 * np.eye(4), TRIANGLE, ranges, DEPTH_M, NOISE, initial_velocity_std=2.0
    )
    np.testing.assert_allclose(x, [*truth, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(P[:2, :2], multilaterate(TRIANGLE, ranges, DEPTH_M, NOISE)[1])
    np.testing.assert_allclose(P[2:, 2:], 4.0 * np.eye(2))


@pytest.mark.parametrize("vessels", [TRIANGLE[:1], TRIANGLE[:2]])
def test_reinitialise_with_too_few_vessels_opens_the_gate_again(vessels: np.ndarray) -> None:
    """One or two vessels cannot fix a position: the filter keeps its place, and its covariance
    grows until every range of the round passes the gate."""
    truth = np.array([12.0, -7.0])
    ranges = slant_ranges(vessels, truth, DEPTH_M)
    lost_x, lost_P = np.array([60.0, 30.0, 1.5, 0.0]), 0.01 * np.eye(4)
    _, _, _, refused = range_update(lost_x, lost_P, vessels[0], DEPTH_M, ranges[0], NOISE)
    assert not refused
    x, P = reinitialise(lost_x, lost_P, vessels, ranges, DEPTH_M, NOISE, initial_velocity_std=2.0)
    np.testing.assert_allclose(x, [60.0, 30.0, 0.0, 0.0])
    for vessel, measured in zip(vessels, ranges, strict=True):
        _, _, nis, accepted = range_update(x, P, vessel, DEPTH_M, measured, NOISE)
        assert accepted and nis <= 1.0
