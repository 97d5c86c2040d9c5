"""The sweep file, its grid of cells, the axes' rules, the cells' seeds, and one cell's study."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w

from protocol.scenario import ScenarioError, read_toml
from protocol.scenarios import scenario_dir
from sim import sweep as sweep_module
from sim import sweep_plot
from sim.montecarlo import Formation, random_formations, run_formation, study_from_scenario
from sim.planner_call import planner_formation
from sim.sweep import (
    MIN_STUDY_VESSELS,
    StudyTable,
    apply_axes,
    cell_seed,
    load_sweep,
    marginals,
    run_cell,
)

SCENARIOS = scenario_dir()
MULTI = SCENARIOS / "paper-multi.toml"
STUDY = {"runs": 10, "duration": 20.0, "random_formations": 2, "seed": 7}


def write_sweep(tmp_path: Path, axes: dict[str, Any], **top: Any) -> Path:
    path = tmp_path / "sweep.toml"
    document = {"base": str(MULTI), "axes": axes, "study": STUDY, **top}
    path.write_text(tomli_w.dumps(document))
    return path


def problems(tmp_path: Path, axes: dict[str, Any], **top: Any) -> str:
    path = write_sweep(tmp_path, axes, **top)
    with pytest.raises(ScenarioError) as raised:
        load_sweep(path)
    text = str(raised.value)
    assert all(line.startswith(f"{path}: ") for line in text.splitlines())
    return text


def test_the_grid_is_the_product_of_the_axes_in_the_files_order(tmp_path: Path) -> None:
    sweep = load_sweep(
        write_sweep(
            tmp_path, {"noise.eta": [0.05, 0.1, 0.2], "planner.method": ["global", "paper"]}
        )
    )
    assert [cell.key for cell in sweep.cells] == [
        f'noise.eta={eta},planner.method="{method}"'
        for eta in (0.05, 0.1, 0.2)
        for method in ("global", "paper")
    ]
    for cell in sweep.cells:
        values = dict(cell.values)
        assert cell.scenario.noise.eta == values["noise.eta"]
        assert cell.scenario.planner.method == values["planner.method"]
        assert cell.seed == cell_seed(7, cell.key)
    assert len({cell.seed for cell in sweep.cells}) == 6
    assert sweep.study == StudyTable(**STUDY)


def test_a_cells_seed_and_scenario_do_not_depend_on_the_rest_of_the_grid(tmp_path: Path) -> None:
    small = load_sweep(write_sweep(tmp_path, {"noise.eta": [0.05, 0.1]}))
    (tmp_path / "larger").mkdir()
    larger = load_sweep(write_sweep(tmp_path / "larger", {"noise.eta": [0.2, 0.1, 0.05, 0.3]}))
    by_key = {cell.key: cell for cell in larger.cells}
    for cell in small.cells:
        assert by_key[cell.key].seed == cell.seed
        assert by_key[cell.key].scenario == cell.scenario
    assert small.fingerprint == larger.fingerprint  # values may be added and the file resumed
    other = load_sweep(write_sweep(tmp_path, {"noise.eta": [0.05]}, study={**STUDY, "seed": 8}))
    assert other.cells[0].seed != small.cells[0].seed
    assert other.fingerprint != small.fingerprint


def test_an_integer_on_a_float_key_is_the_cell_of_that_float(tmp_path: Path) -> None:
    """The scenario holds noise.gamma = 1 as 1.0: one cell, one key, one seed, one scenario."""
    (tmp_path / "int").mkdir()
    written_int = load_sweep(
        write_sweep(tmp_path / "int", {"noise.gamma": [1, 1.5], "targets.depth": [30]})
    )
    written_float = load_sweep(
        write_sweep(tmp_path, {"noise.gamma": [1.0, 1.5], "targets.depth": [30.0]})
    )
    assert [cell.key for cell in written_int.cells] == [
        "noise.gamma=1.0,targets.depth=30.0",
        "noise.gamma=1.5,targets.depth=30.0",
    ]
    assert written_int.cells == written_float.cells
    assert written_int.axes == written_float.axes
    assert [type(value) for axis in written_int.axes for value in axis.values] == [float] * 3


def test_keys_of_values_as_the_scenario_holds_them_are_as_written(tmp_path: Path) -> None:
    """Result files written before keys came from the validated values resume: same keys."""
    axes = {
        "noise.eta": [0.05],
        "planner.starts": [4],
        "planner.method": ["paper"],
        "planner.full_gaussian": [True],
        "vessels.count": [4],
    }
    (cell,) = load_sweep(write_sweep(tmp_path, axes)).cells
    assert cell.key == (
        'noise.eta=0.05,planner.starts=4,planner.method="paper",'
        "planner.full_gaussian=true,vessels.count=4"
    )
    assert cell.seed == cell_seed(7, cell.key)


def test_dotted_toml_keys_and_quoted_keys_are_the_same_axes(tmp_path: Path) -> None:
    quoted = tmp_path / "quoted.toml"
    quoted.write_text(f'base = "{MULTI}"\n[axes]\n"noise.eta" = [0.1]\n"vessels.count" = [4]\n')
    dotted = tmp_path / "dotted.toml"
    dotted.write_text(f'base = "{MULTI}"\n[axes]\nnoise.eta = [0.1]\nvessels.count = [4]\n')
    assert load_sweep(quoted).cells == load_sweep(dotted).cells


@pytest.mark.parametrize("first", ["dotted", "quoted"])
def test_an_axis_written_both_ways_is_refused_not_one_dropped(tmp_path: Path, first: str) -> None:
    lines = {"dotted": "noise.eta = [0.01, 0.02]", "quoted": '"noise.eta" = [0.03]'}
    second = "quoted" if first == "dotted" else "dotted"
    path = tmp_path / "sweep.toml"
    path.write_text(f'base = "{MULTI}"\n[axes]\n{lines[first]}\n{lines[second]}\n')
    with pytest.raises(ScenarioError) as raised:
        load_sweep(path)
    assert f"{path}: axes.noise.eta: given twice, as a dotted key and as a quoted one" in str(
        raised.value
    )


def test_the_base_is_relative_to_the_sweep_file(tmp_path: Path) -> None:
    (tmp_path / "scenario.toml").write_text(MULTI.read_text())
    (tmp_path / "sweeps").mkdir()
    path = tmp_path / "sweeps" / "sweep.toml"
    path.write_text('base = "../scenario.toml"\n[axes]\n"noise.eta" = [0.1]\n')
    assert load_sweep(path).base == tmp_path / "sweeps" / ".." / "scenario.toml"


def test_the_base_may_be_a_built_in_scenario(tmp_path: Path) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text('base = "paper-multi"\n[axes]\n"noise.eta" = [0.1]\n')
    sweep = load_sweep(path)
    assert sweep.base == MULTI
    (tmp_path / "paper-multi.toml").write_text(
        MULTI.read_text().replace("depth = 50.0", "depth = 40.0")
    )
    assert load_sweep(path).base == MULTI  # "paper-multi" names no file here: the built-in
    path.write_text('base = "paper-multi.toml"\n[axes]\n"noise.eta" = [0.1]\n')
    assert load_sweep(path).cells[0].scenario.targets[0].depth == 40.0  # a file beside it wins


def test_a_key_through_an_array_of_tables_sets_every_entry_and_tables_are_created() -> None:
    base = read_toml(MULTI)
    del base["planner"]
    data = apply_axes(base, (("targets.depth", 30), ("planner.method", "paper")))
    assert [target["depth"] for target in data["targets"]] == [30, 30, 30]
    assert data["planner"] == {"method": "paper"}
    assert all(target["depth"] == 50.0 for target in base["targets"])  # the base is not changed


def test_links_and_key_files_are_dropped_from_every_cell() -> None:
    base = read_toml(MULTI)
    base["vessels"][0].update(signing_key="keys/asv1.key", mavlink_zenoh=True)
    data = apply_axes(base, (("noise.eta", 0.1),))
    for vessel in data["vessels"]:
        assert not {"mavlink", "mavlink_zenoh", "signing_key"} & set(vessel)


def test_fewer_vessels_keeps_the_first_ones() -> None:
    base = read_toml(MULTI)
    data = apply_axes(base, (("vessels.count", 2),))
    assert data["vessels"] == [
        {k: v for k, v in vessel.items() if k != "mavlink"} for vessel in base["vessels"][:2]
    ]


def test_added_vessels_follow_the_documented_rule() -> None:
    """Copies of the last vessel, next free ids, on the fleet's mean circle in the widest gaps."""
    base = read_toml(MULTI)
    base["vessels"][-1]["max_speed"] = 1.5
    data = apply_axes(base, (("vessels.count", 6), ("vessels.max_speed", 3.0)))
    vessels = data["vessels"]
    assert [v["id"] for v in vessels] == ["asv1", "asv2", "asv3", "asv4", "asv5", "asv6"]
    assert [v["sysid"] for v in vessels] == [1, 2, 3, 4, 5, 6]
    assert all(v["max_speed"] == 3.0 for v in vessels)  # other vessels.* axes reach them too
    starts = np.array([[v["east"], v["north"]] for v in base["vessels"]])
    centre = starts.mean(axis=0)
    radius = np.mean(np.linalg.norm(starts - centre, axis=1))
    added = np.array([[v["east"], v["north"]] for v in vessels[3:]])
    np.testing.assert_allclose(np.linalg.norm(added - centre, axis=1), radius)
    # The base's bearings from the centroid are about 170, -90 and 10 degrees: the widest gap,
    # 10 to 170, gets the first added vessel at 90 degrees (due north of the centroid).
    np.testing.assert_allclose(added[0], centre + np.array([0.0, radius]), atol=1e-9)
    bearings = np.sort(np.arctan2(*(np.vstack([starts, added]) - centre).T[::-1]))
    gaps = np.diff(np.append(bearings, bearings[0] + 2 * np.pi))
    assert gaps.min() > np.radians(35)  # spread out: nobody starts on top of another


