"""Mission items between ours (protocol.missions.MissionItem) and MAVSDK's MissionRaw items, for
the interop benches, which time the same mission through both clients."""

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


def from_mavsdk(item: mission_raw.MissionItem) -> MissionItem:
    """The MissionItem a MAVSDK MissionRaw item carries (its ``seq`` and ``current`` dropped)."""
    return MissionItem(
        command=item.command,
        x=item.x,
        y=item.y,
        z=item.z,
        frame=item.frame,
        param1=item.param1,
        param2=item.param2,
        param3=item.param3,
        param4=item.param4,
        autocontinue=bool(item.autocontinue),
        mission_type=item.mission_type,
    )
