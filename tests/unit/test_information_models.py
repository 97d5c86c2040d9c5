"""The planner's information model and the simulator's own (sim/montecarlo.py) agree.

The simulator keeps its own FIM, F, CRLB and optimal radius on purpose: written apart from
mission_planner.formation, it is the independent check of the planner's numbers in the Monte
Carlo study. These tests hold the two together, so that a change to one without the other fails.
"""

import numpy as np
import pytest

from mission_planner.formation import crlb_rmse, evaluate
from mission_planner.formation.optimize import optimal_radius as planner_radius
from protocol.noise import NoiseModel
from sim.montecarlo import Study, evaluation_function, posterior_crlb
from sim.montecarlo import optimal_radius as simulator_radius

SEEDS = range(20)


def random_case(seed: int):
    """A formation of 3 to 10 vessels around 1 to 6 targets at 10 to 200 m, any noise model."""
    rng = np.random.default_rng(seed)
    noise = NoiseModel(
        sigma=float(rng.uniform(0.01, 2.0)),
        eta=float(rng.uniform(0.0, 0.2)),
        gamma=float(rng.uniform(0.5, 2.0)),
    )
    vessels = rng.uniform(-500.0, 500.0, (int(rng.integers(3, 11)), 2))
    targets = rng.uniform(-200.0, 200.0, (int(rng.integers(1, 7)), 2))
    depth = rng.uniform(10.0, 200.0, len(targets))
    weights = rng.uniform(0.1, 5.0, len(targets))
    return noise, vessels, targets, depth, weights


@pytest.mark.parametrize("seed", SEEDS)
def test_f_is_the_same_on_both_sides(seed):
    noise, vessels, targets, depth, weights = random_case(seed)
    planner = evaluate(vessels, targets, depth, noise, weights=weights)
    simulator = evaluation_function(vessels, targets, depth, noise, weights=weights)
    assert np.isfinite(planner)
    assert simulator == pytest.approx(planner, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_the_crlb_is_the_same_on_both_sides(seed):
    noise, vessels, targets, depth, _ = random_case(seed)
    study = Study(
        target_ids=tuple(f"auv{j}" for j in range(len(targets))),
        targets_en=targets,
        velocities_en=np.zeros_like(targets),
        depth_m=depth,
        weights=np.ones(len(targets)),
        noise=noise,
        process_noise=0.0,
        gate_probability=0.999,
        initial_velocity_std=0.0,
        ping_interval_s=1.0,
        runs=1,
        duration_s=2.0,
        seed=seed,
    )
    # The posterior bound's first round is the one-round CRLB: sqrt(trace FIM^-1) per target.
    simulator = posterior_crlb(study, vessels)[0]
    planner = crlb_rmse(vessels, targets, depth, noise)
    np.testing.assert_allclose(simulator, planner, rtol=1e-12, atol=0.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_the_optimal_radius_is_the_same_on_both_sides(seed):
    noise, _, _, depth, _ = random_case(seed)
    for depth_m in depth:
        # Each side searches to its own tolerance (the simulator's: 1e-6 m).
        assert simulator_radius(float(depth_m), noise) == pytest.approx(
            planner_radius(float(depth_m), noise), abs=1e-5
        )
