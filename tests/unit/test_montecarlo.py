"""The Monte Carlo study's core: the posterior CRLB, F, random formations, and the filter's scores."""

from __future__ import annotations

from dataclasses import astuple, fields, replace

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from protocol.noise import NoiseModel, range_std
from protocol.scenario import ScenarioError, load_scenario, parse_scenario
from protocol.scenarios import scenario_dir
from sim import montecarlo
from sim.montecarlo import (
    BLOCK_RUNS,
    Formation,
    FormationStats,
    Study,
    _chunks,
    chi2_bounds,
    evaluation_function,
    optimal_radius,
    posterior_crlb,
    random_formations,
    run_formation,
    run_formations,
    study_from_scenario,
)

SCENARIOS = scenario_dir()
TABLE_2 = np.array([[-2.18, -67.65], [50.46, 34.82], [52.13, -33.19]])
SKEWED = np.array([[-120.0, 40.0], [-60.0, 110.0], [90.0, -130.0], [20.0, 20.0]])


def paper_study(**changes: object) -> Study:
    study = study_from_scenario(
        load_scenario(SCENARIOS / "paper-multi.toml"), runs=100, duration_s=300.0, seed=3
    )
    return replace(study, **changes)


def round_information(
    vessels: np.ndarray, study: Study, taper: dict[tuple[int, int], float] | None = None
) -> np.ndarray:
    """FIM_j of one range per vessel, written out pair by pair (docs/math.md, "The per-target FIM"),
    the pair (vessel i, target j)'s information multiplied by ``taper[i, j]`` where given."""
    information = np.zeros((len(study.target_ids), 2, 2))
    for j, (target, depth) in enumerate(zip(study.targets_en, study.depth_m, strict=True)):
        for i, vessel in enumerate(vessels):
            r = np.sqrt(np.sum((target - vessel) ** 2) + depth**2)
            g = (target - vessel) / r
            weight = 1.0 if taper is None else taper.get((i, j), 1.0)
            information[j] += weight * np.outer(g, g) / range_std(r, study.noise) ** 2
    return information


@pytest.mark.parametrize("vessels", [TABLE_2, SKEWED], ids=["table-2", "skewed-4"])
def test_crlb_of_a_static_target_without_process_noise_is_the_one_round_bound_over_the_rounds(
    vessels: np.ndarray,
) -> None:
    study = paper_study(process_noise=0.0, initial_velocity_std=0.0, duration_s=50.0)
    bound = posterior_crlb(study, vessels)
    one_round = np.linalg.inv(round_information(vessels, study))
    rounds = np.arange(1, 51)[:, None]
    expected = np.sqrt((one_round[:, 0, 0] + one_round[:, 1, 1])[None, :] / rounds)
    np.testing.assert_allclose(bound, expected, rtol=1e-10)


def test_crlb_with_an_unknown_constant_velocity_is_the_straight_line_fit_bound() -> None:
    """q = 0: rounds at times t_n inform [position at t_k, velocity] through H_n = [G, (t_n - t_k) G],
    so J = [[sum 1, sum tau], [sum tau, sum tau^2]] (x) FIM + blockdiag(0, I / v0^2)."""
    velocity_std = 0.3
    study = paper_study(process_noise=0.0, initial_velocity_std=velocity_std, duration_s=80.0)
    bound = posterior_crlb(study, TABLE_2)
    information = round_information(TABLE_2, study)
    for k in (0, 9, 79):
        tau = study.times_s[: k + 1] - study.times_s[k]
        moments = np.array([[len(tau), tau.sum()], [tau.sum(), np.sum(tau * tau)]])
        for j in range(3):
            J = np.kron(moments, information[j])
            J[2:, 2:] += np.eye(2) / velocity_std**2
            crlb = np.linalg.inv(J)
            assert bound[k, j] == pytest.approx(np.sqrt(crlb[0, 0] + crlb[1, 1]), rel=1e-9)


def test_process_noise_raises_the_bound() -> None:
    still = posterior_crlb(paper_study(process_noise=0.0), TABLE_2)
    moving = posterior_crlb(paper_study(process_noise=1e-4), TABLE_2)
    np.testing.assert_allclose(moving[0], still[0], rtol=1e-12)
    assert np.all(moving[1:] > still[1:])


