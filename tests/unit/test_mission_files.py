"""The mission readers against files written as QGroundControl, ArduPilot's autotest, MAVProxy and
Mission Planner write them: what they read, and every refusal naming the line (or item) and field.

Every file is written here, field by field in its tool's own format (MAVProxy's `wp save` and
`rally save` format strings, QGroundControl's JSON keys); none is copied from those projects.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from pymavlink import mavwp
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.missions import MissionFileError, read_mission, read_qgc_plan, read_wpl

WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT
CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED
LOITER_TURNS = mavlink.MAV_CMD_NAV_LOITER_TURNS
RELATIVE = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT

# A Rover autotest-style mission: home, set speed 5 m/s, waypoints, loiter 2 turns, set speed 1.5.
# (seq, current, frame, command, p1, p2, p3, p4, lat, lon, alt, autocontinue)
ROVER_ROWS = [
    (0, 0, 0, WAYPOINT, 0, 0, 0, 0, 47.0, 8.0, 420.5, 1),
    (1, 0, RELATIVE, CHANGE_SPEED, 0, 5, 0, 0, 0, 0, 0, 1),
    (2, 0, RELATIVE, WAYPOINT, 0, 0, 0, 0, 47.000450, 8.000210, 0, 1),
    (3, 0, RELATIVE, WAYPOINT, 0, 0, 0, 0, 47.000610, 8.000730, 0, 1),
    (4, 0, RELATIVE, LOITER_TURNS, 2, 0, 10, 0, 47.000300, 8.000900, 0, 1),
    (5, 0, RELATIVE, CHANGE_SPEED, 0, 1.5, 0, 0, 0, 0, 0, 1),
    (6, 0, RELATIVE, WAYPOINT, 0, 0, 0, 0, 47.000020, 8.000050, 0, 1),
]


def wpl_line(row) -> str:
    """One waypoint line exactly as MAVProxy's `wp save` (pymavlink MAVWPLoader.save) writes it."""
    return "%u\t%u\t%u\t%u\t%f\t%f\t%f\t%f\t%f\t%f\t%f\t%u" % row  # noqa: UP031


def wpl_text(rows=ROVER_ROWS, *, comments: dict[int, str] | None = None, newline="\n") -> str:
    lines = ["QGC WPL 110"]
    for row in rows:
        if comments and row[0] in comments:
            lines.append(f"# {comments[row[0]]}")
        lines.append(wpl_line(row))
    return newline.join(lines) + newline


def write(tmp_path: Path, text: str, name: str = "mission.waypoints", *, newline="\n") -> Path:
    path = tmp_path / name
    path.write_bytes(text.replace("\n", newline).encode())
    return path


def commands(items) -> list[int]:
    return [item.command for item in items]


# --- QGC WPL 110: what is read --------------------------------------------------------------------


def test_a_rover_autotest_mission_reads_as_pymavlink_reads_it(tmp_path):
    path = write(tmp_path, wpl_text())
    items, home = read_wpl(path)

    assert commands(items) == [row[3] for row in ROVER_ROWS[1:]]
    assert home == pytest.approx((47.0, 8.0, 420.5))
    assert items[0].param2 == 5.0 and items[4].param2 == 1.5  # DO_CHANGE_SPEED's speed
    assert (items[3].param1, items[3].param3) == (2.0, 10.0)  # LOITER_TURNS: turns, radius
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(ROVER_ROWS)
    for ours, theirs in zip(items, [loader.wp(i) for i in range(1, loader.count())], strict=True):
        assert (ours.command, ours.frame) == (theirs.command, theirs.frame)
        assert (ours.x, ours.y) == (round(theirs.x * 1e7), round(theirs.y * 1e7))
        assert (ours.param1, ours.param2, ours.param3, ours.param4, ours.z) == (
            theirs.param1, theirs.param2, theirs.param3, theirs.param4, theirs.z,
        )  # fmt: skip


@pytest.mark.parametrize("newline", ["\n", "\r\n"], ids=["lf", "crlf"])
def test_comments_blank_lines_and_crlf_are_skipped_as_pymavlink_skips_them(tmp_path, newline):
    text = wpl_text(comments={1: "cruise at 5 m/s", 4: "circle the buoy twice"})
    text = text.replace("\n# circle", "\n\n   \n# circle")  # blank and whitespace-only lines
    path = write(tmp_path, text, newline=newline)

    items, home = read_wpl(path)

    assert items == read_wpl(write(tmp_path, wpl_text(), "plain.waypoints"))[0]
    assert home == pytest.approx((47.0, 8.0, 420.5))
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) == len(ROVER_ROWS)


