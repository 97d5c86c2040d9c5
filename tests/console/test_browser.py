"""The operator console in a real headless Chromium, against a running loop on loopback.

`mission-sim run` (paper-multi, three vessels, each vessel's MAVLink through a UDP relay whose
link the test can cut), `mission-planner serve` and `mission-planner console` as processes, as
`mission-planner demo --console` runs them; the page driven by Playwright. The tests run in
order on one loop: what the page shows, a re-placement previewed and committed, a pause that
holds back the uploads until resume while a vessel cut off turns lost, hold all, hold all sent
while a re-placement waits for a stalled daemon, the token of a console bound off the loopback,
and a console started late marking the plan it found in the status as made before it joined.
"""

from __future__ import annotations

import contextlib
import re
import signal
import socket
import sqlite3
import subprocess
import sys
import time
import tomllib
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import tomli_w
import zenoh

from mission_planner.loop import LoopFiles, LoopProcesses, write_loop_files
from mission_planner.mavlink.state import HEARTBEAT_LOST_AFTER_S
from mission_planner.service.bus import ask_status
from protocol.messages import PlannerStatus
from protocol.scenario import load_scenario
from protocol.scenarios import scenario_dir
from protocol.zenoh_config import zenoh_config
from tests.support.browser import chromium_missing, chromium_page
from tests.support.hosts import LossyUdpProxy
from tests.support.net import free_port, free_ports, wait_for

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.browser,
    pytest.mark.timeout(240),
    pytest.mark.skipif(chromium_missing() is not None, reason=str(chromium_missing())),
]

VESSELS = ("asv1", "asv2", "asv3")
TARGETS = ("auv1", "auv2", "auv3")
TOKEN = "the-fleet-token-0123456789"


@dataclass
class Loop:
    files: LoopFiles
    work: Path
    url: str
    proxies: dict[str, LossyUdpProxy]
    session: zenoh.Session
    processes: LoopProcesses

    def status(self) -> PlannerStatus:
        return ask_status(self.session, "auvloc", timeout_s=3.0)

    def plans(self) -> list[tuple[str, str]]:
        with contextlib.closing(sqlite3.connect(self.files.plan_log)) as db:
            return db.execute(
                "SELECT plan_id, reason FROM plans WHERE executed = 1 ORDER BY rowid"
            ).fetchall()

    def uploads(self) -> list[tuple[str, str, str | None]]:
        with contextlib.closing(sqlite3.connect(self.files.plan_log)) as db:
            return db.execute(
                "SELECT plan_id, vessel, result FROM uploads ORDER BY upload_id"
            ).fetchall()


def client_session(endpoint: str) -> zenoh.Session:
    """A zenoh client of ``endpoint``, once something listens there (bounded)."""
    deadline = time.monotonic() + 20.0
    while True:
        try:
            return zenoh.open(zenoh_config(mode="client", connect=[endpoint]))
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    work = tmp_path_factory.mktemp("console-loop")
    ports = dict(zip(VESSELS, free_ports(len(VESSELS), socket.SOCK_DGRAM), strict=True))
    document = tomllib.loads((scenario_dir() / "paper-multi.toml").read_text())
    for vessel in document["vessels"]:
        vessel["mavlink"] = f"udpin:127.0.0.1:{ports[vessel['id']]}"
    scenario = work / "paper-multi.toml"
    scenario.write_text(tomli_w.dumps(document))
    with contextlib.ExitStack() as stack:
        proxies = {
            vessel: stack.enter_context(LossyUdpProxy(port, drop=0.0, duplicate=0.0, seed=index))
            for index, (vessel, port) in enumerate(ports.items())
        }
        files = write_loop_files(
            load_scenario(scenario),
            work / "run",
            # No drift replans: the tests count the plans they cause.
            policy={"replan_threshold": 1000.0},
            connections={v: f"udpout:127.0.0.1:{p.port}" for v, p in proxies.items()},
        )
        processes = stack.enter_context(
            LoopProcesses(files, work / "run", speed="5", duration_s=100_000.0)
        )
        processes.start_sim()
        url = processes.start_console(free_port())
        processes.start_planner()
        session = stack.enter_context(client_session(files.sim_endpoint))
        result = Loop(files, work / "run", url, proxies, session, processes)

        def placed() -> bool:
            processes.check()
            with contextlib.suppress(Exception):
                status = result.status()
                return status.plan is not None and all(
                    v.mission == "on station" for v in status.vessels
                )
            return False

        assert wait_for(placed, timeout_s=90.0, poll_s=0.5), processes.log("planner")
        yield result


