"""The closed-loop run: the simulator, then the planner daemon, and what the bus shows of both.

The vessels start where the scenario puts them and the EKF converges there for ``warmup_s`` (the
"before" window is its last ``window_s``); then the daemon is started, plans, and sends the fleet
to the formation; the "after" window is the run's last ``window_s``. This process records the
ground truth, the estimates and the plans from the bus, shows progress, and summarises: F and the
EKF error before and after, and the CRLB.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from mission_planner.loop.processes import (
    DemoError,
    DemoInputError,
    LoopProcesses,
    write_loop_files,
)
from mission_planner.loop.recorder import DemoRecorder, listening
from mission_planner.loop.summary import DemoSummary, summarise
from mission_planner.service.bus import BusError, ask_status
from protocol import keys
from protocol.messages import PlannerStatus
from protocol.scenario import Scenario
from protocol.vocabulary import PlanMode

__all__ = ["HORIZON_MAX_SPEED", "DemoRun", "run_demo", "simulator_speed"]

_MIN_WINDOW_S = 10.0
_TAKEOVER_TIMEOUT_S = 60.0

HORIZON_MAX_SPEED = 20.0
"""`--speed max` in horizon mode, sim seconds per wall second. The daemon re-plans every period
and streams each vessel's point every second of sim time, in wall time: `survey` for 900 s, mean
distance off the paths 1.5-1.9 m at 10x, 2.0-3.0 m at 20x, 5.6-7.4 m at 40x, and 80-87 m at the
simulator's full speed (some 500x: 9 plans where 70 were made at 20x), on the 2-core machine."""


def simulator_speed(speed: str, mode: PlanMode) -> str:
    """The simulator's ``--speed`` for the demo's: ``max`` is :data:`HORIZON_MAX_SPEED` in
    horizon mode (the waits for the recorder and the take-over stay as at full speed)."""
    return f"{HORIZON_MAX_SPEED:g}" if speed == "max" and mode == "horizon" else speed


@dataclass(frozen=True)
class DemoRun:
    """A closed-loop run: its summary, and everything the bus showed of it."""

    summary: DemoSummary
    recorder: DemoRecorder


class _Takeover:
    """Says (a liveliness token) when the daemon has taken the fleet over: its plan's every
    vessel has its mission uploaded and started, or ``_TAKEOVER_TIMEOUT_S`` have gone by."""

    def __init__(self, session: zenoh.Session, namespace: str, key: str, *, wanted: bool) -> None:
        self._wanted = wanted  # only a run at full speed waits for the take-over
        self._session = session
        self._namespace = namespace
        self._key = key
        self._started_at: float | None = None
        self._next_check = 0.0
        self.token: zenoh.LivelinessToken | None = None

    def start(self) -> None:
        """The daemon has been started."""
        if self._wanted:
            self._started_at = time.monotonic()

    def check(self) -> None:
        """Ask the daemon every half second until it has taken over."""
        now = time.monotonic()
        if self._started_at is None or self.token is not None or now < self._next_check:
            return
        self._next_check = now + 0.5
        try:
            status = ask_status(self._session, self._namespace, timeout_s=1.0)
            done = status.plan is not None and status.uploads >= len(status.plan.slots)
        except BusError:
            done = False
        if done or now - self._started_at > _TAKEOVER_TIMEOUT_S:
            self.token = self._session.liveliness().declare_token(self._key)


def _no_estimate(recorder: DemoRecorder) -> str:
    """The targets the bus carried no estimate of, the usual reason for no plan."""
    missing = recorder.unestimated()
    if not missing:
        return ""
    return f" (the simulator's tracker published no estimate of {', '.join(missing)})"


