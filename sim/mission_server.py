"""The vehicle side of the MAVLink mission protocol, as a pure object.

Feed :meth:`MissionServer.handle` a mission-protocol message, the peer it came from and the link
time; it returns the messages to send. :meth:`MissionServer.poll` returns what the passage of time
asks for (a request sent again, a transfer given up). No sockets, no clock of its own.

Behaviour (the MAVLink mission microservice as ArduPilot's MissionItemProtocol carries it out):
- One store per mission type (mission, fence, rally), written in place as an upload goes:
  MISSION_COUNT cuts the store to the new count at once, and each item replaces the one at its
  index (or is appended) as it arrives. An upload that ends early (a bad item, the timeout) leaves
  what was written: the new items so far, then the old ones up to the new count.
- Upload: MISSION_COUNT (or MISSION_WRITE_PARTIAL_LIST for a contiguous range of existing items)
  -> legacy MISSION_REQUEST per item -> MISSION_ACK. A request not answered is sent again every
  REQUEST_RESEND_S; UPLOAD_TIMEOUT_S after the last item came (or the count) the upload is given
  up: MAV_MISSION_OPERATION_CANCELLED and the STATUSTEXT "Mission upload timeout". Nothing else
  ends it: a MISSION_ACK from the ground station is ignored (a "cancel" leaves the vehicle asking
  for the next item until the timeout). An item other than the one asked for is answered by
  MAV_MISSION_INVALID_SEQUENCE and the upload goes on; an item outside an upload (a repeat of the
  last one after its ACK was lost, too) by MAV_MISSION_ERROR.
- Count 0 clears the store. Too many items: MAV_MISSION_NO_SPACE. Another peer starting or
  feeding an upload of a type being uploaded: MAV_MISSION_DENIED; the peer uploading may start
  again with a new MISSION_COUNT. An unsupported mission type:
  MAV_MISSION_UNSUPPORTED. Items are checked as they arrive, as ArduPilot checks them
  (:func:`check_item`: only a command it does not know is UNSUPPORTED; frame, latitude,
  longitude, altitude, NaN or infinite params, DO_JUMP targets).
- Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT -> MISSION_ITEM_INT; the
  legacy MISSION_REQUEST -> MISSION_ITEM (float32 degrees), with a STATUSTEXT "got
  MISSION_REQUEST; use MISSION_REQUEST_INT!" the first time; a sequence number out of range gets
  MISSION_COUNT with the real count, then MAV_MISSION_ERROR; a download of a type being uploaded
  gets MAV_MISSION_DENIED.
- Mission items are kept as ArduPilot Rover keeps them (protocol.missions.ardupilot_stored), so
  a download gives back what a Rover's does: NAV_WAYPOINT's param2-4 as 0, DO_CHANGE_SPEED in
  frame 0, whole seconds and metres, altitudes in whole centimetres. Fence and rally items are
  kept as sent.
- ArduPilot keeps the home position as mission item 0: once :attr:`home` is set, item 0 of the
  mission reads back as home whatever was uploaded there, and an empty mission holds home alone.

References
----------
mavlink.io, "Mission Protocol" (operations, errors); docs/design.md, "MAVLink behaviour";
ArduPilot libraries/GCS_MAVLink/MissionItemProtocol.cpp, MissionItemProtocol.h (upload_timeout_ms,
the 1000 ms resend), MissionItemProtocol_Waypoints.cpp (truncate, replace_item, append_item),
GCS_Common.cpp (handle_mission_item: ERROR when not receiving); behaviour, not code.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.missions import (
    ARDUPILOT_LOCATION_COMMANDS,
    MissionItem,
    ardupilot_stored,
    item_from_message,
    item_message,
)

__all__ = [
    "GLOBAL_FRAMES",
    "LOCATION_COMMANDS",
    "LOCATION_FRAMES",
    "MISSION_COMMANDS",
    "REQUEST_RESEND_S",
    "UPLOAD_TIMEOUT_S",
    "MissionServer",
    "Outgoing",
    "Peer",
    "check_item",
    "legacy_item_message",
]

REQUEST_RESEND_S = 1.0
"""How long the vehicle waits for a requested item before asking again (ArduPilot: 1000 ms plus
the link's stream slowdown, 0 on a link that is not saturated)."""
UPLOAD_TIMEOUT_S = 8.0
"""How long an upload waits for its next item before it is given up (ArduPilot's
upload_timeout_ms)."""
DEFAULT_CAPACITY = 500

MISSION_TYPES = (
    mavlink.MAV_MISSION_TYPE_MISSION,
    mavlink.MAV_MISSION_TYPE_FENCE,
    mavlink.MAV_MISSION_TYPE_RALLY,
)
GLOBAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    }
)
LOCATION_FRAMES = GLOBAL_FRAMES | {
    mavlink.MAV_FRAME_MISSION,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
"""The frames ArduPilot takes for an item with a location (anything else: UNSUPPORTED_FRAME)."""
LOCATION_COMMANDS = ARDUPILOT_LOCATION_COMMANDS
"""Commands ArduPilot stores with a location: their frame, latitude and longitude are checked."""
MISSION_COMMANDS = LOCATION_COMMANDS | frozenset(
    getattr(mavlink, f"MAV_CMD_{name}")
    for name in (
        "NAV_RETURN_TO_LAUNCH",
        "NAV_DELAY",
        "NAV_ALTITUDE_WAIT",
        "NAV_SET_YAW_SPEED",
        "NAV_SCRIPT_TIME",
        "NAV_ATTITUDE_TIME",
        "CONDITION_DELAY",
        "CONDITION_DISTANCE",
        "CONDITION_YAW",
        "DO_SET_MODE",
        "DO_JUMP",
        "DO_JUMP_TAG",
        "JUMP_TAG",
        "DO_CHANGE_SPEED",
        "DO_SET_RELAY",
        "DO_REPEAT_RELAY",
        "DO_SET_SERVO",
        "DO_REPEAT_SERVO",
        "DO_DIGICAM_CONFIGURE",
        "DO_DIGICAM_CONTROL",
        "DO_MOUNT_CONTROL",
        "DO_SET_CAM_TRIGG_DIST",
        "DO_FENCE_ENABLE",
        "DO_PARACHUTE",
        "DO_INVERTED_FLIGHT",
        "DO_GRIPPER",
        "DO_GUIDED_LIMITS",
        "DO_AUTOTUNE_ENABLE",
        "DO_VTOL_TRANSITION",
        "DO_SET_REVERSE",
        "DO_ENGINE_CONTROL",
        "DO_WINCH",
        "DO_SET_RESUME_REPEAT_DIST",
        "DO_SEND_SCRIPT_MESSAGE",
        "DO_PAUSE_CONTINUE",
        "DO_SPRAYER",
        "DO_SET_ROI_LOCATION",
        "DO_SET_ROI_NONE",
        "DO_AUX_FUNCTION",
        "DO_GIMBAL_MANAGER_PITCHYAW",
        "IMAGE_START_CAPTURE",
        "IMAGE_STOP_CAPTURE",
        "VIDEO_START_CAPTURE",
        "VIDEO_STOP_CAPTURE",
    )
)
"""The mission commands ArduPilot knows (its upload refuses any other with UNSUPPORTED); which of
them the boat runs is the autopilot's business: the rest it skips, as Rover does."""
_NAN_ALLOWED = {mavlink.MAV_CMD_NAV_WAYPOINT: frozenset({4})}
"""Params that may be NaN ("unchanged"), by command; any other NaN param is INVALID_PARAMn."""
_LAT_E7 = 90 * 10**7
_LON_E7 = 180 * 10**7
_ALT_MAX_M = 83_000.0  # ArduPilot's LOCATION_ALT_MAX_M
_COMMANDS_BY_TYPE = {
    mavlink.MAV_MISSION_TYPE_MISSION: MISSION_COMMANDS,
    mavlink.MAV_MISSION_TYPE_FENCE: frozenset(
        {
            mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT,
            mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
            mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
            mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
        }
    ),
    mavlink.MAV_MISSION_TYPE_RALLY: frozenset({mavlink.MAV_CMD_NAV_RALLY_POINT}),
}
_PARAM_RESULTS = (
    mavlink.MAV_MISSION_INVALID_PARAM1,
    mavlink.MAV_MISSION_INVALID_PARAM2,
    mavlink.MAV_MISSION_INVALID_PARAM3,
    mavlink.MAV_MISSION_INVALID_PARAM4,
)


class Peer(NamedTuple):
    """Who a message came from: the link it arrived on and the sender's system and component."""

    link: Hashable
    sysid: int
    compid: int


class Outgoing(NamedTuple):
    """A message to send: on ``link``, or on every link when ``link`` is None."""

    link: Hashable | None
    message: Any


def check_item(item: MissionItem, seq: int, mission_type: int, *, count: int | None = None) -> int:
    """The MAV_MISSION_RESULT for storing ``item`` at ``seq`` of a ``count``-item list.

    As ArduPilot checks a mission item (AP_Mission::mavlink_int_to_mission_cmd), in its order:
    a NaN param (NAV_WAYPOINT's param4 excepted) or an infinite one is INVALID_PARAMn; command 0
    INVALID; a command ArduPilot does not know UNSUPPORTED; for commands with a location, a
    latitude beyond +-90 INVALID_PARAM5_X, a longitude beyond +-180 INVALID_PARAM6_Y, a NaN or
    out-of-range altitude INVALID_PARAM7 and a frame that is not global UNSUPPORTED_FRAME; a
    DO_JUMP to item 0 or past the end of the list ERROR. Mission item 0 is the home placeholder
    and is not checked.
    """
    if mission_type == mavlink.MAV_MISSION_TYPE_MISSION and seq == 0:
        return mavlink.MAV_MISSION_ACCEPTED
    if mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
        if item.command not in _COMMANDS_BY_TYPE[mission_type]:
            return mavlink.MAV_MISSION_UNSUPPORTED
        if item.frame not in GLOBAL_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        return _check_position(item)
    params = (item.param1, item.param2, item.param3, item.param4)
    may_be_nan = _NAN_ALLOWED.get(item.command, frozenset())
    for number, (value, result) in enumerate(zip(params, _PARAM_RESULTS, strict=True), start=1):
        if math.isinf(value) or (math.isnan(value) and number not in may_be_nan):
            return result
    if item.command == 0:
        return mavlink.MAV_MISSION_INVALID
    if item.command not in MISSION_COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.command in LOCATION_COMMANDS:
        position = _check_position(item)
        if position != mavlink.MAV_MISSION_ACCEPTED:
            return position
        if not abs(item.z) < _ALT_MAX_M:  # NaN too
            return mavlink.MAV_MISSION_INVALID_PARAM7
        if item.frame not in LOCATION_FRAMES:
            return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if item.command == mavlink.MAV_CMD_DO_JUMP:
        target = int(item.param1)
        if target <= 0 or (count is not None and target >= count):
            return mavlink.MAV_MISSION_ERROR
    return mavlink.MAV_MISSION_ACCEPTED


def _check_position(item: MissionItem) -> int:
    if not -_LAT_E7 <= item.x <= _LAT_E7:
        return mavlink.MAV_MISSION_INVALID_PARAM5_X
    if not -_LON_E7 <= item.y <= _LON_E7:
        return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    return mavlink.MAV_MISSION_ACCEPTED


_RAW_XY_COMMANDS = frozenset(
    {mavlink.MAV_CMD_DO_DIGICAM_CONFIGURE, mavlink.MAV_CMD_DO_DIGICAM_CONTROL}
)
_OUT_OF_RANGE_E7 = 2**31 - 1


def _item_from_message(msg: Any) -> MissionItem:
    """A MISSION_ITEM_INT, or a legacy MISSION_ITEM (degrees as floats), as a MissionItem.

    ArduPilot reads a MISSION_ITEM's x/y as degrees for every command but the two camera ones; a
    coordinate that is not a finite number becomes one that check_item refuses.
    """
    if msg.get_type() == "MISSION_ITEM_INT":
        return item_from_message(msg)
    if msg.command in _RAW_XY_COMMANDS:
        x, y = _e7_or_out_of_range(msg.x, 1.0), _e7_or_out_of_range(msg.y, 1.0)
    else:
        x, y = _e7_or_out_of_range(msg.x, 1e7), _e7_or_out_of_range(msg.y, 1e7)
    return replace(item_from_message(msg), x=x, y=y)


def legacy_item_message(msg: Any) -> Any:
    """The MISSION_ITEM ArduPilot sends for a MISSION_ITEM_INT
    (AP_Mission::convert_MISSION_ITEM_INT_to_MISSION_ITEM): latitude and longitude as float32
    degrees (``x * 1.0e-7f``, the int32 rounded to float32 first), the camera commands' raw x/y
    as they are; every other field as it is."""
    if msg.command in _RAW_XY_COMMANDS:
        x, y = float(msg.x), float(msg.y)
    else:
        x, y = (float(np.float32(value) * np.float32(1e-7)) for value in (msg.x, msg.y))
    return mavlink.MAVLink_mission_item_message(
        msg.target_system,
        msg.target_component,
        msg.seq,
        msg.frame,
        msg.command,
        msg.current,
        msg.autocontinue,
        msg.param1,
        msg.param2,
        msg.param3,
        msg.param4,
        x,
        y,
        msg.z,
        msg.mission_type,
    )


def _e7_or_out_of_range(value: float, scale: float) -> int:
    scaled = value * scale
    return round(scaled) if math.isfinite(scaled) and abs(scaled) < 2**31 else _OUT_OF_RANGE_E7


@dataclass
class _Upload:
    """One upload in progress: who sends it, up to which item, what is asked for next, when."""

    peer: Peer
    mission_type: int
    last_seq: int
    next_seq: int
    requested_at_s: float
    received_at_s: float
    """When the last item came (or the upload began): UPLOAD_TIMEOUT_S from here it is given up."""


def _wakeup_s(upload: _Upload) -> float:
    """When the upload next needs the clock: a request to send again, or its timeout."""
    return min(upload.requested_at_s + REQUEST_RESEND_S, upload.received_at_s + UPLOAD_TIMEOUT_S)


@dataclass
class _Store:
    items: list[MissionItem] = field(default_factory=list)
    upload: _Upload | None = None


class MissionServer:
    """The mission stores of one vehicle and the vehicle side of their transfers.

    Parameters
    ----------
    sysid, compid : int
        This vehicle's MAVLink ids (the source of what it sends).
    capacity : int
        The most items a store holds.
    """

    def __init__(self, sysid: int, compid: int, *, capacity: int = DEFAULT_CAPACITY) -> None:
        self.sysid = sysid
        self.compid = compid
        self.capacity = capacity
        self.home: MissionItem | None = None
        """Mission item 0 as ArduPilot reports it; None until the vehicle has a home."""
        self.current_seq = 0
        """The item flagged ``current`` in a download."""
        self.revision = 0
        """Counts the changes of the mission store (not fence or rally)."""
        self._stores = {kind: _Store() for kind in MISSION_TYPES}
        self._legacy_request_warned = False
        """ArduPilot asks for MISSION_REQUEST_INT once a boot (mission_request_warning_sent)."""

    def items(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> list[MissionItem]:
        """The stored items as a download returns them (mission item 0 is home once set)."""
        items = list(self._stores[mission_type].items)
        if items and mission_type == mavlink.MAV_MISSION_TYPE_MISSION and self.home is not None:
            items[0] = self.home
        return items

    def set_home(self, home: MissionItem) -> None:
        """Set the home position (mission item 0); an empty mission then holds home alone."""
        self.home = home
        mission = self._stores[mavlink.MAV_MISSION_TYPE_MISSION]
        if not mission.items:
            mission.items = [home]
            self.revision += 1

    def uploading(self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION) -> bool:
        """True while an upload of ``mission_type`` is in progress."""
        return self._stores[mission_type].upload is not None

    def clear(self, mission_type: int) -> bool:
        """Empty one store (or all, MAV_MISSION_TYPE_ALL); False if one of them is uploading."""
        kinds = MISSION_TYPES if mission_type == mavlink.MAV_MISSION_TYPE_ALL else (mission_type,)
        if any(self._stores[kind].upload is not None for kind in kinds):
            return False
        for kind in kinds:
            self._set_items(kind, [])
        return True

    def handle(self, msg: Any, peer: Peer, now_s: float) -> list[Outgoing]:
        """The replies to one mission-protocol message from ``peer`` at link time ``now_s``."""
        kind = msg.get_type()
        mission_type = getattr(msg, "mission_type", mavlink.MAV_MISSION_TYPE_MISSION)
        if kind == "MISSION_CLEAR_ALL":
            if mission_type not in (*MISSION_TYPES, mavlink.MAV_MISSION_TYPE_ALL):
                return [self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
            cleared = self.clear(mission_type)
            result = mavlink.MAV_MISSION_ACCEPTED if cleared else mavlink.MAV_MISSION_ERROR
            return [self._ack(peer, result, mission_type)]
        if mission_type not in MISSION_TYPES:
            return [self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mission_type)]
        store = self._stores[mission_type]
        if kind == "MISSION_COUNT":
            return self._start_upload(store, peer, mission_type, 0, msg.count - 1, now_s)
        if kind == "MISSION_WRITE_PARTIAL_LIST":
            if not 0 <= msg.start_index <= msg.end_index <= len(store.items):
                return [self._ack(peer, mavlink.MAV_MISSION_ERROR, mission_type)]
            return self._start_upload(
                store, peer, mission_type, msg.start_index, msg.end_index, now_s, partial=True
            )
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._receive_item(store, _item_from_message(msg), msg.seq, peer, now_s)
        if kind == "MISSION_REQUEST_LIST":
            if store.upload is not None:
                return [self._ack(peer, mavlink.MAV_MISSION_DENIED, mission_type)]
            count = len(self.items(mission_type))
            return [
                Outgoing(
                    peer.link,
                    mavlink.MAVLink_mission_count_message(
                        peer.sysid, peer.compid, count, mission_type
                    ),
                )
            ]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._send_item(
                store, msg.seq, peer, mission_type, legacy=kind == "MISSION_REQUEST"
            )
        return []  # MISSION_ACK too: ArduPilot has no handler that ends an upload on one

    def next_wakeup_s(self) -> float:
        """The link time at which :meth:`poll` has something to do (inf: nothing waits)."""
        # A loop rather than min() of a generator: asked of every vessel between ticks.
        wakeup_s = math.inf
        for store in self._stores.values():
            upload = store.upload
            if upload is not None:
                wakeup_s = min(wakeup_s, _wakeup_s(upload))
        return wakeup_s

    def poll(self, now_s: float) -> list[Outgoing]:
        """Requests sent again, and uploads given up, because ``now_s`` has come."""
        out = []
        for store in self._stores.values():
            upload = store.upload
            if upload is None or now_s < _wakeup_s(upload):
                continue
            if now_s >= upload.received_at_s + UPLOAD_TIMEOUT_S:
                store.upload = None
                peer = upload.peer
                out.append(
                    self._ack(peer, mavlink.MAV_MISSION_OPERATION_CANCELLED, upload.mission_type)
                )
                text = mavlink.MAVLink_statustext_message(
                    mavlink.MAV_SEVERITY_WARNING, b"Mission upload timeout"
                )
                out.append(Outgoing(peer.link, text))
                continue
            out.append(self._request(upload, now_s))
        return out

    def _set_items(self, mission_type: int, items: list[MissionItem]) -> None:
        self._stores[mission_type].items = items
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.revision += 1

    def _ack(self, peer: Peer, result: int, mission_type: int) -> Outgoing:
        return Outgoing(
            peer.link,
            mavlink.MAVLink_mission_ack_message(peer.sysid, peer.compid, result, mission_type),
        )

    def _request(self, upload: _Upload, now_s: float) -> Outgoing:
        """Ask for the next item: ArduPilot asks with the legacy MISSION_REQUEST."""
        upload.requested_at_s = now_s
        peer = upload.peer
        return Outgoing(
            peer.link,
            mavlink.MAVLink_mission_request_message(
                peer.sysid, peer.compid, upload.next_seq, upload.mission_type
            ),
        )

    def _start_upload(
        self,
        store: _Store,
        peer: Peer,
        mission_type: int,
        first_seq: int,
        last_seq: int,
        now_s: float,
        *,
        partial: bool = False,
    ) -> list[Outgoing]:
        """Start receiving items first_seq..last_seq: a whole new list (the store cut to its
        count at once, as ArduPilot truncates it), or a partial rewrite."""
        if store.upload is not None and store.upload.peer != peer:
            return [self._ack(peer, mavlink.MAV_MISSION_DENIED, mission_type)]
        store.upload = None
        size = max(len(store.items), last_seq + 1) if partial else last_seq + 1
        if size > self.capacity:
            return [self._ack(peer, mavlink.MAV_MISSION_NO_SPACE, mission_type)]
        if not partial and len(store.items) > last_seq + 1:
            self._set_items(mission_type, store.items[: last_seq + 1])
        if last_seq < first_seq:
            return [self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, mission_type)]
        store.upload = _Upload(peer, mission_type, last_seq, first_seq, now_s, now_s)
        return [self._request(store.upload, now_s)]

    def _receive_item(
        self, store: _Store, item: MissionItem, seq: int, peer: Peer, now_s: float
    ) -> list[Outgoing]:
        upload = store.upload
        mission_type = item.mission_type
        if upload is None:
            return [self._ack(peer, mavlink.MAV_MISSION_ERROR, mission_type)]
        if seq != upload.next_seq:
            return [self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, upload.mission_type)]
        if upload.peer != peer:
            return [self._ack(peer, mavlink.MAV_MISSION_DENIED, mission_type)]
        count = max(len(store.items), upload.last_seq + 1)
        result = check_item(item, seq, upload.mission_type, count=count)
        if result != mavlink.MAV_MISSION_ACCEPTED:
            store.upload = None
            return [self._ack(peer, result, upload.mission_type)]
        # Written in place at once (AP_Mission replace_cmd / add_cmd): the store is the mission,
        # as AP_Mission stores it: downloads, and the autopilot, see what Rover keeps.
        if upload.mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            item = ardupilot_stored(item)
        self._set_items(upload.mission_type, [*store.items[:seq], item, *store.items[seq + 1 :]])
        upload.received_at_s = now_s
        if seq < upload.last_seq:
            upload.next_seq = seq + 1
            return [self._request(upload, now_s)]
        store.upload = None
        return [self._ack(peer, mavlink.MAV_MISSION_ACCEPTED, upload.mission_type)]

    def _send_item(
        self, store: _Store, seq: int, peer: Peer, mission_type: int, *, legacy: bool
    ) -> list[Outgoing]:
        """The answer to a request for item ``seq``, as ArduPilot's MissionItemProtocol gives it:
        MISSION_ITEM_INT; to the legacy MISSION_REQUEST a MISSION_ITEM (degrees as float32) and,
        the first time, a STATUSTEXT asking for MISSION_REQUEST_INT; out of range, MISSION_COUNT
        with the real count, then MISSION_ACK ERROR (MissionItemProtocol_Waypoints::get_item)."""
        if store.upload is not None:
            return [self._ack(peer, mavlink.MAV_MISSION_DENIED, mission_type)]
        items = self.items(mission_type)
        if not 0 <= seq < len(items):
            count = mavlink.MAVLink_mission_count_message(
                peer.sysid, peer.compid, len(items), mission_type
            )
            return [
                Outgoing(peer.link, count),
                self._ack(peer, mavlink.MAV_MISSION_ERROR, mission_type),
            ]
        item = items[seq]
        current = mission_type == mavlink.MAV_MISSION_TYPE_MISSION and seq == self.current_seq
        message = item_message(item, seq, peer.sysid, peer.compid, current=current)
        if not legacy:
            return [Outgoing(peer.link, message)]
        out = [Outgoing(peer.link, legacy_item_message(message))]
        if not self._legacy_request_warned:
            self._legacy_request_warned = True
            warning = mavlink.MAVLink_statustext_message(
                mavlink.MAV_SEVERITY_WARNING, b"got MISSION_REQUEST; use MISSION_REQUEST_INT!"
            )
            out.append(Outgoing(None, warning))
        return out
