"""Receding-horizon paths: the PCRLB recursion, its adjoint gradient, the planner and its limits
(docs/math.md, "The posterior CRLB", "The horizon objective", "The horizon constraints")."""

import numpy as np
import pytest

from mission_planner.formation import (
    FormationError,
    NoiseModel,
    SolveStoppedError,
    constant_velocity_model,
    evaluate,
    fim,
    followable_limits,
    horizon_objective_and_gradient,
    optimal_radius,
    optimize_formation,
    optimize_horizon,
    position_bounds,
    predict_states,
)
from mission_planner.formation.constraints import inside_area, signed_distance

PAPER = NoiseModel(0.1, 0.05, 1.0)
DEPTH_M = 50.0
PAPER_TARGETS = np.array([[-20.0, -20.0], [10.0, -15.0], [5.0, 25.0]])


def random_covariance(rng, m):
    root = rng.normal(size=(m, 4, 4))
    return root @ np.swapaxes(root, -1, -2) + 0.5 * np.eye(4)


def finite_difference_gradient(paths, tracks, depth, covariance, options):
    step = 1e-5
    gradient = np.zeros_like(paths)
    for index in np.ndindex(paths.shape):
        plus, minus = paths.copy(), paths.copy()
        plus[index] += step
        minus[index] -= step
        gradient[index] = (
            horizon_objective_and_gradient(plus, tracks, depth, covariance, PAPER, **options)[0]
            - horizon_objective_and_gradient(minus, tracks, depth, covariance, PAPER, **options)[0]
        ) / (2 * step)
    return gradient


@pytest.mark.parametrize("criterion", ["D", "A", "E"])
@pytest.mark.parametrize("full_gaussian", [False, True], ids=["paper", "full-gaussian"])
@pytest.mark.parametrize("max_range", [None, 160.0], ids=["unlimited", "max-range"])
@pytest.mark.parametrize("seed", range(3))
def test_adjoint_gradient_matches_finite_differences(criterion, full_gaussian, max_range, seed):
    rng = np.random.default_rng(seed)
    steps, n, m = rng.integers(2, 6), rng.integers(1, 4), rng.integers(1, 4)
    paths = rng.uniform(-80.0, 80.0, size=(steps, n, 2))
    velocity = rng.normal(0.0, 1.5, size=(m, 2))
    tracks = (
        rng.uniform(-30.0, 30.0, size=(m, 2))
        + 10.0 * np.arange(steps + 1)[:, None, None] * velocity
    )
    depth = rng.uniform(20.0, 70.0, size=m)
    covariance = random_covariance(rng, m)
    options = {
        "step_s": 10.0,
        "process_noise": float(rng.choice([0.0, 0.015, 0.1])),
        "criterion": criterion,
        "weights": rng.uniform(0.5, 2.0, size=m),
        "full_gaussian": full_gaussian,
        "max_range": max_range,
        "ranges_per_step": float(rng.choice([1.0, 10.0])),
    }
    value, gradient = horizon_objective_and_gradient(
        paths, tracks, depth, covariance, PAPER, **options
    )
    assert np.isfinite(value)
    expected = finite_difference_gradient(paths, tracks, depth, covariance, options)
    np.testing.assert_allclose(gradient, expected, rtol=1e-5, atol=1e-6 * np.abs(expected).max())


@pytest.mark.parametrize(
    ("weights", "match"),
    [
        (np.ones(3), r"weights must have shape \(2,\), got \(3,\)"),
        (np.array([1.0, 0.0]), "weights must be finite and > 0"),
    ],
    ids=["three-for-two-targets", "zero"],
)
def test_the_horizon_objective_refuses_weights_that_do_not_fit_its_targets(weights, match):
    paths = np.zeros((2, 2, 2))
    tracks = np.array([[[30.0, 0.0], [0.0, 30.0]]] * 3)
    covariance = np.broadcast_to(np.eye(4), (2, 4, 4)).copy()
    with pytest.raises(ValueError, match=match):
        horizon_objective_and_gradient(
            paths,
            tracks,
            np.full(2, DEPTH_M),
            covariance,
            PAPER,
            step_s=10.0,
            process_noise=0.01,
            weights=weights,
        )