def test_evaluation_function_of_table_2_is_the_papers() -> None:
    study = paper_study()
    objective = evaluation_function(TABLE_2, study.targets_en, study.depth_m, study.noise)
    assert objective == pytest.approx(7.293, abs=1e-3)  # the paper's Table 2 (README)
    by_pair = float(np.sum(np.log(np.linalg.det(round_information(TABLE_2, study)))))
    assert objective == pytest.approx(by_pair, rel=1e-12)
    weighted = evaluation_function(
        TABLE_2, study.targets_en, study.depth_m, study.noise, weights=np.array([2.0, 1.0, 1.0])
    )
    first = np.log(np.linalg.det(round_information(TABLE_2, study)[0]))
    assert weighted == pytest.approx(objective + first, rel=1e-12)


def test_f_fades_a_range_over_the_last_5_percent_of_the_modem_range_as_the_planners() -> None:
    """docs/math.md, "Modem range": tau = 3u^2 - 2u^3, u = (R - r) / (0.05 R); a range of
    0.975 R (u = 1/2) carries half its information, one beyond R none, one within 0.95 R all."""
    study = paper_study()
    max_range = 120.0
    # 117 m (0.975 R) from auv1, 145 and 146 m from auv2 and auv3; Table 2 is 68-106 m away
    halfway = study.targets_en[0] - [np.sqrt((0.975 * max_range) ** 2 - 50.0**2), 0.0]
    vessels = np.vstack([TABLE_2, halfway])
    objective = evaluation_function(
        vessels, study.targets_en, study.depth_m, study.noise, max_range_m=max_range
    )
    taper = {(3, 0): 0.5, (3, 1): 0.0, (3, 2): 0.0}
    expected = float(np.sum(np.log(np.linalg.det(round_information(vessels, study, taper)))))
    assert objective == pytest.approx(expected, rel=1e-12)
    unlimited = evaluation_function(vessels, study.targets_en, study.depth_m, study.noise)
    assert unlimited - objective > 0.1  # the fourth vessel's information, most of it gone


def test_optimal_radius_at_the_papers_depth() -> None:
    assert optimal_radius(50.0, NoiseModel(0.1, 0.05, 1.0)) == pytest.approx(56.25, abs=0.01)


