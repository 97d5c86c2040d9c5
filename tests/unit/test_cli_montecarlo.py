"""`mission-sim montecarlo`: --json, the table, --plot, the planner's formations, and bad inputs."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from protocol.scenarios import scenario_dir
from sim.cli import app

SCENARIOS = scenario_dir()
MULTI = SCENARIOS / "paper-multi.toml"
TABLE_2 = [[-2.18, -67.65], [50.46, 34.82], [52.13, -33.19]]
FORMATION_KEYS = {
    "name",
    "objective",
    "mean_error",
    "sum_error",
    "rmse",
    "crlb_rmse",
    "nees",
    "nees_bounds",
}
TARGET_KEYS = {"id", "mean_error", "rmse", "crlb_rmse", "nees", "nees_bounds", "nis", "nis_bounds"}


def invoke(*arguments: object):
    return CliRunner().invoke(app, ["montecarlo", *map(str, arguments)])


@pytest.fixture
def formations_file(tmp_path: Path) -> Path:
    path = tmp_path / "formations.json"
    slots = [{"east": east, "north": north} for east, north in TABLE_2]
    skewed = [{"vessel": "asv1", "east": -90.0, "north": 60.0}, *slots[1:]]
    path.write_text(
        json.dumps([{"name": "table-2", "slots": slots}, {"name": "skewed", "slots": skewed}])
    )
    return path


def test_json_is_one_object_with_the_documented_fields(formations_file: Path) -> None:
    result = invoke(
        MULTI,
        "--formations",
        formations_file,
        "--runs",
        20,
        "--duration",
        30,
        "--random-formations",
        2,
        "--json",
        "--workers",
        1,
    )
    assert result.exit_code == 0, result.stderr
    document = json.loads(result.stdout)
    assert {"runs", "duration", "formations", "elapsed_s"} <= set(document)
    assert (document["runs"], document["duration"]) == (20, 30.0)
    names = [formation["name"] for formation in document["formations"]]
    assert names == ["table-2", "skewed", "random-1", "random-2"]
    for formation in document["formations"]:
        assert set(formation) >= FORMATION_KEYS
        low, high = formation["nees_bounds"]
        assert low < 2.0 < high
        assert [target["id"] for target in formation["per_target"]] == ["auv1", "auv2", "auv3"]
        for target in formation["per_target"]:
            assert set(target) >= TARGET_KEYS
            assert 0.0 < target["crlb_rmse"] < target["mean_error"]
        # The paper's headline measure: each target's time-averaged error, summed over targets.
        per_target = [target["mean_error"] for target in formation["per_target"]]
        assert formation["sum_error"] == pytest.approx(sum(per_target), rel=1e-12)
    assert document["formations"][0]["objective"] == pytest.approx(7.2929, abs=1e-4)
    assert "comparison" not in document  # no "optimal" formation to compare


def test_table_names_every_formation(
    formations_file: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("COLUMNS", raising=False)  # as in a pipe, where nothing sets it
    result = invoke(
        MULTI,
        "--formations",
        formations_file,
        "--runs",
        10,
        "--duration",
        10,
        "--random-formations",
        1,
        "--workers",
        1,
    )
    assert result.exit_code == 0, result.stderr
    for text in ("Monte Carlo EKF study", "table-2", "skewed", "random-1", "summed", "NEES"):
        assert text in result.stdout
    # in a pipe (or a log) every number whole: rich's 80 columns cut them to "0.27…"
    assert "…" not in result.stdout
    rows = [line for line in result.stdout.splitlines() if line.startswith("│ table-2")]
    assert len(rows) == 1 and len(re.findall(r"\d+\.\d{3,4}\b", rows[0])) == 8


def test_plot_writes_a_png(tmp_path: Path, formations_file: Path) -> None:
    png = tmp_path / "study.png"
    result = invoke(
        MULTI,
        "--formations",
        formations_file,
        "--runs",
        10,
        "--duration",
        20,
        "--random-formations",
        3,
        "--plot",
        png,
        "--workers",
        1,
    )
    assert result.exit_code == 0, result.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 50_000
    assert result.stdout.endswith(f"wrote {png}\n")


def test_a_plot_name_it_cannot_write_is_refused_before_the_study(tmp_path: Path) -> None:
    result = invoke(MULTI, "--runs", 10, "--duration", 20, "--plot", tmp_path / "study.txt")
    assert result.exit_code == 2
    assert "'.txt' is no figure format matplotlib writes" in " ".join(
        result.output.replace("│", " ").split()
    )
    assert "Monte Carlo EKF study" not in result.output  # nothing ran


def planner_objective(method: str) -> float:
    command = [
        sys.executable,
        "-m",
        "mission_planner",
        "plan",
        str(MULTI),
        "--method",
        method,
        "--json",
    ]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, check=True)
    return json.loads(done.stdout)["objective"]


@pytest.mark.io
def test_the_planners_formations_through_the_study() -> None:
    """The issue's "must show" on the paper's example, at its full size: 200 runs of 1000 s."""
    result = invoke(MULTI, "--runs", 200, "--duration", 1000, "--random-formations", 3, "--json")
    assert result.exit_code == 0, result.stderr
    document = json.loads(result.stdout)
    by_name = {formation["name"]: formation for formation in document["formations"]}
    optimal, paper = by_name["optimal"], by_name["paper"]
    # F from the filter's own measurement model is the planner's F.
    assert optimal["objective"] == pytest.approx(planner_objective("global"), abs=1e-6)
    assert paper["objective"] == pytest.approx(planner_objective("paper"), abs=1e-6)
    # Efficient and consistent: final RMSE within 20 % of the posterior CRLB, NEES inside its bounds.
    assert optimal["rmse"] == pytest.approx(optimal["crlb_rmse"], rel=0.2)
    assert optimal["nees_bounds"][0] < optimal["nees"] < optimal["nees_bounds"][1]
    assert optimal["mean_error"] < paper["mean_error"]
    comparison = document["comparison"]
    random = [by_name[f"random-{k}"]["mean_error"] for k in range(1, 4)]
    assert comparison["random_average_error"] == pytest.approx(sum(random) / 3)
    assert comparison["optimal_beats"] == sum(error > optimal["mean_error"] for error in random)
    assert comparison["optimal_sum_error"] == optimal["sum_error"]


def write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda text: text.replace("depth = 50.0", "depth = -5.0", 1), "targets[0].depth"),
        (lambda text: text.replace("[ekf]", "[ekf]\nprocess_nosie = 1.0"), "ekf.process_nosie"),
        (
            lambda text: text.replace(
                'id = "auv1"', 'id = "auv1"\nwaypoints = [[0.0, 0.0]]\nspeed = 1.0'
            ),
            "targets[0].waypoints",
        ),
    ],
    ids=["negative-depth", "unknown-key", "waypoints"],
)
def test_a_bad_scenario_exits_2_naming_the_file_and_the_key(tmp_path: Path, edit, key: str) -> None:
    path = write(tmp_path, edit(MULTI.read_text()))
    result = invoke(path, "--runs", 2, "--duration", 5)
    assert result.exit_code == 2
    assert str(path) in result.stderr
    assert key in result.stderr
    assert result.stdout == ""


def test_a_missing_scenario_exits_2(tmp_path: Path) -> None:
    result = invoke(tmp_path / "nowhere.toml")
    assert result.exit_code == 2
    assert "nowhere.toml" in result.stderr
    assert "no such file" in result.stderr


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "Invalid JSON"),
        ('[{"name": "a", "slots": [{"east": 1.0}]}]', "[0][slots][0][north]: Field required"),
        (
            '[{"name": "a", "slots": [{"east": 0, "north": 0}, {"east": 1, "north": 1}]}]',
            "not all on one line",
        ),
        (
            '[{"name": "a", "slots": [{"east": 0, "north": 0}, {"east": 9, "north": 1}, {"east": 1, "north": 9}]},'
            ' {"name": "a", "slots": [{"east": 0, "north": 0}, {"east": 9, "north": 1}, {"east": 1, "north": 9}]}]',
            "[1].name: duplicate name 'a'",
        ),
    ],
    ids=["not-json", "missing-north", "collinear", "duplicate-name"],
)
def test_a_bad_formations_file_exits_2_naming_the_file(
    tmp_path: Path, content: str, message: str
) -> None:
    path = write(tmp_path, content, "formations.json")
    result = invoke(MULTI, "--formations", path, "--runs", 2, "--duration", 5)
    assert result.exit_code == 2
    assert str(path) in result.stderr
    assert message in result.stderr


def test_a_too_short_study_exits_2() -> None:
    result = invoke(MULTI, "--duration", 1)
    assert result.exit_code == 2
    assert "at least 2 ping rounds" in result.stderr


@pytest.mark.parametrize("policies", [None, "static"], ids=["formations", "policies"])
def test_a_mistyped_huge_duration_exits_2_in_one_line(policies: str | None) -> None:
    extra = () if policies is None else ("--policies", policies)
    result = invoke(MULTI, "--duration", "1e9", "--runs", 2, *extra)
    assert result.exit_code == 2
    assert "Traceback" not in result.stderr
    assert "duration 1e+09 s is 1e+09 ping rounds of 1 s; a study runs at most 1,000,000" in (
        result.stderr
    )


@pytest.mark.parametrize("kept", [1, 2])
def test_fewer_than_3_vessels_exit_2_naming_the_scenario_before_the_planner_runs(
    tmp_path: Path, kept: int
) -> None:
    text = MULTI.read_text()
    cut = text.index(f'[[vessels]]\nid = "asv{kept + 1}"')
    path = write(tmp_path, text[:cut] + text[text.index("[planner]") :])
    result = invoke(path, "--runs", 2, "--duration", 5)
    assert result.exit_code == 2
    assert result.stderr == (
        f"{path}: vessels: a study of static formations needs at least 3 vessels, got {kept}: "
        "the ranges of fewer, held still, leave every target a mirror image (--policies studies "
        "vessels that move)\n"
    )
    assert result.stdout == ""


def without_times(document: dict) -> dict:
    """The study's numbers: everything but the seconds it took."""
    document = {key: value for key, value in document.items() if key != "elapsed_s"}
    document["formations"] = [
        {key: value for key, value in formation.items() if key != "elapsed_s"}
        for formation in document["formations"]
    ]
    return document