def covariance_form_bounds(paths, tracks, depth, covariance, step_s, q):
    """The PCRLB in covariance form, one range at a time (the matrix inversion lemma), written
    independently of the information form under test: P = F P F' + Q, then for each vessel
    P = P - P H' (H P H' + s^2)^-1 H P with H = [g', 0, 0]."""
    F, Q = constant_velocity_model(step_s, q)
    P = covariance.copy()
    out = [P[:, :2, :2].copy()]
    for k, vessels in enumerate(paths, start=1):
        P = F @ P @ F.T + Q
        for vessel in vessels:
            offset = tracks[k] - vessel
            r = np.sqrt((offset**2).sum(axis=1) + depth**2)
            H = np.zeros((len(depth), 4))
            H[:, :2] = offset / r[:, None]
            s = PAPER.sigma * (1.0 + PAPER.eta * r)
            PH = np.einsum("mij,mj->mi", P, H)
            P = (
                P
                - np.einsum("mi,mj->mij", PH, PH)
                / (np.einsum("mi,mi->m", H, PH) + s * s)[:, None, None]
            )
        out.append(P[:, :2, :2].copy())
    return np.array(out)


def test_pcrlb_recursion_equals_the_covariance_form_of_the_filter():
    rng = np.random.default_rng(7)
    paths = rng.uniform(-100.0, 100.0, size=(6, 3, 2))
    tracks = np.array([[0.0, 0.0], [40.0, -30.0]]) + 10.0 * np.arange(7)[:, None, None] * np.array(
        [[1.5, 0.0], [0.0, -1.0]]
    )
    covariance = random_covariance(rng, 2)
    depth = np.array([50.0, 30.0])
    bound = position_bounds(
        paths, tracks, depth, covariance, PAPER, step_s=10.0, process_noise=0.015
    )
    expected = covariance_form_bounds(paths, tracks, depth, covariance, 10.0, 0.015)
    np.testing.assert_allclose(bound.position, expected, rtol=1e-8)
    np.testing.assert_allclose(bound.rmse, np.sqrt(np.trace(expected, axis1=2, axis2=3)))


def test_static_information_adds_up_to_k_times_the_fim():
    # q = 0, a static target whose velocity is (almost) known: J(K)_pos = J(0)_pos + K FIM.
    vessels = np.array([[-50.0, 10.0], [40.0, 30.0], [10.0, -60.0]])
    target = np.array([[5.0, -3.0]])
    covariance = np.diag([25.0, 25.0, 1e-12, 1e-12])[None]
    steps = 8
    bound = position_bounds(
        np.broadcast_to(vessels, (steps, 3, 2)),
        np.broadcast_to(target, (steps + 1, 1, 2)),
        [DEPTH_M],
        covariance,
        PAPER,
        step_s=10.0,
        process_noise=0.0,
    )
    expected = np.eye(2) / 25.0 + steps * fim(vessels, target, DEPTH_M, PAPER)[0]
    np.testing.assert_allclose(np.linalg.inv(bound.position[-1, 0]), expected, rtol=1e-6)


def test_predict_states_moves_the_estimate_and_grows_its_covariance():
    states = np.array([[10.0, 20.0, 1.0, -0.5]])
    covariance = np.diag([4.0, 4.0, 0.25, 0.25])[None]
    predicted, grown = predict_states(states, covariance, 30.0, 0.01)
    np.testing.assert_allclose(predicted, [[40.0, 5.0, 1.0, -0.5]])
    F, Q = constant_velocity_model(30.0, 0.01)
    np.testing.assert_allclose(grown[0], F @ covariance[0] @ F.T + Q)
    assert grown[0, 0, 0] == pytest.approx(4.0 + 30.0**2 * 0.25 + 0.01 * 30.0**3 / 3.0)


def bearings_mod_180(points):
    angles = np.sort(np.degrees(np.arctan2(points[:, 1], points[:, 0])) % 180.0)
    return np.diff(np.r_[angles, angles[0] + 180.0])


