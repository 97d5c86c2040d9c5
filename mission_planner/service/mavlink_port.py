"""VesselPort over MAVLink: the daemon's vessels through mission_planner.mavlink.

One :class:`MavlinkVesselPort` per vessel wraps a MissionClient; it is also the GuidedPort of
horizon mode (service/guided.py): GUIDED, position targets, DO_CHANGE_SPEED. The client folds telemetry into its
state only while it reads its link, so a pump thread polls it, in short slices of ``poll_s``,
whenever no operation runs; an operation (upload, download, start) waits at most one slice and
has the link to itself until it ends.

:func:`open_ports` opens one transport per distinct connection of the config (vessels sharing a
connection share its transport, kept apart by system id) and MAVLink over zenoh on the daemon's
own session for vessels with a ``zenoh_prefix``.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator

import zenoh
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import (
    MissionClient,
    MissionResult,
    Outcome,
    Signing,
    Transport,
    ZenohTransport,
    open_transport,
)
from mission_planner.mavlink.items import without_home_placeholder
from mission_planner.service.config import PlannerConfig, VesselEntry
from mission_planner.service.vessels import UPLOAD_CANCELLED, VesselError, VesselSnapshot
from protocol.missions import MissionItem, deg_to_e7, e7_to_deg
from protocol.scenario import read_signing_key
from protocol.vocabulary import RoverMode

__all__ = ["MavlinkVesselPort", "open_ports"]

_TARGET_REPORT_INTERVAL_S = 1.0  # POSITION_TARGET_GLOBAL_INT, asked for in GUIDED


class MavlinkVesselPort:
    """One vessel (a VesselPort) over a MissionClient; ``arm`` arms it before a start.

    With its ``transport``, the snapshot counts the frames dropped for their signature, and a
    failure says when signing is why (the vessel signs with another key, or not at all).
    """

    def __init__(
        self,
        vessel_id: str,
        client: MissionClient,
        *,
        arm: bool = True,
        poll_s: float = 0.02,
        transport: Transport | None = None,
    ) -> None:
        self.vessel_id = vessel_id
        self._client = client
        self._transport = transport
        self._arm = arm
        self._poll_s = poll_s
        self._turn = threading.Condition()
        self._waiting = 0
        self._operating = False
        self._uploading = False
        self._closed = threading.Event()
        self._pump = threading.Thread(
            target=self._run_pump, name=f"mavlink-{vessel_id}", daemon=True
        )
        self._pump.start()

    def snapshot(self) -> VesselSnapshot:
        state = self._client.state
        mode = None
        if state.rover_mode is not None:
            mode = state.rover_mode.name
        elif state.heartbeat_at_s is not None:
            mode = f"custom {state.custom_mode}"
        current = state.mission_current_seq
        if current is not None and state.is_ardupilot:
            current -= 1  # item 0 is ArduPilot's home, the slot items follow
        return VesselSnapshot(
            vessel=self.vessel_id,
            link=self._client.link_status(),
            lat=None if state.lat_e7 is None else e7_to_deg(state.lat_e7),
            lon=None if state.lon_e7 is None else e7_to_deg(state.lon_e7),
            mode=mode,
            armed=state.armed,
            mission_current=current,
            mission_count=_slot_items(state.mission_total, ardupilot=state.is_ardupilot),
            rejected_frames=0
            if self._transport is None
            else self._transport.frame_counts(self._client.target_system).rejected,
            target_lat=None if state.target_lat_e7 is None else e7_to_deg(state.target_lat_e7),
            target_lon=None if state.target_lon_e7 is None else e7_to_deg(state.target_lon_e7),
            heading_deg=state.heading_deg,
            boots=state.boots,
            link_problem=None
            if self._transport is None
            else self._transport.signing_problem(self._client.target_system),
        )

    def upload_mission(self, items: list[MissionItem], *, timeout_s: float) -> None:
        with self._operation():
            with self._turn:
                self._uploading = True
            try:
                outcome = self._client.upload(items, timeout_s=timeout_s)
            finally:
                with self._turn:
                    self._uploading = False
            if outcome.result is MissionResult.CANCELLED:
                raise VesselError(UPLOAD_CANCELLED, outcome.detail)
            self._check(outcome)

    def cancel_upload(self) -> None:
        with self._turn:
            if self._uploading:
                self._client.cancel()

    def download_mission(self, *, timeout_s: float) -> list[MissionItem]:
        with self._operation():
            outcome = self._check(self._client.download(timeout_s=timeout_s))
        return without_home_placeholder(
            list(outcome.items),
            autopilot=self._client.state.autopilot,
            mission_type=mavlink.MAV_MISSION_TYPE_MISSION,
        )

    def start_mission(self, *, timeout_s: float) -> None:
        with self._operation():
            if self._arm and not self._client.state.armed:
                self._check(self._client.arm(True, timeout_s=timeout_s))
            self._check(self._client.start(timeout_s=timeout_s))

    def engage_guided(self, *, timeout_s: float) -> None:
        with self._operation():
            if self._arm and not self._client.state.armed:
                self._check(self._client.arm(True, timeout_s=timeout_s))
            self._check(self._client.set_mode(RoverMode.GUIDED, timeout_s=timeout_s))
            self._check(
                self._client.set_message_interval(
                    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT,
                    _TARGET_REPORT_INTERVAL_S,
                    timeout_s=timeout_s,
                )
            )

    def set_position_target(self, lat: float, lon: float, *, timeout_s: float) -> None:
        with self._operation():
            self._check(
                self._client.set_position_target(
                    deg_to_e7(lat), deg_to_e7(lon), timeout_s=timeout_s
                )
            )

    def send_position_target(self, lat: float, lon: float) -> None:
        try:
            self._client.send_position_target(deg_to_e7(lat), deg_to_e7(lon))
        except OSError as exc:
            raise VesselError("link error", str(exc)) from None

    def change_speed(self, speed_m_s: float, *, timeout_s: float) -> None:
        with self._operation():
            self._check(self._client.change_speed(speed_m_s, timeout_s=timeout_s))

    def hold(self, *, timeout_s: float) -> None:
        with self._operation():
            self._check(self._client.set_mode(RoverMode.HOLD, timeout_s=timeout_s))

    def close(self) -> None:
        self._closed.set()
        self._pump.join(2.0 + self._poll_s)

    @property
    def pump(self) -> threading.Thread:
        """The telemetry pump thread (to watch its health)."""
        return self._pump

    def _check(self, outcome: Outcome) -> Outcome:
        if not outcome.ok:
            problem = None
            if self._transport is not None:
                problem = self._transport.signing_problem(self._client.target_system)
            detail = outcome.detail if problem is None else f"{outcome.detail} ({problem})"
            raise VesselError(outcome.result.value, detail)
        return outcome

    @contextlib.contextmanager
    def _operation(self) -> Iterator[None]:
        with self._turn:
            self._waiting += 1
            while self._operating:
                self._turn.wait()
            self._waiting -= 1
            self._operating = True
        try:
            yield
        except OSError as exc:
            raise VesselError("link error", str(exc)) from None
        finally:
            with self._turn:
                self._operating = False
                self._turn.notify_all()

    def _run_pump(self) -> None:
        while not self._closed.is_set():
            with self._turn:
                while (self._waiting or self._operating) and not self._closed.is_set():
                    self._turn.wait(self._poll_s)
                if self._closed.is_set():
                    return
                self._operating = True
            try:
                self._client.poll(self._poll_s)
            except OSError:
                self._closed.wait(self._poll_s)
            finally:
                with self._turn:
                    self._operating = False
                    self._turn.notify_all()


def _slot_items(total: int | None, *, ardupilot: bool) -> int | None:
    """How many slot items a MISSION_CURRENT total means (None: no MISSION_CURRENT yet, or an
    autopilot that does not say). The total is the last item's seq, ArduPilot's home (item 0)
    not counted, so ArduPilot's home alone is 0; UINT16_MAX is no mission; elsewhere 0 is "not
    supported"."""
    if total is None or (total == 0 and not ardupilot):
        return None
    if total == 0xFFFF:
        return 0
    return total if ardupilot else total + 1


