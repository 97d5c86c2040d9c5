"""MAVLink for the planner: mission transfers, commands, vessel telemetry, transports, signing.

Blocking use, one client per vessel (any thread; see client.py for the threading rules)::

    from mission_planner.mavlink import MissionClient, open_transport

    with open_transport("udpin:0.0.0.0:14550") as transport:     # or "zenoh:auvloc/vessels/asv1"
        client = MissionClient(transport.link(1), target_system=1)
        outcome = client.upload(items, verify=True)                # protocol.missions items
        if outcome.ok:
            client.start()
        else:
            print(outcome)  # "timeout: no request for 9 s after item 3 (4 of 12 items sent) [step SEND_ITEMS]"

The pieces, from the inside out:

- results.py: MissionResult (every MAV_MISSION_RESULT, plus TIMEOUT, NO_HEARTBEAT, CANCELLED,
  PROTOCOL_ERROR, INVALID_INPUT, BUSY, MISMATCH, LINK_ERROR), CommandResult, Outcome.
- transfer.py, command.py, guided.py: the transfers as pure state machines (upload, download,
  clear, set current; COMMAND_LONG; a GUIDED position target and its report), each with its step
  enum, retries and deadline; no I/O, no clock.
- items.py: MissionItem <-> MISSION_ITEM_INT, the ArduPilot home placeholder (with_ and
  without_home_placeholder), comparison with what the vessel keeps (first_difference).
- state.py: VesselTelemetry and the heartbeat ONLINE / STALE / LOST (/ UNKNOWN) thresholds.
- link.py: the Link and Clock protocols the client is written against.
- client.py: MissionClient, the blocking API that drives the state machines over a Link.
- transport.py: pymavlink connection strings and MAVLink over zenoh, one Link per vessel.
- signing.py: MAVLink 2 signing (keys read with protocol.scenario.read_signing_key).

This package sets MAVLINK20=1 before pymavlink is imported (docs/design.md, "Known pitfalls").
"""

import os

os.environ.setdefault("MAVLINK20", "1")

from mission_planner.mavlink.client import (
    DEFAULT_HEARTBEAT_TIMEOUT_S,
    MissionClient,
    Progress,
)
from mission_planner.mavlink.items import (
    first_difference,
    with_home_placeholder,
    without_home_placeholder,
)
from mission_planner.mavlink.link import Clock, Link, LinkClosedError, MonotonicClock
from mission_planner.mavlink.results import CommandResult, MissionResult, Outcome
from mission_planner.mavlink.signing import Signing
from mission_planner.mavlink.state import VesselTelemetry
from mission_planner.mavlink.transfer import Timeouts
from mission_planner.mavlink.transport import (
    ConnectionTransport,
    Transport,
    ZenohTransport,
    open_transport,
)

__all__ = [
    "DEFAULT_HEARTBEAT_TIMEOUT_S",
    "Clock",
    "CommandResult",
    "ConnectionTransport",
    "Link",
    "LinkClosedError",
    "MissionClient",
    "MissionResult",
    "MonotonicClock",
    "Outcome",
    "Progress",
    "Signing",
    "Timeouts",
    "Transport",
    "VesselTelemetry",
    "ZenohTransport",
    "first_difference",
    "open_transport",
    "with_home_placeholder",
    "without_home_placeholder",
]
