"""optimize_formation: the paper's two examples, the methods, constraints and assignment."""

import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

from mission_planner.formation import (
    FormationError,
    NoiseModel,
    assign_slots,
    evaluate,
    objective_and_gradient,
    optimal_radius,
    optimize_formation,
)

PAPER = NoiseModel(0.1, 0.05, 1.0)
MULTI_TARGETS = np.array([[-20.0, -20.0], [10.0, -15.0], [5.0, 25.0]])
TABLE_2 = np.array([[-2.18, -67.65], [50.46, 34.82], [52.13, -33.19]])


def bearings_apart_mod_180(slots):
    bearings = np.sort(np.degrees(np.arctan2(slots[:, 1], slots[:, 0])) % 180.0)
    gaps = np.diff(np.concatenate([bearings, bearings[:1] + 180.0]))
    return gaps


def test_optimal_radius_is_the_known_56_25_m():
    assert optimal_radius(50.0, PAPER) == pytest.approx(56.25, abs=0.01)


@pytest.mark.parametrize(
    "start",
    [
        np.array([[-10.0, -80.0], [0.0, -85.0], [10.0, -80.0]]),
        np.array([[5.0, 0.0], [0.0, 5.0], [-5.0, -5.0]]),
        np.array([[300.0, 300.0], [310.0, 290.0], [-200.0, 100.0]]),
    ],
    ids=["south", "near-target", "far"],
)
def test_paper_example_1_global_optimum(start):
    result = optimize_formation(start, np.zeros((1, 2)), 50.0, PAPER)
    assert result.success
    np.testing.assert_allclose(np.hypot(*result.slots.T), 56.25, atol=0.3)
    np.testing.assert_allclose(bearings_apart_mod_180(result.slots), 60.0, atol=0.5)
    assert result.objective == pytest.approx(2.6132, abs=0.001)


def test_paper_table_2_is_a_local_optimum():
    assert evaluate(TABLE_2, MULTI_TARGETS, 50.0, PAPER) == pytest.approx(7.293, abs=5e-4)
    # Ascend from Table 2 to the local maximum it approximates: F is flat there (the maximum lies
    # a few metres away, F = 7.2939, 1e-3 higher), and its Hessian is negative definite.
    found = minimize(
        lambda x: -evaluate(x.reshape(3, 2), MULTI_TARGETS, 50.0, PAPER),
        TABLE_2.ravel(),
        jac=lambda x: (
            -objective_and_gradient(x.reshape(3, 2), MULTI_TARGETS, 50.0, PAPER)[1].ravel()
        ),
        method="BFGS",
        options={"gtol": 1e-10},
    )
    optimum = found.x.reshape(3, 2)
    assert np.abs(optimum - TABLE_2).max() < 5.0
    assert 0.0 <= -found.fun - evaluate(TABLE_2, MULTI_TARGETS, 50.0, PAPER) < 2e-3
    assert -found.fun < 7.3654 - 0.05  # a local optimum, not the global one
    step = 1e-4
    hessian = np.zeros((6, 6))
    for k in range(6):
        plus, minus = found.x.copy(), found.x.copy()
        plus[k] += step
        minus[k] -= step
        hessian[:, k] = (
            objective_and_gradient(plus.reshape(3, 2), MULTI_TARGETS, 50.0, PAPER)[1].ravel()
            - objective_and_gradient(minus.reshape(3, 2), MULTI_TARGETS, 50.0, PAPER)[1].ravel()
        ) / (2 * step)
    assert np.linalg.eigvalsh(0.5 * (hessian + hessian.T)).max() < 0.0


def test_paper_method_stays_at_table_2_and_global_beats_it():
    paper = optimize_formation(TABLE_2, MULTI_TARGETS, 50.0, PAPER, method="paper")
    assert paper.objective == pytest.approx(7.293, abs=5e-4)
    assert np.abs(paper.slots - TABLE_2).max() < 0.2
    best = optimize_formation(TABLE_2, MULTI_TARGETS, 50.0, PAPER, method="global")
    assert best.objective > paper.objective + 0.05


@pytest.mark.parametrize("seed", range(6))
def test_global_beats_table_2_from_any_start(seed):
    rng = np.random.default_rng(100 + seed)
    start = rng.uniform(-150.0, 150.0, size=(3, 2))
    result = optimize_formation(start, MULTI_TARGETS, 50.0, PAPER, seed=seed)
    assert result.objective > 7.293 + 0.05
    assert result.objective == pytest.approx(7.3654, abs=1e-3)


