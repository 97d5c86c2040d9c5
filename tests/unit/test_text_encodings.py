"""Every text file the project reads, as Windows tools write it: UTF-8 with a byte-order mark
(Notepad, "UTF-8 with BOM") and UTF-16 after its mark (Windows PowerShell 5's ``>``), either
byte order. Each loads as the plain UTF-8 file does; text that is neither is refused naming
the byte where it breaks.
"""

from __future__ import annotations

import codecs
import json
from pathlib import Path

import pytest

from mission_planner.service.config import load_config
from protocol.files import InputFileError, read_text
from protocol.missions import read_mission, write_qgc_plan, write_wpl
from protocol.scenario import load_scenario
from protocol.scenarios import scenario_dir
from protocol.zenoh_config import zenoh_config
from sim.cli import _file_formations
from tests.support.missions import mission

ROOT = Path(__file__).resolve().parents[2]
PLANNER = ROOT / "mission_planner" / "configs" / "paper-multi-planner.toml"

ENCODINGS = {
    "utf-8 with its mark": lambda text: codecs.BOM_UTF8 + text.encode("utf-8"),
    "utf-16 little-endian": lambda text: codecs.BOM_UTF16_LE + text.encode("utf-16-le"),
    "utf-16 big-endian": lambda text: codecs.BOM_UTF16_BE + text.encode("utf-16-be"),
}


def rewritten(source: Path, directory: Path, encoding: str) -> Path:
    """``source`` written again in ``encoding`` in ``directory``."""
    path = directory / f"{encoding.replace(' ', '-')}{source.suffix}"
    path.write_bytes(ENCODINGS[encoding](source.read_text(encoding="utf-8")))
    return path


@pytest.mark.parametrize("encoding", ENCODINGS)
def test_each_loader_reads_the_file_as_windows_tools_write_it(encoding, tmp_path):
    scenario = scenario_dir() / "paper-multi.toml"
    assert load_scenario(rewritten(scenario, tmp_path, encoding)) == load_scenario(scenario)

    plain_config = tmp_path / "plain-planner.toml"  # beside it: its plan log is relative
    plain_config.write_bytes(PLANNER.read_bytes())
    assert load_config(rewritten(PLANNER, tmp_path, encoding)) == load_config(plain_config)

    for write, suffix in ((write_qgc_plan, ".plan"), (write_wpl, ".waypoints")):
        plain = tmp_path / f"asv1{suffix}"
        write(plain, mission(), home=(47.0, 8.0, 0.0))
        assert read_mission(rewritten(plain, tmp_path, encoding)) == read_mission(plain)

    zenoh_file = tmp_path / "zenoh.json5"
    zenoh_file.write_text('{\n  // a comment, as JSON5 allows\n  mode: "client",\n}\n')
    conf = zenoh_config(config_file=rewritten(zenoh_file, tmp_path, encoding))
    assert json.loads(conf.get_json("mode")) == "client"

    formations = tmp_path / "formations.json"
    formations.write_text(
        json.dumps([{"name": "wide", "slots": [{"east": e, "north": 0.0} for e in (-90, 0, 90)]}])
    )
    ((name, slots),) = _file_formations(rewritten(formations, tmp_path, encoding))
    assert name == "wide" and slots.tolist() == [[-90.0, 0.0], [0.0, 0.0], [90.0, 0.0]]


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (codecs.BOM_UTF8 + b"lat = 47.0 # \xff\n", "is not UTF-8 text (byte 16)"),
        (b"lat = 47.0 # \xff\n", "is not UTF-8 text (byte 13)"),
        (codecs.BOM_UTF16_LE + "lat".encode("utf-16-le") + b"\x00\xd8", "is not UTF-16 text"),
        ("lat = 47.0\n".encode("utf-16-le"), "a NUL at byte 1: UTF-16 without its mark"),
    ],
)
def test_text_that_is_neither_is_refused_naming_the_byte(data, reason, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_bytes(data)
    with pytest.raises(InputFileError, match=reason.replace("(", r"\(").replace(")", r"\)")):
        read_text(path)