@pytest.fixture(scope="module")
def page(loop):
    """The console open in Chromium (each test also stands alone: ``-k`` picks one)."""
    with chromium_page() as page:
        page.goto(loop.url)
        yield page


def vessel_link(page, vessel: str) -> str | None:
    return page.get_attribute(f'#layer-vessels g.vessel[data-vessel="{vessel}"]', "data-link")


def confirm(page, button: str) -> None:
    page.click(button)
    page.wait_for_selector("#confirm[open]")
    page.click("#confirm-yes")


def test_the_page_shows_every_vessel_and_one_ellipse_per_target_within_10_s(loop, page):
    opened = time.monotonic()
    page.goto(loop.url)
    page.wait_for_function(
        """() => document.querySelectorAll('#layer-vessels g.vessel').length === 3
              && document.querySelectorAll('#layer-ellipses ellipse.sigma1').length === 3""",
        timeout=10_000,
    )
    print(f"\nevery vessel and ellipse on the map {time.monotonic() - opened:.2f} s after opening")
    ellipses = page.eval_on_selector_all(
        "#layer-ellipses g",
        "groups => groups.map(g => [g.dataset.target, g.querySelectorAll('.sigma1').length,"
        " g.querySelectorAll('.sigma2').length])",
    )
    assert sorted(ellipses) == [[target, 1, 1] for target in TARGETS]
    assert sorted(
        page.eval_on_selector_all("#layer-targets g", "gs => gs.map(g => g.dataset.target)")
    ) == list(TARGETS)
    assert {vessel: vessel_link(page, vessel) for vessel in VESSELS} == dict.fromkeys(
        VESSELS, "online"
    )
    assert page.locator("#layer-slots rect.slot").count() == 3
    assert page.locator("#layer-area polygon").count() == 1
    rows = page.eval_on_selector_all(
        "#vessels tbody tr", "rows => rows.map(r => [r.dataset.id, r.cells[1].textContent])"
    )
    assert sorted(rows) == [[vessel, "online"] for vessel in VESSELS]
    assert page.locator("#plans tbody tr[data-kind='first']").count() == 1
    # This console was up before the daemon: it heard the first plan published, at a known time.
    assert page.inner_text("#plans thead th:first-child") == "heard"
    heard = page.inner_text("#plans tbody tr[data-kind='first'] td:first-child")
    assert re.fullmatch(r"\d\d:\d\d:\d\d", heard), heard
    assert page.get_attribute("#planner-state", "data-state") == "planning"
    assert page.inner_text("#f-now") != "–" and page.inner_text("#f-plan") != "–"
    page.wait_for_function(
        "() => /; now holding$/.test(document.getElementById('plan-line').textContent)"
    )
    # The cursor's position in WGS84 near the datum (47 N, 8 E).
    box = page.locator("#map").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    assert "47.00" in page.inner_text("#cursor") and "8.00" in page.inner_text("#cursor")
    # Every update is measured in the page with the Performance API (bench/console.py reads the
    # same measures at 50 x 50); the times are printed, not judged: a busy machine stretches them.
    page.wait_for_function(
        "() => performance.getEntriesByName('console-update-painted').length >= 3"
    )
    script, painted = page.evaluate(
        "() => ['console-update', 'console-update-painted']"
        ".map(n => performance.getEntriesByName(n).map(e => e.duration))"
    )
    assert len(script) >= len(painted) >= 3
    print(f"an update's script max {max(script):.1f} ms, to the next paint max {max(painted):.1f}")