def _signing(entry: VesselEntry) -> Signing | None:
    if entry.signing_key is None:
        return None
    return Signing(read_signing_key(entry.signing_key))


def open_ports(
    config: PlannerConfig, session: zenoh.Session
) -> tuple[dict[str, MavlinkVesselPort], dict[str, Transport]]:
    """A port per configured vessel, and the transports they use by connection (``zenoh:PREFIX``
    for MAVLink over zenoh), to close after the ports.

    Raises ValueError naming the vessel when two vessels share a connection with different
    signing keys (one connection signs with one key).
    """
    transports: dict[str, Transport] = {}
    keys_by_connection: dict[str, str | None] = {}
    ports: dict[str, MavlinkVesselPort] = {}
    try:
        for entry in config.vessels:
            transport: Transport
            if entry.zenoh_prefix is not None:
                transport = ZenohTransport(session, entry.zenoh_prefix, signing=_signing(entry))
                transports[f"zenoh:{entry.zenoh_prefix}"] = transport
            else:
                connection = entry.connection
                assert connection is not None
                if connection in transports:
                    if keys_by_connection[connection] != entry.signing_key:
                        raise ValueError(
                            f"vessel {entry.id}: shares {connection} with another vessel "
                            "but not its signing key"
                        )
                    transport = transports[connection]
                else:
                    transport = open_transport(connection, signing=_signing(entry))
                    transports[connection] = transport
                    keys_by_connection[connection] = entry.signing_key
            if entry.require_signed:
                transport.require_signed(entry.sysid)
            client = MissionClient(
                transport.link(entry.sysid),
                entry.sysid,
                entry.compid,
                heartbeat_timeout_s=config.execution.heartbeat_timeout_s,
            )
            ports[entry.id] = MavlinkVesselPort(
                entry.id, client, arm=config.execution.arm, transport=transport
            )
    except Exception:
        for port in ports.values():
            port.close()
        for transport in transports.values():
            transport.close()
        raise
    return ports, transports