@pytest.mark.io
def test_the_same_seed_gives_the_same_numbers_on_one_worker_and_on_two(
    formations_file: Path,
) -> None:
    common = (MULTI, "--formations", formations_file, "--runs", 21, "--duration", 40, "--json")
    documents = []
    for workers in (1, 2):
        result = invoke(*common, "--random-formations", 2, "--workers", workers)
        assert result.exit_code == 0, result.stderr
        documents.append(without_times(json.loads(result.stdout)))
    assert documents[0] == documents[1]
    assert len(documents[0]["formations"]) == 4


POLICY_KEYS = {
    "name",
    "mean_error",
    "sum_error",
    "rmse",
    "pcrlb_rmse",
    "final_rmse",
    "error_over_time",
    "rmse_over_time",
    "pcrlb_over_time",
    "travel",
}


@pytest.mark.io
def test_policies_through_the_solver_process_as_one_json_object_and_a_plot(tmp_path: Path) -> None:
    """The whole path: the study starts `mission-planner solver` on loopback, asks it every
    plan over zenoh, stops it; the single vessel's static policy is reported unobservable."""
    scenario = tmp_path / "one-vessel.toml"
    text = MULTI.read_text()
    head, _, _ = text.partition("[[vessels]]")
    scenario.write_text(
        head.replace("process_noise = 0.0", "")
        + '[[vessels]]\nid = "asv1"\nsysid = 1\neast = -60.0\nnorth = -40.0\n'
        + "[ekf]\nprocess_noise = 0.01\nlaunch_std = 5.0\n"
    )
    png = tmp_path / "policies.png"
    result = invoke(
        scenario, "--policies", "static,horizon", "--runs", 2, "--duration", 30, "--json",
        "--plot", png,
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    document = json.loads(result.stdout)
    assert (document["runs"], document["duration"], document["seed"]) == (2, 30.0, 0)
    static, horizon = document["policies"]
    assert [static["name"], horizon["name"]] == ["static", "horizon"]
    assert set(horizon) >= POLICY_KEYS and set(static) >= POLICY_KEYS
    assert horizon["plans"] == 3.0 and horizon["travel"] > 20.0
    assert len(horizon["error_over_time"]) == 30
    assert all(error > 0.0 for _, error in horizon["error_over_time"])
    assert [t for t, _ in horizon["rmse_over_time"]] == [t for t, _ in horizon["pcrlb_over_time"]]
    assert all(rmse >= error for (_, rmse), (_, error) in zip(
        horizon["rmse_over_time"], horizon["error_over_time"], strict=True
    ))  # fmt: skip
    assert static["mean_error"] is None
    assert static["mean_error_reason"].startswith("unobservable: in 2 of 2 runs")
    assert all(rmse is None for _, rmse in static["rmse_over_time"])
    assert static["rmse_over_time_reason"] == static["mean_error_reason"]
    assert static["last_reason"] == "waiting for vessels: 1 online, 2 needed"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--policies", "static,teleport"], "'teleport' is not one of static, replan, horizon"),
        (["--policies", "horizon,horizon"], "'horizon' is given twice"),
        (["--policies", "static", "--random-formations", 3], "--formations and --random"),
    ],
)
def test_bad_policy_options_exit_2(arguments: list[object], message: str) -> None:
    result = invoke(MULTI, *arguments)
    assert result.exit_code == 2
    assert message in result.stderr


