"""Scripted vessels and estimate payloads for the planner daemon's tests (no sockets)."""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np

from mission_planner.service import daemon as daemon_module
from mission_planner.service.config import parse_config
from mission_planner.service.vessels import UPLOAD_CANCELLED, VesselError, VesselSnapshot
from protocol import keys
from protocol.geo import Datum, enu2geodetic
from protocol.messages import SimClock, TargetEstimate, encode
from protocol.missions import MissionItem
from protocol.vocabulary import LinkState

DATUM = Datum(47.0, 8.0)
TARGETS = {"auv1": (-20.0, -20.0), "auv2": (10.0, -15.0), "auv3": (5.0, 25.0)}
STARTS = {"asv1": (-20.0, -70.0), "asv2": (0.0, -80.0), "asv3": (20.0, -70.0)}


def config_data(**overrides):
    data = {
        "datum": {"lat": 47.0, "lon": 8.0},
        "planner": {"starts": 4},
        "policy": {
            "replan_threshold": 0.05,
            "min_interval_s": 0.0,
            "check_interval_s": 0.0,
            "estimate_timeout_s": 60.0,
        },
        "execution": {
            "upload_timeout_s": 1.0,
            "retries": 3,
            "backoff_initial_s": 0.05,
            "backoff_max_s": 0.2,
        },
        "targets": [{"id": target} for target in TARGETS],
        "vessels": [
            {"id": vessel, "sysid": index + 1, "connection": f"udpout:127.0.0.1:{14561 + index}"}
            for index, vessel in enumerate(STARTS)
        ],
    }
    for table, values in overrides.items():
        data[table] = {**data.get(table, {}), **values}
    return data


def make_config(**overrides):
    return parse_config(config_data(**overrides))


class FakeVessel:
    """A vessel that holds what it is sent; ``failures`` uploads fail first with ``cause``;
    ``downloads_denied`` downloads are DENIED first (an upload open on it)."""

    def __init__(
        self, vessel_id: str, east: float, north: float, *, heading_deg: float = 45.0
    ) -> None:
        self.vessel_id = vessel_id
        self.heading_deg = heading_deg
        self.link = LinkState.ONLINE
        lat, lon = enu2geodetic(east, north, DATUM)
        self.lat, self.lon = float(lat), float(lon)
        self.mission: list[MissionItem] = []
        self.uploads: list[list[MissionItem]] = []
        self.downloads = 0
        self.downloads_denied = 0
        self.starts = 0
        self.failures = 0
        self.cause = "MAV_MISSION_DENIED"
        self.upload_delay_s = 0.0
        self.upload_begun = threading.Event()
        self.cancels = 0
        self._uploading = False
        self._cancel = threading.Event()
        self.mode = "HOLD"
        self.current: int | None = None
        self.holds = 0
        self._lock = threading.Lock()

    def snapshot(self) -> VesselSnapshot:
        return VesselSnapshot(
            self.vessel_id,
            self.link,
            self.lat,
            self.lon,
            mode=self.mode,
            mission_current=self.current,
            mission_count=len(self.mission),
            heading_deg=self.heading_deg,
        )

    def upload_mission(self, items, *, timeout_s):
        with self._lock:
            self._uploading = True
        self.upload_begun.set()
        cancelled = self._cancel.wait(self.upload_delay_s)
        with self._lock:
            self._uploading = False
            self._cancel.clear()
            if cancelled:
                raise VesselError(UPLOAD_CANCELLED, "the upload was cancelled")
            if self.link != LinkState.ONLINE:
                raise VesselError("TIMEOUT", "no answer")
            if self.failures > 0:
                self.failures -= 1
                raise VesselError(self.cause, "scripted refusal")
            self.mission = list(items)
            self.uploads.append(list(items))

    def cancel_upload(self):
        with self._lock:
            if self._uploading:
                self.cancels += 1
                self._cancel.set()

    def download_mission(self, *, timeout_s):
        with self._lock:
            self.downloads += 1
            if self.downloads_denied > 0:  # an upload is open on it (ArduPilot: up to 8 s)
                self.downloads_denied -= 1
                raise VesselError("MAV_MISSION_DENIED", "vessel answered MAV_MISSION_DENIED")
            return list(self.mission)

    def start_mission(self, *, timeout_s):
        self.starts += 1
        self.mode, self.current = "AUTO", 0

    def hold(self, *, timeout_s):
        if self.link != LinkState.ONLINE:
            raise VesselError("TIMEOUT", "no answer")
        self.holds += 1
        self.mode = "HOLD"

    def close(self):
        pass


