"""`mission-planner plan`: the table, --json, --plot, mission files, and every bad input."""

import errno
import itertools
import json
import os
import re
import subprocess
import sys
import tomllib

import numpy as np
import pytest
import tomli_w
from typer.testing import CliRunner

from mission_planner import plots
from mission_planner.cli import app
from protocol.geo import Datum, enu2geodetic
from protocol.missions import read_qgc_plan, read_wpl
from protocol.scenarios import scenario_dir
from tests.support.paths import leg_speeds

SCENARIOS = scenario_dir()
MULTI = (SCENARIOS / "paper-multi.toml").read_text()


def invoke(*arguments):
    return CliRunner().invoke(app, ["plan", *map(str, arguments)])


def test_plan_prints_slots_targets_and_objective():
    result = invoke(SCENARIOS / "paper-multi.toml")
    assert result.exit_code == 0, result.stderr
    for text in ("asv1", "asv2", "asv3", "auv1", "auv3", "CRLB", "F = 7.3654", "method global"):
        assert text in result.stdout
    assert result.stderr == ""
    # the summary in one line, as the README shows it: the search's count and time, no reason
    last = result.stdout.splitlines()[-1]
    assert re.fullmatch(
        r"plan [0-9a-f]{12}: F = 7\.3654 \(from 2\.4291\), criterion D, method global, "
        r"31 local solve\(s\), \d+\.\d{3} s",
        last,
    ), last


def test_plan_json_is_one_object_with_the_documented_fields():
    result = invoke(SCENARIOS / "paper-multi.toml", "--json")
    assert result.exit_code == 0, result.stderr
    document = json.loads(result.stdout)
    assert document["objective"] == pytest.approx(7.3654, abs=1e-3)
    assert document["method"] == "global"
    assert [slot["vessel"] for slot in document["slots"]] == ["asv1", "asv2", "asv3"]
    assert [target["id"] for target in document["targets"]] == ["auv1", "auv2", "auv3"]
    for slot in document["slots"]:
        assert set(slot) == {"vessel", "east", "north", "lat", "lon", "travel"}
        lat, lon = enu2geodetic(slot["east"], slot["north"], Datum(47.0, 8.0))
        assert (slot["lat"], slot["lon"]) == pytest.approx((float(lat), float(lon)), abs=1e-9)
    assert all(0.5 < target["crlb_rmse"] < 1.0 for target in document["targets"])


def test_plan_method_option_overrides_the_scenario():
    result = invoke(SCENARIOS / "paper-multi.toml", "--json", "--method", "paper")
    document = json.loads(result.stdout)
    assert document["method"] == "paper"
    assert document["objective_before"] < document["objective"] < 7.293


def test_plan_writes_a_plot(tmp_path):
    png = tmp_path / "formation.png"
    result = invoke(SCENARIOS / "paper-single.toml", "--plot", png)
    assert result.exit_code == 0, result.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20_000


def test_a_plot_without_a_suffix_is_a_png_named_as_written_in_a_directory_made_for_it(tmp_path):
    result = invoke(SCENARIOS / "paper-multi.toml", "--plot", tmp_path / "new" / "dir" / "figure")
    assert result.exit_code == 0, result.stderr
    png = tmp_path / "new" / "dir" / "figure.png"
    assert result.stdout.splitlines()[-1] == f"wrote {png}"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in (tmp_path / "new" / "dir").iterdir()) == ["figure.png"]


def test_a_plot_in_another_format_is_written_in_it(tmp_path):
    svg = tmp_path / "formation.svg"
    result = invoke(SCENARIOS / "paper-multi.toml", "--plot", svg)
    assert result.exit_code == 0, result.stderr
    assert b"<svg" in svg.read_bytes()[:1000]


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("formation.txt", "'.txt' is no figure format matplotlib writes"),
        ("a-dir", "is a directory"),
    ],
)
def test_a_plot_that_cannot_be_written_is_refused_before_anything_is_done(name, message, tmp_path):
    (tmp_path / "a-dir").mkdir()
    result = invoke(
        SCENARIOS / "paper-multi.toml", "--qgc-dir", tmp_path / "qgc", "--plot", tmp_path / name
    )
    assert result.exit_code == 2
    assert message in " ".join(result.output.replace("│", " ").split())
    assert not (tmp_path / "qgc").exists()  # nothing written