def test_space_separated_fields_and_mission_planners_home_line_are_read(tmp_path):
    rows = [(0, 1, 0, 0, 0, 0, 0, 0, 47.0, 8.0, 0, 1), *ROVER_ROWS[1:3]]  # home command 0
    text = "QGC WPL 110\n" + "\n".join(" ".join(str(v) for v in row) for row in rows) + "\n"
    items, home = read_wpl(write(tmp_path, text))
    assert commands(items) == [CHANGE_SPEED, WAYPOINT]
    assert home == (47.0, 8.0, 0.0)


def test_a_nan_yaw_is_the_mavlink_unset_value_and_reads_back_as_nan(tmp_path):
    rows = [*ROVER_ROWS[:2], (2, 0, RELATIVE, WAYPOINT, 0, 0, 0, math.nan, 47.0004, 8.0002, 0, 1)]
    items, _ = read_wpl(write(tmp_path, wpl_text(rows)))
    assert math.isnan(items[1].param4)


def test_read_mission_tells_the_kinds_apart_by_content(tmp_path):
    path = write(tmp_path, wpl_text(), "mission.txt")
    assert read_mission(path) == read_wpl(path)


# --- QGC WPL 110: refusals, naming the file's real line and the field -----------------------------


def bad_row(seq_row: int, **changes):
    """ROVER_ROWS with row ``seq_row`` changed (field name -> value, as text)."""
    names = ["seq", "current", "frame", "command", "p1", "p2", "p3", "p4", "lat", "lon", "alt"]
    rows = []
    for row in ROVER_ROWS:
        fields = wpl_line(row).split("\t")
        if row[0] == seq_row:
            for name, value in changes.items():
                fields[names.index(name)] = value
        rows.append("\t".join(fields))
    return rows


@pytest.mark.parametrize(
    ("changes", "field", "message"),
    [
        ({"lat": "nan"}, "latitude", "NaN: a MISSION_ITEM_INT needs a number here"),
        ({"lon": "-inf"}, "longitude", "-inf is not a finite number"),
        ({"lat": "1e300"}, "latitude", "1e+300 is beyond +-90 degrees"),
        ({"lat": "-90.5"}, "latitude", "-90.5 is beyond +-90 degrees"),
        ({"lon": "180.000001"}, "longitude", "180 is beyond +-180 degrees"),
        ({"p1": "inf"}, "param1", "inf is not a finite number"),
        ({"p3": "1e39"}, "param3", "1e+39 does not fit MISSION_ITEM_INT's float32"),
        ({"alt": "nan"}, "altitude", "NaN: a MISSION_ITEM_INT needs a number here"),
        ({"command": "70000"}, "command", "70000 is out of range 0..65535"),
        ({"frame": "-1"}, "frame", "-1 is out of range 0..255"),
        ({"command": "16.5"}, "command", "'16.5' is not an integer"),
        ({"p2": "fast"}, "param2", "'fast' is not a number"),
        ({"seq": "7"}, "seq", "7, expected 3"),
    ],
    ids=lambda value: value if isinstance(value, str) else None,
)
def test_a_bad_value_names_the_line_and_the_field(tmp_path, changes, field, message):
    rows = bad_row(3, **changes)
    text = "QGC WPL 110\n# written by hand\n\n" + "\n".join(rows) + "\n"
    path = write(tmp_path, text)
    with pytest.raises(MissionFileError) as caught:
        read_wpl(path)
    # header, comment and blank line, then seq 0..3: seq 3 is on line 7 of the file
    assert str(caught.value) == f"{path}: line 7: {field}: {message}"