def test_re_place_now_previews_the_formation_then_commits_it(loop, page):
    before = loop.status()
    with page.expect_response(lambda response: "/api/replan" in response.url) as answer:
        page.click("#act-replan")
    preview = answer.value.json()
    page.wait_for_selector("#preview-panel:not([hidden])")
    assert page.locator("#layer-preview-slots rect.slot.preview").count() == 3
    assert page.locator("#layer-preview polyline.preview-line").count() == 3
    assert "Proposed formation: F" in page.inner_text("#preview-text")
    assert loop.status().replans == before.replans  # a dry run changes nothing
    page.click("#preview-commit")
    assert wait_for(lambda: loop.status().replans == before.replans + 1, timeout_s=10.0)
    plan = loop.status().plan
    assert plan.reason.startswith("operator")
    assert [(s.vessel, s.east, s.north) for s in plan.slots] == [
        (s["vessel"], s["east"], s["north"]) for s in preview["slots"]
    ]
    page.wait_for_selector("#preview-panel[hidden]", state="attached")
    page.wait_for_selector("#plans tbody tr[data-kind='operator']")


def test_pause_stops_the_uploads_until_resume_and_a_vessel_cut_off_turns_lost(loop, page):
    confirm(page, "#act-pause")
    page.wait_for_selector("#planner-state[data-state='paused']")
    assert loop.status().state == "paused"
    plans, uploads = loop.plans(), loop.uploads()
    cut = time.monotonic()
    loop.proxies["asv3"].drop = 1.0  # a fleet change: the planner would re-place at once
    stale = page.wait_for_selector(
        '#layer-vessels g.vessel[data-vessel="asv3"][data-link="stale"]', timeout=15_000
    )
    stale_s = time.monotonic() - cut
    assert stale.query_selector("rect.halo.stale") is not None  # a diamond, not only a colour
    lost = page.wait_for_selector(
        '#layer-vessels g.vessel[data-vessel="asv3"][data-link="lost"]', timeout=20_000
    )
    lost_s = time.monotonic() - cut
    print(f"\nasv3 stale on the map after {stale_s:.1f} s, lost after {lost_s:.1f} s")
    # Not before its heartbeats were missed that long (the last came at most 1 s before the cut);
    # how much later, on a busy machine, is no matter for a test.
    assert stale_s < lost_s and lost_s >= HEARTBEAT_LOST_AFTER_S - 1.0
    assert lost.query_selector("path.cross.lost") is not None
    assert "LOST" in lost.text_content()
    assert page.inner_text('#vessels tr[data-id="asv3"] td:nth-child(2)') == "LOST"
    # Watch a few status periods more: nothing planned, nothing uploaded.
    assert not wait_for(lambda: loop.plans() != plans, timeout_s=4.0, poll_s=0.2)
    assert loop.uploads() == uploads
    confirm(page, "#act-resume")
    page.wait_for_selector("#planner-state[data-state='planning']")

    def replaced() -> bool:
        new = [plan_id for plan_id, reason in loop.plans() if "lost asv3" in reason]
        done = {(v, r) for p, v, r in loop.uploads() if new and p == new[-1]}
        return {("asv1", "ok"), ("asv2", "ok")} <= done

    assert wait_for(replaced, timeout_s=20.0, poll_s=0.2), loop.plans()
    page.wait_for_selector("#plans tbody tr[data-kind='vessel lost']")
    loop.proxies["asv3"].drop = 0.0
    page.wait_for_function(
        "() => [...document.querySelectorAll('#layer-vessels g.vessel')]"
        ".every(g => g.dataset.link === 'online')",
        timeout=20_000,
    )


def test_hold_all_stops_every_vessel_until_resume(loop, page):
    confirm(page, "#act-hold")
    assert wait_for(lambda: all(v.mode == "HOLD" for v in loop.status().vessels), timeout_s=15.0), (
        loop.status().vessels
    )
    assert loop.status().state == "paused"
    page.wait_for_selector("#planner-state[data-state='paused']")
    page.wait_for_function(
        "() => [...document.querySelectorAll('#vessels tbody tr')]"
        ".every(r => r.cells[2].textContent === 'HOLD')"
    )
    confirm(page, "#act-resume")
    assert wait_for(lambda: all(v.mode == "AUTO" for v in loop.status().vessels), timeout_s=20.0), (
        loop.status().vessels
    )