def test_an_output_that_fails_names_the_files_written_before_it(tmp_path, monkeypatch):
    def disk_full(path, **_):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(plots, "plot_formation", disk_full)
    result = invoke(
        SCENARIOS / "paper-multi.toml", "--qgc-dir", tmp_path / "qgc", "--plot", tmp_path / "f.png"
    )
    assert result.exit_code == 2
    assert result.stderr.startswith("cannot write output: [Errno 28] No space left on device")
    written = ", ".join(str(tmp_path / "qgc" / f"asv{k}.plan") for k in (1, 2, 3))
    assert result.stderr.rstrip("\n").endswith(f"; written before it: {written}")


def test_an_undefined_start_is_null_with_its_reason_in_the_json(tmp_path):
    data = tomllib.loads(MULTI)
    for vessel in data["vessels"]:
        vessel["east"], vessel["north"] = 0.0, -80.0  # all on one point: F = -inf there
    scenario = tmp_path / "one-point.toml"
    scenario.write_text(tomli_w.dumps(data))
    result = invoke(scenario, "--json")
    assert result.exit_code == 0, result.stderr
    document = json.loads(result.stdout)
    assert document["objective_before"] is None
    assert document["objective_before_reason"].startswith("the objective is -inf where the vessels")
    assert document["objective"] > 7.0


def test_bounds_that_fix_every_vessel_say_where_no_formation_observes(tmp_path):
    # Two vessels on one point 100 km off, kept within 1e-300 m of it: scipy fixes every variable
    # and returns no iteration count, which ended the plan in "AttributeError: nit".
    data = tomllib.loads(MULTI)
    data["targets"] = data["targets"][:1]
    data["vessels"] = data["vessels"][:2]
    for vessel in data["vessels"]:
        vessel["east"], vessel["north"] = 100_000.0, 0.0
    data["planner"].pop("area", None)
    data["planner"]["max_distance"] = 1e-300
    scenario = tmp_path / "fixed.toml"
    scenario.write_text(tomli_w.dumps(data))
    result = invoke(scenario)
    assert result.exit_code == 2, result.stderr
    assert result.stderr == (
        f"{scenario}: planner: no formation found that observes every target from two or more "
        "directions (F = -inf) within planner.max_distance (1e-300 m) of the targets\n"
    )


def test_a_number_too_long_for_python_to_read_is_a_toml_error(tmp_path):
    scenario = tmp_path / "long.toml"
    scenario.write_text(MULTI.replace("sigma = 0.1", "sigma = 1" + "1" * 5000, 1))
    assert "1" * 5000 in scenario.read_text()
    result = invoke(scenario)
    assert result.exit_code == 2
    assert result.stderr.startswith(f"{scenario}: (file): not a TOML a program reads: Exceeds")


def test_too_wide_a_separation_without_an_area_names_the_bound_that_holds(tmp_path):
    data = tomllib.loads(MULTI)
    data["planner"]["min_separation"] = 10_000.0
    del data["planner"]["area"]
    scenario = tmp_path / "apart.toml"
    scenario.write_text(tomli_w.dumps(data))
    result = invoke(scenario)
    assert result.exit_code == 2
    assert "10000 m apart within planner.max_distance (2000 m) of the targets" in result.stderr


@pytest.mark.parametrize(
    ("planner", "keys"),
    [
        ({"area": [[-40.0, -90.0], [40.0, -90.0], [40.0, 0.0], [-40.0, 0.0]]}, "planner.area"),
        (
            {"area": [[-40.0, -90.0], [40.0, -90.0], [40.0, 0.0], [-40.0, 0.0]],
             "min_separation": 60.0},
            "planner.area or planner.min_separation",
        ),
    ],
    ids=["area", "area-and-separation"],
)  # fmt: skip
def test_the_paper_method_that_breaks_the_constraints_is_refused_and_writes_nothing(
    tmp_path, planner, keys
):
    # A 80 m x 90 m operating area: the paper's iteration ends 11.3 m west of it.
    data = tomllib.loads(MULTI)
    data["planner"].update(planner)
    scenario = tmp_path / "small.toml"
    scenario.write_text(tomli_w.dumps(data))
    result = invoke(scenario, "--method", "paper", "--wpl-dir", tmp_path / "wpl")
    assert result.exit_code == 2
    assert result.stderr.startswith(
        f"{scenario}: planner.method: the paper's method keeps to no {keys}, and its formation "
        "breaks them by "
    )
    assert not (tmp_path / "wpl").exists()
    assert invoke(scenario, "--wpl-dir", tmp_path / "wpl").exit_code == 0  # global keeps to them


def test_mode_plans_a_horizon_scenario_static_and_a_static_one_as_paths():
    survey = json.loads(invoke("survey", "--mode", "static", "--json").stdout)
    assert "paths" not in survey or survey["paths"] is None
    assert len(survey["slots"]) == 3
    paths = json.loads(invoke("paper-multi", "--mode", "horizon", "--json").stdout)
    assert paths["horizon_s"] > 0 and len(paths["paths"]) == 3