def test_a_coordinate_outside_int32_is_refused_in_any_frame(tmp_path):
    mission_frame = mavlink.MAV_FRAME_MISSION
    rows = [*ROVER_ROWS[:2], (2, 0, mission_frame, 3000, 0, 0, 0, 0, 250.0, 0, 0, 1)]
    with pytest.raises(MissionFileError, match="line 4: latitude: 250 x 1e7 does not fit"):
        read_wpl(write(tmp_path, wpl_text(rows)))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("QGC WPL 110\n0\t1\t0\t16\n", "line 2: expected 12 fields (seq current frame command"),
        ("QGC WPL 110\n", "no home line"),
        ("QGC WPL 110\n# only a comment\n\n", "no home line"),
        ("QGC WPL 100\n0 1 0 16 0 0 0 0 47 8 0 1\n", "is 'QGC WPL 100', a waypoint file version"),
        ("QGC WPL PB 110\n", "is 'QGC WPL PB 110', a waypoint file version this does not read"),
        ("", "holds nothing but blank or comment lines"),
        ("# nothing\n\n", "holds nothing but blank or comment lines"),
        ("waypoints:\n  - 47.0, 8.0\n", "is neither QGC WPL 110 nor JSON (its first line is"),
    ],
    ids=["short-line", "no-home", "comment-only", "wpl-100", "wpl-pb", "empty", "comments", "yaml"],
)
def test_a_file_that_is_not_a_wpl_mission_says_what_it_is(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(MissionFileError, match="^" + str(path).replace(".", r"\.")) as caught:
        read_wpl(path)
    assert message in str(caught.value)


def test_a_line_number_counts_crlf_lines_as_an_editor_does(tmp_path):
    rows = bad_row(2, lat="nan")
    path = write(tmp_path, "QGC WPL 110\n#\n#\n" + "\n".join(rows) + "\n", newline="\r\n")
    with pytest.raises(MissionFileError, match=r": line 6: latitude: NaN"):
        read_wpl(path)


ACCEPTED = "missions are read from QGC WPL 110 files (.waypoints, .txt) and QGroundControl .plan"


def mavproxy_fence_wpl() -> str:
    """`fence save` of MAVProxy's fence module: QGC WPL 110 of fence items, no home line."""
    polygon = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    circle = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
    corners = [(47.0, 8.0), (47.001, 8.0), (47.001, 8.002), (47.0, 8.002)]
    rows = [(i, 0, 0, polygon, 4, 0, 0, 0, lat, lon, 0, 0) for i, (lat, lon) in enumerate(corners)]
    rows.append((4, 0, 0, circle, 20, 0, 0, 0, 47.0005, 8.001, 0, 0))
    return wpl_text(rows)


def mavproxy_rally_wpl() -> str:
    rally = mavlink.MAV_CMD_NAV_RALLY_POINT
    return wpl_text([(0, 0, RELATIVE, rally, 0, 0, 0, 0, 47.0007, 8.0011, 0, 0)])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            mavproxy_fence_wpl(),
            "line 2: command 5001 (MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION) is a fence item: "
            "this is a fence file (as MAVProxy saves one), not a mission",
        ),
        (
            mavproxy_rally_wpl(),
            "line 2: command 5100 (MAV_CMD_NAV_RALLY_POINT) is a rally point item: this is a rally "
            "point file (as MAVProxy saves one), not a mission",
        ),
        (
            # MAVProxy's `rally save` (its legacy format)
            "RALLY %f\t%f\t%f\t%f\t%f\t%d\n" % (47.0007, 8.0011, 30.0, 40.0, 0.0, 0)  # noqa: UP031
            + "RALLY %f\t%f\t%f\t%f\t%f\t%d\n" % (47.0012, 7.9995, 30.0, 40.0, 0.0, 0),  # noqa: UP031
            "is a MAVProxy rally point file (RALLY lines), not a mission",
        ),
        (
            # a legacy MAVProxy fence file: the return point, then the polygon, closed
            "# fence for the lake\n47.000500 8.001000\n47.000000 8.000000\n47.001000 8.000000\n"
            "47.001000 8.002000\n47.000000 8.000000\n",
            "is a MAVProxy fence file (one latitude longitude pair a line), not a mission",
        ),
    ],
    ids=["fence-wpl", "rally-wpl", "rally-legacy", "fence-legacy"],
)
def test_mavproxy_fence_and_rally_files_are_named_as_such(tmp_path, text, message):
    path = write(tmp_path, text, "field.txt")
    for reader in (read_wpl, read_mission):
        with pytest.raises(MissionFileError) as caught:
            reader(path)
        assert str(caught.value) == f"{path}: {message}; {ACCEPTED} files"


