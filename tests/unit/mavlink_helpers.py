"""Building MAVLink messages as a ground station sends them, for tests without sockets."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol.missions import MissionItem
from protocol.missions import item_message as protocol_item_message

GCS = (255, 190)
_PARSER = mavlink.MAVLink(None)


def sent_by(msg: Any, sysid: int = GCS[0], compid: int = GCS[1]) -> Any:
    """``msg`` framed by (sysid, compid) and parsed back: what a vehicle would receive."""
    sender = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return _PARSER.decode(bytearray(msg.pack(sender)))


def item_message(item: MissionItem, seq: int, target: tuple[int, int] = (1, 1)) -> Any:
    """A MISSION_ITEM_INT for ``item`` at ``seq``, to the vessel ``target``."""
    return protocol_item_message(item, seq, *target)


def command_long(command: int, *params: float, target: tuple[int, int] = (1, 1)) -> Any:
    """A COMMAND_LONG with up to seven params (the rest 0)."""
    values = [*params, *([0.0] * (7 - len(params)))]
    return mavlink.MAVLink_command_long_message(target[0], target[1], command, 0, *values)


def types(outgoing: list[Any]) -> list[str]:
    """The message types of a list of sim.mission_server.Outgoing."""
    return [out.message.get_type() for out in outgoing]
