"""Targets that report their own navigation over MAVLink (ArduSub and the like) as estimates.

Many AUVs and ROVs run ArduSub, or a navigation computer that speaks its messages. For a
``[[targets]]`` entry with ``mavlink`` (or ``zenoh_prefix``) and ``sysid``, every
GLOBAL_POSITION_INT of that system becomes a TargetEstimate:

- position: lat, lon (degrees x 1e7) to ENU metres at the config's datum; depth = -relative_alt
  (mm, relative to home, which ArduSub keeps at the surface); velocity: vy east, vx north (cm/s);
- covariance (ENU, m^2), from the first that is known and at most ``max_age_s`` old: the
  position block of ODOMETRY's pose_covariance (MAV_FRAME_LOCAL_NED or LOCAL_ENU; NaN in its
  first element means unknown, as the spec says), else GPS_RAW_INT's h_acc (a fix of 2D or
  better; the 1-sigma in mm, taken for each axis), else the entry's ``std``;
- time: the planner's UNIX time when it arrived (a vehicle's time_boot_ms restarts with it).

The estimate goes to :meth:`PlannerDaemon.ingest_estimate` as the JSON payload of its zenoh key,
so that it is decoded, validated and counted when refused exactly as an estimate from the bus.
A position without any known uncertainty is refused as ``no_uncertainty``, a vehicle that has
no position yet (0, 0) as ``no_position``.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable

import zenoh
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import LinkClosedError, Transport, ZenohTransport, open_transport
from mission_planner.service.config import PlannerConfig, TargetEntry
from protocol import keys
from protocol.geo import Datum, geodetic2enu
from protocol.messages import SCHEMA_VERSION

__all__ = ["EstimateError", "MavlinkTarget", "TargetFixer", "open_target_sources"]

log = logging.getLogger("auvloc.planner.targets")

_POLL_S = 0.2
_GPS_FIX_2D = mavlink.GPS_FIX_TYPE_2D_FIX


class EstimateError(ValueError):
    """A position that cannot be an estimate (no uncertainty known, no position yet): the cause
    it is counted under and the detail."""

    def __init__(self, cause: str, detail: str) -> None:
        super().__init__(detail)
        self.cause = cause
        self.detail = detail


def _enu_covariance(frame: int, pose_covariance: list[float]) -> list[list[float]] | None:
    """The horizontal block of ODOMETRY's pose covariance (upper triangle of the 6x6, row by
    row: x, y, z, roll, pitch, yaw) in ENU, or None if unknown or in a frame we cannot turn."""
    if not pose_covariance or math.isnan(pose_covariance[0]):
        return None
    xx, xy, yy = pose_covariance[0], pose_covariance[1], pose_covariance[6]
    if frame == mavlink.MAV_FRAME_LOCAL_NED:  # x north, y east
        return [[yy, xy], [xy, xx]]
    if frame == mavlink.MAV_FRAME_LOCAL_ENU:
        return [[xx, xy], [xy, yy]]
    return None


class TargetFixer:
    """One target's MAVLink messages folded into TargetEstimate payloads (no I/O)."""

    def __init__(
        self,
        target: str,
        datum: Datum,
        *,
        std_m: float | None,
        max_age_s: float = 5.0,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.target = target
        self._datum = datum
        self._std_m = std_m
        self._max_age_s = max_age_s
        self._clock = clock
        self._odometry: tuple[float, list[list[float]]] | None = None
        self._gps: tuple[float, list[list[float]]] | None = None

    def _fresh(self, entry: tuple[float, list[list[float]]] | None, now: float):
        return None if entry is None or now - entry[0] > self._max_age_s else entry[1]

    def covariance(self, now: float) -> tuple[list[list[float]], str]:
        """The newest known horizontal covariance (ENU, m^2) and where it came from."""
        for source, entry in (("ODOMETRY", self._odometry), ("GPS_RAW_INT", self._gps)):
            covariance = self._fresh(entry, now)
            if covariance is not None:
                return covariance, source
        if self._std_m is not None:
            variance = self._std_m**2
            return [[variance, 0.0], [0.0, variance]], "std"
        raise EstimateError(
            "no_uncertainty",
            f"{self.target}: a position but no ODOMETRY covariance, no GPS_RAW_INT h_acc and "
            "no std in its [[targets]] entry",
        )

    def fold(self, msg: mavlink.MAVLink_message) -> bytes | None:
        """Take one message of the target's system; the estimate payload a position makes.

        Raises EstimateError for a position that cannot be an estimate.
        """
        now = self._clock()
        kind = msg.get_type()
        if kind == "ODOMETRY":
            covariance = _enu_covariance(msg.frame_id, list(msg.pose_covariance))
            if covariance is not None:
                self._odometry = (now, covariance)
        elif kind == "GPS_RAW_INT":
            h_acc_mm = getattr(msg, "h_acc", 0)
            if msg.fix_type >= _GPS_FIX_2D and h_acc_mm > 0:
                variance = (h_acc_mm / 1000.0) ** 2
                self._gps = (now, [[variance, 0.0], [0.0, variance]])
        elif kind == "GLOBAL_POSITION_INT":
            return self._estimate(msg, now)
        return None

    def _estimate(self, msg: mavlink.MAVLink_global_position_int_message, now: float) -> bytes:
        if msg.lat == 0 and msg.lon == 0:
            raise EstimateError(
                "no_position", f"{self.target}: GLOBAL_POSITION_INT at 0, 0 (no position yet)"
            )
        covariance, _ = self.covariance(now)
        east, north = geodetic2enu(msg.lat / 1e7, msg.lon / 1e7, self._datum)
        document = {
            "schema": SCHEMA_VERSION,
            "target": self.target,
            "time": now,
            "east": float(east),
            "north": float(north),
            "depth": -msg.relative_alt / 1000.0,
            "covariance": covariance,
            "ve": msg.vy / 100.0,
            "vn": msg.vx / 100.0,
        }
        return json.dumps(document).encode()


class MavlinkTarget:
    """A thread that reads one target's system on a transport and feeds the daemon."""

    def __init__(
        self,
        entry: TargetEntry,
        transport: Transport,
        fixer: TargetFixer,
        ingest: Callable[[str, bytes], None],
        reject: Callable[[str, str], None],
        *,
        namespace: str,
    ) -> None:
        assert entry.sysid is not None
        self.target = entry.id
        self._link = transport.link(entry.sysid)
        self._fixer = fixer
        self._ingest = ingest
        self._reject = reject
        self._key = keys.target_estimate(namespace, entry.id)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"target-{entry.id}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._link.recv(_POLL_S)
            except LinkClosedError:
                return
            if msg is None:
                continue
            try:
                payload = self._fixer.fold(msg)
            except EstimateError as exc:
                self._reject(exc.cause, exc.detail)
                continue
            if payload is not None:
                self._ingest(self._key, payload)

    def close(self) -> None:
        """Stop reading (the transport is closed by its owner)."""
        self._stop.set()
        self._thread.join(2.0 * _POLL_S + 1.0)
        self._link.close()


def open_target_sources(
    config: PlannerConfig,
    session: zenoh.Session | None,
    ingest: Callable[[str, bytes], None],
    reject: Callable[[str, str], None],
    *,
    shared: dict[str, Transport] | None = None,
    clock: Callable[[], float] = time.time,
) -> tuple[list[MavlinkTarget], list[Transport]]:
    """A reader per MAVLink target of ``config``, and the transports opened for them (to close
    after the readers). A target on a connection of ``shared`` (the vessels' transports, by
    connection string) reads that transport, kept apart by its system id.

    Raises ValueError naming the target for a system id that a vessel on the same connection has.
    """
    shared = shared or {}
    vessel_sysids = {(v.connection or f"zenoh:{v.zenoh_prefix}", v.sysid) for v in config.vessels}
    opened: dict[str, Transport] = {}
    readers: list[MavlinkTarget] = []
    datum = config.datum.geo()
    try:
        for entry in config.targets:
            if entry.mavlink is None and entry.zenoh_prefix is None:
                continue
            name = entry.mavlink or f"zenoh:{entry.zenoh_prefix}"
            if (name, entry.sysid) in vessel_sysids:
                raise ValueError(f"target {entry.id}: sysid {entry.sysid} is a vessel's on {name}")
            transport = shared.get(name) or opened.get(name)
            if transport is None:
                if entry.zenoh_prefix is not None:
                    if session is None:
                        raise ValueError(f"target {entry.id}: zenoh_prefix needs a zenoh session")
                    transport = ZenohTransport(session, entry.zenoh_prefix)
                else:
                    transport = open_transport(name)
                opened[name] = transport
            fixer = TargetFixer(entry.id, datum, std_m=entry.std, clock=clock)
            readers.append(
                MavlinkTarget(
                    entry, transport, fixer, ingest, reject, namespace=config.zenoh.namespace
                )
            )
            log.info(
                "target %s: estimates from MAVLink system %d on %s", entry.id, entry.sysid, name
            )
    except Exception:
        for reader in readers:
            reader.close()
        for transport in opened.values():
            transport.close()
        raise
    return readers, list(opened.values())
