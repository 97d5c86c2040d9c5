"""`mission-sim run` as a process: exit codes, errors, status, clean stop on Ctrl-C and SIGTERM."""

import copy
import signal
import subprocess
import sys
import threading
import tomllib
from pathlib import Path

import pytest
import tomli_w
import zenoh

from protocol import keys
from protocol.messages import SimClock, decode
from protocol.scenarios import scenario_dir
from protocol.zenoh_config import zenoh_config
from tests.support.net import LOOPBACK, free_port, wait_for

SCENARIOS = scenario_dir()
MISSION_SIM = str(Path(sys.executable).parent / "mission-sim")


def write_scenario(directory: Path, change=lambda data: None) -> Path:
    """paper-multi on free UDP ports (changed by ``change``) as a TOML file."""
    data = tomllib.loads((SCENARIOS / "paper-multi.toml").read_text())
    data = copy.deepcopy(data)
    for vessel in data["vessels"]:
        vessel["mavlink"] = f"udpin:{LOOPBACK}:{free_port(kind=2)}"
    change(data)
    path = directory / "scenario.toml"
    path.write_text(
        tomli_w.dumps(
            {table: data[table] for table in ("datum", "noise", "planner", "targets", "vessels")}
        )
    )
    return path


def mission_sim(*args, timeout=120):
    return subprocess.run(
        [MISSION_SIM, *args], capture_output=True, text=True, timeout=timeout, check=False
    )


def test_a_short_run_at_full_speed_reports_and_exits_0(tmp_path):
    path = write_scenario(tmp_path)
    listen = f"tcp/{LOOPBACK}:{free_port()}"
    result = mission_sim("run", str(path), "--speed", "max", "--duration", "30", "--listen", listen)
    assert result.returncode == 0, result.stderr
    assert "t      30.0 s (max)" in result.stderr
    assert "asv1 MANUAL" in result.stderr and "mean error" in result.stderr


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (
            lambda d: d["vessels"][1].update(max_speed=-1.0),
            "vessels[1].max_speed: Input should be greater than 0",
        ),
        (
            lambda d: d["vessels"][2].update(mavlink=d["vessels"][0]["mavlink"]),
            "vessels[2].mavlink: duplicate mavlink",
        ),
        (
            lambda d: d["vessels"][0].update(signing_key="nowhere.key"),
            "vessels[0].signing_key: no such file",
        ),
    ],
    ids=["negative-speed", "shared-endpoint", "missing-key"],
)
def test_a_bad_scenario_is_refused_naming_file_and_key(tmp_path, change, expected):
    path = write_scenario(tmp_path, change)
    result = mission_sim("run", str(path), "--duration", "1")
    assert result.returncode == 2
    assert f"{path}: {expected}" in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--speed", "fast"], "'fast' is neither a positive number nor 'max'"),
        (["--speed", "0"], "'0' is neither a positive number nor 'max'"),
        (["--listen", "127.0.0.1:7447"], "'127.0.0.1:7447' is not <protocol>/<address>"),
    ],
    ids=["speed-word", "speed-zero", "endpoint"],
)
def test_bad_options_are_refused(tmp_path, args, expected):
    result = mission_sim("run", str(write_scenario(tmp_path)), "--duration", "1", *args)
    assert result.returncode == 2
    assert expected in result.stderr


def test_a_missing_scenario_file_is_bad_input(tmp_path):
    result = mission_sim("run", str(tmp_path / "none.toml"))
    assert result.returncode == 2
    assert f"{tmp_path / 'none.toml'}: (file): no such file" in result.stderr


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_signal_stops_a_run_cleanly(tmp_path, signum):
    endpoint = f"tcp/{LOOPBACK}:{free_port()}"
    process = subprocess.Popen(
        [MISSION_SIM, "run", str(write_scenario(tmp_path)), "--speed", "5", "--listen", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    clocks = []
    ticking = threading.Event()

    def on_clock(sample):
        clocks.append(decode(SimClock, sample.payload.to_bytes()).time)
        if len(clocks) >= 3:
            ticking.set()

    try:
        with zenoh.open(zenoh_config(connect=[endpoint])) as session:
            subscriber = session.declare_subscriber(keys.sim_clock("auvloc"), on_clock)
            assert wait_for(ticking.is_set, timeout_s=60.0), "the simulator never ticked"
            subscriber.undeclare()
        process.send_signal(signum)
        _, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, stderr
    assert "Traceback" not in stderr
    assert clocks == sorted(clocks)
