"""configs/secure/ as deployed: a router with TLS, user/password authentication and access control
on loopback, the simulator and the planner daemon as its clients, each with its own identity and
the vessels' MAVLink signed. Certificates, passwords and signing keys are made for the test by
configs/secure/make-secrets.sh (openssl) in a scratch directory.
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from typer.testing import CliRunner

from mission_planner.cli import app
from mission_planner.service.bus import ask_status
from mission_planner.service.config import parse_config
from protocol import keys
from protocol.messages import ENCODING, TargetEstimate, encode
from protocol.scenario import read_toml, write_toml
from protocol.zenoh_config import zenoh_config
from tests.support.net import free_port, wait_for

pytestmark = [pytest.mark.io, pytest.mark.timeout(240)]

ROOT = Path(__file__).resolve().parents[2]
SECURE = ROOT / "configs" / "secure"


@contextlib.contextmanager
def running(command: list[str], log: Path) -> Iterator[subprocess.Popen]:
    with log.open("ab") as out:
        process = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, cwd=log.parent)
        try:
            yield process
        finally:
            process.terminate()
            try:
                process.wait(30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(10)


@pytest.fixture(scope="module")
def deployment(tmp_path_factory):
    """configs/secure/ copied to a scratch directory with fresh secrets, and running."""
    if shutil.which("openssl") is None:
        pytest.skip("make-secrets.sh needs openssl")
    work = tmp_path_factory.mktemp("secure")
    for name in ("router.json5", "scenario.toml", "make-secrets.sh"):
        shutil.copy(SECURE / name, work / name)
    planner = parse_config(read_toml(SECURE / "planner.toml"))
    # The plan log here, not in the compose file's volume.
    log = planner.log.model_copy(update={"plan_log": "planner.sqlite"})
    write_toml(planner.model_copy(update={"log": log}), work / "planner.toml")
    subprocess.run(
        ["sh", str(work / "make-secrets.sh"), str(work / "secrets"), "localhost", "127.0.0.1"],
        check=True,
        capture_output=True,
    )
    endpoint = f"tls/localhost:{free_port()}"
    python = [sys.executable, "-m"]
    with contextlib.ExitStack() as stack:
        router = stack.enter_context(
            running(
                [*python, "mission_planner", "router", "--zenoh-config", "router.json5",
                 "--listen", endpoint.replace("localhost", "127.0.0.1")],
                work / "router.log",
            )
        )  # fmt: skip
        assert wait_for(
            lambda: "router up" in (work / "router.log").read_text() or router.poll() is not None,
            timeout_s=30.0,
            poll_s=0.1,
        )
        assert router.poll() is None, (work / "router.log").read_text()
        operator = stack.enter_context(session(work, "operator", endpoint))
        sim = stack.enter_context(
            running(
                [*python, "sim", "run", "scenario.toml", "--speed", "10", "--connect", endpoint],
                work / "sim.log",
            )
        )
        planner = stack.enter_context(
            running(
                [*python, "mission_planner", "serve", "--config", "planner.toml",
                 "--connect", endpoint],
                work / "serve.log",
            )
        )  # fmt: skip

        def on_station() -> bool:
            for process, name in ((router, "router"), (sim, "sim"), (planner, "serve")):
                assert process.poll() is None, (work / f"{name}.log").read_text()
            try:
                status = ask_status(operator, "auvloc", timeout_s=1.0)
            except RuntimeError:
                return False
            return status.plan is not None and all(v.mode == "AUTO" for v in status.vessels)

        assert wait_for(on_station, timeout_s=120.0, poll_s=0.5), (work / "serve.log").read_text()
        yield work, endpoint, operator


@contextlib.contextmanager
def session(work: Path, identity: str, endpoint: str) -> Iterator[zenoh.Session]:
    conf = zenoh_config(config_file=work / "secrets" / f"{identity}.json5", connect=[endpoint])
    with zenoh.open(conf) as opened:
        yield opened


def cli(*arguments: str):
    return CliRunner().invoke(app, list(arguments))


def test_an_anonymous_client_cannot_even_connect(deployment):
    _, endpoint, _ = deployment
    result = cli("replan", "--dry-run", "--connect", endpoint, "--timeout", "3")

    assert result.exit_code == 1
    assert f"cannot open a zenoh client session at {endpoint}" in result.stderr


def test_only_the_operator_identity_gets_a_replan(deployment):
    work, endpoint, _ = deployment
    tracker = str(work / "secrets" / "tracker.json5")
    # A status answers in milliseconds, a dry run within a few seconds: both waits are ample.
    status_as_tracker = cli(
        "status", "--zenoh-config", tracker, "--connect", endpoint, "--timeout", "3"
    )
    as_tracker = cli(
        "replan", "--dry-run", "--zenoh-config", tracker, "--connect", endpoint, "--timeout", "10"
    )
    as_operator = cli(
        "replan", "--dry-run", "--json", "--zenoh-config",
        str(work / "secrets" / "operator.json5"), "--connect", endpoint,
    )  # fmt: skip

    # Authenticated, but the router routes neither query to the planner: zenoh answers as if
    # no daemon were there, and the line names both causes.
    assert status_as_tracker.exit_code == 1
    assert (
        "no planner daemon answered on auvloc/planner/status (none is on the bus, or your "
        "identity, user tracker, may not ask it)"
    ) in status_as_tracker.stderr
    assert as_tracker.exit_code == 1
    assert "no planner daemon answered on auvloc/planner/replan" in as_tracker.stderr
    assert "your identity, user tracker, may not ask it" in as_tracker.stderr
    assert as_operator.exit_code == 0, as_operator.stderr
    assert '"slots"' in as_operator.stdout


def test_the_operator_sees_the_estimates_the_console_draws(deployment):
    work, endpoint, _ = deployment
    heard: list[str] = []
    with session(work, "operator", endpoint) as as_operator:
        subscriber = as_operator.declare_subscriber(
            keys.target_estimates_all("auvloc"), lambda sample: heard.append(str(sample.key_expr))
        )
        assert wait_for(lambda: len(set(heard)) == 3, timeout_s=10.0), heard
        subscriber.undeclare()
    assert sorted(set(heard)) == [
        keys.target_estimate("auvloc", t) for t in ("auv1", "auv2", "auv3")
    ]


def test_estimates_from_identities_that_are_no_tracker_never_reach_the_daemon(deployment):
    work, endpoint, operator = deployment
    before = ask_status(operator, "auvloc")
    forged = TargetEstimate(
        target="auv1",
        time=0.0,
        east=123.0,
        north=-123.0,
        depth=50.0,
        covariance=((0.01, 0.0), (0.0, 0.01)),
    )
    key = keys.target_estimate("auvloc", "auv1")
    with (
        session(work, "operator", endpoint) as as_operator,
        session(work, "vessel", endpoint) as as_vessel,
    ):
        for _ in range(20):
            for intruder in (as_operator, as_vessel):
                intruder.put(key, encode(forged), encoding=zenoh.Encoding(ENCODING))
                intruder.put(key, b'{"schema": 99}')
            time.sleep(0.05)
        # Then ten more of the simulator's: what was forged before them has had its turn.
        sent = ask_status(operator, "auvloc").estimates.accepted
        assert wait_for(
            lambda: ask_status(operator, "auvloc").estimates.accepted >= sent + 10,
            timeout_s=20.0,
        )
    after = ask_status(operator, "auvloc")

    assert after.estimates.accepted > before.estimates.accepted  # the simulator's keep coming
    assert after.rejected.by_cause.get("schema", 0) == before.rejected.by_cause.get("schema", 0)
    assert after.estimates.stale == before.estimates.stale  # time 0: it would have been stale
    assert all(target.east != 123.0 for target in after.targets)


def test_an_unsigned_forged_mavlink_frame_never_changes_a_vessel(deployment):
    work, endpoint, operator = deployment
    before = {v.vessel: v for v in ask_status(operator, "auvloc").vessels}
    mav = mavlink.MAVLink(None, 1, 1)  # asv1's system id, no signing key
    forged = [
        mavlink.MAVLink_heartbeat_message(11, 3, 1, 0, 4, 3).pack(mav),  # MANUAL
        mavlink.MAVLink_global_position_int_message(0, 480000000, 90000000, 0, 0, 0, 0, 0, 0).pack(
            mav
        ),
    ]
    out = keys.mavlink_raw_out(keys.vessel_prefix("auvloc", "asv1"))
    # As the vessels' identity (allowed to publish there) and as the operator (not allowed).
    with (
        session(work, "vessel", endpoint) as as_vessel,
        session(work, "operator", endpoint) as as_operator,
    ):
        for _ in range(20):
            for intruder in (as_vessel, as_operator):
                for frame in forged:
                    intruder.put(out, frame)
            time.sleep(0.05)
        assert wait_for(
            lambda: (
                ask_status(operator, "auvloc").vessels[0].rejected_frames
                >= before["asv1"].rejected_frames + 40
            ),
            timeout_s=10.0,
        )
    time.sleep(1.0)
    after = {v.vessel: v for v in ask_status(operator, "auvloc").vessels}

    # The forged fix is about 110 km north-east of the datum; the vessel is where it drives.
    assert after["asv1"].mode == "AUTO"
    assert abs(after["asv1"].east) < 200.0
    assert abs(after["asv1"].north) < 200.0
    # 20 rounds of two frames from the vessel identity; the operator's never got through.
    assert after["asv1"].rejected_frames - before["asv1"].rejected_frames == 40