@pytest.mark.io
def test_a_scenario_planned_in_horizon_mode_is_studied_with_its_static_formation(tmp_path):
    # planner_call read horizon's `plan --json` as a static plan and failed with 8 pydantic errors
    path = write(
        tmp_path, MULTI.read_text().replace("[planner]\n", '[planner]\nmode = "horizon"\n')
    )
    result = invoke(path, "--runs", 4, "--duration", 20, "--random-formations", 1, "--json")
    assert result.exit_code == 0, result.stderr
    static = json.loads(invoke(MULTI, "--runs", 4, "--duration", 20, "--random-formations", 1,
                               "--json").stdout)  # fmt: skip
    document = json.loads(result.stdout)
    assert [f["objective"] for f in document["formations"]] == [
        f["objective"] for f in static["formations"]
    ]


def with_modem_range(tmp_path: Path, max_range: float, vessels: list[list[float]]) -> Path:
    """paper-multi with ``[planner] max_range`` and its vessels at ``vessels`` (ENU m)."""
    text = MULTI.read_text()
    edits = [('method = "global"\n', f'method = "global"\nmax_range = {max_range}\n')]
    for (east, north), start in zip(
        vessels, ["-20.0\nnorth = -70.0", "0.0\nnorth = -80.0", "20.0\nnorth = -70.0"], strict=True
    ):
        edits.append((f"east = {start}", f"east = {east}\nnorth = {north}"))
    for old, new in edits:
        assert text.count(old) == 1
        text = text.replace(old, new)
    return write(tmp_path, text, "ranged.toml")


