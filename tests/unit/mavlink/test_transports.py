"""The client over real links on 127.0.0.1: UDP (one vessel, several), MAVLink over zenoh,
signing, and a lossy link. Protocol timing is the unit tests' business (fake time); these tests
check the plumbing, each against its own peer on its own port."""

from __future__ import annotations

import socket
import threading

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from mission_planner.mavlink import (
    ConnectionTransport,
    MissionClient,
    MissionResult,
    Signing,
    Timeouts,
    ZenohTransport,
    open_transport,
)
from protocol import keys
from protocol.vocabulary import LinkState
from tests.support.hosts import LossyUdpProxy, TcpVessel, UdpVessel, ZenohVessel, zenoh_pair
from tests.support.missions import mission
from tests.support.net import wait_for
from tests.support.vessel import ScriptedVessel

KEY = bytes(range(1, 33))
QUICK = Timeouts(timeout_s=0.3, item_timeout_s=0.1, retries=2)


def holds(vessel: ScriptedVessel, items) -> bool:
    stored = vessel.missions[0]
    return len(stored) == len(items) and all(
        a.same_as(b) for a, b in zip(items, stored, strict=True)
    )


@pytest.mark.io
def test_uploads_over_udp_and_reads_the_vessels_telemetry():
    vessel = ScriptedVessel(position_e7=(470001000, 80002000))
    with (
        UdpVessel(vessel) as host,
        ConnectionTransport(f"udpout:127.0.0.1:{host.port}") as transport,
    ):
        client = MissionClient(transport.link(1), 1)
        for _ in range(100):  # bounded wait for the first position report
            if client.poll(0.05).lat_e7 is not None:
                break

        outcome = client.upload(mission(), verify=True)

    assert outcome.ok, outcome
    assert holds(vessel, outcome.items)
    assert (outcome.items[0].x, outcome.items[0].y) == (470001000, 80002000)
    assert client.state.is_ardupilot
    assert client.link_status() is LinkState.ONLINE


@pytest.mark.io
def test_uploads_over_tcp_where_frames_arrive_in_pieces():
    vessel = ScriptedVessel(position_e7=(470001000, 80002000))
    with (
        TcpVessel(vessel) as host,
        ConnectionTransport(f"tcp:127.0.0.1:{host.port}") as transport,
    ):
        client = MissionClient(transport.link(1), 1)
        for _ in range(100):  # bounded wait for the first position report
            if client.poll(0.05).lat_e7 is not None:
                break

        outcome = client.upload(mission(), verify=True)

    assert outcome.ok, outcome
    assert holds(vessel, outcome.items)
    assert (outcome.items[0].x, outcome.items[0].y) == (470001000, 80002000)
    assert transport.bad_frames == 0


@pytest.mark.io
def test_vessels_sharing_a_link_are_kept_apart_by_system_id():
    vessels = [
        ScriptedVessel(system_id=sysid, position_e7=(470000000 + sysid, 80000000))
        for sysid in (1, 2, 3)
    ]
    missions = {v.system_id: mission(v.system_id + 1) for v in vessels}
    outcomes = {}
    with (
        UdpVessel(*vessels) as host,
        ConnectionTransport(f"udpout:127.0.0.1:{host.port}") as transport,
    ):
        clients = {
            v.system_id: MissionClient(transport.link(v.system_id), v.system_id) for v in vessels
        }

        def upload(sysid: int) -> None:
            outcomes[sysid] = clients[sysid].upload(missions[sysid])

        workers = [threading.Thread(target=upload, args=(sysid,)) for sysid in clients]
        for worker in workers:
            worker.start()
        for worker in workers:
            worker.join(timeout=30)

    for vessel in vessels:
        outcome = outcomes[vessel.system_id]
        assert outcome.ok, outcome
        assert holds(vessel, outcome.items)
        assert len(vessel.missions[0]) == len(missions[vessel.system_id]) + 1
        assert clients[vessel.system_id].state.lat_e7 == 470000000 + vessel.system_id


@pytest.mark.io
def test_mavlink_over_zenoh_reaches_the_vessel_under_its_prefix():
    prefix = keys.vessel_prefix("auvloc", "asv1")
    vessel, bystander = ScriptedVessel(), ScriptedVessel()
    with (
        zenoh_pair() as (vessel_side, planner_side),
        ZenohVessel(vessel_side, prefix, vessel),
        ZenohVessel(vessel_side, keys.vessel_prefix("auvloc", "asv2"), bystander),
        ZenohTransport(planner_side, prefix) as transport,
    ):
        client = MissionClient(transport.link(1), 1)

        outcome = client.upload(mission(), verify=True)

    assert outcome.ok, outcome
    assert holds(vessel, outcome.items)
    assert bystander.missions[0] == []


