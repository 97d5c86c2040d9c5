"""`mission-sim run` as a process: exit codes, errors, status, clean stop on Ctrl-C and SIGTERM."""

import contextlib
import copy
import os
import pty
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest
import tomli_w
import zenoh

from mission_planner.plan import plan_command_run
from protocol import keys
from protocol.messages import SimClock, decode
from protocol.missions import read_wpl, slot_mission, write_wpl
from protocol.scenarios import scenario_dir
from protocol.zenoh_config import zenoh_config
from tests.support.net import LOOPBACK, free_port, free_ports, wait_for

pytestmark = pytest.mark.io

SCENARIOS = scenario_dir()
MISSION_SIM = str(Path(sys.executable).parent / "mission-sim")
MISSION_PLANNER = str(Path(sys.executable).parent / "mission-planner")


def write_scenario(directory: Path, change=lambda data: None) -> Path:
    """paper-multi on free UDP ports (changed by ``change``) as a TOML file."""
    data = tomllib.loads((SCENARIOS / "paper-multi.toml").read_text())
    data = copy.deepcopy(data)
    ports = free_ports(len(data["vessels"]), socket.SOCK_DGRAM)  # all different
    for vessel, port in zip(data["vessels"], ports, strict=True):
        vessel["mavlink"] = f"udpin:{LOOPBACK}:{port}"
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


def test_a_short_run_at_full_speed_is_quiet_in_a_pipe_and_exits_0(tmp_path):
    path = write_scenario(tmp_path)
    listen = f"tcp/{LOOPBACK}:{free_port()}"
    result = mission_sim("run", str(path), "--speed", "max", "--duration", "30", "--listen", listen)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    assert result.stdout == ""


@pytest.mark.io
def test_a_connect_endpoint_nobody_listens_on_is_said_and_the_run_goes_on(tmp_path):
    path = write_scenario(tmp_path)
    dead = f"tcp/{LOOPBACK}:{free_port()}"
    listen = f"tcp/{LOOPBACK}:{free_port()}"
    own = ("--listen", f"tcp/{LOOPBACK}:{free_port()}")
    alone = mission_sim(
        "run", str(path), "--speed", "max", "--duration", "5", "--connect", dead, *own
    )
    assert alone.returncode == 0, alone.stderr
    assert alone.stderr == (
        f"zenoh: reached none of {dead}: the simulator runs on, and joins them when they come up\n"
    )
    with zenoh.open(zenoh_config(mode="peer", listen=[listen])):
        joined = mission_sim(
            "run", str(path), "--speed", "max", "--duration", "5", "--connect", listen, *own
        )
    assert joined.returncode == 0, joined.stderr
    assert joined.stderr == ""