def test_added_vessels_validate_as_a_scenario(tmp_path: Path) -> None:
    sweep = load_sweep(write_sweep(tmp_path, {"vessels.count": [3, 10]}))
    assert [len(cell.scenario.vessels) for cell in sweep.cells] == [3, 10]


@pytest.mark.parametrize(
    ("axes", "expected"),
    [
        (
            {"noise.etta": [0.1]},
            "cell (noise.etta=0.1): noise.etta: unknown key",
        ),
        (
            {"noise.eta": [0.05, -1.0]},
            "cell (noise.eta=-1.0): noise.eta: Input should be greater than or equal to 0",
        ),
        (
            {"targets.depth": [50, -5], "noise.gamma": [1.0, 1.5]},
            "cell (targets.depth=-5.0, noise.gamma=1.0) and 1 more cells: targets[0].depth: "
            "Input should be greater than 0",
        ),
        (
            # named as a valid cell of the same values is: noise.gamma = 1 is the cell 1.0
            {"noise.eta": [-0.1], "noise.gamma": [1]},
            "cell (noise.eta=-0.1, noise.gamma=1.0): noise.eta: "
            "Input should be greater than or equal to 0",
        ),
        (
            {"planner.method": ["global", "newton"]},
            "cell (planner.method=\"newton\"): planner.method: Input should be 'global' or 'paper'",
        ),
        (
            {"vessels.count": [2, 3]},
            f"cell (vessels.count=2): vessels.count: the Monte Carlo study needs at least "
            f"{MIN_STUDY_VESSELS} vessels",
        ),
        (
            {"sim.ping_interval": [1.0, 25.0]},
            "cell (sim.ping_interval=25.0): study: duration must cover at least 2 ping rounds",
        ),
        (
            {"noise.eta.deep": [1.0]},
            "cell (noise.eta.deep=1.0): noise.eta.deep: noise.eta.deep goes through a value",
        ),
    ],
    ids=[
        "unknown-key",
        "negative",
        "grouped",
        "integer-on-float",
        "bad-method",
        "two-vessels",
        "short",
        "not-a-table",
    ],
)
def test_a_bad_cell_is_named_with_the_scenarios_message(
    tmp_path: Path, axes: dict[str, Any], expected: str
) -> None:
    assert expected in problems(tmp_path, axes)