@pytest.mark.io
def test_a_zenoh_sample_may_carry_several_frames():
    prefix = "auvloc/vessels/asv1"
    mav = mavlink.MAVLink(None, 1, 1)
    frames = b"".join(
        msg.pack(mav)
        for msg in (
            mavlink.MAVLink_heartbeat_message(11, 3, 1, 10, 4, 3),
            mavlink.MAVLink_global_position_int_message(0, 470000007, 80000009, 0, 0, 0, 0, 0, 0),
        )
    )
    with (
        zenoh_pair() as (vessel_side, planner_side),
        ZenohTransport(planner_side, prefix) as transport,
    ):
        link = transport.link(1)
        publisher = vessel_side.declare_publisher(keys.mavlink_raw_out(prefix))
        kinds = []
        for _ in range(100):  # until the subscription is matched, bounded
            publisher.put(frames)
            msg = link.recv(0.1)
            if msg is not None:
                kinds.append(msg.get_type())
                kinds.append(link.recv(1.0).get_type())
                break
        publisher.undeclare()

    assert kinds == ["HEARTBEAT", "GLOBAL_POSITION_INT"]


@pytest.mark.parametrize(
    ("signing", "result", "problem"),
    [
        (Signing(KEY), None, None),
        (Signing(bytes(32)), MissionResult.NO_HEARTBEAT, "system 1 signs with another key"),
        (None, MissionResult.TIMEOUT, "system 1 signs its frames and we have no key"),
    ],
    ids=["right-key", "wrong-key", "no-key"],
)
@pytest.mark.io
def test_a_vessel_that_requires_signing_takes_only_the_right_key(signing, result, problem):
    vessel = ScriptedVessel()
    with (
        UdpVessel(vessel, signing_key=KEY) as host,
        ConnectionTransport(f"udpout:127.0.0.1:{host.port}", signing=signing) as transport,
    ):
        client = MissionClient(transport.link(1), 1, heartbeat_timeout_s=1.5, timeouts=QUICK)

        outcome = client.upload(mission())
        rejected = host.rejected
        said = transport.signing_problem(1)

    if result is None:
        assert outcome.ok, outcome
        assert holds(vessel, outcome.items)
        assert rejected == 0
        assert said is None
    else:
        # Its frames fail our check (another key: we never hear it), or ours fail its (no key).
        assert outcome.result is result, outcome
        assert vessel.missions[0] == []
        assert said.startswith(problem), said
        assert rejected > 0 or result is MissionResult.NO_HEARTBEAT


def forged_position(system_id: int) -> bytes:
    """An unsigned HEARTBEAT and GLOBAL_POSITION_INT of ``system_id`` (MANUAL, far away)."""
    mav = mavlink.MAVLink(None, system_id, 1)
    return b"".join(
        msg.pack(mav)
        for msg in (
            mavlink.MAVLink_heartbeat_message(11, 3, 1, 0, 4, 3),
            mavlink.MAVLink_global_position_int_message(0, 10**8, 10**8, 0, 0, 0, 0, 0, 0),
        )
    )


@pytest.mark.io
def test_unsigned_frames_of_a_system_that_must_sign_never_reach_its_link():
    with (
        UdpVessel(ScriptedVessel(), signing_key=KEY) as host,
        ConnectionTransport(f"udpout:127.0.0.1:{host.port}", signing=Signing(KEY)) as transport,
    ):
        transport.require_signed(1)
        link = transport.link(1)
        assert MissionClient(link, 1, timeouts=QUICK).upload(mission()).ok
        # Forged frames from the vessel's own address (as a spoofed source would be).
        for _ in range(20):
            host._sock.sendto(forged_position(1), host._peer)
        assert wait_for(lambda: transport.frame_counts(1).unsigned_dropped >= 40, timeout_s=5.0)
        received = [msg for _ in range(40) if (msg := link.recv(0.05)) is not None]
        counts = transport.frame_counts(1)

    assert received  # its signed telemetry goes on
    assert all(msg.get_signed() for msg in received)
    assert counts.unsigned_dropped == 40
    assert counts.signed == counts.accepted > 0


