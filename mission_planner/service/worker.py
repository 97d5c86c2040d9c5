"""One vessel's executor: its mission uploaded, started, retried and watched, on its own thread.

The daemon loop (service/daemon.py) only assigns missions; :class:`VesselWorker` carries them out
over the vessel's :class:`~mission_planner.service.vessels.VesselPort` with blocking transfers, so
a slow or silent vessel never holds up the loop or the other vessels. What it is doing is a
:class:`WorkerState`; :func:`mission_state` turns that and the vessel's own report into the
``mission`` field of `mission-planner status`.
"""

from __future__ import annotations

import logging
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Generic, TypeVar

from mission_planner.mavlink.transfer import UPLOAD_LEFT_OPEN_S
from mission_planner.service.health import ThreadHealth
from mission_planner.service.planlog import PlanLog
from mission_planner.service.vessels import (
    UPLOAD_CANCELLED,
    VesselError,
    VesselPort,
    VesselSnapshot,
)
from protocol.missions import MissionItem, item_held
from protocol.vocabulary import LinkState

__all__ = [
    "VesselExecutor",
    "VesselWorker",
    "WorkerState",
    "WorkerStatus",
    "mission_state",
    "path_mission_state",
]

log = logging.getLogger("auvloc.planner")

_FAULT_PAUSE_S = 1.0  # after an unexpected fault, wait this before retrying
_LINK_POLL_S = 0.2  # how often to look at a link that is not online
_MONITOR_INTERVAL_S = 1.0
_SETTLE_S = 3.0  # after a transfer: MISSION_CURRENT from before it may still be in the state
_DENIED_RETRY_S = 1.0  # between downloads the vessel refused while an upload was open on it
_DENIED = "MAV_MISSION_DENIED"


class WorkerState(StrEnum):
    """What a vessel's worker is doing with its mission (the values are what status shows)."""

    IDLE = "idle"
    WAITING_FOR_LINK = "waiting for link"
    UPLOADING = "uploading"
    RETRYING = "retrying"
    HELD = "held"  # the vessel already held the mission (found after a restart)
    UPLOADED = "uploaded"
    STARTED = "started"
    FAILED = "failed"  # gave up after its retries, until the next assignment
    FAULT = "fault"  # an error not of the vessel's doing (a full disk, a bug)
    # Horizon mode in GUIDED (service/guided.py):
    ENGAGING = "setting GUIDED"  # arming, GUIDED, the first target and its speed
    FOLLOWING = "following"  # streaming its path; the vessel reports a target it was sent
    NOT_TAKEN = "target not taken"  # streaming, but the vessel reports another target
    PAUSED = "paused"  # it had something to command, and waits for the end of a pause


@dataclass(frozen=True)
class WorkerStatus:
    """A worker's state, the last error it met and, while retrying, when (time.monotonic, s) the
    next try is due."""

    state: WorkerState = WorkerState.IDLE
    last_error: str | None = None
    retry_at_s: float | None = None

    @classmethod
    def now(
        cls, state: WorkerState, error: str | None = None, retry_in_s: float | None = None
    ) -> WorkerStatus:
        """The status set now: a retry ``retry_in_s`` from now is due at that monotonic time."""
        return cls(state, error, None if retry_in_s is None else time.monotonic() + retry_in_s)


@dataclass
class _Assignment:
    plan_id: str
    items: list[MissionItem]
    check_held: bool = False
    restart: bool = False  # start it again even if the vessel holds it (after a hold)


PortT = TypeVar("PortT", bound=VesselPort)