def test_paper_method_follows_equation_11_and_stops_at_first_non_improvement():
    start = np.array([[-20.0, -70.0], [0.0, -80.0], [20.0, -70.0]])
    mu = 0.9
    result = optimize_formation(start, MULTI_TARGETS, 50.0, PAPER, method="paper", mu=mu)
    formation, exponent = start.copy(), 1
    value, gradient = objective_and_gradient(formation, MULTI_TARGETS, 50.0, PAPER)
    while True:
        candidate = formation + mu**exponent * gradient
        candidate_value, candidate_gradient = objective_and_gradient(
            candidate, MULTI_TARGETS, 50.0, PAPER
        )
        if not candidate_value > value:
            break
        formation, value, gradient, exponent = (
            candidate,
            candidate_value,
            candidate_gradient,
            exponent + 1,
        )
    assert result.n_iterations == exponent - 1
    assert result.objective == pytest.approx(value, abs=1e-12)
    np.testing.assert_allclose(np.sort(result.slots, axis=0), np.sort(formation, axis=0))


def test_paper_method_stops_below_the_global_optimum_from_a_poor_start():
    start = np.array([[-20.0, -70.0], [0.0, -80.0], [20.0, -70.0]])
    paper = optimize_formation(start, MULTI_TARGETS, 50.0, PAPER, method="paper")
    best = optimize_formation(start, MULTI_TARGETS, 50.0, PAPER)
    assert paper.start_objective < paper.objective < 7.293 < best.objective


def test_global_is_deterministic_for_a_seed():
    start = np.array([[-20.0, -70.0], [0.0, -80.0], [20.0, -70.0], [40.0, 40.0]])
    first = optimize_formation(start, MULTI_TARGETS, 50.0, PAPER, seed=3, starts=6)
    second = optimize_formation(start, MULTI_TARGETS, 50.0, PAPER, seed=3, starts=6)
    np.testing.assert_array_equal(first.slots, second.slots)
    np.testing.assert_array_equal(first.start_objectives, second.start_objectives)


def test_assignment_gives_least_total_travel():
    rng = np.random.default_rng(4)
    current = rng.uniform(-100.0, 100.0, size=(5, 2))
    slots = rng.uniform(-100.0, 100.0, size=(5, 2))
    ordered, travel = assign_slots(current, slots)
    brute = min(
        np.linalg.norm(current - slots[list(order)], axis=1).sum()
        for order in itertools.permutations(range(5))
    )
    assert travel.sum() == pytest.approx(brute)
    np.testing.assert_allclose(travel, np.linalg.norm(current - ordered, axis=1))
    assert sorted(map(tuple, ordered)) == sorted(map(tuple, slots))


def test_result_slots_are_assigned_to_the_nearest_vessels():
    start = np.array([[-20.0, -70.0], [0.0, -80.0], [20.0, -70.0]])
    result = optimize_formation(start, MULTI_TARGETS, 50.0, PAPER)
    _, travel = assign_slots(start, result.slots[::-1])
    assert result.travel.sum() == pytest.approx(travel.sum())


def test_area_and_separation_are_respected():
    start = np.array([[-20.0, -70.0], [0.0, -80.0], [20.0, -70.0]])
    area = [[-40.0, -40.0], [40.0, -40.0], [40.0, 40.0], [-40.0, 40.0]]
    result = optimize_formation(start, MULTI_TARGETS, 50.0, PAPER, area=area, min_separation=60.0)
    assert result.success and result.max_violation <= 1e-3
    assert np.all(np.abs(result.slots) <= 40.0 + 1e-3)
    gaps = [np.linalg.norm(a - b) for a, b in itertools.combinations(result.slots, 2)]
    assert min(gaps) >= 60.0 - 1e-3
    unconstrained = optimize_formation(start, MULTI_TARGETS, 50.0, PAPER)
    assert result.objective < unconstrained.objective


