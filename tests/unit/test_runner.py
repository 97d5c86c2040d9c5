"""Running the world against the wall clock (sim.runner) and the MAVLink links (sim.links)."""

import copy
import itertools
import json
import os
import socket
import threading
import time
import tomllib

import pytest
import zenoh
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from protocol import keys
from protocol.geo import enu2geodetic
from protocol.messages import encode
from protocol.missions import MissionItem, slot_mission
from protocol.scenario import parse_scenario
from protocol.scenarios import scenario_dir
from protocol.vocabulary import enable_signing
from protocol.zenoh_config import zenoh_config
from sim.links import PymavlinkLink, ZenohMavlinkLink
from sim.runner import (
    SINK_FLUSH_EVERY_S,
    RunOptions,
    Wakeup,
    ZenohPublisher,
    open_links,
    run_world,
)
from sim.world import World
from tests.support.net import LOOPBACK, free_port, wait_for
from tests.unit.mavlink_helpers import command_long, item_message

SCENARIOS = scenario_dir()
PAPER = tomllib.loads((SCENARIOS / "paper-multi.toml").read_text())
NAMESPACE = "test"


def scenario(**vessel0):
    """paper-multi without its fixed MAVLink ports; ``vessel0`` fields for asv1."""
    data = copy.deepcopy(PAPER)
    for vessel in data["vessels"]:
        vessel.pop("mavlink", None)
    data["sim"] = {"gps_std": 0.3, "dropout": 0.05, "outlier_probability": 0.02}
    data["zenoh"] = {"namespace": NAMESPACE}
    data["vessels"][0].update(vessel0)
    return parse_scenario(data)


class Recorder:
    """A TickSink that keeps the encoded ranges, estimates and vessel truth."""

    def __init__(self):
        self.ranges, self.estimates, self.vessels = [], [], []

    def publish(self, tick):
        self.ranges += [encode(r) for r in tick.ranges]
        self.estimates += [encode(e) for e in tick.estimates]
        self.vessels += [encode(v) for v in tick.vessel_truth]

    def flush(self):
        """Nothing kept: publish took it all."""


class ScriptedGcs:
    """A MavlinkLink for vessel 0 that acts at given sim times: upload a slot, arm, start.

    It answers the vessel's mission requests as they come, like a ground station would.
    """

    name = "scripted"
    heard = True

    def __init__(self, world):
        self.world = world
        lat, lon = enu2geodetic(40.0, 30.0, world.datum)
        self.mission = [MissionItem(command=16, x=0, y=0), *slot_mission(float(lat), float(lon))]
        self.script = [
            (3.0, mavlink.MAVLink_mission_count_message(1, 1, 3, 0)),
            (6.0, command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)),
            (6.0, command_long(mavlink.MAV_CMD_MISSION_START)),
        ]
        self.pending = []
        self.received = []
        self._mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        self._parser = mavlink.MAVLink(None)

    def _framed(self, msg):
        return self._parser.decode(bytearray(msg.pack(self._mav)))

    def fileno(self):
        return None

    def receive(self):
        due = [msg for at, msg in self.script if at <= self.world.time_s]
        self.script = [(at, msg) for at, msg in self.script if at > self.world.time_s]
        out, self.pending = [self._framed(m) for m in self.pending + due], []
        return out

    def send(self, msg):
        self.received.append(msg)
        if msg.get_type() == "MISSION_REQUEST":  # ArduPilot asks with the legacy request
            self.pending.append(item_message(self.mission[msg.seq], msg.seq))

    def flush(self):
        pass

    def close(self):
        pass


def run_in_thread(world, links, sink, options, timeout_s=60.0):
    stop, wakeup = threading.Event(), Wakeup()
    result = {}
    thread = threading.Thread(
        target=lambda: result.update(
            status=run_world(world, links, sink, options, stop=stop, wakeup=wakeup)
        )
    )
    thread.start()
    return thread, stop, wakeup, result


def run_to_end(world, links, sink, options):
    thread, _stop, wakeup, result = run_in_thread(world, links, sink, options)
    thread.join(timeout=120.0)
    assert not thread.is_alive()
    wakeup.close()
    return result["status"]


@pytest.mark.parametrize("speed", [40.0, None], ids=["x40", "max"])
def test_the_streams_do_not_depend_on_the_speed(speed):
    reference_world = World(scenario())
    reference = Recorder()
    run_to_end(
        reference_world,
        [[ScriptedGcs(reference_world)], [], []],
        reference,
        RunOptions(speed=None, duration_s=20.0),
    )
    world = World(scenario())
    recorder = Recorder()
    gcs = ScriptedGcs(world)
    status = run_to_end(world, [[gcs], [], []], recorder, RunOptions(speed=speed, duration_s=20.0))
    assert status.time_s == 20.0 and status.modes["asv1"] == "AUTO"
    assert recorder.ranges == reference.ranges and len(recorder.ranges) > 100
    assert recorder.estimates == reference.estimates and recorder.estimates
    assert recorder.vessels == reference.vessels  # the boat moved the same way
    moved = json.loads(recorder.vessels[-3])
    assert moved["vessel"] == "asv1" and moved["speed"] > 1.0