class VesselExecutor(ABC, Generic[PortT]):
    """What every vessel's executor shares: its own thread (watched by ``health``), the condition
    an assignment, a pause or a stop wakes it with, and the lock its commands and a hold take
    turns on. A subclass carries out its assignments in ``_run``."""

    def __init__(
        self,
        port: PortT,
        planlog: PlanLog,
        *,
        on_change: Callable[[], None],
        health: ThreadHealth | None,
    ) -> None:
        self.port = port
        self._planlog = planlog
        self._on_change = on_change
        self._wake = threading.Condition()
        self._stopping = False
        self._paused = False
        # Held from the executor's check that it is not paused to the end of the command that
        # check let through (a mission start, GUIDED's engagement), and by a hold: a command in
        # flight never undoes a hold that came during it.
        self._commanding = threading.Lock()
        self.status = WorkerStatus()
        self.uploads = 0
        self._health = health or ThreadHealth()
        self._name = f"vessel-{port.vessel_id}"
        self._thread = self._health.thread(self._name, self._run)

    def start(self) -> None:
        """Start the worker thread."""
        self._thread.start()

    def set_paused(self, paused: bool) -> None:
        """While ``paused`` command the vessel into nothing new (no transfer, no mode change);
        go on with the latest assignment after."""
        with self._wake:
            self._paused = paused
            self._wake.notify_all()

    def hold(self, *, timeout_s: float) -> None:
        """Switch the vessel to HOLD (pause the worker first: what it would command after this
        waits for the end of the pause). Raises VesselError."""
        with self._commanding:
            self.port.hold(timeout_s=timeout_s)

    def stop(self, timeout_s: float) -> bool:
        """Stop after the call in flight; True if the thread ended within ``timeout_s``."""
        with self._wake:
            self._stopping = True
            self._wake.notify_all()
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    @property
    def state(self) -> WorkerState:
        """What the worker is doing now."""
        return self.status.state

    @property
    def last_error(self) -> str | None:
        """The last error the worker met (None: none since its last success)."""
        return self.status.last_error

    def doing(self) -> str:
        """What the worker is doing, as status shows it: a retry counts down to its next try, or
        says it waits for the end of a pause (its wait does not run out while paused)."""
        status = self.status
        if status.state is WorkerState.RETRYING and status.retry_at_s is not None:
            if self._paused:
                return "retrying after the pause"
            return f"retrying in {max(status.retry_at_s - time.monotonic(), 0.0):.1f} s"
        return status.state.value

    @abstractmethod
    def _run(self) -> None:
        """Carry out the assignments until stopped (the thread's body)."""