@pytest.mark.parametrize("seed", range(3))
def test_static_target_q0_long_horizon_reduces_to_the_paper_formation(seed):
    # The planner finds the static optimum itself: it starts from a plan of vessels holding
    # random places 30-90 m from the target. They reach the ring in a step or two; the information
    # of those steps leans the later optimum by a little (F within 1e-3 of F*, i.e. 0.1 % of the
    # information, bearings within 3 degrees: F is flat along the ring).
    rng = np.random.default_rng(seed)
    bearing = rng.uniform(0.0, 2.0 * np.pi, 3)
    start = rng.uniform(30.0, 90.0, 3)[:, None] * np.stack([np.sin(bearing), np.cos(bearing)], -1)
    steps = 30
    target = np.zeros((1, 2))
    result = optimize_horizon(
        start,
        target,
        np.eye(2)[None] * 100.0,
        DEPTH_M,
        PAPER,
        process_noise=0.0,
        horizon_s=10.0 * steps,
        max_speed=2.5,
        initial_paths=np.broadcast_to(start[:, None, :], (3, steps, 2)),
        max_iter=1000,
    )
    assert result.success, result.message
    final = result.paths[:, -1]
    static = optimize_formation(start, target, DEPTH_M, PAPER)
    assert evaluate(final, target, DEPTH_M, PAPER) == pytest.approx(static.objective, abs=1e-3)
    np.testing.assert_allclose(np.hypot(*final.T), optimal_radius(DEPTH_M, PAPER), atol=0.1)
    np.testing.assert_allclose(bearings_mod_180(final), 60.0, atol=3.0)


def test_static_optimum_is_a_fixed_point_for_one_target():
    # Vessels at the global static optimum, q = 0, a static target: from a start jittered by 10 m
    # the plan returns to a static optimum at every step (it may turn about the target).
    target = np.zeros((1, 2))
    static = optimize_formation(
        np.array([[150.0, 0.0], [140.0, 30.0], [160.0, -20.0]]), target, DEPTH_M, PAPER
    )
    jitter = np.random.default_rng(3).normal(0.0, 10.0, size=(3, 12, 2))
    result = optimize_horizon(
        static.slots,
        target,
        np.eye(2)[None] * 100.0,
        DEPTH_M,
        PAPER,
        process_noise=0.0,
        max_speed=2.5,
        initial_paths=static.slots[:, None, :] + jitter,
        max_iter=1000,
    )
    assert result.success, result.message
    per_step = [evaluate(result.paths[:, k], target, DEPTH_M, PAPER) for k in range(13)]
    np.testing.assert_allclose(per_step, static.objective, atol=1e-4)


def test_static_optimum_held_is_within_1e4_of_the_horizon_optimum_for_three_targets():
    # With several targets the static optimum, held, is stationary for the horizon objective, but
    # time-sharing between formations can add a little (ln det is concave in the information, so
    # a mixture of formations can beat any single one): the planner finds that, and it is tiny.
    static = optimize_formation(
        np.array([[150.0, 0.0], [140.0, 30.0], [160.0, -20.0]]), PAPER_TARGETS, DEPTH_M, PAPER
    )
    covariance = np.zeros((3, 4, 4))
    covariance[:, :2, :2] = 100.0 * np.eye(2)
    covariance[:, 2:, 2:] = 4.0 * np.eye(2)
    tracks = np.broadcast_to(PAPER_TARGETS, (13, 3, 2))
    hold = np.broadcast_to(static.slots, (12, 3, 2))
    held, gradient = horizon_objective_and_gradient(
        hold, tracks, np.full(3, DEPTH_M), covariance, PAPER, step_s=10.0, process_noise=0.0
    )
    assert np.abs(gradient).max() < 1e-4
    jitter = np.random.default_rng(3).normal(0.0, 3.0, size=(3, 12, 2))
    result = optimize_horizon(
        static.slots,
        np.concatenate([PAPER_TARGETS, np.zeros((3, 2))], axis=1),
        covariance,
        DEPTH_M,
        PAPER,
        process_noise=0.0,
        max_speed=2.5,
        initial_paths=np.swapaxes(hold, 0, 1) + jitter,
    )
    assert result.success, result.message
    assert held - 1e-9 <= result.objective <= held * (1.0 + 1e-4)