@pytest.mark.parametrize(
    ("document", "expected"),
    [
        ({"axes": {"noise.eta": [0.1, 0.1]}}, "axes.noise.eta[1]: duplicate value 0.1"),
        ({"axes": {"noise.eta": [0.1, "x"]}}, "axes.noise.eta: the values of an axis are all"),
        ({"axes": {"noise.eta": [0.1, [1, 2]]}}, "axes.noise.eta[1]: a value is a number, a"),
        ({"axes": {"noise.eta": [math.inf]}}, "axes.noise.eta[0]: Input should be a finite number"),
        ({"axes": {"vessels.count": [3.5]}}, "axes.vessels.count: a vessel count is an integer"),
        ({"axes": {"sim.dropout": [0.1]}}, "axes.sim.dropout: the Monte Carlo study does not read"),
        ({"axes": {"eta": [0.1]}}, "axes.eta: an axis is a dotted scenario key"),
        ({"axes": {"noise.eta": []}}, "axes.noise.eta: List should have at least 1 item"),
        ({"axes": {}}, "axes: Dictionary should have at least 1 item"),
        ({"axes": {"noise.eta": [0.1]}, "study": {"runs": 0}}, "study.runs: Input should be"),
        ({"axes": {"noise.eta": [0.1]}, "stduy": {}}, "stduy: unknown key"),
    ],
    ids=[
        "duplicate",
        "mixed",
        "a-list",
        "infinite",
        "fractional-count",
        "not-read",
        "not-dotted",
        "empty",
        "no-axes",
        "runs",
        "typo",
    ],
)
def test_a_bad_sweep_file_names_the_key(
    tmp_path: Path, document: dict[str, Any], expected: str
) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(tomli_w.dumps({"base": str(MULTI), **document}))
    with pytest.raises(ScenarioError, match=None) as raised:
        load_sweep(path)
    assert f"{path}: {expected}" in str(raised.value)