@pytest.mark.io
def test_a_udpout_link_takes_frames_only_from_its_peer():
    with (
        UdpVessel(ScriptedVessel()) as host,
        ConnectionTransport(f"udpout:127.0.0.1:{host.port}") as transport,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
    ):
        link = transport.link(1)
        assert MissionClient(link, 1, timeouts=QUICK).upload(mission()).ok
        ours = transport._conn.port.getsockname()
        for _ in range(20):
            stranger.sendto(forged_position(1), ours)
        assert wait_for(lambda: transport.foreign_datagrams >= 20, timeout_s=5.0)
        positions = []
        while (msg := link.recv(0.05)) is not None:
            if msg.get_type() == "GLOBAL_POSITION_INT":
                positions.append(msg.lat)

    assert transport.foreign_datagrams == 20
    assert 10**8 not in positions


@pytest.mark.io
def test_a_client_that_requires_signing_ignores_an_unsigned_vessel():
    with (
        UdpVessel(ScriptedVessel()) as host,
        ConnectionTransport(
            f"udpout:127.0.0.1:{host.port}", signing=Signing(KEY, accept_unsigned=False)
        ) as transport,
    ):
        client = MissionClient(transport.link(1), 1, heartbeat_timeout_s=1.5)

        outcome = client.upload(mission())

    assert outcome.result is MissionResult.NO_HEARTBEAT
    assert transport.frame_counts(1).unsigned_dropped > 0
    assert transport.signing_problem(1).startswith("system 1 does not sign its frames")


@pytest.mark.io
@pytest.mark.timeout(20)
def test_a_lossy_link_still_delivers_the_whole_mission():
    # 25 % of datagrams lost each way, 10 % duplicated: far beyond what the spec's 5 retries are
    # sized for (one exchange in 140 would fail all six tries), so both ends retry as on a bad
    # radio: the client 10 times, the vessel for as long as ArduPilot does (about 8 s). Loopback
    # has no latency to wait for: 500 ms for an answer instead of the radio's 1500 ms.
    vessel = ScriptedVessel(request_retries=32)
    items = mission()
    with (
        UdpVessel(vessel) as host,
        LossyUdpProxy(host.port, drop=0.25, duplicate=0.1, seed=7) as proxy,
        ConnectionTransport(f"udpout:127.0.0.1:{proxy.port}") as transport,
    ):
        client = MissionClient(transport.link(1), 1, timeouts=Timeouts(timeout_s=0.5, retries=10))

        outcome = client.upload(items)

    assert outcome.ok, outcome
    assert holds(vessel, outcome.items)
    assert all(a.same_as(b) for a, b in zip(items, vessel.missions[0][1:], strict=True))
    _, dropped, duplicated = (sum(c) for c in zip(*proxy.counts.values(), strict=True))
    assert dropped > 0
    assert duplicated > 0


@pytest.mark.io
def test_every_link_of_a_system_gets_its_messages_until_closed():
    with (
        UdpVessel(ScriptedVessel()) as host,
        ConnectionTransport(f"udpout:127.0.0.1:{host.port}") as transport,
    ):
        used, listening, closed = transport.link(1), transport.link(1), transport.link(1)
        closed.close()

        assert MissionClient(used, 1).upload(mission(1)).ok
        assert listening.recv(0.0) is not None
        assert closed.recv(0.0) is None


@pytest.mark.io
def test_bad_frames_are_counted_and_dropped():
    with ConnectionTransport("udpin:127.0.0.1:0") as transport:
        port = transport._conn.port.getsockname()[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sender:
            link = transport.link(1)
            for _ in range(50):  # bounded: until the reader has seen one
                sender.sendto(b"\xfd\x09garbage-that-is-no-frame\xfe\x00", ("127.0.0.1", port))
                if link.recv(0.05) is None and transport.bad_frames:
                    break
        assert transport.bad_frames > 0


@pytest.mark.io
def test_a_closed_transport_gives_a_link_error():
    with UdpVessel(ScriptedVessel()) as host:
        transport = ConnectionTransport(f"udpout:127.0.0.1:{host.port}")
        client = MissionClient(transport.link(1), 1)
        transport.close()

        outcome = client.upload(mission())

    assert outcome.result is MissionResult.LINK_ERROR
    assert "transport closed" in outcome.detail


def test_a_zenoh_connection_string_needs_a_prefix():
    with pytest.raises(ValueError, match="no key prefix after 'zenoh:'"):
        open_transport("zenoh:")


@pytest.mark.io
def test_a_udpin_port_another_process_holds_is_refused_not_shared():
    # pymavlink's SO_REUSEADDR would let the kernel hand each datagram to one of the two.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        holder.bind(("127.0.0.1", 0))
        port = holder.getsockname()[1]
        with pytest.raises(OSError, match=f"127.0.0.1:{port} is in use by another process"):
            open_transport(f"udpin:127.0.0.1:{port}")
    transport = open_transport(f"udpin:127.0.0.1:{port}")  # let go of: it opens
    transport.close()