class Stall:
    """A TickSink that, at sim time ``at_s``, stops the run's clock-world for ``stall_s`` (the
    clock it gives run_world jumps on, as when the process is stopped), noting each tick's
    (clock, sim time)."""

    def __init__(self, at_s: float, stall_s: float) -> None:
        self.at_s, self.stall_s = at_s, stall_s
        self.offset_s = 0.0
        self.ticks: list[tuple[float, float]] = []

    def clock(self) -> float:
        return time.monotonic() + self.offset_s

    def publish(self, tick):
        if tick.time_s >= self.at_s and not self.offset_s:
            self.offset_s = self.stall_s
        self.ticks.append((self.clock(), tick.time_s))

    def flush(self):
        """Nothing kept: publish took it all."""


def test_a_run_that_was_stopped_goes_on_at_its_pace_instead_of_racing_to_catch_up():
    """Stopped for 3 s at 40x, a run catching up would run two minutes of sim time at full speed
    in a blink (the world past the planner before it looked); it gives up the lost time instead."""
    speed, stall = 40.0, Stall(at_s=1.0, stall_s=3.0)
    stop, wakeup = threading.Event(), Wakeup()
    run_world(
        World(scenario()),
        [[], [], []],
        stall,
        RunOptions(speed=speed, duration_s=41.0),
        stop=stop,
        wakeup=wakeup,
        clock=stall.clock,
    )
    wakeup.close()
    after = [(wall, sim) for wall, sim in stall.ticks if sim > stall.at_s]
    (first_wall, first_sim), (last_wall, last_sim) = after[0], after[-1]
    assert last_sim == 41.0
    # 40 sim s at 40x: 1 s of wall time, bar the half second it may catch up (MAX_LAG_S; caught
    # up in full, a few hundredths of a second).
    assert last_wall - first_wall >= (last_sim - first_sim) / speed - 0.5 - 0.1


class FlushLog:
    """A TickSink that notes each publish and flush with the wall clock."""

    def __init__(self) -> None:
        self.events: list[tuple[str, float]] = []

    def publish(self, tick):
        self.events.append(("publish", time.monotonic()))

    def flush(self):
        self.events.append(("flush", time.monotonic()))


@pytest.mark.parametrize("speed", [40.0, None])
def test_the_sink_hands_over_every_tick_when_paced_and_in_bursts_at_full_speed(speed):
    """Paced, each tick's messages go out before the runner waits; at full speed every
    SINK_FLUSH_EVERY_S of wall time (a put after a pause costs zenoh a thread's wakeup), and the
    last ones when the run ends."""
    log = FlushLog()
    stop, wakeup = threading.Event(), Wakeup()
    run_world(
        World(scenario()),
        [[], [], []],
        log,
        RunOptions(speed=speed, duration_s=5.0 if speed else 120.0),
        stop=stop,
        wakeup=wakeup,
    )
    wakeup.close()
    kinds = [kind for kind, _ in log.events]
    assert kinds[-1] == "flush"
    if speed is not None:
        assert kinds[:-1] == ["publish", "flush"] * 20  # and the run's end
    else:
        flushes = [at for kind, at in log.events if kind == "flush"][:-1]
        assert all(b - a >= SINK_FLUSH_EVERY_S for a, b in itertools.pairwise(flushes))
        assert kinds.count("publish") == 480


class Tee:
    """Publish on zenoh and keep what was published."""

    def __init__(self, publisher):
        self.publisher = publisher
        self.recorder = Recorder()

    def publish(self, tick):
        self.publisher.publish(tick)
        self.recorder.publish(tick)

    def flush(self):
        self.publisher.flush()