def test_one_vessel_alone_localises_a_target_by_moving():
    # Single-beacon navigation: one static range is rank 1 (unobservable in the plane); the
    # planned path makes J full rank.
    start = np.array([[80.0, 30.0]])
    target = np.zeros((1, 4))
    covariance = np.diag([1e4, 1e4, 0.25, 0.25])[None]  # 100 m: barely known
    result = optimize_horizon(
        start, target, covariance, DEPTH_M, PAPER, process_noise=0.0, max_speed=2.5
    )
    assert result.success, result.message
    tracks = np.swapaxes(result.target_tracks, 0, 1)
    hold = position_bounds(
        np.broadcast_to(start, (12, 1, 2)),
        tracks,
        [DEPTH_M],
        covariance,
        PAPER,
        step_s=10.0,
        process_noise=0.0,
    )
    held = np.linalg.eigvalsh(hold.position[-1, 0])
    assert held[1] > 1e3 * held[0]  # one direction stays at its prior
    assert hold.rmse[-1, 0] > 50.0
    assert result.pcrlb_rmse[0, -1] < 2.0
    planned = np.linalg.eigvalsh(
        np.linalg.inv(
            position_bounds(
                np.swapaxes(result.paths[:, 1:], 0, 1),
                tracks,
                [DEPTH_M],
                covariance,
                PAPER,
                step_s=10.0,
                process_noise=0.0,
            ).position[-1, 0]
        )
        - np.eye(2) / 1e4
    )
    assert planned[0] > 0.1 * planned[1]  # the ranges' information is full rank


def test_moving_targets_are_followed_and_the_plan_beats_holding_still():
    targets = np.array([[0.0, 0.0, 1.5, 0.0], [100.0, 50.0, 0.0, 1.5]])
    covariance = np.array([np.diag([4.0, 4.0, 0.1, 0.1])] * 2)
    vessels = np.array([[-80.0, -60.0], [50.0, -80.0], [150.0, 120.0]])
    result = optimize_horizon(
        vessels, targets, covariance, DEPTH_M, PAPER, process_noise=0.015, max_speed=2.5
    )
    assert result.success, result.message
    assert result.objective > result.start_objective
    np.testing.assert_allclose(result.paths[:, 0], vessels)
    np.testing.assert_allclose(result.times_s, 10.0 * np.arange(13))
    np.testing.assert_allclose(result.target_tracks[0, -1], [180.0, 0.0])
    np.testing.assert_allclose(result.target_tracks[1, -1], [100.0, 230.0])
    assert np.all(result.leg_speeds <= 2.5 + 1e-6)
    # Every target ends with a vessel within twice the radius of most information.
    gaps = np.linalg.norm(result.paths[:, -1, None] - result.target_tracks[None, :, -1], axis=-1)
    assert np.all(gaps.min(axis=0) < 2.0 * optimal_radius(DEPTH_M, PAPER))
    assert np.all(result.pcrlb_rmse[:, -1] < result.pcrlb_rmse[:, 0])


def test_position_only_estimates_get_the_broad_velocity_prior():
    vessels = np.array([[-60.0, 0.0], [60.0, 10.0]])
    position_only = optimize_horizon(
        vessels, np.zeros((1, 2)), np.eye(2)[None] * 4.0, DEPTH_M, PAPER, velocity_std=2.0, starts=1
    )
    explicit = optimize_horizon(
        vessels,
        np.zeros((1, 4)),
        np.diag([4.0, 4.0, 4.0, 4.0])[None],
        DEPTH_M,
        PAPER,
        starts=1,
    )
    assert position_only.objective == pytest.approx(explicit.objective, rel=1e-9)
    np.testing.assert_allclose(position_only.paths, explicit.paths, atol=1e-6)


def test_estimate_age_predicts_the_targets_first():
    vessels = np.array([[-60.0, 0.0], [60.0, 10.0], [0.0, 70.0]])
    state = np.array([[0.0, 0.0, 1.0, 0.5]])
    covariance = np.diag([4.0, 4.0, 0.1, 0.1])[None]
    aged = optimize_horizon(vessels, state, covariance, DEPTH_M, PAPER, estimate_age_s=20.0)
    np.testing.assert_allclose(aged.target_tracks[0, 0], [20.0, 10.0])
    _, grown = predict_states(state, covariance, 20.0, 1e-4)
    assert aged.pcrlb_rmse[0, 0] == pytest.approx(np.sqrt(grown[0, 0, 0] + grown[0, 1, 1]))


AREA = [[-200.0, -200.0], [35.0, -200.0], [35.0, 200.0], [-200.0, 200.0]]