@pytest.mark.parametrize("min_separation", [0.0, 10.0])
def test_slots_on_one_point_are_said_unless_a_separation_keeps_them_apart(tmp_path, min_separation):
    # paper-multi's three targets and seven vessels: the D-optimum puts two of them on one point
    data = tomllib.loads(MULTI)
    data["vessels"] += [
        {"id": f"asv{4 + i}", "sysid": 4 + i, "east": -60.0 + 25.0 * i, "north": -95.0}
        for i in range(4)
    ]
    data["planner"]["min_separation"] = min_separation
    scenario = tmp_path / "seven.toml"
    scenario.write_text(tomli_w.dumps(data))
    result = invoke(scenario, "--json")
    assert result.exit_code == 0, result.stderr
    slots = np.array([[s["east"], s["north"]] for s in json.loads(result.stdout)["slots"]])
    gaps = [np.linalg.norm(a - b) for a, b in itertools.combinations(slots, 2)]
    if min_separation == 0.0:
        assert min(gaps) < 1.0
        assert result.stderr.startswith("slots closer than 5 m: ")
        assert result.stderr.rstrip().endswith("[planner] min_separation keeps them apart")
    else:
        assert min(gaps) >= 10.0 - 1e-3
        assert result.stderr == ""


@pytest.mark.parametrize("starts", [16, 1])
def test_slots_nearly_on_one_line_are_said_and_named_in_the_json(tmp_path, starts):
    # paper-multi's targets at 30 m under noise that grows fast with range: the best local
    # optimum lines the vessels up (docs/math.md, "Mirror ambiguity"). With 16 starts the global
    # method finds a triangle; one solve from the lined-up slots keeps them, and says so.
    data = tomllib.loads(MULTI)
    data["noise"].update(eta=0.02, gamma=1.5)
    for target in data["targets"]:
        target["depth"] = 30.0
    for vessel, (east, north) in zip(
        data["vessels"], [(-32.6, 1.2), (-5.0, 2.7), (24.4, 5.0)], strict=True
    ):
        vessel.update(east=east, north=north)
    data["planner"].update(starts=starts, hops=0)
    scenario = tmp_path / "shallow.toml"
    scenario.write_text(tomli_w.dumps(data))
    result = invoke(scenario, "--json")
    assert result.exit_code == 0, result.stderr
    report = json.loads(result.stdout)
    if starts == 1:
        assert report["mirror_ambiguous"] == ["auv1", "auv2", "auv3"]
        assert result.stderr.startswith("slots nearly on one line: a round of ranges hardly ")
        assert result.stderr.count("\n") == 1
    else:
        assert report["mirror_ambiguous"] == []
        assert result.stderr == ""


def test_plan_writes_mission_files_that_read_back(tmp_path):
    result = invoke(
        SCENARIOS / "paper-multi.toml",
        "--json",
        "--qgc-dir",
        tmp_path / "qgc",
        "--wpl-dir",
        tmp_path / "wpl",
    )
    slots = {slot["vessel"]: slot for slot in json.loads(result.stdout)["slots"]}
    starts = {"asv1": (-20.0, -70.0), "asv2": (0.0, -80.0), "asv3": (20.0, -70.0)}
    for vessel, slot in slots.items():
        start_lat, start_lon = enu2geodetic(*starts[vessel], Datum(47.0, 8.0))
        for items, home in (
            read_qgc_plan(tmp_path / "qgc" / f"{vessel}.plan"),
            read_wpl(tmp_path / "wpl" / f"{vessel}.waypoints"),
        ):
            assert [item.command for item in items] == [16, 17]
            assert all(item.lat == pytest.approx(slot["lat"], abs=1e-7) for item in items)
            assert all(item.lon == pytest.approx(slot["lon"], abs=1e-7) for item in items)
            assert home == pytest.approx((float(start_lat), float(start_lon), 0.0), abs=1e-7)