def formations_json(tmp_path: Path, vessels: list[list[float]]) -> Path:
    path = tmp_path / "ranged.json"
    slots = [{"east": east, "north": north} for east, north in vessels]
    path.write_text(json.dumps([{"name": "f", "slots": slots}]))
    return path


def strict_json(text: str) -> dict:
    """The document, refusing NaN and Infinity (which JSON has not)."""

    def refuse(constant: str) -> None:
        raise AssertionError(f"{constant} in --json")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.io
def test_f_under_a_modem_range_is_the_planners(tmp_path: Path) -> None:
    """Vessels 117 m (0.975 R) from auv1 under a 120 m range: the planner's F of them, the
    F at its start (`objective_before`), is the study's; without the taper (a hard cut at R,
    which hears every one of these ranges) it would be 6.8445."""
    vessels = [TABLE_2[0], TABLE_2[1], [85.8, -20.0]]
    scenario = with_modem_range(tmp_path, 120.0, vessels)
    command = [sys.executable, "-m", "mission_planner", "plan", str(scenario), "--json"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, check=True)
    planner = json.loads(done.stdout)["objective_before"]
    result = invoke(
        scenario,
        "--formations",
        formations_json(tmp_path, vessels),
        "--runs",
        8,
        "--duration",
        5,
        "--random-formations",
        0,
        "--json",
        "--workers",
        1,
    )
    assert result.exit_code == 0, result.stderr
    study = strict_json(result.stdout)["formations"][0]["objective"]
    assert study == pytest.approx(planner, rel=1e-12)
    assert planner == pytest.approx(6.5342, abs=1e-4)