def run_demo(
    scenario: Scenario,
    work_dir: Path,
    *,
    speed: str = "10",
    duration_s: float = 360.0,
    warmup_s: float = 60.0,
    window_s: float = 30.0,
    on_progress: Callable[[DemoRecorder], None] | None = None,
    connections: dict[str, str] | None = None,
    policy: dict[str, object] | None = None,
    console_port: int | None = None,
    on_console: Callable[[str], None] | None = None,
) -> DemoRun:
    """Run the closed loop on ``scenario`` (see the module docstring) and summarise it.

    At ``speed`` max (:data:`HORIZON_MAX_SPEED` in horizon mode, :func:`simulator_speed`) the
    simulator keeps to real time until this process's recorder is up and,
    from ``warmup_s``, until the daemon has taken the fleet over (every planned vessel's mission
    uploaded and started, or ``_TAKEOVER_TIMEOUT_S`` gone by): the daemon then acts in sim time
    as it would in the field, however fast the rest runs. The windows shrink to a third of what
    follows the warm-up (down to ``_MIN_WINDOW_S``) in a short run.

    ``on_progress`` is called with the recorder about ten times a second; ``connections`` and
    ``policy`` go to :func:`~mission_planner.loop.processes.write_loop_files` (a proxy in a
    vessel's link, other replan settings); with ``console_port`` the operator console runs
    beside the loop on 127.0.0.1:``console_port``, and ``on_console`` is called with its URL once
    it accepts connections.
    """
    room_s = (duration_s - warmup_s) / 3.0
    window_s = min(window_s, room_s)
    if not (room_s >= _MIN_WINDOW_S and window_s >= _MIN_WINDOW_S):  # a NaN too
        raise DemoInputError(
            f"--duration {duration_s:g} s leaves no time to re-place the fleet after the "
            f"{warmup_s:g} s warm-up: give at least {warmup_s + 3.0 * _MIN_WINDOW_S:g} s"
        )
    started = time.monotonic()
    files = write_loop_files(scenario, work_dir, policy=policy, connections=connections)
    namespace = scenario.zenoh.namespace
    recorder = DemoRecorder([t.id for t in scenario.targets], [v.id for v in scenario.vessels])
    taken_over = keys.alive(namespace, "demo", "taken-over")
    status: PlannerStatus | None = None
    with (
        LoopProcesses(
            files,
            work_dir,
            speed=simulator_speed(speed, scenario.planner.mode),
            duration_s=duration_s,
            waits=[(0.0, keys.alive(namespace, "demo", "recorder")), (warmup_s, taken_over)]
            if speed == "max"
            else [],
        ) as loop,
        listening(files, recorder, namespace) as session,
    ):
        sim = loop.start_sim()
        console_url = None if console_port is None else loop.start_console(console_port)
        takeover = _Takeover(session, namespace, taken_over, wanted=speed == "max")
        while sim.poll() is None:
            loop.check()
            if console_url is not None and loop.console_serves():
                if on_console is not None:
                    on_console(console_url)
                console_url = None
            if loop.planner is None and recorder.time_s >= warmup_s:
                loop.start_planner()
                takeover.start()
            takeover.check()
            if on_progress is not None:
                on_progress(recorder)
            if loop.planner is not None and recorder.time_s >= duration_s - 1.0:
                break
            time.sleep(0.1)
        loop.check()
        if loop.planner is None:
            raise DemoError(f"the simulator ended before the warm-up was over:\n{loop.log('sim')}")
        # Asked here, not only while the simulator runs: it may end between two looks (its last
        # sim second is 50 ms at 20x), and the planner's counts stay as they were.
        with contextlib.suppress(Exception):
            status = ask_status(session, namespace, timeout_s=2.0)
        if not recorder.plans:
            raise DemoError(
                f"the planner made no plan{_no_estimate(recorder)}:\n{loop.log('planner')}"
            )
        while sim.poll() is None and time.monotonic() - started < duration_s * 10:
            time.sleep(0.1)
    summary = summarise(
        recorder,
        scenario,
        before=(warmup_s - window_s, warmup_s),
        after=(duration_s - window_s, duration_s),
        status=status,
        elapsed_s=time.monotonic() - started,
        loiter_radius_m=max(v.loiter_radius for v in scenario.vessels),
    )
    return DemoRun(summary, recorder)