def check_limits(result, *, max_speed, area=None, min_separation=0.0):
    legs = np.linalg.norm(np.diff(result.paths, axis=1), axis=-1)
    assert np.all(legs <= max_speed * result.step_s + 1e-3)
    if area is not None:
        assert np.all(
            signed_distance(result.paths[:, 1:].reshape(-1, 2), np.array(area))[0] >= -1e-3
        )
    if min_separation > 0.0:
        pairs = np.triu_indices(result.paths.shape[0], 1)
        start_gaps = np.linalg.norm(result.paths[pairs[0], 0] - result.paths[pairs[1], 0], axis=-1)
        for k in range(1, result.paths.shape[1]):
            gaps = np.linalg.norm(result.paths[pairs[0], k] - result.paths[pairs[1], k], axis=-1)
            # Vessels that start closer open their gap at half the top speed (docs/math.md).
            required = np.minimum(min_separation, start_gaps + 0.5 * max_speed * result.step_s * k)
            assert np.all(gaps >= required - 1e-3)
        assert np.all(gaps >= min_separation - 1e-3)  # and by the end of the horizon, all of it
    assert result.max_violation <= 1e-3


STRIP = [[-200.0, -200.0], [-40.0, -200.0], [-40.0, 200.0], [-200.0, 200.0]]


def test_speed_area_and_separation_hold_where_they_bind():
    # The ring of most information around the target has radius 56 m; west of x = -40 m only 88
    # degrees of it are left (bearings 60 degrees apart mod 180 need 120); 110 m apart is more
    # than any two of three vessels on that ring can be (97 m).
    targets = np.zeros((1, 2))
    covariance = np.eye(2)[None] * 4.0
    vessels = np.array([[-150.0, 0.0], [-140.0, 30.0], [-160.0, -30.0]])
    free = optimize_horizon(vessels, targets, covariance, DEPTH_M, PAPER, max_speed=1.5)
    check_limits(free, max_speed=1.5)
    assert not np.all(inside_area(free.paths.reshape(-1, 2), np.array(STRIP)))
    final = free.paths[:, -1]
    assert np.linalg.norm(final[:, None] - final[None], axis=-1).max() < 110.0
    bounded = optimize_horizon(
        vessels,
        targets,
        covariance,
        DEPTH_M,
        PAPER,
        max_speed=1.5,
        area=STRIP,
        min_separation=110.0,
    )
    assert bounded.success, bounded.message
    check_limits(bounded, max_speed=1.5, area=STRIP, min_separation=110.0)
    assert bounded.objective < free.objective


def test_a_vessel_outside_the_area_enters_it_as_fast_as_it_can():
    targets = np.zeros((1, 2))
    vessels = np.array([[-120.0, 0.0], [30.0, 40.0], [300.0, 0.0]])  # the last 265 m outside
    result = optimize_horizon(
        vessels, targets, np.eye(2)[None] * 4.0, DEPTH_M, PAPER, area=AREA, max_speed=2.5
    )
    assert result.max_violation <= 1e-3
    outside = result.paths[2, :, 0] - 35.0
    allowed = np.maximum(265.0 - 0.8 * 25.0 * np.arange(13), 0.0)  # in at 80 % of top speed
    assert np.all(outside <= allowed + 1e-3)
    assert np.all(inside_area(result.paths[:2].reshape(-1, 2), np.array(AREA)))


def test_turn_rate_binds_the_heading_change_per_step():
    targets = np.array([[0.0, 0.0, 0.0, 1.0]])
    covariance = np.diag([400.0, 400.0, 0.1, 0.1])[None]
    vessel = np.array([[100.0, 0.0]])
    free = optimize_horizon(
        vessel, targets, covariance, DEPTH_M, PAPER, max_speed=2.0, heading_deg=0.0
    )
    assert free.max_turn_deg > 30.0
    limited = optimize_horizon(
        vessel,
        targets,
        covariance,
        DEPTH_M,
        PAPER,
        max_speed=2.0,
        heading_deg=0.0,
        max_turn_rate=2.0,  # 20 degrees per 10 s step
    )
    assert limited.success, limited.message
    # Between legs that move (a vessel that stops may pivot: docs/math.md), at most 20 degrees.
    legs = np.diff(limited.paths[0], axis=0)
    lengths = np.linalg.norm(legs, axis=1)
    before = np.concatenate([[[0.0, 1.0]], legs[:-1] / np.maximum(lengths[:-1, None], 1e-12)])
    moving = np.concatenate([[True], lengths[:-1] > 1.0]) & (lengths > 1.0)
    turns = np.degrees(
        np.arccos(np.clip(np.sum(before * legs, axis=1) / np.maximum(lengths, 1e-12), -1.0, 1.0))
    )
    assert moving.sum() >= 6
    assert np.all(turns[moving] <= 20.0 + 0.1)