@pytest.mark.io
def test_the_streams_through_zenoh_do_not_depend_on_the_speed():
    endpoint = f"tcp/{LOOPBACK}:{free_port()}"
    received = {}
    with (
        zenoh.open(zenoh_config(listen=[endpoint])) as sim_session,
        zenoh.open(zenoh_config(connect=[endpoint])) as listener,
    ):
        for speed in (None, 40.0):
            samples = []
            lock = threading.Lock()

            def keep(sample, samples=samples, lock=lock):
                with lock:
                    samples.append(sample.payload.to_bytes())

            subscribers = [
                listener.declare_subscriber(keys.ranges_all(NAMESPACE), keep),
                listener.declare_subscriber(keys.target_estimates_all(NAMESPACE), keep),
            ]
            probes = [
                sim_session.declare_publisher(keys.range_measurement(NAMESPACE, "asv1", "auv1")),
                sim_session.declare_publisher(keys.target_estimate(NAMESPACE, "auv1")),
            ]
            assert wait_for(lambda probes=probes: all(p.matching_status.matching for p in probes))
            world = World(scenario())
            tee = Tee(ZenohPublisher(sim_session, NAMESPACE, world))
            run_to_end(world, [[], [], []], tee, RunOptions(speed=speed, duration_s=15.0))
            published = tee.recorder.ranges + tee.recorder.estimates
            count = len(published)
            assert wait_for(lambda samples=samples, count=count: len(samples) >= count)
            for entity in (*subscribers, *probes):
                entity.undeclare()
            assert sorted(samples) == sorted(published)
            received[speed] = (tee.recorder.ranges, tee.recorder.estimates)
    assert received[None] == received[40.0]
    assert len(received[None][0]) > 100 and received[None][1]


@pytest.mark.parametrize(
    ("all_keys", "one_key", "kinds"),
    [
        (keys.ranges_all, lambda ns: keys.range_measurement(ns, "asv2", "auv3"), ("ranges",)),
        (
            keys.sim_truth_all,
            lambda ns: keys.sim_truth(ns, "vessels", "asv2"),
            ("target_truth", "vessel_truth"),
        ),
    ],
    ids=["ranges", "truth"],
)
@pytest.mark.io
def test_ranges_and_truth_are_built_and_put_only_while_someone_subscribes_to_them(
    all_keys, one_key, kinds
):
    """A planner takes the estimates: with nobody subscribed to the ranges (or the truth), the
    ticks' range (truth) messages are never built; a subscriber that comes later gets every one
    from then on."""
    endpoint = f"tcp/{LOOPBACK}:{free_port()}"
    estimates, heard_samples = [], []
    with (
        zenoh.open(zenoh_config(listen=[endpoint])) as sim_session,
        zenoh.open(zenoh_config(connect=[endpoint])) as listener,
    ):
        world = World(scenario())
        publisher = ZenohPublisher(sim_session, NAMESPACE, world)

        def run_for(duration_s):
            ticks, end_s = [], world.time_s + duration_s
            while world.time_s < end_s - 1e-9:
                tick = world.step(time.monotonic())
                publisher.publish(tick)
                publisher.flush()
                ticks.append(tick)
            return ticks

        listener.declare_subscriber(
            keys.target_estimates_all(NAMESPACE), lambda s: estimates.append(s)
        )
        probe = sim_session.declare_publisher(keys.target_estimate(NAMESPACE, "auv1"))
        assert wait_for(lambda: probe.matching_status.matching)
        unheard = run_for(10.0)
        assert wait_for(lambda: len(estimates) == sum(len(t.estimates) for t in unheard))
        assert estimates
        assert not any(kind in vars(tick) for tick in unheard for kind in kinds)

        listener.declare_subscriber(
            all_keys(NAMESPACE), lambda s: heard_samples.append(s.payload.to_bytes())
        )
        probe = sim_session.declare_publisher(one_key(NAMESPACE))
        assert wait_for(lambda: probe.matching_status.matching)
        heard = run_for(10.0)
        published = [encode(m) for tick in heard for kind in kinds for m in getattr(tick, kind)]
        assert len(published) > 50
        assert wait_for(lambda: len(heard_samples) >= len(published))
        assert sorted(heard_samples) == sorted(published)


@pytest.mark.io
def test_mavlink_over_zenoh_is_framed_only_while_someone_subscribes():
    endpoint = f"tcp/{LOOPBACK}:{free_port()}"
    prefix = keys.vessel_prefix(NAMESPACE, "asv1")
    heartbeat = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_SURFACE_BOAT, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0, 3
    )
    heard = []
    with (
        zenoh.open(zenoh_config(listen=[endpoint])) as sim_session,
        zenoh.open(zenoh_config(connect=[endpoint])) as gcs_session,
    ):
        link = ZenohMavlinkLink(sim_session, prefix, 1, 1)
        try:
            for _ in range(5):
                link.send(heartbeat)
                link.flush()
            assert link.mav.total_packets_sent == 0
            parser = mavlink.MAVLink(None)
            gcs_session.declare_subscriber(
                keys.mavlink_raw_out(prefix),
                lambda sample: heard.extend(parser.parse_buffer(sample.payload.to_bytes()) or []),
            )

            def beat():
                link.send(heartbeat)
                link.flush()
                return bool(heard)

            assert wait_for(beat)
            assert heard[0].get_type() == "HEARTBEAT" and heard[0].get_srcSystem() == 1
        finally:
            link.close()


def gcs_connection(port, key=None):
    connection = mavutil.mavlink_connection(
        f"udpout:{LOOPBACK}:{port}", source_system=255, source_component=190
    )
    if key is not None:
        enable_signing(connection.mav, key)
    return connection