class VesselWorker(VesselExecutor[VesselPort]):
    """One vessel's executor: uploads the latest assigned mission, starts it, retries with backoff,
    and keeps watching that the vessel still holds it.

    A new assignment supersedes an old one: the upload in flight of the old one is cancelled
    (logged as ``superseded``; a link that came back after a cut would leave it waiting out its
    timeout for a vessel that gave it up), any other transfer finished first. At shutdown the
    transfer in flight is finished (or timed out) and logged. After ``retries`` failed retries the
    vessel shows as failed until it is given another mission. Once a mission is held, the worker
    looks at the vessel every second: when its MISSION_CURRENT counts other items than the
    mission's (a reboot or restart that lost it, someone else's upload) or, every
    ``verify_interval_s`` (0: never), a download shows other items, the mission is uploaded and
    started again. While paused it starts no transfer and watches nothing (the transfer in flight
    is finished); :meth:`restart` starts the held mission again.
    """

    def __init__(
        self,
        port: VesselPort,
        planlog: PlanLog,
        *,
        upload_timeout_s: float,
        retries: int,
        backoff_initial_s: float,
        backoff_max_s: float,
        auto_start: bool,
        verify_interval_s: float = 0.0,
        on_change: Callable[[], None] = lambda: None,
        health: ThreadHealth | None = None,
    ) -> None:
        self._upload_timeout_s = upload_timeout_s
        self._retries = retries
        self._backoff_initial_s = backoff_initial_s
        self._backoff_max_s = backoff_max_s
        self._auto_start = auto_start
        self._verify_interval_s = verify_interval_s
        self._desired: _Assignment | None = None
        self._held: _Assignment | None = None
        self._given_up: _Assignment | None = None
        self._uploading: _Assignment | None = None
        self._settled_at = 0.0
        self._verified_at = 0.0
        self._uploads_again = 0
        super().__init__(port, planlog, on_change=on_change, health=health)

    def assign(self, plan_id: str, items: list[MissionItem], *, check_held: bool = False) -> None:
        """Make ``items`` this vessel's mission; ``check_held`` downloads first and skips the
        upload if the vessel already holds them (after a restart)."""
        with self._wake:
            self._desired = _Assignment(plan_id, list(items), check_held)
            if self._uploading is not None:
                self.port.cancel_upload()  # under the lock: never the next assignment's upload
            self._wake.notify_all()

    def restart(self) -> None:
        """Start the held mission again (after a hold); uploaded only if the vessel lost it."""
        with self._wake:
            held = self._held
            if held is not None and held is self._desired:
                self._desired = _Assignment(held.plan_id, held.items, check_held=True, restart=True)
                self._wake.notify_all()

    @property
    def held_plan(self) -> str | None:
        """The plan id whose mission the vessel is known to hold."""
        held = self._held
        return None if held is None else held.plan_id

    @property
    def held_items(self) -> int | None:
        """How many items the held mission has (None: none held)."""
        held = self._held
        return None if held is None else len(held.items)

    def _set_state(
        self, state: WorkerState, error: str | None = None, *, retry_in_s: float | None = None
    ) -> None:
        self.status = WorkerStatus.now(state, error, retry_in_s)
        self._on_change()

    def _next(self) -> _Assignment | None:
        """The next assignment to carry out; None when stopping, or when a second has passed."""
        with self._wake:
            if self._idle():
                self._wake.wait(_MONITOR_INTERVAL_S)
            if self._stopping or self._idle():
                return None
            return self._desired

    def _idle(self) -> bool:
        desired = self._desired
        return not self._stopping and (
            self._paused or desired is None or desired is self._held or desired is self._given_up
        )

    def _pause(self, seconds: float, assignment: _Assignment) -> bool:
        """Wait ``seconds`` (and while paused) unless stopped or superseded; True if the wait
        ran out."""
        deadline = time.monotonic() + seconds
        with self._wake:
            while not self._stopping and self._desired is assignment:
                left = deadline - time.monotonic()
                if left <= 0.0 and not self._paused:
                    return True
                self._wake.wait(left if left > 0.0 else _MONITOR_INTERVAL_S)
        return False

    def _run(self) -> None:
        while not self._stopping:
            assignment = self._next()
            try:
                if assignment is not None:
                    self._execute(assignment)
                elif not self._stopping and not self._paused:
                    self._watch_held()
            except Exception as exc:  # not the vessel's doing (a full disk, a bug): go on
                self._health.fault(self._name, exc)
                self._set_state(WorkerState.FAULT, f"{type(exc).__name__}: {exc}")
                if assignment is not None:
                    self._pause(_FAULT_PAUSE_S, assignment)

    def _execute(self, assignment: _Assignment) -> None:
        backoff = self._backoff_initial_s
        for attempt in range(1, self._retries + 2):
            if self._paused:
                self._set_state(WorkerState.PAUSED, self.last_error)
                if not self._pause(0.0, assignment):
                    return
            while self.port.snapshot().link != LinkState.ONLINE:
                self._set_state(WorkerState.WAITING_FOR_LINK, self.last_error)
                if not self._pause(_LINK_POLL_S, assignment):
                    return
            upload_id = self._planlog.start_upload(assignment.plan_id, self.port.vessel_id, attempt)
            try:
                if assignment.check_held and self._holds(assignment.items):
                    started = assignment.restart and self._start(assignment)
                    self._planlog.end_upload(upload_id, "already_held", "mission matches the plan")
                    self._now_held(assignment, WorkerState.STARTED if started else WorkerState.HELD)
                    return
                if self._stopping:  # a shutdown came during the check: begin no transfer
                    self._planlog.end_upload(upload_id, "stopped", "the daemon was stopping")
                    return
                self._set_state(WorkerState.UPLOADING, self.last_error)
                self._upload(assignment)
                started = not self._stopping and self._start(assignment)
            except VesselError as exc:
                if exc.cause == UPLOAD_CANCELLED and self._desired is not assignment:
                    self._planlog.end_upload(upload_id, "superseded", "a newer plan came")
                    log.info(
                        "%s: upload of plan %s cancelled for a newer plan",
                        self.port.vessel_id,
                        assignment.plan_id,
                    )
                    return
                self._planlog.end_upload(upload_id, exc.cause, exc.detail)
                log.warning("%s: attempt %d failed: %s", self.port.vessel_id, attempt, exc)
                self._set_state(WorkerState.RETRYING, str(exc), retry_in_s=backoff)
                if not self._pause(backoff, assignment):
                    return
                backoff = min(2.0 * backoff, self._backoff_max_s)
                continue
            self._planlog.end_upload(upload_id, "ok")
            self.uploads += 1
            log.info("%s: mission of plan %s accepted", self.port.vessel_id, assignment.plan_id)
            self._now_held(assignment, WorkerState.STARTED if started else WorkerState.UPLOADED)
            return
        self._given_up = assignment  # until the next assignment
        self._set_state(WorkerState.FAILED, self.last_error)

    def _upload(self, assignment: _Assignment) -> None:
        """Upload ``assignment``'s items; while it runs, :meth:`assign` cancels it."""
        with self._wake:
            if self._desired is not assignment:
                raise VesselError(UPLOAD_CANCELLED, "superseded before it began")
            self._uploading = assignment
        try:
            self.port.upload_mission(assignment.items, timeout_s=self._upload_timeout_s)
        finally:
            with self._wake:
                self._uploading = None

    def _start(self, assignment: _Assignment) -> bool:
        """Start the mission (with ``auto_start``) unless paused; True if started. Paused (a
        hold came during the transfer), the start waits for the end of the pause: ``assignment``
        is then carried out again as a restart (the vessel holds the mission: only started)."""
        if not self._auto_start:
            return False
        with self._commanding:
            if not self._paused:
                self.port.start_mission(timeout_s=self._upload_timeout_s)
                return True
        with self._wake:
            if self._desired is assignment:
                self._desired = _Assignment(
                    assignment.plan_id, assignment.items, check_held=True, restart=True
                )
        return False

    def _now_held(self, assignment: _Assignment, state: WorkerState) -> None:
        assignment.restart = False
        self._held = assignment
        self._settled_at = self._verified_at = time.monotonic()
        self._set_state(state)

    def _watch_held(self) -> None:
        """Upload the held mission again if the vessel no longer holds it; each time in a row
        wait twice as long before looking again (a vessel that keeps reporting other items)."""
        held = self._held
        now = time.monotonic()
        settle_s = _SETTLE_S * 2.0 ** min(self._uploads_again, 4)
        if held is None or held is not self._desired or now - self._settled_at < settle_s:
            return
        snapshot = self.port.snapshot()
        if snapshot.link != LinkState.ONLINE:
            return
        if snapshot.mission_count is not None and snapshot.mission_count != len(held.items):
            why = f"it holds {snapshot.mission_count} mission items, the plan {len(held.items)}"
        elif self._verify_interval_s > 0 and now - self._verified_at >= self._verify_interval_s:
            self._verified_at = now
            if self._holds(held.items) is not False:
                self._uploads_again = 0
                return
            why = "its mission differs from the plan's"
        else:
            self._uploads_again = 0
            return
        log.warning("%s: %s: uploading the mission again", self.port.vessel_id, why)
        self._uploads_again += 1
        self._held = None
        held.check_held = False
        self._execute(held)

    def _holds(self, items: list[MissionItem]) -> bool | None:
        """Whether the vessel holds ``items`` (None: the download failed), each compared with
        what ArduPilot keeps of it (protocol.missions.item_held): a leg's other speed or hold time
        is another mission, which command and position alone did not see. The daemon's vessels
        are ArduPilot Rovers (README, "Real ArduPilot boats"); one that keeps every field
        matches as sent.

        A download DENIED because an upload is open on the vessel (ours cancelled, or another
        ground station's) is tried again each second until such an upload must have ended."""
        give_up_at = time.monotonic() + UPLOAD_LEFT_OPEN_S
        while True:
            try:
                held = self.port.download_mission(timeout_s=self._upload_timeout_s)
                break
            except VesselError as exc:
                if exc.cause == _DENIED and time.monotonic() < give_up_at:
                    with self._wake:
                        if not self._stopping:
                            self._wake.wait(_DENIED_RETRY_S)
                    if not self._stopping:
                        continue
                log.info("%s: could not download its mission (%s)", self.port.vessel_id, exc)
                return None
        return len(held) == len(items) and all(
            item_held(sent, kept, ardupilot=True) for sent, kept in zip(items, held, strict=True)
        )