def test_a_plan_is_made_at_0_8_of_top_speed_and_within_the_boats_own_turn_rate():
    # Survey's boats (2.5 m/s, 30 deg/s: 300 degrees a 10 s step, any turn) and a slow-turning one.
    speed, turn = followable_limits(np.array([2.5, 2.0]), np.array([30.0, 5.0]), 10.0)
    np.testing.assert_allclose(speed, [2.0, 1.6])
    np.testing.assert_allclose(turn, [18.0, 5.0])
    # The daemon's config knows no turn rate: any turn, 180 degrees a step, here of 5 s.
    _, unknown = followable_limits(np.array([2.0]), None, 5.0)
    np.testing.assert_allclose(unknown, [36.0])


def test_warm_start_reaches_the_same_optimum_at_least_as_fast():
    targets = np.array([[0.0, 0.0, 1.5, 0.0], [100.0, 50.0, 0.0, 1.5]])
    covariance = np.array([np.diag([4.0, 4.0, 0.1, 0.1])] * 2)
    vessels = np.array([[-80.0, -60.0], [50.0, -80.0], [150.0, 120.0]])
    options = {"process_noise": 0.015, "max_speed": 2.5, "min_separation": 20.0}
    first = optimize_horizon(vessels, targets, covariance, DEPTH_M, PAPER, **options)
    # One step later: the vessels where the plan put them, the targets moved on.
    moved = targets.copy()
    moved[:, :2] += 10.0 * targets[:, 2:]
    cold = optimize_horizon(first.paths[:, 1], moved, covariance, DEPTH_M, PAPER, **options)
    warm = optimize_horizon(
        first.paths[:, 1], moved, covariance, DEPTH_M, PAPER, warm_start=first, **options
    )
    assert warm.warm_started and not cold.warm_started
    assert warm.success, warm.message
    assert warm.objective >= cold.objective - 1e-4 * abs(cold.objective)
    assert warm.n_evaluations <= cold.n_evaluations
    # Re-planned at once from its own answer, the plan stays put.
    again = optimize_horizon(
        first.paths[:, 1],
        moved,
        covariance,
        DEPTH_M,
        PAPER,
        warm_start=warm,
        warm_start_age_s=0.0,
        **options,
    )
    np.testing.assert_allclose(again.paths, warm.paths, atol=0.05)
    assert again.n_iterations <= 3


def test_more_starts_never_plan_worse():
    targets = np.array([[0.0, 0.0, 1.0, 0.5], [80.0, -40.0, -0.5, 1.0]])
    covariance = np.array([np.diag([4.0, 4.0, 0.1, 0.1])] * 2)
    vessels = np.array([[-50.0, 90.0], [120.0, 60.0], [20.0, -150.0]])
    one = optimize_horizon(vessels, targets, covariance, DEPTH_M, PAPER, process_noise=0.015)
    four = optimize_horizon(
        vessels, targets, covariance, DEPTH_M, PAPER, process_noise=0.015, starts=4
    )
    assert four.objective >= one.objective - 1e-9


def test_a_solve_stops_at_the_first_evaluation_after_its_caller_says_so():
    # Field size, cold: ten vessels 300 m apart, six AUVs at 1.5 m/s (about a second of solving).
    rng = np.random.default_rng(4)
    vessels = np.column_stack([np.linspace(-1350.0, 1350.0, 10), np.full(10, -400.0)])
    heading = rng.uniform(0.0, 2.0 * np.pi, 6)
    targets = np.column_stack(
        [rng.uniform(-300.0, 300.0, (6, 2)), 1.5 * np.sin(heading), 1.5 * np.cos(heading)]
    )
    covariance = np.array([np.diag([25.0, 25.0, 0.2, 0.2])] * 6)
    asked = []

    def shutting_down() -> bool:
        asked.append(len(asked))
        return len(asked) >= 3

    with pytest.raises(SolveStoppedError):
        optimize_horizon(
            vessels,
            targets,
            covariance,
            DEPTH_M,
            PAPER,
            process_noise=0.015,
            max_speed=2.5,
            should_stop=shutting_down,
        )
    assert len(asked) == 3  # the objective was not evaluated once more