def test_targets_out_of_range_of_a_vessel_have_null_numbers_and_say_why(tmp_path: Path) -> None:
    """Table 2 under a 100 m modem range: auv1 and auv3 are heard by 2 vessels, no filter
    starts; auv2 by 3, tracked."""
    scenario = with_modem_range(tmp_path, 100.0, TABLE_2)
    arguments = [
        scenario,
        "--formations",
        formations_json(tmp_path, TABLE_2),
        "--runs",
        8,
        "--duration",
        30,
        "--random-formations",
        0,
        "--workers",
        1,
    ]
    result = invoke(*arguments, "--json")
    assert result.exit_code == 0, result.stderr
    document = strict_json(result.stdout)
    assert document["max_range"] == 100.0
    formation = document["formations"][0]
    auv1, auv2, auv3 = formation["per_target"]
    for target in (auv1, auv3):
        assert target["heard_by"] == 2
        for key in ("mean_error", "rmse", "crlb_rmse", "nees", "nis", "start_s_mean"):
            assert target[key] is None
            assert target[f"{key}_reason"] == (
                f"no filter, no bound: 2 of 3 vessels come within max_range (100 m) of "
                f"{target['id']}, and a fix needs 3 not on one line"
            )
    assert auv2["heard_by"] == 3 and 0.0 < auv2["crlb_rmse"] < auv2["mean_error"] < 1.0
    assert formation["mean_error"] is None and formation["sum_error"] is None
    assert formation["mean_error_reason"].startswith("no filter, no bound for auv1, auv3:")
    assert isinstance(formation["objective"], float)  # two vessels inform a target: F is finite
    table = invoke(*arguments)
    assert table.exit_code == 0, table.stderr
    text = " ".join(table.stdout.split())
    assert "f: no filter, no bound: 2 of 3 vessels come within max_range (100 m) of auv3" in text


def test_a_comparison_without_a_paper_formation_gives_its_nulls_a_reason(tmp_path: Path) -> None:
    path = tmp_path / "optimal.json"
    slots = [{"east": east, "north": north} for east, north in TABLE_2]
    path.write_text(json.dumps([{"name": "optimal", "slots": slots}]))
    result = invoke(MULTI, "--formations", path, "--runs", 8, "--duration", 20,
                    "--random-formations", 1, "--workers", 1, "--json")  # fmt: skip
    assert result.exit_code == 0, result.stderr
    comparison = json.loads(result.stdout)["comparison"]
    for key in ("paper_mean_error", "paper_sum_error"):
        assert comparison[key] is None
        assert comparison[f"{key}_reason"].startswith("no formation named paper")


@pytest.mark.io
def test_a_fleet_that_starts_out_of_modem_range_is_studied_in_the_planners_formation(
    tmp_path: Path,
) -> None:
    # The planner places it (F 7.07 under a 90 m range); its --json then gives the F at the
    # start as null with a reason beside it, which the study refused as an unknown key.
    scenario = with_modem_range(tmp_path, 90.0, [[-20.0, -170.0], [0.0, -180.0], [20.0, -170.0]])
    result = invoke(scenario, "--runs", 4, "--duration", 5, "--random-formations", 0, "--json")
    assert result.exit_code == 0, result.stderr
    (optimal,) = strict_json(result.stdout)["formations"]  # no paper: its ascent cannot start
    assert optimal["name"] == "optimal"
    assert optimal["objective"] == pytest.approx(7.0719, abs=1e-4)
    assert "montecarlo: no paper-method formation, studied without it: " in result.stderr
