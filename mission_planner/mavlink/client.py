"""MissionClient: one vessel's mission transfers, commands and telemetry, as a blocking API.

::

    with open_transport("udpout:192.168.2.2:14550") as transport:
        client = MissionClient(transport.link(1), target_system=1)
        outcome = client.upload(items, verify=True, progress=lambda done, total: ...)
        if not outcome.ok:
            print(outcome)      # one line naming the cause, e.g. "MAV_MISSION_DENIED: ..."
        client.start()          # ArduPilot: DO_SET_MISSION_CURRENT(1, 1), then AUTO
        client.state            # VesselTelemetry: heartbeat, position, mode, current item

        client.set_mode(RoverMode.GUIDED)                  # or drive it in GUIDED (guided.py):
        client.set_position_target(lat_e7, lon_e7)         # confirmed by its report of the target
        client.change_speed(1.5)                           # while driving to the target
        client.send_position_target(lat_e7, lon_e7)        # streamed: no wait, no answer

Every operation returns an Outcome (results.py) and never raises for what the vessel or the link
does. Before anything is sent, an operation checks its input (INVALID_INPUT) and waits up to
``heartbeat_timeout_s`` for a HEARTBEAT from the vessel unless one came within
HEARTBEAT_LOST_AFTER_S (NO_HEARTBEAT). ``timeout_s`` on any operation bounds the whole call.

``upload`` puts the ArduPilot home placeholder in front of the items when the vessel's HEARTBEAT
names ArduPilot (items.with_home_placeholder), at the vessel's last known position. Success is
the vessel's MISSION_ACK ACCEPTED after every item went out. When every item went out but no ACK
surely answers the upload (none came: ArduPilot does not repeat a lost one; or ACCEPTED came only
after the last item was resent unasked, which a rebooted vessel may answer; or ERROR came, ArduPilot's
answer to an item after the upload it completed), the client downloads
the mission and compares: only a vessel that holds it makes the upload a success. With
``verify=True`` it downloads and compares in any case (MISMATCH names the first difference;
ArduPilot's item 0, which it overwrites with home, is left out of the comparison).

Threads: a client serves one operation at a time; an operation called while another runs returns
BUSY at once instead of waiting. No lock is held while the caller's ``progress`` callback runs, so
the callback may call the client (``cancel()``, ``state``). ``state`` may be read from any thread.
The planner daemon runs one client per vessel, each from its own worker thread, over one shared
transport (transport.py), which keeps vessels apart by system id.

Telemetry (HEARTBEAT, GLOBAL_POSITION_INT, MISSION_CURRENT, MISSION_ITEM_REACHED,
POSITION_TARGET_GLOBAL_INT) is folded into
``state`` whenever the client reads its link: during operations, and during ``poll(duration_s)``,
which an idle worker calls to keep the state fresh. Messages that queued up between operations
are folded in at the start of the next one; mission-protocol messages among them are stale and
dropped, so that a late answer to an earlier transfer cannot answer the new one.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink.command import (
    SetMissionCurrentCommand,
    arm,
    change_speed,
    mission_start,
    set_message_interval,
    set_mode,
)
from mission_planner.mavlink.guided import PositionTargetTransfer, position_target_message
from mission_planner.mavlink.items import (
    first_difference,
    needs_home_placeholder,
    with_home_placeholder,
)
from mission_planner.mavlink.link import Clock, Link, MonotonicClock
from mission_planner.mavlink.results import CommandResult, MissionResult, Outcome
from mission_planner.mavlink.state import HEARTBEAT_LOST_AFTER_S, VesselTelemetry, apply_message
from mission_planner.mavlink.transfer import (
    DEFAULT_TIMEOUTS,
    UPLOAD_LEFT_OPEN_S,
    ClearTransfer,
    DownloadTransfer,
    SetCurrentTransfer,
    Timeouts,
    Transfer,
    UploadTransfer,
    check_items,
)
from protocol.missions import MissionItem, reported_current
from protocol.retransmit import RoundTripEstimator
from protocol.vocabulary import LinkState, RoverMode

__all__ = [
    "DEFAULT_HEARTBEAT_TIMEOUT_S",
    "DOWNLOAD_WINDOW",
    "UNREAD_GRACE_S",
    "MissionClient",
    "Progress",
]

DEFAULT_HEARTBEAT_TIMEOUT_S = 5.0
DOWNLOAD_WINDOW = 8
"""Item requests a download keeps out to an ArduPilot vessel, which answers each one on its own
(its MissionItemProtocol keeps no download state); other vessels are asked one item at a time. At
57.6 kbit/s and 40 ms each way a round trip holds about a dozen items."""
_WAKE_S = 0.1  # longest wait between two looks at cancel()
_DRAIN_LIMIT = 10_000  # messages folded in at the start of an operation, at most
UNREAD_GRACE_S = 0.5
"""How long the link may go unread before its silence stops counting against the vessel: longer
than a daemon pump's slice (0.02 s) or an operation's wait for its turn (see link_status)."""

Progress = Callable[[int, int], None]
"""``progress(done, total)``: items sent (upload) or received (download) so far."""
Results = type[MissionResult] | type[CommandResult]


class MissionClient:
    """Mission transfers, commands and telemetry of the vessel ``target_system`` over ``link``.

    ``target_component`` is the vessel's autopilot (MAV_COMP_ID_AUTOPILOT1 by default): only its
    messages answer a transfer or update the state.
    """

    def __init__(
        self,
        link: Link,
        target_system: int,
        target_component: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
        *,
        clock: Clock | None = None,
        timeouts: Timeouts = DEFAULT_TIMEOUTS,
        heartbeat_timeout_s: float = DEFAULT_HEARTBEAT_TIMEOUT_S,
    ) -> None:
        self.target_system = target_system
        self.target_component = target_component
        self.timeouts = timeouts
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self._link = link
        self._clock = clock if clock is not None else MonotonicClock()
        self._state = VesselTelemetry(target_system, target_component)
        self._read_at: float | None = None
        self._lock = threading.Lock()
        self._busy = False
        self._cancel = threading.Event()
        self._deadline = math.inf
        self._timeout_s: float | None = None
        self.round_trip = RoundTripEstimator()
        """The link's measured round trip, kept across transfers: their retransmission timers."""
        self._upload_open_until = -math.inf
        """Until when an upload of ours that ended early may still be open on the vessel."""
        self._mission: tuple[MissionItem, ...] | None = None
        """The vessel's mission as this client last uploaded or downloaded it (home placeholder
        included): which item its MISSION_CURRENT names when an item is made current."""

    @property
    def state(self) -> VesselTelemetry:
        """The latest telemetry (a frozen snapshot)."""
        return self._state

    def link_status(self) -> LinkState:
        """ONLINE, STALE or LOST by the age of the vessel's last HEARTBEAT (UNKNOWN: none yet).

        The age counts only while the link is read: a link unread for over UNREAD_GRACE_S (this
        process stopped or starved of CPU, the vessel's frames waiting in the socket) is judged
        as it was UNREAD_GRACE_S after its last read, so that our own stall is not taken for the
        vessel's silence; one unread for HEARTBEAT_LOST_AFTER_S is judged on the clock again
        (nobody reads it: the vessel is as good as lost).
        """
        return self._state.link_status(self._heard_until())

    def _heard_until(self) -> float:
        now = self._clock.now()
        read_at = self._read_at
        if read_at is None or now - read_at >= HEARTBEAT_LOST_AFTER_S:
            return now
        return min(now, read_at + UNREAD_GRACE_S)

    def _recv(self, timeout_s: float) -> mavlink.MAVLink_message | None:
        msg = self._link.recv(timeout_s)
        self._read_at = self._clock.now()
        return msg

    def cancel(self) -> None:
        """Ask the running operation to stop (it ends as CANCELLED); no effect when idle."""
        self._cancel.set()

    def poll(self, duration_s: float) -> VesselTelemetry:
        """Read telemetry for ``duration_s``; returns at once while an operation runs."""
        if not self._begin():
            return self._state
        try:
            self._settle(duration_s)
        finally:
            self._end()
        return self._state

    def upload(
        self,
        items: Sequence[MissionItem],
        *,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        progress: Progress | None = None,
        verify: bool = False,
        timeout_s: float | None = None,
    ) -> Outcome:
        """Upload ``items`` (the slot items: no home placeholder) as the vessel's ``mission_type``.

        The outcome's ``items`` are what went out, placeholder included. ``timeout_s`` bounds the
        whole call, here and in every operation (None: the protocol's own timeouts bound it);
        past it, the transfer is cancelled (the vessel told) and the outcome is TIMEOUT.
        """
        items = list(items)
        problem = check_items(items, mission_type)
        if problem is not None:
            return Outcome(MissionResult.INVALID_INPUT, problem)

        def body() -> Outcome:
            state = self._state
            lat, lon = state.lat_e7, state.lon_e7
            home = None if lat is None or lon is None or (lat, lon) == (0, 0) else (lat, lon)
            wire = with_home_placeholder(
                items, autopilot=state.autopilot, mission_type=mission_type, home_e7=home
            )
            transfer = UploadTransfer(
                wire,
                mission_type=mission_type,
                after_open_upload=self._clock.now() < self._upload_open_until,
                **self._mission_target(),
            )
            uploaded = self._run(transfer, progress)
            ended = transfer.outcome
            completed = ended is not None and ended.ok and not transfer.ack_uncertain
            self._upload_open_until = (
                -math.inf if completed else self._clock.now() + UPLOAD_LEFT_OPEN_S
            )
            if not (transfer.ack_uncertain or (uploaded.ok and verify)):
                return uploaded
            if transfer.ack_uncertain:
                # The vessel's answers to the last item resent unasked may still be coming
                # (ArduPilot answers each with ERROR): not the download's to take.
                self._settle(self.round_trip.timeout_s(self.timeouts.item_timeout_s, 0))
            checked = self._compare_with_vessel(uploaded, mission_type, state.autopilot)
            if checked.result is MissionResult.CANCELLED:  # by our caller, not the vessel's fault
                detail = f"{uploaded.detail}, and {checked.detail}"
                return Outcome(MissionResult.CANCELLED, detail, uploaded.step, uploaded.items)
            if transfer.ack_uncertain:
                # ArduPilot does not repeat a lost ACK: the vessel's mission decides.
                if checked.ok:
                    detail = f"{uploaded.detail}; {checked.detail}"
                    return Outcome(MissionResult.SUCCESS, detail, checked.step, uploaded.items)
                result = MissionResult.PROTOCOL_ERROR if uploaded.ok else uploaded.result
                detail = f"{uploaded.detail}, and {checked.detail}"
                return Outcome(result, detail, uploaded.step, uploaded.items)
            if checked.ok:
                detail = f"vessel accepted {len(uploaded.items)} items and holds them"
                return Outcome(MissionResult.SUCCESS, detail, checked.step, uploaded.items)
            detail = f"vessel accepted the upload, but {checked.detail}"
            return Outcome(checked.result, detail, checked.step, uploaded.items)

        return self._remember(self._operate(MissionResult, body, timeout_s), mission_type)

    def download(
        self,
        *,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        progress: Progress | None = None,
        timeout_s: float | None = None,
    ) -> Outcome:
        """Download the vessel's ``mission_type`` items as it holds them (ArduPilot: item 0 is its
        home; items.without_home_placeholder gives the slot items)."""
        return self._remember(
            self._operate(
                MissionResult, lambda: self._run(self._download(mission_type), progress), timeout_s
            ),
            mission_type,
        )

    def clear(
        self,
        *,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        timeout_s: float | None = None,
    ) -> Outcome:
        """Clear the vessel's ``mission_type`` items."""
        return self._operate(
            MissionResult,
            lambda: self._run(ClearTransfer(mission_type=mission_type, **self._mission_target())),
            timeout_s,
        )

    def set_current(self, seq: int, *, timeout_s: float | None = None) -> Outcome:
        """Make item ``seq`` the current one (the vessel heads there next; ArduPilot: to the first
        navigation command from there, which its MISSION_CURRENT then names)."""
        return self._operate(
            MissionResult,
            lambda: self._run(
                SetCurrentTransfer(seq, reported=self._reported(seq), **self._target())
            ),
            timeout_s,
        )

    def set_mode(self, mode: RoverMode, *, timeout_s: float | None = None) -> Outcome:
        """Switch an ArduPilot Rover to ``mode`` (MAV_CMD_DO_SET_MODE, custom mode)."""
        return self._operate(
            CommandResult, lambda: self._run(set_mode(mode, **self._target())), timeout_s
        )

    def arm(self, armed: bool = True, *, timeout_s: float | None = None) -> Outcome:
        """Arm (or disarm) the vessel (MAV_CMD_COMPONENT_ARM_DISARM)."""
        return self._operate(
            CommandResult, lambda: self._run(arm(armed, **self._target())), timeout_s
        )

    def set_position_target(
        self, lat_e7: int, lon_e7: int, *, timeout_s: float | None = None
    ) -> Outcome:
        """Send a GUIDED position target (SET_POSITION_TARGET_GLOBAL_INT) and wait until the
        vessel's POSITION_TARGET_GLOBAL_INT names it (or it says it reached it), resending on
        timeout. Setpoints have no ACK; a vessel not in GUIDED takes none (guided.py)."""
        return self._operate(
            CommandResult,
            lambda: self._run(PositionTargetTransfer(lat_e7, lon_e7, **self._target())),
            timeout_s,
        )

    def send_position_target(self, lat_e7: int, lon_e7: int) -> None:
        """Send a GUIDED position target and return: for streaming, at any time, also while an
        operation runs (``state`` shows what the vessel reports it drives to)."""
        self._link.send(
            position_target_message(
                lat_e7,
                lon_e7,
                target_system=self.target_system,
                target_component=self.target_component,
            )
        )

    def change_speed(self, speed_m_s: float, *, timeout_s: float | None = None) -> Outcome:
        """MAV_CMD_DO_CHANGE_SPEED (ground speed). ArduPilot Rover sets the speed it drives at
        only while it drives to a point (a GUIDED target, an AUTO waypoint); keeping station it
        answers ACCEPTED all the same, without effect on the next leg; entering AUTO or GUIDED
        resets the speed to WP_SPEED."""
        return self._operate(
            CommandResult,
            lambda: self._run(change_speed(speed_m_s, **self._target())),
            timeout_s,
        )

    def set_message_interval(
        self, message_id: int, interval_s: float, *, timeout_s: float | None = None
    ) -> Outcome:
        """Ask the vessel to stream ``message_id`` every ``interval_s`` s (MAV_CMD_SET_MESSAGE_INTERVAL)."""
        return self._operate(
            CommandResult,
            lambda: self._run(set_message_interval(message_id, interval_s, **self._target())),
            timeout_s,
        )

    def start(self, first_seq: int | None = None, *, timeout_s: float | None = None) -> Outcome:
        """Run the mission from item ``first_seq`` (default: the first after ArduPilot's home
        placeholder, else 0), whatever the vessel was doing.

        ArduPilot: MAV_CMD_DO_SET_MISSION_CURRENT(first_seq, param2 = 1) (Rover 4.5+: it resets
        the jump counters and resumes a stopped or completed mission), done once the vessel
        answered ACCEPTED and its MISSION_CURRENT named the item; a vessel that answers
        UNSUPPORTED (older firmware) gets MISSION_SET_CURRENT, confirmed by MISSION_CURRENT alone;
        then AUTO (a no-op when in AUTO already). Not MISSION_START: Rover denies it with a first
        item, and in AUTO it restarts nothing, so a boat keeping station on an old mission stays.
        Other autopilots: MAV_CMD_MISSION_START from ``first_seq``.
        """

        def body() -> Outcome:
            if not self._state.is_ardupilot:
                return self._run(mission_start(first_seq or 0, **self._target()))
            seq = 1 if first_seq is None else first_seq
            reported = self._reported(seq)
            current = self._run(SetMissionCurrentCommand(seq, reported=reported, **self._target()))
            if current.result is CommandResult.UNSUPPORTED:
                current = self._run(SetCurrentTransfer(seq, reported=reported, **self._target()))
            if not current.ok:
                return current
            auto = self._run(set_mode(RoverMode.AUTO, **self._target()))
            if not auto.ok:
                return auto
            return Outcome(CommandResult.ACCEPTED, f"{current.detail}, in AUTO", auto.step)

        return self._operate(CommandResult, body, timeout_s)

    def _remember(self, outcome: Outcome, mission_type: int) -> Outcome:
        """Keep the mission an upload or download ``outcome`` shows on the vessel."""
        if outcome.ok and mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self._mission = tuple(outcome.items)
        return outcome

    def _reported(self, seq: int) -> tuple[int, ...]:
        """The items the vessel's MISSION_CURRENT may name once ``seq`` is current
        (protocol.missions.reported_current), as far as this client knows its mission (else
        ``seq``)."""
        if self._mission is None or not self._state.is_ardupilot:
            return (seq,)
        return reported_current(self._mission, seq)

    def _target(self) -> dict:
        return {
            "target_system": self.target_system,
            "target_component": self.target_component,
            "timeouts": self.timeouts,
        }

    def _mission_target(self) -> dict:
        return {**self._target(), "rtt": self.round_trip}

    def _download(self, mission_type: int) -> DownloadTransfer:
        window = DOWNLOAD_WINDOW if self._state.is_ardupilot else 1
        return DownloadTransfer(mission_type=mission_type, window=window, **self._mission_target())

    def _begin(self) -> bool:
        with self._lock:
            if self._busy:
                return False
            self._busy = True
            self._cancel.clear()
            return True

    def _end(self) -> None:
        with self._lock:
            self._busy = False

    def _operate(
        self, results: Results, body: Callable[[], Outcome], timeout_s: float | None
    ) -> Outcome:
        """Run ``body`` as this client's one operation, after a heartbeat check."""
        if not self._begin():
            return Outcome(results.BUSY, "another operation is running on this vessel")
        self._timeout_s = timeout_s
        self._deadline = math.inf if timeout_s is None else self._clock.now() + timeout_s
        try:
            self._drain()
            return self._await_heartbeat(results) or body()
        except OSError as exc:
            return Outcome(results.LINK_ERROR, f"link failed: {exc}")
        finally:
            self._end()

    def _observe(self, msg: mavlink.MAVLink_message, now: float) -> bool:
        """Fold ``msg``, read at ``now``, into the state; True if it is the vessel's and
        addressed to us."""
        if (
            msg.get_srcSystem() != self.target_system
            or msg.get_srcComponent() != self.target_component
        ):
            return False
        self._state = apply_message(self._state, msg, now)
        to_system = getattr(msg, "target_system", 0)
        to_component = getattr(msg, "target_component", 0)
        return to_system in (0, self._link.source_system) and to_component in (
            0,
            self._link.source_component,
        )

    def _settle(self, duration_s: float) -> None:
        """Fold in what the vessel sends for ``duration_s``; its mission-protocol messages,
        answers to a transfer that has ended, are dropped."""
        end = self._clock.now() + duration_s
        while (remaining := end - self._clock.now()) > 0:
            msg = self._recv(remaining)
            if msg is not None:
                self._observe(msg, self._clock.now())

    def _drain(self) -> None:
        for _ in range(_DRAIN_LIMIT):
            msg = self._recv(0.0)
            if msg is None:
                return
            self._observe(msg, self._clock.now())

    def _await_heartbeat(self, results: Results) -> Outcome | None:
        """None once the vessel's heartbeat is recent, else NO_HEARTBEAT after the timeout."""
        wait_s = min(self.heartbeat_timeout_s, self._deadline - self._clock.now())
        end = self._clock.now() + wait_s
        while self.link_status() in (LinkState.LOST, LinkState.UNKNOWN):
            remaining = end - self._clock.now()
            if remaining <= 0 or self._cancel.is_set():
                return Outcome(
                    results.NO_HEARTBEAT,
                    f"none from system {self.target_system} component "
                    f"{self.target_component} within {wait_s:g} s",
                )
            msg = self._recv(min(remaining, _WAKE_S))
            if msg is not None:
                self._observe(msg, self._clock.now())
        return None

    def _run(self, transfer: Transfer[Any, Any], progress: Progress | None = None) -> Outcome:
        """Drive ``transfer`` over the link until it ends."""
        clock = self._clock
        self._send(transfer.start(clock.now()))
        reported = (0, 0)
        while (ended := transfer.outcome) is None:
            if self._cancel.is_set():
                self._send(transfer.cancel())  # it ends as CANCELLED
                continue
            now = clock.now()
            if now >= self._deadline:
                self._send(transfer.cancel())
                cancelled = transfer.outcome
                return Outcome(
                    transfer.results.TIMEOUT,
                    f"not done within the call's {self._timeout_s:g} s",
                    transfer.step,
                    () if cancelled is None else cancelled.items,
                )
            wait_s = min(transfer.deadline, self._deadline) - now
            msg = self._recv(min(max(wait_s, 0.0), _WAKE_S))
            now = clock.now()
            out = transfer.handle(msg, now) if msg is not None and self._observe(msg, now) else []
            out += transfer.poll(now)
            self._send(out)
            if progress is not None and transfer.progress != reported:
                reported = transfer.progress
                progress(*reported)
        return ended

    def _send(self, messages: list) -> None:
        for msg in messages:
            self._link.send(msg)

    def _compare_with_vessel(
        self, uploaded: Outcome, mission_type: int, autopilot: int | None
    ) -> Outcome:
        """Download the mission and compare it with what went out: SUCCESS, MISMATCH naming the
        first difference (ArduPilot: its item 0, its home, left out, and each item compared with
        what ArduPilot keeps of it, protocol.missions.item_held), or the download's failure."""
        downloaded = self._run(self._download(mission_type))
        if not downloaded.ok:
            detail = f"downloading it back failed: {downloaded.detail}"
            return Outcome(downloaded.result, detail, downloaded.step, uploaded.items)
        difference = first_difference(
            uploaded.items,
            downloaded.items,
            ardupilot=needs_home_placeholder(autopilot, mission_type),
        )
        if difference is not None:
            detail = f"downloaded back, {difference}"
            return Outcome(MissionResult.MISMATCH, detail, downloaded.step, uploaded.items)
        detail = "downloaded back, the vessel holds them"
        return Outcome(MissionResult.SUCCESS, detail, downloaded.step, uploaded.items)