def test_random_formations_are_uniform_inside_the_area_and_repeatable() -> None:
    study = paper_study()
    area = Polygon([(-100.0, -100.0), (120.0, -80.0), (0.0, 140.0)])
    drawn = random_formations(200, 3, study, area=area, rng=np.random.default_rng(5))
    assert [f.name for f in drawn[:3]] == ["random-1", "random-2", "random-3"]
    points = np.concatenate([f.vessels_en for f in drawn])
    assert all(area.contains(Point(p)) for p in points)
    # uniform: the centroid of the draws is the area's centroid (600 points, std ~ 2.6 m per axis)
    centroid = np.array(area.centroid.coords[0])
    np.testing.assert_allclose(points.mean(axis=0), centroid, atol=10.0)
    again = random_formations(200, 3, study, area=area, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(again[7].vessels_en, drawn[7].vessels_en)


def test_random_formations_without_an_area_leave_room_for_the_optimal_radius() -> None:
    study = paper_study()
    points = np.concatenate(
        [
            f.vessels_en
            for f in random_formations(300, 3, study, area=None, rng=np.random.default_rng(6))
        ]
    )
    # targets span east -20..10 and north -20..25: a square of half side 22.5 + 56.25 m
    centre, half = np.array([-5.0, 2.5]), 22.5 + optimal_radius(50.0, study.noise)
    assert np.all(np.abs(points - centre) <= half)
    assert np.all(np.abs(points - centre).max(axis=0) > 0.95 * half)


def test_random_formations_under_a_modem_range_fix_every_target() -> None:
    """paper-multi's area, 300 m square, under 120 m: most draws leave a target heard by fewer
    than 3 vessels (19 of the 20 the study drew at seed 0 did, before this rule); those are
    drawn again, and a range no draw can meet is said."""
    study = paper_study(max_range_m=120.0)
    area = Polygon([(-150.0, -150.0), (150.0, -150.0), (150.0, 150.0), (-150.0, 150.0)])
    for formation in random_formations(20, 3, study, area=area, rng=np.random.default_rng(1)):
        offset = study.targets_en[None] - formation.vessels_en[:, None]
        slant = np.sqrt(np.sum(offset * offset, axis=-1) + study.depth_m**2)
        assert np.all(slant <= 120.0)  # three vessels: every one hears every target
    with pytest.raises(ValueError, match="only 0 fix every target within max_range 60 m"):
        random_formations(
            1, 3, paper_study(max_range_m=60.0), area=area, rng=np.random.default_rng(1)
        )


def test_a_formation_on_one_line_is_refused() -> None:
    with pytest.raises(ValueError, match="not all on one line"):
        Formation("line", np.array([[0.0, 0.0], [10.0, 10.0], [20.0, 20.0]]))


@pytest.mark.parametrize("vessels", [TABLE_2, SKEWED], ids=["table-2", "skewed-4"])
def test_the_filter_is_consistent_and_efficient_on_static_targets(vessels: np.ndarray) -> None:
    stats = run_formation(paper_study(), Formation("f", vessels))
    assert stats.nees_bounds == chi2_bounds(100 * 3, 2)
    assert stats.nees_bounds[0] < stats.nees < stats.nees_bounds[1]
    assert stats.nis_bounds[0] < stats.nis < stats.nis_bounds[1]
    for target in stats.per_target:
        assert target.nees_bounds[0] < target.nees < target.nees_bounds[1]
        assert target.rmse == pytest.approx(target.crlb_rmse, rel=0.2)
        assert target.rejected_fraction < 0.01
    assert stats.run_mean_error.shape == (100, 3)
    assert stats.rmse_t.shape == stats.crlb_t.shape == (300, 3)


def test_the_filter_tracks_targets_at_constant_velocity() -> None:
    velocities = np.array([[0.2, 0.0], [0.0, -0.1], [0.15, 0.15]])
    stats = run_formation(paper_study(velocities_en=velocities), Formation("f", TABLE_2))
    assert stats.nees_bounds[0] < stats.nees < stats.nees_bounds[1]
    assert stats.rmse == pytest.approx(stats.crlb_rmse, rel=0.2)


def test_a_seed_gives_the_same_study_and_formations_share_their_noise() -> None:
    study = paper_study(runs=20, duration_s=20.0)
    first = run_formation(study, Formation("a", TABLE_2))
    again = run_formation(study, Formation("b", TABLE_2))
    np.testing.assert_array_equal(first.run_mean_error, again.run_mean_error)
    other_seed = run_formation(replace(study, seed=4), Formation("a", TABLE_2))
    assert not np.array_equal(first.run_mean_error, other_seed.run_mean_error)


def test_waypoint_targets_are_refused_naming_the_key() -> None:
    data = {
        "datum": {"lat": 47.0, "lon": 8.0},
        "targets": [
            {"id": "auv1", "east": 0.0, "north": 0.0, "depth": 50.0},
            {
                "id": "auv2",
                "east": 0.0,
                "north": 0.0,
                "depth": 50.0,
                "waypoints": [[0.0, 0.0]],
                "speed": 1.0,
            },
        ],
        "vessels": [
            {"id": f"asv{i}", "sysid": i, "east": 10.0 * i, "north": 0.0} for i in (1, 2, 3)
        ],
    }
    with pytest.raises(ScenarioError, match=r"x\.toml: targets\[1\]\.waypoints: target 'auv2'"):
        study_from_scenario(parse_scenario(data), runs=2, duration_s=10.0, seed=0, source="x.toml")


def test_a_study_needs_two_ping_rounds() -> None:
    with pytest.raises(ValueError, match="at least 2 ping rounds"):
        paper_study(duration_s=1.0)


@pytest.mark.parametrize("duration_s", [1e12, 1e6 + 2.0, float("nan")])
def test_a_study_of_more_ping_rounds_than_the_limit_is_refused_before_any_array(
    duration_s: float,
) -> None:
    # 1e12 s would be a 7 TiB array of ping times, and its per-round sums more.
    with pytest.raises(ValueError, match="a study runs at most 1,000,000"):
        paper_study(duration_s=duration_s)


def test_a_study_of_exactly_the_limit_has_that_many_rounds() -> None:
    assert len(paper_study(duration_s=1e6).times_s) == 1_000_000


def assert_same_stats(first: FormationStats, second: FormationStats) -> None:
    """Every number of two studies bit for bit (NaN where NaN), the time they took aside."""
    for field in fields(FormationStats):
        if field.name == "elapsed_s":
            continue
        a, b = getattr(first, field.name), getattr(second, field.name)
        if field.name == "per_target":
            for one, other in zip(a, b, strict=True):
                assert one.id == other.id
                numbers = [np.hstack(astuple(t)[1:]) for t in (one, other)]
                assert np.array_equal(*numbers, equal_nan=True), (one, other)
        elif isinstance(a, str):
            assert a == b
        else:
            assert np.array_equal(a, b, equal_nan=True), field.name


def moving_study() -> Study:
    """Moving targets, a range-dependent noise with gamma != 1 and a run count that is not a
    multiple of BLOCK_RUNS, so that nothing about the cut is special."""
    return paper_study(
        runs=3 * BLOCK_RUNS + 5,
        duration_s=120.0,
        velocities_en=np.array([[0.5, 0.0], [0.0, -1.0], [1.2, 0.4]]),
        noise=NoiseModel(0.1, 0.02, 1.3),
        process_noise=1e-3,
    )


@pytest.mark.io
@pytest.mark.parametrize(
    ("workers", "max_range_m"),
    [(2, None), (3, None), (2, 110.0), (3, 150.0)],
    ids=["2", "3", "2-ranged-110", "3-ranged-150"],
)
def test_the_same_seed_gives_bit_identical_results_on_one_process_and_on_several(
    workers: int, max_range_m: float | None
) -> None:
    # ranged: the targets leave the range of some vessels during the runs; at 110 m the skewed
    # formation fixes none of them, at 150 m all
    study = replace(moving_study(), max_range_m=max_range_m)
    formations = [Formation("table-2", TABLE_2), Formation("skewed", SKEWED)]
    alone = run_formations(study, formations, workers=1)
    shared = run_formations(study, formations, workers=workers)
    for one, other in zip(alone, shared, strict=True):
        assert_same_stats(one, other)
    assert alone[0].mean_error != alone[1].mean_error  # two formations, not one twice


def test_a_runs_noise_does_not_depend_on_how_many_runs_there_are() -> None:
    study = moving_study()
    fewer = run_formation(replace(study, runs=BLOCK_RUNS + 3), Formation("f", TABLE_2))
    more = run_formation(study, Formation("f", TABLE_2))
    np.testing.assert_array_equal(fewer.run_mean_error, more.run_mean_error[: BLOCK_RUNS + 3])


def test_the_chunks_cover_every_run_once_in_whole_blocks() -> None:
    for runs, count in [(200, 2), (29, 3), (5, 2), (64, 7)]:
        chunks = _chunks(runs, count)
        assert [run for chunk in chunks for run in chunk] == list(range(runs))
        assert all(chunk.start % BLOCK_RUNS == 0 for chunk in chunks)
        assert len(chunks) == min(count, -(-runs // BLOCK_RUNS))


def test_a_bad_worker_count_is_refused() -> None:
    with pytest.raises(ValueError, match="workers must be >= 1, or -1 for every core, got 0"):
        run_formation(paper_study(runs=2, duration_s=2.0), Formation("f", TABLE_2), workers=0)


def assert_close_stats(first: FormationStats, second: FormationStats) -> None:
    """Every number of two studies to rounding (NaN where NaN), but the vessels and the time."""
    for field in fields(FormationStats):
        if field.name in ("name", "vessels_en", "elapsed_s"):
            continue
        a, b = getattr(first, field.name), getattr(second, field.name)
        if field.name == "per_target":
            for one, other in zip(a, b, strict=True):
                numbers = [np.hstack(astuple(t)[1:]).astype(float) for t in (one, other)]
                np.testing.assert_allclose(*numbers, rtol=1e-12, atol=1e-15, err_msg=one.id)
        else:
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15, err_msg=field.name)


FAR = np.array([[140.0, -140.0]])  # 206-219 m from every target of paper-multi


def test_a_vessel_out_of_modem_range_contributes_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    """The tester's case: Table 2 (68-106 m from the targets) and a fourth vessel 206-219 m from
    them, under a 120 m modem range, is Table 2 alone: the filters, the CRLB, F."""
    study = paper_study(runs=2 * BLOCK_RUNS + 3, duration_s=80.0, max_range_m=120.0)
    with_far = run_formation(study, Formation("far", np.vstack([TABLE_2, FAR])))
    assert [target.heard_by for target in with_far.per_target] == [3, 3, 3]
    # Table 2 alone, its ranges drawn with the noise its vessels had beside the fourth
    blocks = montecarlo._noise_blocks
    monkeypatch.setattr(
        montecarlo, "_noise_blocks", lambda s, n, runs: (b[:, :3] for b in blocks(s, 4, runs))
    )
    alone = run_formation(study, Formation("table-2", TABLE_2))
    assert alone.objective == pytest.approx(7.2929, abs=1e-4)  # the paper's Table 2 F
    assert_close_stats(with_far, alone)
    assert np.isfinite(alone.mean_error) and np.isfinite(alone.crlb_rmse)


def test_a_moving_target_that_leaves_a_vessels_range_loses_its_ranges_from_then() -> None:
    """auv1 at 0.5 m/s east leaves a fourth vessel (-90, -20) 120 m behind it at t = 79 s: the
    bound is the unlimited one until then and above it after; the filter takes no range from
    that vessel, refuses none, and stays consistent and efficient."""
    velocities = np.array([[0.5, 0.0], [0.0, 0.0], [0.0, 0.0]])
    study = paper_study(runs=50, duration_s=200.0, velocities_en=velocities, max_range_m=120.0)
    vessels = np.vstack([TABLE_2, [[-90.0, -20.0]]])
    stats = run_formation(study, Formation("f", vessels))
    unlimited = posterior_crlb(replace(study, max_range_m=None), vessels)
    leaves = int(np.argmax(np.hypot(70.0 + 0.5 * study.times_s, 50.0) > 120.0))
    assert leaves == 79
    np.testing.assert_allclose(stats.crlb_t[:leaves], unlimited[:leaves], rtol=1e-12)
    assert np.all(stats.crlb_t[leaves:, 0] > unlimited[leaves:, 0])
    assert stats.crlb_t[-1, 0] > 1.1 * unlimited[-1, 0]  # 0.124 m against 0.110 m
    np.testing.assert_allclose(stats.crlb_t[:, 1:], unlimited[:, 1:], rtol=1e-12)
    auv1 = stats.per_target[0]
    assert auv1.heard_by == 4
    assert auv1.rejected_fraction < 0.01  # the ranges not heard are not counted as refused
    assert auv1.nis_bounds[0] < auv1.nis < auv1.nis_bounds[1]
    assert auv1.nees_bounds[0] < auv1.nees < auv1.nees_bounds[1]
    assert auv1.rmse == pytest.approx(auv1.crlb_rmse, rel=0.2)


def test_a_target_heard_by_two_vessels_never_starts_and_the_others_are_tracked_as_before() -> None:
    """Table 2 under a 100 m modem range: auv1 and auv3 are 102 and 106 m from one vessel each
    (heard by 2), auv2 is 68-81 m from all three: auv2's filters are what they are without the
    range limit, bit for bit; auv1's and auv3's never start and have no bound."""
    study = paper_study(runs=BLOCK_RUNS + 5, duration_s=60.0)
    limited = run_formation(replace(study, max_range_m=100.0), Formation("f", TABLE_2))
    unlimited = run_formation(study, Formation("f", TABLE_2))
    assert [target.heard_by for target in limited.per_target] == [2, 3, 2]
    for j in (0, 2):
        target = limited.per_target[j]
        undefined = (target.mean_error, target.rmse, target.crlb_rmse, target.nees, target.nis)
        assert np.isnan(undefined).all() and np.isnan(target.start_s_max)
        assert np.isnan(limited.crlb_t[:, j]).all()
    assert np.isnan(limited.mean_error) and np.isnan(limited.sum_error)
    assert astuple(limited.per_target[1]) == astuple(unlimited.per_target[1])
    np.testing.assert_array_equal(limited.rmse_t[:, 1], unlimited.rmse_t[:, 1])
    # two vessels fix no target, but inform it: F is finite (the planner's too)
    assert np.isfinite(limited.objective)
