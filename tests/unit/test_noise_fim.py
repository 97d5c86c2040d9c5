"""Noise model, information weight and per-target FIM (docs/math.md, "Range noise" and "The per-target FIM")."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mission_planner.formation import NoiseModel, crlb, crlb_rmse, fim, information_weight
from mission_planner.formation.noise import range_taper
from protocol.noise import range_std

PAPER = NoiseModel(0.1, 0.05, 1.0)


def test_range_std_is_the_papers_std_form():
    r = np.array([10.0, 75.0, 200.0])
    np.testing.assert_allclose(range_std(r, PAPER), 0.1 * (1.0 + 0.05 * r))


@pytest.mark.parametrize(
    "bad", [{"sigma": 0.0}, {"sigma": np.nan}, {"eta": -1.0}, {"gamma": np.inf}], ids=str
)
def test_noise_model_refuses_bad_constants(bad):
    with pytest.raises(ValueError, match="must be finite"):
        NoiseModel(**{"sigma": 0.1, "eta": 0.05, "gamma": 1.0, **bad})


@pytest.mark.parametrize("full_gaussian", [False, True], ids=["paper", "full-gaussian"])
@pytest.mark.parametrize("gamma", [0.5, 1.0, 2.0])
def test_information_weight_derivative_matches_finite_differences(full_gaussian, gamma):
    noise = NoiseModel(0.2, 0.03, gamma)
    r = np.linspace(20.0, 400.0, 50)
    _c, dc = information_weight(r, noise, full_gaussian=full_gaussian, max_range=300.0)
    h = 1e-5
    plus, _ = information_weight(r + h, noise, full_gaussian=full_gaussian, max_range=300.0)
    minus, _ = information_weight(r - h, noise, full_gaussian=full_gaussian, max_range=300.0)
    np.testing.assert_allclose(dc, (plus - minus) / (2 * h), rtol=1e-5, atol=1e-9)


def test_full_gaussian_adds_the_variance_term():
    r = np.array([80.0])
    s = range_std(r, PAPER)
    ds = 0.1 * 0.05
    c, _ = information_weight(r, PAPER, full_gaussian=True)
    np.testing.assert_allclose(c, 1.0 / s**2 + 2.0 * ds**2 / s**2)


def test_taper_is_one_inside_zero_beyond_and_continuous():
    r = np.array([10.0, 94.0, 95.0, 97.5, 100.0, 150.0])
    tau, _ = range_taper(r, 100.0)
    assert tau[0] == 1.0 and tau[1] == 1.0
    assert 0.0 < tau[3] < 1.0
    assert tau[4] == 0.0 and tau[5] == 0.0


def test_fim_of_single_vessel_is_its_outer_product():
    vessels = np.array([[30.0, 40.0], [0.0, 0.0]])
    targets = np.array([[0.0, 0.0]])
    matrix = fim(vessels[:1], targets, [50.0], PAPER)[0]
    r = np.sqrt(30.0**2 + 40.0**2 + 50.0**2)
    g = np.array([-30.0, -40.0]) / r
    np.testing.assert_allclose(matrix, np.outer(g, g) / range_std(r, PAPER) ** 2)


def test_crlb_is_inverse_of_fim_and_inf_when_singular():
    vessels = np.array([[56.0, 0.0], [0.0, 56.0], [-40.0, -40.0]])
    targets = np.array([[0.0, 0.0], [100.0, 0.0]])
    depth = np.array([50.0, 50.0])
    bound = crlb(vessels, targets, depth, PAPER)
    np.testing.assert_allclose(
        bound[0] @ fim(vessels, targets, depth, PAPER)[0], np.eye(2), atol=1e-9
    )
    collinear = np.array([[-50.0, 0.0], [50.0, 0.0]])
    assert np.all(np.isinf(crlb_rmse(collinear, np.array([[0.0, 0.0]]), [50.0], PAPER)))


coordinates = st.floats(-500.0, 500.0, allow_nan=False)
vessel_arrays = arrays(np.float64, st.tuples(st.integers(2, 6), st.just(2)), elements=coordinates)
target_arrays = arrays(np.float64, st.tuples(st.integers(1, 4), st.just(2)), elements=coordinates)


@settings(max_examples=60, deadline=None)
@given(vessels=vessel_arrays, targets=target_arrays, depth=st.floats(1.0, 300.0))
def test_fim_is_symmetric_and_positive_semidefinite(vessels, targets, depth):
    matrices = fim(vessels, targets, depth, PAPER, full_gaussian=True)
    np.testing.assert_allclose(matrices, np.swapaxes(matrices, 1, 2))
    eigenvalues = np.linalg.eigvalsh(matrices)
    assert np.all(eigenvalues >= -1e-12 * np.abs(eigenvalues).max(initial=1.0))
