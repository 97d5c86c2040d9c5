"""Our mission items (protocol.missions.MissionItem) as MAVSDK's MissionRaw items, for the interop
benches, which time the same mission through both clients (back: protocol.missions.item_from_message,
which reads MAVSDK's items as it reads MISSION_ITEM_INT)."""

from __future__ import annotations

from mavsdk.plugins import mission_raw

from protocol.missions import MissionItem


def as_mavsdk(items: list[MissionItem]) -> list[mission_raw.MissionItem]:
    """``items`` as MAVSDK's MissionRaw wants them: numbered from 0, the first one current."""
    return [
        mission_raw.MissionItem(
            seq,
            item.frame,
            item.command,
            1 if seq == 0 else 0,
            int(item.autocontinue),
            item.param1,
            item.param2,
            item.param3,
            item.param4,
            item.x,
            item.y,
            item.z,
            item.mission_type,
        )
        for seq, item in enumerate(items)
    ]