def wait_message(connection, kind, condition=lambda m: True, timeout_s=20.0):
    found = []

    def poll():
        while (msg := connection.recv_match(type=kind, blocking=False)) is not None:
            if msg.get_srcSystem() == 1 and condition(msg):
                found.append(msg)
        return bool(found)

    assert wait_for(poll, timeout_s), f"no {kind}"
    return found[0]


def heartbeat(connection):
    connection.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


@pytest.fixture
def running_vessel(tmp_path):
    """Vessel asv1 on a udpin port (and a signing key if asked), the world running at x20."""
    started = []

    def start(signing_key=None):
        port = free_port(socket.SOCK_DGRAM)
        fields = {"mavlink": f"udpin:{LOOPBACK}:{port}"}
        if signing_key is not None:
            (tmp_path / "key").write_bytes(signing_key)
            fields["signing_key"] = str(tmp_path / "key")
        vessel_scenario = scenario(**fields)
        world = World(vessel_scenario)
        wakeup = Wakeup()
        closers = []
        links = open_links(vessel_scenario, None, wakeup, opened=closers.append)
        thread, stop, wakeup, _ = run_in_thread(world, links, Recorder(), RunOptions(speed=20.0))
        started.append((thread, stop, wakeup, closers))
        return port, world, links[0][0]

    yield start
    for thread, stop, wakeup, closers in started:
        stop.set()
        wakeup.set()
        thread.join(timeout=30.0)
        assert not thread.is_alive()
        for link in closers:
            link.close()


@pytest.mark.io
def test_a_ground_station_on_udp_hears_the_boat_and_commands_it(running_vessel):
    port, world, _ = running_vessel()
    gcs = gcs_connection(port)
    heartbeat(gcs)
    beat = wait_message(gcs, "HEARTBEAT")
    assert beat.type == mavlink.MAV_TYPE_SURFACE_BOAT
    gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = wait_message(gcs, "COMMAND_ACK")
    assert ack.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and ack.result == 0
    assert wait_for(lambda: world.autopilots[0].armed)
    gcs.close()


@pytest.mark.io
def test_a_signing_vessel_ignores_unsigned_frames_and_signs_its_own(running_vessel):
    key = os.urandom(32)
    port, world, link = running_vessel(signing_key=key)
    stranger = gcs_connection(port)
    heartbeat(stranger)
    stranger.mav.command_long_send(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )
    friend = gcs_connection(port, key)
    heartbeat(friend)
    beat = wait_message(friend, "HEARTBEAT")  # an unsigned frame would be BAD_DATA here
    assert beat.get_signed()
    friend.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    ack = wait_message(friend, "COMMAND_ACK")
    assert ack.command == mavlink.MAV_CMD_REQUEST_MESSAGE
    # The stranger's ARM came first on the same socket and was dropped, not acted on.
    assert not world.autopilots[0].armed
    assert isinstance(link, PymavlinkLink) and link.rejected >= 2
    stranger.close()
    friend.close()


@pytest.mark.io
def test_mavlink_over_zenoh_takes_several_frames_per_sample():
    port = free_port()
    endpoint = f"tcp/{LOOPBACK}:{port}"
    prefix = keys.vessel_prefix(NAMESPACE, "asv1")
    vessel_scenario = scenario(mavlink_zenoh=True)
    world = World(vessel_scenario)
    replies = []
    with (
        zenoh.open(zenoh_config(listen=[endpoint])) as sim_session,
        zenoh.open(zenoh_config(connect=[endpoint])) as gcs_session,
    ):
        parser = mavlink.MAVLink(None)
        subscriber = gcs_session.declare_subscriber(
            keys.mavlink_raw_out(prefix),
            lambda sample: replies.extend(parser.parse_buffer(sample.payload.to_bytes()) or []),
        )
        wakeup = Wakeup()
        links = open_links(vessel_scenario, sim_session, wakeup, opened=lambda link: None)
        assert isinstance(links[0][0], ZenohMavlinkLink)
        thread, stop, wakeup, _ = run_in_thread(world, links, Recorder(), RunOptions(speed=20.0))
        try:
            assert wait_for(lambda: any(m.get_type() == "HEARTBEAT" for m in replies))
            sender = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
            frames = command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, 148.0).pack(sender)
            sender.seq += 1
            frames += command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).pack(sender)
            gcs_session.put(keys.mavlink_raw_in(prefix), frames)
            acked = lambda: {m.command for m in replies if m.get_type() == "COMMAND_ACK"}  # noqa: E731
            assert wait_for(lambda: acked() == {512, 400})
            assert any(m.get_type() == "AUTOPILOT_VERSION" for m in replies)
        finally:
            stop.set()
            wakeup.set()
            thread.join(timeout=30.0)
            links[0][0].close()
            subscriber.undeclare()