def test_a_bad_base_is_named_by_its_own_file(tmp_path: Path) -> None:
    base = tmp_path / "base.toml"
    base.write_text(MULTI.read_text().replace("depth = 50.0", "depth = -5.0", 1))
    path = tmp_path / "sweep.toml"
    path.write_text(tomli_w.dumps({"base": "base.toml", "axes": {"noise.eta": [0.1]}}))
    with pytest.raises(ScenarioError, match=r"base\.toml: targets\[0\]\.depth"):
        load_sweep(path)
    path.write_text(tomli_w.dumps({"base": "nowhere.toml", "axes": {"noise.eta": [0.1]}}))
    with pytest.raises(ScenarioError, match=r"sweep\.toml: base: no such file .*nowhere\.toml"):
        load_sweep(path)


def test_many_bad_cells_are_listed_up_to_a_limit(tmp_path: Path) -> None:
    text = problems(tmp_path, {"sim.ping_interval": [float(k) for k in range(21, 51)]})
    lines = text.splitlines()
    assert len(lines) == sweep_module.MAX_PROBLEMS + 1
    assert lines[-1].endswith("cells: 10 more problems not listed")


@pytest.fixture(scope="module")
def fast_base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The paper's example with a quick planner (2 starts, 1 hop): the cells stay small."""
    data = read_toml(MULTI)
    data["planner"].update(starts=2, hops=1)
    path = tmp_path_factory.mktemp("base") / "fast.toml"
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.io
def test_a_cell_runs_the_study_of_its_own_scenario(tmp_path: Path, fast_base: Path) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(
        tomli_w.dumps({"base": str(fast_base), "axes": {"noise.eta": [0.1]}, "study": STUDY})
    )
    sweep = load_sweep(path)
    cell = sweep.cells[0]
    result = run_cell(cell, sweep.study)
    assert result.ok, result.error
    assert result.key == cell.key and result.seed == cell.seed
    assert 0.0 < result.planner_s < result.elapsed_s

    # The same study by hand: the planner's formation for the cell's scenario, then random ones.
    scenario_file = tmp_path / "cell.toml"
    scenario_file.write_text(tomli_w.dumps(cell.scenario.model_dump(exclude_none=True)))
    study = study_from_scenario(cell.scenario, runs=10, duration_s=20.0, seed=cell.seed)
    planned = run_formation(study, Formation("planned", planner_formation(scenario_file)))
    randoms = [
        run_formation(study, formation)
        for formation in random_formations(
            2, 3, study, area=cell.scenario.area_polygon, rng=study.generator("formations")
        )
    ]
    metrics = result.metrics
    assert metrics["planned_objective"] == planned.objective
    assert metrics["planned_mean_error"] == planned.mean_error
    assert metrics["planned_crlb_rmse"] == planned.crlb_rmse
    assert (metrics["planned_nees_low"], metrics["planned_nees_high"]) == planned.nees_bounds
    assert metrics["random_mean_error"] == pytest.approx(np.mean([s.mean_error for s in randoms]))
    assert metrics["random_count"] == 2
    assert metrics["planned_beats"] == sum(s.mean_error > planned.mean_error for s in randoms)
    assert set(metrics) == set(sweep_module.METRICS)