def test_each_reader_names_the_other_kind(tmp_path):
    wpl = write(tmp_path, wpl_text())
    plan = write(tmp_path, json.dumps(qgc_plan([qgc_item(WAYPOINT, [0, 0, 0, 0, 47, 8, 0])])), "p")
    with pytest.raises(MissionFileError, match=r"a QGC WPL 110 file, not a QGroundControl \.plan"):
        read_qgc_plan(wpl)
    with pytest.raises(MissionFileError, match=r"a JSON file \(a QGroundControl .plan\?\)"):
        read_wpl(plan)


# --- QGroundControl .plan ------------------------------------------------------------------------


def qgc_item(command: int, params: list, *, jump_id: int = 1, frame: int = RELATIVE) -> dict:
    """A SimpleItem as QGroundControl 4 saves it (params 1-7; NaN saved as null)."""
    return {
        "AMSLAltAboveTerrain": None,
        "Altitude": params[6],
        "AltitudeMode": 1,
        "autoContinue": True,
        "command": command,
        "doJumpId": jump_id,
        "frame": frame,
        "params": params,
        "type": "SimpleItem",
    }


def qgc_plan(items: list, home=(47.0, 8.0, 420.5)) -> dict:
    """A whole .plan file as QGroundControl 4 saves one for an ArduPilot Rover."""
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": 2,
            "firmwareType": 3,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": 5,
            "items": items,
            "plannedHomePosition": list(home),
            "vehicleType": 10,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


QGC_ITEMS = [
    qgc_item(CHANGE_SPEED, [1, 5, -1, 0, 0, 0, 0], jump_id=1),
    qgc_item(WAYPOINT, [0, 0, 0, None, 47.00045, 8.00021, 0], jump_id=2),
    qgc_item(LOITER_TURNS, [2, 0, 10, 0, 47.0003, 8.0009, 0], jump_id=3),
]


def test_a_qgroundcontrol_4_plan_reads_with_null_as_nan(tmp_path):
    path = write(tmp_path, json.dumps(qgc_plan(QGC_ITEMS), indent=4), "rover.plan")
    items, home = read_qgc_plan(path)
    assert commands(items) == [CHANGE_SPEED, WAYPOINT, LOITER_TURNS]
    assert items[0].param2 == 5.0
    assert math.isnan(items[1].param4)
    assert (items[1].x, items[1].y) == (470004500, 80002100)
    assert home == (47.0, 8.0, 420.5)
    # same_as, not ==: from Python 3.13 a dataclass's == compares field by field, and NaN != NaN.
    again, again_home = read_mission(path)
    assert all(a.same_as(b, tol=0.0) for a, b in zip(items, again, strict=True))
    assert again_home == home


def older_forms() -> dict[str, list]:
    """The same three items in the two older SimpleItem forms that QGroundControl still loads."""
    coordinate_form, param_keys_form = [], []
    for item in QGC_ITEMS:
        older = {k: v for k, v in item.items() if k != "params"}
        older["coordinate"] = item["params"][4:]
        coordinate_form.append({**older, "params": item["params"][:4]})
        oldest = {**older, "type": "missionItem"}
        oldest.update({f"param{i + 1}": item["params"][i] for i in range(4)})
        param_keys_form.append(oldest)
    return {"coordinate-and-4-params": coordinate_form, "param1-4-keys": param_keys_form}


@pytest.mark.parametrize("form", ["coordinate-and-4-params", "param1-4-keys"])
def test_older_simple_items_read_as_qgroundcontrol_reads_them(tmp_path, form):
    current = read_qgc_plan(write(tmp_path, json.dumps(qgc_plan(QGC_ITEMS)), "new.plan"))
    path = write(tmp_path, json.dumps(qgc_plan(older_forms()[form])), "old.plan")
    items, home = read_qgc_plan(path)
    assert home == current[1]
    assert len(items) == len(current[0])
    assert all(a.same_as(b, tol=0.0) for a, b in zip(items, current[0], strict=True))


def survey(kind: str) -> dict:
    """A ComplexItem as QGroundControl saves a survey, corridor scan or structure scan."""
    return {
        "TransectStyleComplexItem": {"CameraCalc": {}, "Items": []},
        "complexItemType": kind,
        "polygon": [[47.0, 8.0], [47.001, 8.0], [47.001, 8.001]],
        "type": "ComplexItem",
        "version": 5,
    }