def test_a_solve_that_is_not_stopped_plans_the_same():
    targets = np.array([[0.0, 0.0, 1.5, 0.0], [100.0, 50.0, 0.0, 1.5]])
    covariance = np.array([np.diag([4.0, 4.0, 0.1, 0.1])] * 2)
    vessels = np.array([[-80.0, -60.0], [50.0, -80.0], [150.0, 120.0]])
    options = {"process_noise": 0.015, "max_speed": 2.5}
    plain = optimize_horizon(vessels, targets, covariance, DEPTH_M, PAPER, **options)
    asked = []

    def running() -> bool:
        asked.append(len(asked))
        return False

    watched = optimize_horizon(
        vessels, targets, covariance, DEPTH_M, PAPER, should_stop=running, **options
    )
    np.testing.assert_array_equal(watched.paths, plain.paths)
    assert watched.objective == plain.objective
    assert len(asked) >= watched.n_iterations > 0  # asked at every evaluation of the solve


def test_finite_difference_gradient_plans_the_same():
    targets = np.array([[0.0, 0.0, 1.0, 0.0]])
    covariance = np.diag([4.0, 4.0, 0.1, 0.1])[None]
    vessels = np.array([[-60.0, 0.0], [60.0, 10.0]])
    options = {"process_noise": 0.015, "horizon_s": 60.0}
    exact = optimize_horizon(vessels, targets, covariance, DEPTH_M, PAPER, **options)
    differences = optimize_horizon(
        vessels, targets, covariance, DEPTH_M, PAPER, gradient="finite-difference", **options
    )
    assert differences.objective == pytest.approx(exact.objective, rel=1e-5)


VESSELS = np.array([[0.0, 0.0], [50.0, 0.0]])
TARGET = np.zeros((1, 2))
COV = np.eye(2)[None]


@pytest.mark.parametrize(
    ("arguments", "match"),
    [
        ({"vessels": np.zeros((0, 2))}, "at least one vessel"),
        ({"vessels": [[0.0, 0.0, 0.0]]}, r"vessels must have shape \(n, 2\)"),
        ({"targets": np.zeros((1, 3))}, r"targets must have shape \(m, 2\) or \(m, 4\)"),
        ({"covariance": np.eye(2)[None] * -1.0}, "positive definite"),
        ({"covariance": np.eye(3)[None]}, r"covariance must have shape \(1, 2, 2\)"),
        ({"covariance": np.eye(4)[None]}, "targets have no velocity"),
        ({"covariance": np.array([[[1.0, 0.5], [0.0, 1.0]]])}, "symmetric"),
        ({"depth_m": -5.0}, "depth_m"),
        ({"horizon_s": 125.0}, "whole number of steps"),
        ({"step_s": 0.0}, "step_s must be finite and > 0"),
        ({"max_speed": [1.0, 0.0]}, "max_speed must be > 0"),
        ({"max_turn_rate": -3.0}, "max_turn_rate must be > 0"),
        ({"process_noise": -1.0}, "process_noise"),
        ({"estimate_age_s": -1.0}, "estimate_age_s"),
        ({"criterion": "X"}, "criterion must be one of"),
        ({"gradient": "guess"}, "gradient must be one of"),
        ({"starts": 0}, "starts must be an integer"),
        ({"weights": [0.0]}, "weights"),
        ({"area": [[0.0, 0.0], [1.0, 1.0]]}, "area"),
        ({"initial_paths": np.zeros((2, 3, 2))}, r"initial_paths must have shape \(2, 12, 2\)"),
    ],
    ids=lambda value: value if isinstance(value, str) else None,
)
def test_bad_inputs_raise_errors_that_name_them(arguments, match):
    call = {"vessels": VESSELS, "targets": TARGET, "covariance": COV, "depth_m": DEPTH_M}
    call.update(arguments)
    with pytest.raises(FormationError, match=match):
        optimize_horizon(**call)
