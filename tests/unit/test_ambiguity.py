"""Mirror ambiguity (formation.ambiguity): vessels nearly on one line, and what the planner does."""

from dataclasses import replace

import numpy as np
import pytest

from mission_planner.formation import (
    MIRROR_MARGIN,
    NoiseModel,
    evaluate,
    mirror_ambiguous,
    mirror_images,
    mirror_margin,
    optimize_formation,
)
from mission_planner.plan import formation_plan, mirror_ambiguous_targets
from protocol.geo import Datum
from protocol.scenario import load_scenario
from protocol.scenarios import scenario_dir
from sim.montecarlo import Formation, run_formation, study_from_scenario

PAPER = NoiseModel(0.1, 0.05, 1.0)
# Shallow AUVs under noise that grows fast with range: the sweep's cell that found it.
SHALLOW = NoiseModel(0.1, 0.02, 1.5)
SHALLOW_DEPTH_M = 30.0
MULTI_TARGETS = np.array([[-20.0, -20.0], [10.0, -15.0], [5.0, 25.0]])
MULTI_STARTS = np.array([[-20.0, -70.0], [0.0, -80.0], [20.0, -70.0]])


def lined_up_solve():
    """One local solve of the shallow case from slots nearly on one line: it keeps them so."""
    return optimize_formation(
        np.array([[-32.6, 1.2], [-5.0, 2.7], [24.4, 5.0]]),
        MULTI_TARGETS,
        SHALLOW_DEPTH_M,
        SHALLOW,
        starts=1,
        hops=0,
    )


def minor_axis_ratio(formation: np.ndarray) -> float:
    singular = np.linalg.svd(formation - formation.mean(axis=0), compute_uv=False)
    return float(singular[1] / singular[0])


def test_targets_are_reflected_across_the_line_of_the_vessels():
    vessels = np.array([[0.0, 0.0], [10.0, 10.0], [30.0, 30.0]])
    images = mirror_images(vessels, np.array([[0.0, 10.0], [5.0, 5.0]]))
    np.testing.assert_allclose(images, [[10.0, 0.0], [5.0, 5.0]], atol=1e-9)


def test_vessels_on_one_line_give_no_margin_and_leave_the_targets_off_it_ambiguous():
    vessels = np.array([[-40.0, 0.0], [0.0, 0.0], [35.0, 0.0]])
    margin = mirror_margin(vessels, MULTI_TARGETS, 50.0, PAPER)
    np.testing.assert_allclose(margin, 0.0, atol=1e-9)
    assert mirror_ambiguous(vessels, MULTI_TARGETS, 50.0, PAPER).all()


def test_a_target_at_the_middle_of_a_spread_formation_is_its_own_image_not_ambiguous():
    # three vessels 120 degrees apart at the optimal radius: the known one-target optimum
    bearings = np.radians([90.0, 210.0, 330.0])
    vessels = 56.25 * np.stack([np.cos(bearings), np.sin(bearings)], axis=1)
    target = np.array([[0.0, 0.0]])
    assert mirror_margin(vessels, target, 50.0, PAPER)[0] < MIRROR_MARGIN
    assert not mirror_ambiguous(vessels, target, 50.0, PAPER).any()


def test_the_papers_table_2_formation_is_not_ambiguous():
    table_2 = np.array([[-2.18, -67.65], [50.46, 34.82], [52.13, -33.19]])
    assert mirror_margin(table_2, MULTI_TARGETS, 50.0, PAPER).min() > 10.0 * MIRROR_MARGIN
    assert not mirror_ambiguous(table_2, MULTI_TARGETS, 50.0, PAPER).any()


def test_two_vessels_are_never_judged():
    vessels = np.array([[-30.0, 0.0], [30.0, 0.0]])
    assert not mirror_ambiguous(vessels, MULTI_TARGETS, 50.0, PAPER).any()


def test_the_global_method_skips_the_lined_up_optimum_of_shallow_targets():
    # F's best local optimum here is three vessels within 0.3 m of a line (F 2.609); the next,
    # a triangle, gives up 0.04.
    result = optimize_formation(MULTI_STARTS, MULTI_TARGETS, SHALLOW_DEPTH_M, SHALLOW)
    assert not result.mirror_ambiguous.any()
    assert minor_axis_ratio(result.slots) > 0.5
    lined_up = lined_up_solve()
    assert lined_up.mirror_ambiguous.all() and minor_axis_ratio(lined_up.slots) < 0.05
    assert result.objective == pytest.approx(lined_up.objective - 0.04, abs=0.01)
    assert evaluate(result.slots, MULTI_TARGETS, SHALLOW_DEPTH_M, SHALLOW) == pytest.approx(
        result.objective
    )


def test_a_lined_up_formation_kept_because_no_solve_found_another_is_said():
    lined_up = lined_up_solve()
    plan = formation_plan(
        lined_up,
        datum=Datum(47.0, 8.0),
        vessel_ids=["asv1", "asv2", "asv3"],
        target_ids=["auv1", "auv2", "auv3"],
        targets=MULTI_TARGETS,
        depth_m=np.full(3, SHALLOW_DEPTH_M),
        plan_id="p",
        time=0.0,
        reason="test",
    )
    note = mirror_ambiguous_targets(plan, lined_up)
    assert note is not None and "tells auv1, auv2, auv3 from its mirror image" in note


def test_the_filters_on_the_planned_formation_for_shallow_targets_stay_efficient():
    # Before: the lined-up optimum, every filter on a mirror image (mean error 12.7 m, NEES 3.6e4
    # over 20 runs of 300 s; mission-sim montecarlo of this scenario).
    study = study_from_scenario(
        load_scenario(scenario_dir() / "paper-multi.toml"), runs=20, duration_s=300.0, seed=3
    )
    study = replace(study, noise=SHALLOW, depth_m=np.full(3, SHALLOW_DEPTH_M))
    result = optimize_formation(MULTI_STARTS, MULTI_TARGETS, SHALLOW_DEPTH_M, SHALLOW)
    stats = run_formation(study, Formation("planned", result.slots))
    assert stats.nees_bounds[0] < stats.nees < stats.nees_bounds[1]
    assert stats.rmse == pytest.approx(stats.crlb_rmse, rel=0.2)