@pytest.mark.parametrize(
    ("max_range", "area"),
    [
        (100.0, [[-150.0, -150.0], [150.0, -150.0], [150.0, 150.0], [-150.0, 150.0]]),
        (90.0, [[-150.0, -150.0], [150.0, -150.0], [150.0, 150.0], [-150.0, 150.0]]),
        (90.0, None),
    ],
    ids=["100-m-in-an-area", "90-m-in-an-area", "90-m"],
)
def test_a_short_modem_range_is_planned_from_starts_where_the_targets_are_heard(max_range, area):
    # paper-multi's vessels and targets (its 300 m area): every vessel starts out of a 90-100 m
    # modem's range, and starts drawn anywhere in the area were too (F = -inf, flat: no solve
    # moved); a ring 50 m round the targets' centre gives F = 6.6, the global search more.
    start = np.array([[-20.0, -70.0], [0.0, -80.0], [20.0, -70.0]])
    assert evaluate(start, MULTI_TARGETS, 50.0, PAPER, max_range=max_range) == -np.inf
    result = optimize_formation(
        start, MULTI_TARGETS, 50.0, PAPER, area=area, max_range=max_range, seed=0
    )
    assert result.success
    assert result.objective > 6.6
    heard = (
        np.hypot(np.linalg.norm(result.slots[:, None] - MULTI_TARGETS[None], axis=-1), 50.0)
        <= max_range
    )
    assert np.all(heard.sum(axis=0) >= 2)  # every target heard from two vessels or more


def test_non_convex_area_is_respected():
    start = np.array([[-20.0, -70.0], [0.0, -80.0], [20.0, -70.0]])
    # A square with a notch cut into its north edge down to the origin.
    area = [[-60.0, -60.0], [60.0, -60.0], [60.0, 60.0], [0.0, 0.0], [-60.0, 60.0]]
    result = optimize_formation(start, MULTI_TARGETS, 50.0, PAPER, area=area, starts=6)
    assert result.success
    for east, north in result.slots:
        assert -60.0 - 1e-3 <= east <= 60.0 + 1e-3 and -60.0 - 1e-3 <= north <= 60.0 + 1e-3
        assert north <= abs(east) + 1e-3  # not inside the notch


def test_paper_method_reports_violated_constraints():
    start = np.array([[-20.0, -70.0], [0.0, -80.0], [20.0, -70.0]])
    result = optimize_formation(
        start, MULTI_TARGETS, 50.0, PAPER, method="paper", min_separation=200.0
    )
    assert result.max_violation > 0.0 and not result.success


@pytest.mark.parametrize("criterion", ["A", "E"])
def test_other_criteria_place_vessels_on_a_ring_for_one_target(criterion):
    start = np.array([[-10.0, -80.0], [0.0, -85.0], [10.0, -80.0]])
    result = optimize_formation(start, np.zeros((1, 2)), 50.0, PAPER, criterion=criterion)
    radii = np.hypot(*result.slots.T)
    assert np.ptp(radii) < 1.0
    assert 30.0 < radii.mean() < 90.0


@pytest.mark.parametrize(
    ("arguments", "match"),
    [
        ({"vessels": np.zeros((1, 2))}, "at least 2 vessels"),
        ({"vessels": np.zeros((3, 3))}, r"vessels must have shape \(n, 2\)"),
        ({"vessels": np.array([[0.0, np.nan], [1.0, 1.0]])}, "vessels must be finite"),
        ({"depth_m": -5.0}, "depth must be > 0"),
        ({"method": "annealing"}, "method must be one of"),
        ({"criterion": "T"}, "criterion must be one of"),
        ({"mu": 1.5}, r"mu must be in \(0, 1\)"),
        ({"starts": 0}, "starts must be an integer >= 1"),
        ({"max_iter": 0}, "max_iter must be an integer >= 1, got 0"),
        ({"weights": np.array([1.0, -1.0])}, "weights must be 1 numbers > 0"),
        ({"max_range": -3.0}, "max_range must be finite and > 0"),
        ({"area": [[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]}, "simple polygon"),
    ],
    ids=lambda value: value if isinstance(value, str) else None,
)
def test_bad_inputs_raise_errors_that_name_them(arguments, match):
    inputs = {
        "vessels": np.array([[0.0, 10.0], [10.0, 0.0]]),
        "targets": np.zeros((1, 2)),
        "depth_m": 50.0,
    }
    inputs.update(arguments)
    with pytest.raises(FormationError, match=match):
        optimize_formation(**inputs)


@pytest.mark.parametrize("method", ["global", "paper"])
def test_without_an_area_the_slots_stay_within_max_distance_of_the_targets(method):
    # The optimum is 56.25 m out; a 30 m bound holds the fleet closer, from a start 200 m away.
    start = np.array([[200.0, 0.0], [210.0, 0.0], [200.0, 10.0]])
    options = {"method": method, "starts": 4, "max_iter": 2000}
    result = optimize_formation(
        start, np.array([[0.0, 0.0]]), 50.0, PAPER, max_distance=30.0, **options
    )
    free = optimize_formation(start, np.array([[0.0, 0.0]]), 50.0, PAPER, **options)

    assert np.all(np.abs(result.slots) <= 30.0 + 1e-9)
    assert np.max(np.abs(free.slots)) > 30.0