def test_hold_all_is_sent_while_a_re_place_waits_for_a_stalled_daemon(loop, page):
    planner = loop.processes.planner
    assert planner is not None
    page.wait_for_selector("#act-replan:enabled", timeout=10_000)  # a fresh status, not paused
    planner.send_signal(signal.SIGSTOP)  # the daemon stalls: the dry run waits for its answer
    try:
        with page.expect_request(lambda request: "/api/replan" in request.url):
            page.click("#act-replan")
        page.wait_for_selector("#act-replan:disabled", state="attached")
        assert page.is_enabled("#act-hold")
        with page.expect_request(lambda request: "/api/hold" in request.url):
            confirm(page, "#act-hold")
        assert page.is_disabled("#act-hold")  # one hold at a time
        assert page.is_disabled("#act-pause")  # the other actions wait for both
    finally:
        planner.send_signal(signal.SIGCONT)
    assert wait_for(lambda: all(v.mode == "HOLD" for v in loop.status().vessels), timeout_s=15.0), (
        loop.status().vessels
    )
    # Both answered (the dry run's preview forgotten): resume, as the hold test does.
    page.wait_for_selector("#act-resume:enabled", timeout=20_000)
    if page.is_visible("#preview-panel"):
        page.click("#preview-cancel")
    confirm(page, "#act-resume")
    assert wait_for(lambda: all(v.mode == "AUTO" for v in loop.status().vessels), timeout_s=20.0), (
        loop.status().vessels
    )


def post(url: str, token: str) -> int:
    request = urllib.request.Request(
        url,
        data=b"{}",
        method="POST",
        headers={"Content-Type": "application/json", "Authorization": f"Bearer {token}"},
    )
    try:
        with urllib.request.urlopen(request, timeout=10.0) as response:
            return response.status
    except urllib.error.HTTPError as exc:
        return exc.code


@contextlib.contextmanager
def another_console(loop: Loop, log_path: Path, host: str, *options: str) -> Iterator[str]:
    """A second `mission-planner console` on ``host`` (and a free port), started now; the URL
    of its page on 127.0.0.1 once it serves."""
    port = free_port()
    with log_path.open("wb") as log:
        console = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "mission_planner",
                "console",
                "--connect",
                loop.files.sim_endpoint,
                "--http",
                f"{host}:{port}",
                *options,
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    try:
        assert wait_for(lambda: "console at" in log_path.read_text(), timeout_s=20.0)
        yield f"http://127.0.0.1:{port}/"
    finally:
        console.terminate()
        console.wait(20)


def test_off_the_loopback_a_wrong_token_is_refused(loop, page, tmp_path):
    token_file = tmp_path / "console.token"
    token_file.write_text(TOKEN + "\n")
    token_file.chmod(0o600)
    log_path = tmp_path / "console.log"
    # Any address: the test talks to 127.0.0.1 only.
    with another_console(loop, log_path, "0.0.0.0", "--token-file", str(token_file)) as url:
        page.goto(url)
        page.wait_for_selector("#token-dialog[open]")
        page.fill("#token-input", "not-the-fleet-token")
        page.click("#token-dialog button")
        page.wait_for_function(
            "() => document.querySelector('#token-text').textContent.includes('refused')"
        )
        assert page.locator("#token-dialog[open]").count() == 1
        assert page.evaluate("window.auvlocConsole.frames") == 0
        assert page.locator("#layer-vessels g.vessel").count() == 0
        assert post(url + "api/hold", "not-the-fleet-token") == 401
        assert loop.status().state == "planning"  # the hold was not passed on
        assert wait_for(lambda: "refused request (bad_token)" in log_path.read_text(), 5.0)
        page.fill("#token-input", TOKEN)
        page.click("#token-dialog button")
        page.wait_for_function(
            "() => document.querySelectorAll('#layer-vessels g.vessel').length === 3",
            timeout=10_000,
        )


def test_a_console_started_late_marks_the_plan_it_found_as_made_before(loop, page, tmp_path):
    plan_id = loop.status().plan.plan_id
    with another_console(loop, tmp_path / "console.log", "127.0.0.1") as url:
        page.goto(url)
        row = f"#plans tbody tr[data-plan='{plan_id}']"
        page.wait_for_selector(row, timeout=10_000)
        heard = page.inner_text(f"{row} td:first-child")
        assert re.fullmatch(r"before \d\d:\d\d:\d\d", heard), heard
        assert "the estimates' time base" in page.get_attribute(f"{row} td:first-child", "title")
