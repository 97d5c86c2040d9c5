"""The evaluation function F and its analytic gradient (docs/math.md, "The criteria" and "The gradient of F"; paper eq. 10)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mission_planner.formation import NoiseModel, evaluate, objective_and_gradient
from mission_planner.formation.fim import outer_sums, pair_geometry
from mission_planner.formation.noise import information_weight
from mission_planner.formation.objective import criterion_terms, information_gradient

PAPER = NoiseModel(0.1, 0.05, 1.0)


def finite_difference_gradient(vessels, targets, depth, **options):
    step = 1e-6
    gradient = np.zeros_like(vessels)
    for index in np.ndindex(vessels.shape):
        plus, minus = vessels.copy(), vessels.copy()
        plus[index] += step
        minus[index] -= step
        gradient[index] = (
            evaluate(plus, targets, depth, PAPER, **options)
            - evaluate(minus, targets, depth, PAPER, **options)
        ) / (2 * step)
    return gradient


@pytest.mark.parametrize("criterion", ["D", "A", "E"])
@pytest.mark.parametrize("full_gaussian", [False, True], ids=["paper", "full-gaussian"])
@pytest.mark.parametrize("max_range", [None, 160.0], ids=["unlimited", "max-range"])
@pytest.mark.parametrize("seed", range(4))
def test_gradient_matches_finite_differences(criterion, full_gaussian, max_range, seed):
    rng = np.random.default_rng(seed)
    vessels = rng.uniform(-80.0, 80.0, size=(rng.integers(3, 7), 2))
    targets = rng.uniform(-30.0, 30.0, size=(rng.integers(1, 5), 2))
    depth = rng.uniform(20.0, 70.0, size=targets.shape[0])
    options = {
        "criterion": criterion,
        "full_gaussian": full_gaussian,
        "max_range": max_range,
        "weights": rng.uniform(0.5, 2.0, size=targets.shape[0]),
    }
    value, gradient = objective_and_gradient(vessels, targets, depth, PAPER, **options)
    assert np.isfinite(value)
    expected = finite_difference_gradient(vessels, targets, depth, **options)
    np.testing.assert_allclose(gradient, expected, rtol=2e-5, atol=1e-7 * np.abs(expected).max())


@pytest.mark.parametrize("criterion", ["D", "A", "E"])
@pytest.mark.parametrize("full_gaussian", [False, True], ids=["paper", "full-gaussian"])
@pytest.mark.parametrize("max_range", [None, 160.0], ids=["unlimited", "max-range"])
def test_the_static_and_the_horizon_forms_of_the_gradient_agree(
    criterion, full_gaussian, max_range
):
    # FormationObjective writes the pair formula its own way, for speed; the horizon's adjoint
    # uses information_gradient. Both must be the same derivative.
    rng = np.random.default_rng(7)
    compared = 0
    for _ in range(5):
        vessels = rng.uniform(-120.0, 120.0, size=(rng.integers(2, 11), 2))
        targets = rng.uniform(-60.0, 60.0, size=(rng.integers(1, 20), 2))
        depth = rng.uniform(20.0, 100.0, size=targets.shape[0])
        weights = rng.uniform(0.5, 2.0, size=targets.shape[0])
        options = {"full_gaussian": full_gaussian, "max_range": max_range}
        geometry = pair_geometry(vessels, targets, depth)
        c, dc = information_weight(geometry.r, PAPER, **options)
        a, b, e = outer_sums(geometry, c / geometry.r**2)
        value, fa, fb, fe, bad = criterion_terms(a, b, e, weights, criterion)
        if bad.any():
            continue
        horizon_form = information_gradient(geometry, c, dc, fa, fb, fe)
        static_value, static_form = objective_and_gradient(
            vessels, targets, depth, PAPER, criterion=criterion, weights=weights, **options
        )
        assert static_value == pytest.approx(value, rel=1e-12)
        np.testing.assert_allclose(
            static_form, horizon_form, rtol=1e-9, atol=1e-12 * np.abs(horizon_form).max()
        )
        compared += 1
    assert compared >= 3


def test_paper_table_2_formation_has_the_known_objective():
    vessels = np.array([[-2.18, -67.65], [50.46, 34.82], [52.13, -33.19]])
    targets = np.array([[-20.0, -20.0], [10.0, -15.0], [5.0, 25.0]])
    assert evaluate(vessels, targets, 50.0, PAPER) == pytest.approx(7.293, abs=5e-4)


def test_weights_scale_each_targets_term():
    vessels = np.array([[-50.0, 10.0], [40.0, 30.0], [10.0, -60.0]])
    targets = np.array([[0.0, 0.0], [20.0, 5.0]])
    single = [evaluate(vessels, targets[j : j + 1], 50.0, PAPER) for j in range(2)]
    weighted = evaluate(vessels, targets, 50.0, PAPER, weights=np.array([2.0, 0.5]))
    assert weighted == pytest.approx(2.0 * single[0] + 0.5 * single[1])


@pytest.mark.parametrize(
    ("vessels", "case"),
    [
        (np.array([[-60.0, 0.0], [-20.0, 0.0], [70.0, 0.0]]), "collinear with the target"),
        (np.array([[30.0, 30.0], [30.0, 30.0]]), "vessels on one spot"),
        (np.array([[30.0, 30.0]]), "one vessel"),
    ],
    ids=["collinear", "coincident", "one-vessel"],
)
@pytest.mark.parametrize("criterion", ["D", "A"])
def test_degenerate_geometry_gives_minus_inf_never_nan(vessels, case, criterion):
    value, gradient = objective_and_gradient(
        vessels, np.zeros((1, 2)), [50.0], PAPER, criterion=criterion
    )
    assert value == -np.inf, case
    assert np.all(np.isfinite(gradient))


def test_out_of_modem_range_target_gives_minus_inf():
    vessels = np.array([[0.0, 50.0], [50.0, 0.0], [-40.0, -40.0]])
    targets = np.array([[0.0, 0.0], [2000.0, 0.0]])
    assert evaluate(vessels, targets, 50.0, PAPER, max_range=300.0) == -np.inf
    assert np.isfinite(evaluate(vessels, targets[:1], 50.0, PAPER, max_range=300.0))


positions = st.floats(-300.0, 300.0, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    shift_east=positions,
    shift_north=positions,
    criterion=st.sampled_from(["D", "A", "E"]),
)
def test_objective_is_invariant_to_translation_and_vessel_permutation(
    seed, shift_east, shift_north, criterion
):
    rng = np.random.default_rng(seed)
    vessels = rng.uniform(-100.0, 100.0, size=(4, 2))
    targets = rng.uniform(-40.0, 40.0, size=(3, 2))
    depth = rng.uniform(10.0, 80.0, size=3)
    base = evaluate(vessels, targets, depth, PAPER, criterion=criterion)
    shift = np.array([shift_east, shift_north])
    moved = evaluate(vessels + shift, targets + shift, depth, PAPER, criterion=criterion)
    permuted = evaluate(vessels[rng.permutation(4)], targets, depth, PAPER, criterion=criterion)
    assert moved == pytest.approx(base, rel=1e-9, abs=1e-9)
    assert permuted == pytest.approx(base, rel=1e-12, abs=1e-12)
