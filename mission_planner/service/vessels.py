"""What the daemon needs from a vessel, whatever carries its MAVLink.

:class:`VesselPort` is the daemon's view of one vessel: a snapshot of its state, and blocking calls
to upload, download and start a mission. The MAVLink adapter (mission_planner.service.mavlink_port)
implements it over the mission client; tests implement it with scripted vessels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from protocol.missions import MissionItem
from protocol.vocabulary import LinkState

__all__ = ["UPLOAD_CANCELLED", "VesselError", "VesselPort", "VesselSnapshot"]


@dataclass(frozen=True)
class VesselSnapshot:
    """A vessel's last reported state; positions in WGS84 degrees, None until reported.

    ``mission_current`` indexes the slot items (0: going to the slot, 1: holding it), any home
    placeholder not counted; ``mission_count`` is how many such items the vessel says it holds
    (MISSION_CURRENT's total; 0: no mission; None: not reported). ``rejected_frames``: frames
    that claimed to be the vessel's and were dropped for their signature. ``target_lat``,
    ``target_lon``: the point it reports driving to or keeping station at
    (POSITION_TARGET_GLOBAL_INT), None until reported. ``heading_deg``: its heading, degrees
    clockwise from north (None: not reported). ``boots``: the reboots heard since the daemon
    started (mission_planner.mavlink.state.VesselTelemetry). ``link_problem``: why it may not
    hear us or we it, from its frames' signatures (a key that differs from ours; None: nothing
    wrong seen).
    """

    vessel: str
    link: LinkState
    lat: float | None = None
    lon: float | None = None
    mode: str | None = None
    armed: bool = False
    mission_current: int | None = None
    mission_count: int | None = None
    rejected_frames: int = 0
    target_lat: float | None = None
    target_lon: float | None = None
    heading_deg: float | None = None
    boots: int = 0
    link_problem: str | None = None


UPLOAD_CANCELLED = "cancelled"
"""The VesselError cause of an upload stopped by :meth:`VesselPort.cancel_upload`."""


class VesselError(RuntimeError):
    """A vessel did not do what was asked; ``cause`` names why (e.g. ``MAV_MISSION_DENIED``)."""

    def __init__(self, cause: str, detail: str = "") -> None:
        super().__init__(f"{cause}: {detail}" if detail else cause)
        self.cause = cause
        self.detail = detail


class VesselPort(Protocol):
    """One commanded vessel. Every call is blocking, bounded by its timeout, and thread-safe."""

    vessel_id: str

    def snapshot(self) -> VesselSnapshot:
        """The vessel's state now (never blocks)."""
        ...

    def upload_mission(self, items: list[MissionItem], *, timeout_s: float) -> None:
        """Replace the vessel's mission with ``items`` (slot items, without any home
        placeholder); raise VesselError naming the cause (the vessel may then hold part of
        ``items`` over its old mission: ArduPilot writes each item as it comes)."""
        ...

    def cancel_upload(self) -> None:
        """Stop the mission upload in flight, if one is: it raises VesselError
        UPLOAD_CANCELLED soon, and the vessel is told (MISSION_ACK OPERATION_CANCELLED). Never
        blocks. ArduPilot ignores the cancel: it keeps the items it got over its old mission and
        waits 8 s for the next, denying downloads; the next upload of ours starts it again."""
        ...

    def download_mission(self, *, timeout_s: float) -> list[MissionItem]:
        """The vessel's mission as slot items (any home placeholder removed)."""
        ...

    def start_mission(self, *, timeout_s: float) -> None:
        """Run the mission from its first slot item, whatever the vessel was doing (ArduPilot:
        DO_SET_MISSION_CURRENT, then AUTO), arming it first if so configured; raise
        VesselError."""
        ...

    def hold(self, *, timeout_s: float) -> None:
        """Switch to HOLD: the vessel stops where it is and keeps its mission; raise
        VesselError."""
        ...

    def close(self) -> None:
        """Release the link (idempotent)."""
        ...