def test_a_failing_cell_is_returned_with_its_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def planner_fails(_path: Path) -> np.ndarray:
        time.sleep(0.05)  # the planner ran a while before it failed
        raise RuntimeError("`mission-planner plan` failed (exit 1): no feasible formation\nat all")

    monkeypatch.setattr(sweep_module, "planner_formation", planner_fails)
    sweep = load_sweep(write_sweep(tmp_path, {"noise.eta": [0.1]}))
    result = run_cell(sweep.cells[0], sweep.study)
    assert not result.ok
    assert result.error == "`mission-planner plan` failed (exit 1): no feasible formation; at all"
    assert result.metrics == {}
    assert 0.05 <= result.planner_s <= result.elapsed_s


def test_marginals_average_each_value_over_the_other_axes(tmp_path: Path) -> None:
    sweep = load_sweep(write_sweep(tmp_path, {"noise.eta": [0.05, 0.1], "noise.gamma": [1.0, 1.5]}))
    rows = []
    for index, cell in enumerate(sweep.cells):
        values = dict(cell.values)
        rows.append(
            {
                "cell": cell.key,
                **values,
                "status": "failed" if index == 3 else "done",
                "planned_mean_error": 10 * values["noise.eta"] + values["noise.gamma"],
                "random_mean_error": 2.0,
            }
        )
    by_value = {(m.axis, m.value): m for m in marginals(sweep, rows)}
    eta = by_value[("noise.eta", 0.05)]
    assert (eta.cells, eta.planned_mean_error) == (2, pytest.approx(1.75))
    assert eta.error_ratio == pytest.approx(1.75 / 2.0)
    gamma = by_value[("noise.gamma", 1.5)]  # its 0.1 cell failed: one cell left
    assert (gamma.cells, gamma.planned_mean_error) == (1, pytest.approx(2.0))
    assert by_value[("noise.eta", 0.1)].random_mean_error == 2.0
    assert not math.isnan(by_value[("noise.gamma", 1.0)].planned_mean_error)


def test_an_axis_averaged_over_many_slices_has_a_band_per_metric_and_a_log_scale_for_them(
    tmp_path: Path,
) -> None:
    # 8 combinations of the other axes (over MAX_SLICES): one mean curve and band per metric.
    # The means span less than a decade, the bands far more (one cell far off, as at 30 m
    # depth): on a linear scale the lower band was a line at 0.
    sweep = load_sweep(
        write_sweep(
            tmp_path,
            {
                "noise.eta": [0.02, 0.1],
                "noise.gamma": [0.5, 1.5],
                "planner.full_gaussian": [True, False],
                "targets.depth": [30.0, 80.0],
            },
        )
    )
    rows = []
    for index, cell in enumerate(sweep.cells):
        far = index % 8 == 0
        rows.append(
            {
                "cell": cell.key,
                "status": "done",
                **dict(cell.values),
                "planned_mean_error": 3.0 if far else 0.05,
                "random_mean_error": 14.0 if far else 0.2,
                "random_median_error": 10.0 if far else 0.15,
                "planned_rmse": 0.1,
                "planned_crlb_rmse": 0.1,
                "planned_nees": 2.0,
                "planned_nees_low": 1.5,
                "planned_nees_high": 2.5,
                "_ratio": (3.0 / 14.0) if far else 0.25,
            }
        )
    figure = sweep_plot._axis_figure(sweep, sweep.axes[0], rows)
    errors = figure.axes[0]
    assert errors.get_yscale() == "log"
    bands = [band.get_facecolor()[0][:3] for band in errors.collections]
    assert len(bands) == 3 and len({tuple(colour) for colour in bands}) == 3
