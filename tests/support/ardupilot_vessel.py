"""Test fixture: the simulator's mission server (ArduPilot's MissionItemProtocol) as a vessel for
FakeLink (fake time) and the socket hosts (tests/support/hosts.py).

Only the mission protocol and a HEARTBEAT a second, as an ArduPilot boat; for the whole boat
(modes, commands, a hull) run the simulator. ``drop`` says which of its messages the link loses,
``lose`` which of the ground station's; ``on_request`` sees each item it asks for.
"""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.missions import MissionItem, deg_to_e7
from sim.mission_server import MissionServer, Peer

HOME = MissionItem(command=mavlink.MAV_CMD_NAV_WAYPOINT, x=deg_to_e7(47.0), y=deg_to_e7(8.0))


class ArduPilotMissionVessel:
    """The vehicle side of the mission protocol as the simulator (and ArduPilot) has it."""

    component_id = mavlink.MAV_COMP_ID_AUTOPILOT1

    def __init__(
        self,
        system_id: int = 1,
        *,
        drop: Callable[[mavlink.MAVLink_message], bool] = lambda msg: False,
    ) -> None:
        self.system_id = system_id
        self.server = MissionServer(system_id, self.component_id)
        self.server.set_home(HOME)
        self.drop = drop
        self.lose: Callable[[mavlink.MAVLink_message], bool] = lambda msg: False
        self.on_request: Callable[[mavlink.MAVLink_message], None] = lambda msg: None
        self._next_heartbeat = 0.0

    def held(self) -> list[tuple[int, int, int]]:
        """The slot items it holds (after home): command, latitude and longitude (1e-7 deg)."""
        return [(item.command, item.x, item.y) for item in self.server.items()[1:]]

    def next_wakeup(self) -> float:
        return min(self._next_heartbeat, self.server.next_wakeup_s())

    def on_time(self, now: float) -> list:
        out = [o.message for o in self.server.poll(now)]
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + 1.0
            out += self.telemetry()
        return [msg for msg in out if not self.drop(msg)]

    def on_message(self, msg: mavlink.MAVLink_message, now: float) -> list:
        kind = msg.get_type()
        if (
            not kind.startswith("MISSION_")
            or getattr(msg, "target_system", 0)
            not in (
                0,
                self.system_id,
            )
            or self.lose(msg)
        ):
            return []
        peer = Peer("link", msg.get_srcSystem(), msg.get_srcComponent())
        out = [o.message for o in self.server.handle(msg, peer, now)]
        for reply in out:
            if reply.get_type() == "MISSION_REQUEST":
                self.on_request(reply)
        return [reply for reply in out if not self.drop(reply)]

    def telemetry(self) -> list:
        return [
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_SURFACE_BOAT,
                mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                0,
                mavlink.MAV_STATE_ACTIVE,
                3,
            )
        ]