def fleet():
    return {vessel: FakeVessel(vessel, *position) for vessel, position in STARTS.items()}


def estimate_payload(target, east, north, *, time_s=0.0, ve=None, vn=None, variance=0.25):
    message = TargetEstimate(
        target=target,
        time=time_s,
        east=east,
        north=north,
        depth=50.0,
        covariance=((variance, 0.0), (0.0, variance)),
        ve=ve,
        vn=vn,
    )
    return keys.target_estimate("auvloc", target), encode(message)


def slots_of(plan):
    return np.array([[slot.east, slot.north] for slot in plan.slots])


class FakeGuidedVessel(FakeVessel):
    """A FakeVessel that also takes GUIDED as Rover does, without a hull: engaged it is armed in
    GUIDED; a position target (outside GUIDED: none) becomes its reported target and, after
    ``lag`` of the way, its position; a speed change is taken (``speeds``), or refused by a
    vessel that ``refuses_speed`` (FAILED, as some firmware might: ``refused``)."""

    def __init__(
        self,
        vessel_id: str,
        east: float,
        north: float,
        *,
        lag: float = 0.0,
        refuses_speed: bool = False,
    ) -> None:
        super().__init__(vessel_id, east, north)
        self.armed = False
        self.lag = lag
        self.refuses_speed = refuses_speed
        self.refused: list[float] = []
        self.engaged = 0
        self.boots = 0
        self.targets: list[tuple[float, float]] = []
        self.speeds: list[float] = []
        self.target: tuple[float, float] | None = None
        self.track: list[tuple[float, float]] = [(self.lat, self.lon)]  # every place it has been

    def snapshot(self) -> VesselSnapshot:
        with self._lock:
            target = self.target
            return VesselSnapshot(
                self.vessel_id,
                self.link,
                self.lat,
                self.lon,
                mode=self.mode,
                armed=self.armed,
                target_lat=None if target is None else target[0],
                target_lon=None if target is None else target[1],
                boots=self.boots,
            )

    def reboot(self):
        """Back up as ArduPilot Rover boots: disarmed in MANUAL, no target, its boot counted."""
        with self._lock:
            self.boots += 1
            self.armed, self.mode, self.target = False, "MANUAL", None

    def engage_guided(self, *, timeout_s):
        with self._lock:
            if self.link != LinkState.ONLINE:
                raise VesselError("TIMEOUT", "no answer")
            self.engaged += 1
            self.armed, self.mode, self.target = True, "GUIDED", None

    def set_position_target(self, lat, lon, *, timeout_s):
        self.send_position_target(lat, lon)
        if self.target is None:
            raise VesselError("TIMEOUT", "the vessel did not take the target")

    def send_position_target(self, lat, lon):
        with self._lock:
            self.targets.append((lat, lon))
            if self.mode != "GUIDED":
                return
            self.target = (lat, lon)
            self.lat += (1.0 - self.lag) * (lat - self.lat)
            self.lon += (1.0 - self.lag) * (lon - self.lon)
            self.track.append((self.lat, self.lon))

    def change_speed(self, speed_m_s, *, timeout_s):
        with self._lock:
            if self.refuses_speed:
                self.refused.append(speed_m_s)
                raise VesselError("MAV_RESULT_FAILED", "vessel answered MAV_RESULT_FAILED")
            self.speeds.append(speed_m_s)


def guided_fleet(**options):
    return {
        vessel: FakeGuidedVessel(vessel, *position, **options)
        for vessel, position in STARTS.items()
    }


def clock_payload(time_s):
    return encode(SimClock(time=time_s))


def during_the_solve(monkeypatch, solver: str, event: Callable[[], object]) -> Callable[[], None]:
    """Patch the daemon's ``solver`` (``replan``, static mode, or ``solve_horizon``) so that
    ``event`` happens while the loop solves: after the solve, before its plan is adopted.
    Returns what undoes the patch."""
    solve = getattr(daemon_module, solver)

    def solved_then(*args, **kwargs):
        answer = solve(*args, **kwargs)
        event()
        return answer

    monkeypatch.setattr(daemon_module, solver, solved_then)
    return lambda: monkeypatch.setattr(daemon_module, solver, solve)
