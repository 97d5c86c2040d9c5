"""Test fixture: a scripted vessel, the vehicle side of the mission and command protocols.

Not a vehicle model and not the simulator (that is sim/autopilot.py): just enough of an ArduPilot
boat for the client's tests, modelled on ArduPilot's MissionItemProtocol where it matters
(MAV_MISSION_INVALID_SEQUENCE for an item it did not ask for, stray items ignored, re-requests on
its own timeout, OPERATION_CANCELLED when the ground station goes quiet), with the spec's timing
(re-request after 250 ms, 5 retries; ArduPilot itself re-requests after 1 s). It keeps no clock of its
own: ``on_message(msg, now)`` and ``on_time(now)`` return what it sends, so the same object runs in
fake time behind a FakeLink and in real time behind a UDP socket (udp.py).

Tests that need misbehaviour subclass it and override ``on_message``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.missions import MissionItem, item_from_message, item_message
from protocol.vocabulary import RoverMode


@dataclass
class _Receiving:
    """An upload in progress on the vessel's side."""

    gcs: tuple[int, int]
    mission_type: int
    count: int
    items: list[MissionItem] = field(default_factory=list)
    request_at: float = 0.0
    retries: int = 0


class ScriptedVessel:
    """A vessel that answers the mission protocol, COMMAND_LONG, and sends HEARTBEAT (+ position)."""

    def __init__(
        self,
        *,
        system_id: int = 1,
        component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
        autopilot: int = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
        heartbeat_period_s: float | None = 1.0,
        position_e7: tuple[int, int] | None = None,
        request_timeout_s: float = 0.25,
        request_retries: int = 5,
        legacy_requests: bool = False,
        command_results: dict[int, int] | None = None,
    ) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.autopilot = autopilot
        self.heartbeat_period_s = heartbeat_period_s
        self.position_e7 = position_e7
        self.request_timeout_s = request_timeout_s
        self.request_retries = request_retries
        self.legacy_requests = legacy_requests
        self.command_results = command_results or {}
        self.custom_mode = int(RoverMode.HOLD)
        self.armed = False
        self.current_seq = 0
        self.missions: dict[int, list[MissionItem]] = {0: [], 1: [], 2: []}
        self.uploads_accepted = 0
        self.received: list[mavlink.MAVLink_message] = []
        self._receiving: _Receiving | None = None
        self._next_heartbeat = 0.0 if heartbeat_period_s is not None else math.inf

    # The protocol a Peer follows (tests/support/fake_link.py).

    def next_wakeup(self) -> float:
        wake = self._next_heartbeat
        if self._receiving is not None:
            wake = min(wake, self._receiving.request_at + self.request_timeout_s)
        return wake

    def on_time(self, now: float) -> list:
        out = []
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + self.heartbeat_period_s
            out += self.telemetry()
        receiving = self._receiving
        if receiving is not None and now >= receiving.request_at + self.request_timeout_s:
            if receiving.retries >= self.request_retries:
                self._receiving = None
                out.append(
                    self._ack(
                        receiving.gcs,
                        mavlink.MAV_MISSION_OPERATION_CANCELLED,
                        receiving.mission_type,
                    )
                )
            else:
                receiving.retries += 1
                out.append(self._request_next(now))
        return out

    def on_message(self, msg: mavlink.MAVLink_message, now: float) -> list:
        self.received.append(msg)
        gcs = (msg.get_srcSystem(), msg.get_srcComponent())
        kind = msg.get_type()
        if getattr(msg, "target_system", self.system_id) not in (0, self.system_id):
            return []
        if kind == "MISSION_COUNT":
            return self.on_count(gcs, msg.count, msg.mission_type, now)
        if kind == "MISSION_ITEM_INT":
            return self.on_item(gcs, msg, now)
        if kind == "MISSION_REQUEST_LIST":
            count = len(self.missions[msg.mission_type])
            return [mavlink.MAVLink_mission_count_message(*gcs, count, msg.mission_type)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self.missions[msg.mission_type]
            if msg.seq >= len(items):
                return [self._ack(gcs, mavlink.MAV_MISSION_INVALID_SEQUENCE, msg.mission_type)]
            return [item_message(items[msg.seq], msg.seq, *gcs)]
        if kind == "MISSION_CLEAR_ALL":
            self.missions[msg.mission_type] = []
            return [self._ack(gcs, mavlink.MAV_MISSION_ACCEPTED, msg.mission_type)]
        if kind == "MISSION_SET_CURRENT":
            if msg.seq < len(self.missions[0]):
                self.current_seq = msg.seq
            return [self._mission_current()]
        if kind == "COMMAND_LONG":
            return self.on_command(gcs, msg)
        return []

    # What an ArduPilot-like vessel does; subclasses override these to misbehave.

    def on_count(self, gcs: tuple[int, int], count: int, mission_type: int, now: float) -> list:
        if count == 0:
            self.missions[mission_type] = []
            self.uploads_accepted += 1
            return [self._ack(gcs, mavlink.MAV_MISSION_ACCEPTED, mission_type)]
        self._receiving = _Receiving(gcs, mission_type, count)
        return [self._request_next(now)]

    def on_item(self, gcs: tuple[int, int], msg: mavlink.MAVLink_message, now: float) -> list:
        receiving = self._receiving
        if receiving is None or msg.mission_type != receiving.mission_type:
            return []  # ArduPilot ignores items outside an upload
        if msg.seq != len(receiving.items):
            return [self._ack(gcs, mavlink.MAV_MISSION_INVALID_SEQUENCE, receiving.mission_type)]
        receiving.items.append(item_from_message(msg))
        receiving.retries = 0
        if len(receiving.items) < receiving.count:
            return [self._request_next(now)]
        self.missions[receiving.mission_type] = receiving.items
        self._receiving = None
        self.uploads_accepted += 1
        return [self._ack(gcs, mavlink.MAV_MISSION_ACCEPTED, receiving.mission_type)]

    def on_command(self, gcs: tuple[int, int], msg: mavlink.MAVLink_message) -> list:
        result = self.command_results.get(msg.command, mavlink.MAV_RESULT_ACCEPTED)
        if msg.command == mavlink.MAV_CMD_DO_SET_MODE and result == mavlink.MAV_RESULT_ACCEPTED:
            self.custom_mode = int(msg.param2)
        if (
            msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
            and result == mavlink.MAV_RESULT_ACCEPTED
        ):
            self.armed = msg.param1 == 1
        ack = mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, *gcs)
        if (
            msg.command == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT
            and result == mavlink.MAV_RESULT_ACCEPTED
        ):
            self.current_seq = int(msg.param1)
            return [ack, self._mission_current()]  # ArduPilot volunteers it after the ACK
        return [ack]

    def telemetry(self) -> list:
        out = [
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_SURFACE_BOAT,
                self.autopilot,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0),
                self.custom_mode,
                mavlink.MAV_STATE_ACTIVE,
                3,
            )
        ]
        if self.position_e7 is not None:
            lat, lon = self.position_e7
            out.append(mavlink.MAVLink_global_position_int_message(0, lat, lon, 0, 0, 0, 0, 0, 0))
        return out

    def _request_next(self, now: float) -> mavlink.MAVLink_message:
        receiving = self._receiving
        receiving.request_at = now
        seq = len(receiving.items)
        kind = (
            mavlink.MAVLink_mission_request_message
            if self.legacy_requests
            else mavlink.MAVLink_mission_request_int_message
        )
        return kind(*receiving.gcs, seq, receiving.mission_type)

    def _ack(self, gcs: tuple[int, int], result: int, mission_type: int) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_mission_ack_message(*gcs, result, mission_type)

    def _mission_current(self) -> mavlink.MAVLink_message:
        count = len(self.missions[0])
        total = count - 1 if count > 1 else 0xFFFF  # home (item 0) is not counted
        return mavlink.MAVLink_mission_current_message(self.current_seq, total)