@pytest.mark.parametrize("kind", ["survey", "CorridorScan", "StructureScan"])
def test_a_complex_item_is_refused_naming_it_and_its_type(tmp_path, kind):
    path = write(tmp_path, json.dumps(qgc_plan([QGC_ITEMS[0], survey(kind)])), "survey.plan")
    with pytest.raises(MissionFileError) as caught:
        read_qgc_plan(path)
    assert str(caught.value).startswith(
        f"{path}: mission.items[1]: a ComplexItem (complexItemType {kind!r}), which "
        "QGroundControl turns into waypoints only as it sends the mission"
    )


def plan_with(**changes) -> dict:
    """QGC_ITEMS' plan with item 1 changed: key -> value, or ("params", i) -> value."""
    items = json.loads(json.dumps(QGC_ITEMS))
    for key, value in changes.items():
        if key.startswith("p") and key[1:].isdigit():
            items[1]["params"][int(key[1:])] = value
        else:
            items[1][key] = value
    return qgc_plan(items)


@pytest.mark.parametrize(
    ("document", "message"),
    [
        (plan_with(p4=None), "mission.items[1].params[4] (latitude): None is not a number"),
        (plan_with(p4=95.0), "mission.items[1].params[4] (latitude): 95 is beyond +-90 degrees"),
        (plan_with(p5=1e300), "mission.items[1].params[5] (longitude): 1e+300 is beyond +-180"),
        (plan_with(p0=math.inf), "mission.items[1].params[0] (param1): inf is not a finite number"),
        (
            plan_with(p1=10**400),  # a number written out in 400 digits
            "mission.items[1].params[1] (param2): an integer beyond any float is not a number",
        ),
        (
            qgc_plan(QGC_ITEMS, home=(10**400, 8.0, 0.0)),
            "mission.plannedHomePosition[0] (latitude): an integer beyond any float",
        ),
        (plan_with(p6=math.nan), "mission.items[1].params[6] (altitude): NaN: a MISSION_ITEM_INT"),
        (plan_with(command="16"), "mission.items[1].command: '16' is not an integer"),
        (plan_with(frame=300), "mission.items[1].frame: 300 is out of range 0..255"),
        (plan_with(autoContinue=1), "mission.items[1]: autoContinue: 1 is not true or false"),
        (plan_with(params=[0, 0, 0]), "mission.items[1]: params is not a list of 7"),
        (plan_with(type="Waypoint"), "mission.items[1]: unsupported item type 'Waypoint'"),
        (
            qgc_plan(QGC_ITEMS, home=(None, 8.0, 0.0)),
            "mission.plannedHomePosition[0] (latitude): None is not a number",
        ),
        ({"fileType": "GeoFence"}, 'not a QGroundControl plan ("fileType" is not "Plan")'),
        ({"fileType": "Plan", "mission": {}}, "no mission.items list"),
    ],
    ids=[
        "null-latitude",
        "latitude-95",
        "longitude-huge",
        "infinite-param",
        "400-digit-param",
        "400-digit-home",
        "nan-altitude",
        "string-command",
        "frame-300",
        "autocontinue-int",
        "short-params",
        "unknown-type",
        "null-home",
        "other-file-type",
        "no-items",
    ],
)
def test_a_bad_plan_names_the_item_and_the_field(tmp_path, document, message):
    path = write(tmp_path, json.dumps(document, indent=4), "bad.plan")
    with pytest.raises(MissionFileError) as caught:
        read_qgc_plan(path)
    assert str(caught.value).startswith(f"{path}: {message}")


def test_broken_json_names_its_line(tmp_path):
    text = json.dumps(qgc_plan(QGC_ITEMS), indent=4).replace('"command": 16,', '"command": 16')
    path = write(tmp_path, text, "broken.plan")
    line = text[: text.index('"command": 16')].count("\n") + 2  # the next key, where it breaks
    with pytest.raises(MissionFileError, match=rf": line {line}: not valid JSON: Expecting ','"):
        read_qgc_plan(path)


def test_a_number_too_long_for_python_to_read_is_not_a_plan(tmp_path):
    text = json.dumps(qgc_plan(QGC_ITEMS), indent=4).replace(
        '"command": 16,', '"command": 1' + "6" * 5000 + ","
    )
    path = write(tmp_path, text, "long.plan")
    with pytest.raises(MissionFileError, match=r"long\.plan: not a \.plan file: Exceeds the limit"):
        read_qgc_plan(path)


def test_a_missing_file_says_so(tmp_path):
    with pytest.raises(MissionFileError, match=r"nowhere\.plan: no such file"):
        read_mission(tmp_path / "nowhere.plan")