@pytest.mark.io
def test_console_script_runs_from_a_fresh_process():
    completed = subprocess.run(
        [
            sys.executable,
            "-m",
            "mission_planner",
            "plan",
            str(SCENARIOS / "paper-single.toml"),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert completed.returncode == 0, completed.stderr
    slots = np.array([[s["east"], s["north"]] for s in json.loads(completed.stdout)["slots"]])
    np.testing.assert_allclose(np.hypot(*slots.T), 56.25, atol=0.3)


@pytest.mark.io
def test_a_static_json_plan_starts_without_pymavlink_rich_or_the_horizon_planner():
    """What `plan --json` without mission files never uses is not imported (start-up time)."""
    watched = ("pymavlink", "rich", "mission_planner.formation.horizon")
    code = (
        "import atexit, sys\n"
        f"watched = {watched!r}\n"
        "atexit.register(lambda: print(sorted(m for m in sys.modules if m.startswith(watched)),"
        " file=sys.stderr))\n"
        "from mission_planner.cli import main\n"
        "sys.argv[0] = 'mission-planner'\n"
        "main()\n"
    )
    completed = subprocess.run(
        [sys.executable, "-c", code, "plan", str(SCENARIOS / "paper-multi.toml"), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert completed.returncode == 0, completed.stderr
    assert json.loads(completed.stdout)["objective"] == pytest.approx(7.3654, abs=1e-3)
    assert completed.stderr.strip() == "[]"


BAD = [
    ("unknown-key", ("lat = 47.0", "lat = 47.0\nheight = 3.0"), "datum.height: unknown key"),
    (
        "missing-field",
        ("north = -20.0\ndepth = 50.0", "north = -20.0"),
        "targets[0].depth: missing field",
    ),
    (
        "wrong-type",
        ("east = -20.0", 'east = "west"', 1),
        "targets[0].east: Input should be a valid number",
    ),
    (
        "non-finite",
        ("east = -20.0", "east = nan", 1),
        "targets[0].east: Input should be a finite number",
    ),
    (
        "depth-not-positive",
        ("depth = 50.0", "depth = 0.0", 1),
        "targets[0].depth: Input should be greater than 0",
    ),
    ("duplicate-id", ('id = "auv2"', 'id = "auv1"'), "targets[1].id: duplicate id 'auv1'"),
    ("duplicate-sysid", ("sysid = 2", "sysid = 1"), "vessels[1].sysid: duplicate sysid 1"),
    (
        "fewer-than-2-vessels",
        (
            '[[vessels]]\nid = "asv2"\nsysid = 2\nmavlink = "udpin:127.0.0.1:14562"\neast = 0.0\nnorth = -80.0\n\n[[vessels]]\nid = "asv3"\nsysid = 3\nmavlink = "udpin:127.0.0.1:14563"\neast = 20.0\nnorth = -70.0\n',
            "",
        ),
        "vessels: a static formation needs at least 2 vessels, got 1: the ranges of one vessel",
    ),
    (
        "self-intersecting-area",
        (
            "area = [[-150.0, -150.0], [150.0, -150.0], [150.0, 150.0], [-150.0, 150.0]]",
            "area = [[0, 0], [100, 100], [100, 0], [0, 100]]",
        ),
        "planner.area: the polygon intersects itself",
    ),
    (
        "cannot-fit-separation",
        ('method = "global"', 'method = "global"\nmin_separation = 500.0'),
        "planner.min_separation: 3 vessels 500 m apart cannot fit",
    ),
    (
        "target-beyond-modem",
        ('method = "global"', 'method = "global"\nmax_range = 40.0'),
        "targets[0].depth: target 'auv1' at depth 50 m is beyond planner.max_range",
    ),
    (
        "no-feasible-formation",
        (
            "area = [[-150.0, -150.0], [150.0, -150.0], [150.0, 150.0], [-150.0, 150.0]]",
            "area = [[0.0, 0.0], [60.0, 0.0], [60.0, 60.0], [0.0, 60.0]]\nmin_separation = 70.0\nstarts = 2",
        ),
        "planner.min_separation: no formation found that keeps the vessels 70 m apart",
    ),
    ("not-toml", ("[datum]", "[datum"), "(file): not valid TOML"),
]


@pytest.mark.parametrize(
    ("edit", "message"), [case[1:] for case in BAD], ids=[case[0] for case in BAD]
)
def test_bad_scenarios_exit_2_naming_file_and_key(tmp_path, edit, message):
    old, new, *count = edit
    assert old in MULTI
    path = tmp_path / "bad.toml"
    path.write_text(MULTI.replace(old, new, *count))
    result = invoke(path, "--json")
    assert result.exit_code == 2
    assert result.stdout == ""
    assert f"{path}: {message}" in result.stderr


def test_missing_scenario_file_exits_2(tmp_path):
    result = invoke(tmp_path / "absent.toml")
    assert result.exit_code == 2
    assert "absent.toml: (file): no such file" in result.stderr


def test_output_directory_that_is_a_file_exits_2_before_planning(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    result = invoke(SCENARIOS / "paper-multi.toml", "--qgc-dir", blocker)
    assert result.exit_code == 2
    assert "--qgc-dir" in result.stderr


# Horizon mode (`[planner] mode = "horizon"`): paths over the horizon, the PCRLB at its end.


def test_horizon_plan_prints_each_vessels_path_and_the_pcrlb_beside_the_static_formations():
    result = invoke(SCENARIOS / "survey.toml")
    assert result.exit_code == 0, result.stderr
    out = result.stdout
    for text in ("Paths (E, N) m", "asv1", "asv2", "asv3", "auv1", "auv2", "PCRLB", "static"):
        assert text in out
    assert "│ 120 │" in out and "-150.0, -250.0" in out  # a row per step, from the start
    assert "Phi = " in out and "horizon 120 s in 12 steps" in out
    assert "10 ranges per vessel and target per step" in out  # step_s / ping_interval


def test_horizon_plan_json_adds_paths_that_start_at_the_vessels_within_their_speed():
    result = invoke(SCENARIOS / "survey.toml", "--json")
    assert result.exit_code == 0, result.stderr
    document = json.loads(result.stdout)
    assert document["mode"] == "horizon" and document["success"]
    starts = {"asv1": (-150.0, -250.0), "asv2": (-75.0, -275.0), "asv3": (0.0, -250.0)}
    assert [path["vessel"] for path in document["paths"]] == list(starts)
    datum = Datum(47.0, 8.0)
    for path, slot in zip(document["paths"], document["slots"], strict=True):
        points = path["points"]
        assert [point["t"] for point in points] == [10.0 * k for k in range(13)]
        for point in points:
            assert set(point) == {"t", "east", "north", "lat", "lon"}
            lat, lon = enu2geodetic(point["east"], point["north"], datum)
            assert (point["lat"], point["lon"]) == pytest.approx((float(lat), float(lon)))
        track = np.array([[p["east"], p["north"]] for p in points])
        assert tuple(track[0]) == starts[path["vessel"]]
        # What a boat can follow, as the daemon plans it: 0.8 of its 2.5 m/s.
        assert leg_speeds(track[None], 10.0).max() <= 0.8 * 2.5 + 1e-6
        assert (slot["east"], slot["north"]) == tuple(track[-1])  # the slot is where it ends
    for target in document["targets"]:
        # Paths that follow the AUVs against a formation they drive away from.
        assert 0.0 < target["crlb_rmse"] < 0.5 * target["static_pcrlb_rmse"]
    assert document["ranges_per_step"] == 10.0 and document["process_noise"] == 0.05
    assert [slot["vessel"] for slot in document["static"]["slots"]] == list(starts)


def test_a_single_vessel_gets_a_path_and_the_static_comparison_holds_it_in_place():
    result = invoke(SCENARIOS / "single-beacon.toml", "--json")
    assert result.exit_code == 0, result.stderr
    document = json.loads(result.stdout)
    assert document["static"] == {"held": True, "slots": None}
    (target,) = document["targets"]
    assert target["crlb_rmse"] < 0.2 * target["static_pcrlb_rmse"]
    # Circling the AUV within what the boat can follow: 0.8 of 2.5 m/s.
    track = np.array([[[p["east"], p["north"]] for p in document["paths"][0]["points"]]])
    assert leg_speeds(track, 10.0).max() <= 0.8 * 2.5 + 1e-6
    text = invoke(SCENARIOS / "single-beacon.toml").stdout
    assert "held in place" in text and "one vessel has no static formation" in text


def test_horizon_plan_writes_a_plot_and_path_missions_that_read_back(tmp_path):
    png = tmp_path / "paths.png"
    result = invoke(SCENARIOS / "survey.toml", "--json", "--plot", png, "--wpl-dir", tmp_path)
    assert result.exit_code == 0, result.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 40_000
    document = json.loads(result.stdout)
    path = document["paths"][0]["points"]
    items, home = read_wpl(tmp_path / "asv1.waypoints")
    assert home[:2] == pytest.approx((path[0]["lat"], path[0]["lon"]), abs=1e-7)
    # here, speed, waypoint, ...
    assert [item.command for item in items] == [16] + [178, 16] * 12 + [17]
    waypoints = items[2:-1:2]
    for item, point in zip(waypoints, path[1:], strict=True):
        assert (item.lat, item.lon) == pytest.approx((point["lat"], point["lon"]), abs=1e-7)
    speeds = [item.param2 for item in items[1:-1:2]]
    legs = np.hypot(*np.diff([[p["east"], p["north"]] for p in path], axis=0).T) / 10.0
    np.testing.assert_allclose(speeds, np.maximum(legs, 0.1), rtol=1e-5)
    assert max(speeds) <= 0.8 * 2.5 + 1e-6  # DO_CHANGE_SPEED below the boat's top speed