def mission_state(
    worker: VesselWorker,
    snapshot: VesselSnapshot,
    plan_id: str | None,
    distance_m: float | None,
    station_radius_m: float,
) -> str:
    """What the vessel does with the plan's mission, from what it reports.

    ``on station`` only within ``station_radius_m`` of its slot with the loiter item current;
    ``off station`` with the loiter item current but outside it (it drifted or was pushed off);
    ``to slot`` with the waypoint current; ``no mission`` when it reports other items than the
    mission's (lost or replaced); ``stopped in MODE`` outside AUTO; otherwise what the worker is
    doing (:meth:`VesselExecutor.doing`: ``uploading``, ``retrying in ... s``, ``failed``, ...).
    """
    doing = worker.doing()
    if plan_id is None or worker.held_plan != plan_id:
        return doing
    count = snapshot.mission_count
    if count is not None and count != worker.held_items:
        return "no mission"
    if snapshot.mode != "AUTO":
        return doing if snapshot.mode is None else f"stopped in {snapshot.mode}"
    if snapshot.mission_current == 0:
        return "to slot"
    if snapshot.mission_current == 1:
        if distance_m is not None and distance_m <= station_radius_m:
            return "on station"
        return "off station"
    return doing


def path_mission_state(worker: VesselWorker, snapshot: VesselSnapshot, plan_id: str | None) -> str:
    """What the vessel does with a horizon plan's path mission (protocol.missions.path_mission),
    from what it reports: ``on path`` on any of its items but the last, ``at the path's end`` on
    its final loiter; ``no mission`` and ``stopped in MODE`` as :func:`mission_state` has them."""
    doing = worker.doing()
    if plan_id is None or worker.held_plan != plan_id:
        return doing
    count = snapshot.mission_count
    if count is not None and count != worker.held_items:
        return "no mission"
    if snapshot.mode != "AUTO":
        return doing if snapshot.mode is None else f"stopped in {snapshot.mode}"
    if snapshot.mission_current is None or worker.held_items is None:
        return doing
    return "at the path's end" if snapshot.mission_current >= worker.held_items - 1 else "on path"