def test_a_udp_endpoint_another_process_holds_is_refused_not_shared(tmp_path):
    # pymavlink binds with SO_REUSEADDR: a second simulator on the same udpin ports started
    # without a word and took over a running daemon's links.
    path = write_scenario(tmp_path)
    first = tomllib.loads(path.read_text())["vessels"][0]["mavlink"]
    host, port = first.removeprefix("udpin:").rsplit(":", 1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as pymavlink's are
        holder.bind((host, int(port)))
        result = mission_sim(
            "run", str(path), "--speed", "max", "--duration", "5",
            "--listen", f"tcp/{LOOPBACK}:{free_port()}",
        )  # fmt: skip
    assert result.returncode == 1
    assert result.stderr.strip().endswith(
        f"vessels[0].mavlink: cannot open '{first}': {host}:{port} is in use by another process"
    )


def on_a_terminal(command: list[str], env: dict[str, str], timeout_s: float = 120.0) -> str:
    """What ``command`` writes to its stderr when that is a terminal (a pseudo-terminal)."""
    controller, terminal = pty.openpty()
    process = subprocess.Popen(
        command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=terminal, env=env
    )
    os.close(terminal)
    output = b""
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([controller], [], [], 0.5)
            if ready:
                try:
                    chunk = os.read(controller, 65536)
                except OSError:  # the other end closed: the process has ended
                    break
                if not chunk:
                    break
                output += chunk
            elif process.poll() is not None:
                break
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        os.close(controller)
    return output.decode(errors="replace")


TERMINAL_ENV = {**os.environ, "TERM": "xterm-256color", "COLUMNS": "200"}
TERMINAL_ENV.pop("NO_COLOR", None)
COLOUR = re.compile(r"\x1b\[[0-9;]*(3[0-7]|9[0-7]|38;[25])[0-9;]*m")


def test_a_run_at_full_speed_shows_its_status_on_a_terminal(tmp_path):
    path = write_scenario(tmp_path)
    listen = f"tcp/{LOOPBACK}:{free_port()}"
    output = on_a_terminal(
        [MISSION_SIM, "run", str(path), "--speed", "max", "--duration", "30", "--listen", listen],
        TERMINAL_ENV,
    )
    assert "t      30.0 s (max)" in output
    assert "asv1 MANUAL" in output and "mean error" in output


@pytest.mark.parametrize("no_color", [False, True], ids=["colour", "no-color"])
def test_no_color_turns_colour_and_progress_off_on_a_terminal(tmp_path, no_color):
    env = {**TERMINAL_ENV, **({"NO_COLOR": "1"} if no_color else {})}
    path = str(write_scenario(tmp_path))
    refused = on_a_terminal([MISSION_SIM, "run", path, "--speed", "x"], env)
    assert "'x' is neither a positive number nor 'max'" in refused
    assert bool(COLOUR.search(refused)) is not no_color
    listen = f"tcp/{LOOPBACK}:{free_port()}"
    ran = on_a_terminal(
        [MISSION_SIM, "run", path, "--speed", "max", "--duration", "10", "--listen", listen], env
    )
    assert ("t      10.0 s (max)" in ran) is not no_color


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
        (["--speed", "0"], "Invalid value for --speed: '0' is neither a positive number nor 'max'"),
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


def one_boat(directory: Path, mavlink: str, **target: float) -> tuple[Path, Path]:
    """(a scenario of one boat on ``mavlink`` and one target, a slot mission for the boat)."""
    scenario = directory / "one-boat.toml"
    scenario.write_text(
        tomli_w.dumps(
            {
                "datum": {"lat": 47.0, "lon": 8.0},
                "targets": [{"id": "auv1", "east": 0.0, "north": 0.0, "depth": 30.0, **target}],
                "vessels": [
                    {"id": "asv1", "sysid": 1, "mavlink": mavlink, "east": -50.0, "north": 0.0}
                ],
            }
        )
    )
    mission = directory / "asv1.waypoints"
    write_wpl(mission, slot_mission(47.0001, 8.0002), home=(47.0, 8.0, 0.0))
    return scenario, mission


@contextlib.contextmanager
def simulating(scenario: Path, stderr: Path) -> Iterator[subprocess.Popen]:
    """`mission-sim run SCENARIO --speed 5` (its stderr to ``stderr``) until the block ends: then
    SIGTERM and its exit, killed if it outlives the block by 30 s."""
    listen = f"tcp/{LOOPBACK}:{free_port()}"
    with stderr.open("w") as log:
        process = subprocess.Popen(
            [MISSION_SIM, "run", str(scenario), "--speed", "5", "--listen", listen],
            stdout=subprocess.DEVNULL,
            stderr=log,
        )
        try:
            yield process
            process.send_signal(signal.SIGTERM)
            process.wait(timeout=30)
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()


def upload(connection: str, mission: Path) -> subprocess.CompletedProcess:
    command = [MISSION_PLANNER, "upload", "--to", connection, "--wpl", str(mission), "--verify"]
    return subprocess.run(
        [*command, "--timeout", "20"], capture_output=True, text=True, timeout=60, check=False
    )


def test_one_vessel_serves_mavlink_and_takes_a_mission(tmp_path):
    port = free_port(socket.SOCK_DGRAM)
    scenario, mission = one_boat(tmp_path, f"udpin:{LOOPBACK}:{port}", ve=0.5)
    with simulating(scenario, tmp_path / "sim.err") as process:
        uploaded = upload(f"udpout:{LOOPBACK}:{port}", mission)
    assert uploaded.returncode == 0, uploaded.stderr
    assert uploaded.stderr == (
        "system 1 accepted 2 items after the home placeholder, downloaded back and identical\n"
    )
    assert process.returncode == 0, (tmp_path / "sim.err").read_text()


def test_upload_verify_of_a_planned_path_sees_the_rover_read_back_and_calls_it_identical(tmp_path):
    # The simulator keeps items as a Rover does (param2 0, DO_CHANGE_SPEED in frame 0): the
    # comparison of every field called the path of single-beacon's plan a MISMATCH at item 1.
    port = free_port(socket.SOCK_DGRAM)
    scenario, _ = one_boat(tmp_path, f"udpin:{LOOPBACK}:{port}", ve=0.5)
    plan_command_run("single-beacon", wpl_dir=tmp_path / "planned")
    mission = tmp_path / "planned" / "asv1.waypoints"
    items, _ = read_wpl(mission)
    with simulating(scenario, tmp_path / "sim.err") as process:
        uploaded = upload(f"udpout:{LOOPBACK}:{port}", mission)
    assert uploaded.returncode == 0, uploaded.stderr
    assert uploaded.stderr == (
        f"system 1 accepted {len(items)} items after the home placeholder, downloaded back and "
        "identical\n"
    )
    assert process.returncode == 0, (tmp_path / "sim.err").read_text()


def accepts(port: int) -> bool:
    """Whether something listens on loopback TCP ``port`` (connected to, then hung up on)."""
    try:
        socket.create_connection((LOOPBACK, port), timeout=1.0).close()
    except OSError:
        return False
    return True


def test_a_vessel_on_tcpin_serves_one_ground_station_after_another(tmp_path):
    # as ArduPilot SITL's TCP port: a ground station connects, uploads, hangs up; the next one too
    port = free_port()
    scenario, mission = one_boat(tmp_path, f"tcpin:{LOOPBACK}:{port}")
    with simulating(scenario, tmp_path / "sim.err") as process:
        # listening yet? (a first ground station that connects and hangs up at once)
        assert wait_for(lambda: accepts(port), timeout_s=30.0)
        uploads = [upload(f"tcp:{LOOPBACK}:{port}", mission) for _ in range(2)]
    for uploaded in uploads:
        assert uploaded.returncode == 0, uploaded.stderr
        assert uploaded.stderr.endswith("downloaded back and identical\n")
    assert process.returncode == 0, (tmp_path / "sim.err").read_text()


def test_a_wait_keeps_to_real_time_until_its_token_is_alive(tmp_path):
    endpoint = f"tcp/{LOOPBACK}:{free_port()}"
    ready, gate = "auvloc/alive/test/ready", "auvloc/alive/test/gate"
    command = [MISSION_SIM, "run", str(write_scenario(tmp_path)), "--speed", "max"]
    command += ["--duration", "200", "--wait-for", f"0:{ready}", "--wait-for", f"20:{gate}"]
    process = subprocess.Popen(
        [*command, "--listen", endpoint], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    clocks: list[float] = []
    try:
        with zenoh.open(zenoh_config(connect=[endpoint])) as session:
            session.declare_subscriber(
                keys.sim_clock("auvloc"),
                lambda sample: clocks.append(decode(SimClock, sample.payload.to_bytes()).time),
            )
            with session.liveliness().declare_token(ready):
                assert wait_for(lambda: clocks and clocks[-1] >= 20.0, timeout_s=60.0)
                time.sleep(2.0)  # at full speed the clock would run to 200 s meanwhile
                waited = list(clocks)
                with session.liveliness().declare_token(gate):
                    _, stderr = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, stderr
    assert waited[0] < 15.0  # real time (since the start) until the first token
    assert 20.0 <= max(waited) <= 25.0  # real time again from 20 s
    assert clocks[-1] == 200.0
