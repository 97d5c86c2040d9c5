"""Running a World against the wall clock: its MAVLink links, its zenoh output, its pace.

The app part of the simulator (MOOS-IvP's split, STYLE.md): the only code that touches sockets,
zenoh and the wall clock. :func:`run_world` steps the world, hands what a tick produced to a
:class:`TickSink` and to the vessels' MAVLink links, and between ticks serves incoming MAVLink
until the next tick is due: at ``speed`` K a tick of dt sim seconds takes dt / K wall seconds; at
``speed`` None the next tick follows at once (lock step, as fast as it goes). A run that falls
behind its pace by more than MAX_LAG_S (its process stopped or starved of CPU) goes on at the pace
from where it is, as ArduPilot's SITL does, instead of running the lost stretch at full speed: that
would move the world on by a minute of sim time at 20x while the planner and the ground stations,
on the wall clock, look on for a fraction of a second. At ``speed`` None the sink hands its
messages over every SINK_FLUSH_EVERY_S of wall time rather than every tick. Incoming messages are
handed to the world between ticks, so that a run's ranges and estimates depend on the seed and on
what was received before which tick, never on how fast the ticks came.

References
----------
docs/design.md, "zenoh keys"; zenoh-python's examples (STYLE.md): a ready session is passed in, the
caller scopes it, subscriber callbacks never block.
"""

from __future__ import annotations

import contextlib
import os
import selectors
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import zenoh

from protocol import keys
from protocol.console import BAD_INPUT, FAILED, note
from protocol.messages import ENCODING, encode
from protocol.scenario import Scenario, read_signing_key
from protocol.zenoh_config import reached_nobody, session_endpoints, zenoh_config, zenoh_reason
from sim.links import MavlinkLink, PymavlinkLink, ZenohMavlinkLink, subscribed
from sim.mission_server import Outgoing
from sim.world import Tick, World, WorldStatus

__all__ = [
    "MAX_LAG_S",
    "SINK_FLUSH_EVERY_S",
    "LivelinessWaits",
    "RunOptions",
    "SimRunError",
    "TickSink",
    "Wakeup",
    "ZenohPublisher",
    "open_links",
    "run_world",
    "simulate",
]


MAX_LAG_S = 0.5
"""How far (wall s) a paced run may fall behind before it gives up the lost time."""

SINK_FLUSH_EVERY_S = 0.005
"""At ``speed`` None, the longest (wall s) a tick's messages wait in the sink: a zenoh put after a
pause wakes the session's sending thread (some 20 us), so a few milliseconds of ticks (some ten
at a 1000 s run's pace of ten by ten) go as one burst; a paced run hands them over every tick."""


@dataclass(frozen=True)
class RunOptions:
    """How to run: ``speed`` (sim seconds per wall second; None: as fast as possible),
    ``duration_s`` (sim seconds; None: until stopped), how often to report status (wall s)."""

    speed: float | None = 1.0
    duration_s: float | None = None
    status_interval_s: float = 0.25


class TickSink(Protocol):
    """Where a tick's ranges, estimates, truth and clock go."""

    def publish(self, tick: Tick) -> None:
        """Take one tick's output (it may be kept until :meth:`flush`)."""

    def flush(self) -> None:
        """Hand over everything taken so far."""


class Wakeup:
    """A self-pipe: set() from any thread or signal handler ends the runner's wait at once."""

    def __init__(self) -> None:
        self._read, self._write = os.pipe()
        os.set_blocking(self._read, False)
        os.set_blocking(self._write, False)

    def fileno(self) -> int:
        """The descriptor to wait on."""
        return self._read

    def set(self) -> None:
        """Wake the waiter (never blocks)."""
        with contextlib.suppress(BlockingIOError):  # a full pipe: a wakeup is pending already
            os.write(self._write, b"\0")

    def drain(self) -> None:
        """Forget the wakeups so far."""
        with contextlib.suppress(BlockingIOError):
            while os.read(self._read, 4096):
                pass

    def close(self) -> None:
        """Close both ends."""
        os.close(self._read)
        os.close(self._write)


class ZenohPublisher:
    """Publishes ticks on the zenoh contract's keys (JSON, application/json).

    Ranges, estimates and truth are published with CongestionControl.BLOCK, so that none is lost
    to a congested subscriber; the clock with DROP, since the next one supersedes it. A tick's
    messages are encoded at once and put, in order, at the next :meth:`flush`.
    """

    def __init__(self, session: zenoh.Session, namespace: str, world: World) -> None:
        self.session = session
        self.namespace = namespace
        block = zenoh.CongestionControl.BLOCK
        ns = namespace
        self._ranges = {
            (v, t): self._declare(keys.range_measurement(ns, v, t), block)
            for v in world.vessel_ids
            for t in world.tracks.ids
        }
        self._estimates = {
            t: self._declare(keys.target_estimate(ns, t), block) for t in world.tracks.ids
        }
        self._target_truth = {
            t: self._declare(keys.sim_truth(ns, "targets", t), block) for t in world.tracks.ids
        }
        self._vessel_truth = {
            v: self._declare(keys.sim_truth(ns, "vessels", v), block) for v in world.vessel_ids
        }
        self._clock = self._declare(keys.sim_clock(ns), zenoh.CongestionControl.DROP)
        # Never put on: their matching status says whether anyone subscribes to any range, any
        # truth.
        self._any_range = self._declare(keys.ranges_all(ns), block)
        self._any_truth = self._declare(keys.sim_truth_all(ns), block)
        self._pending: list[tuple[zenoh.Publisher, bytes]] = []

    def _declare(self, key: str, congestion: zenoh.CongestionControl) -> zenoh.Publisher:
        return self.session.declare_publisher(
            key, encoding=zenoh.Encoding(ENCODING), congestion_control=congestion
        )

    def publish(self, tick: Tick) -> None:
        """Encode every message of the tick for its key; the ranges and the truth only while
        someone subscribes to them (built, encoded and put, they are most of a run's messages)."""
        # Loops without a call of ours per message: some 130 000 messages a 1000 s run of ten by ten.
        ranges, estimates, pending = self._ranges, self._estimates, self._pending
        if tick.arrived is not None and subscribed(self._any_range.matching_status):
            pending += [(ranges[m.vessel, m.target], encode(m)) for m in tick.ranges]
        pending += [(estimates[e.target], encode(e)) for e in tick.estimates]
        if tick.truth is not None and subscribed(self._any_truth.matching_status):
            pending += [(self._target_truth[t.target], encode(t)) for t in tick.target_truth]
            pending += [(self._vessel_truth[v.vessel], encode(v)) for v in tick.vessel_truth]
        pending.append((self._clock, encode(tick.clock)))

    def flush(self) -> None:
        """Put what :meth:`publish` encoded, in order."""
        for publisher, payload in self._pending:
            publisher.put(payload)
        self._pending.clear()


class LivelinessWaits:
    """Waits for :func:`run_world`: from each ``(sim time, key expression)`` on, the clock keeps
    to real time until a zenoh liveliness token matching the key expression has been alive. A
    run at full speed thus waits for a process that must not miss what follows (the demo's
    recorder, the planner taking over the fleet) while the vessels go on sending telemetry.

    The callbacks only note the token and wake the runner. Use as a context manager.
    """

    def __init__(
        self, session: zenoh.Session, waits: Sequence[tuple[float, str]], wakeup: Wakeup
    ) -> None:
        self._waits = sorted(waits)
        self._wakeup = wakeup
        self._lock = threading.Lock()
        self._alive: set[str] = set()
        self._subscribers = [
            session.liveliness().declare_subscriber(key, self._on_token(key), history=True)
            for key in sorted({key for _, key in waits})
        ]

    def _on_token(self, key: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                with self._lock:
                    self._alive.add(key)
                self._wakeup.set()

        return on_sample

    def waiting_for(self, time_s: float) -> str | None:
        """The key expression the run waits for at ``time_s``, or None."""
        with self._lock:
            return next(
                (
                    key
                    for at_s, key in self._waits
                    if time_s >= at_s - 1e-9 and key not in self._alive
                ),
                None,
            )

    def __call__(self, time_s: float) -> bool:
        return self.waiting_for(time_s) is not None

    def __enter__(self) -> LivelinessWaits:
        return self

    def __exit__(self, *exc_info: object) -> None:
        for subscriber in self._subscribers:
            subscriber.undeclare()


def open_links(
    scenario: Scenario,
    session: zenoh.Session | None,
    wakeup: Wakeup,
    *,
    opened: Callable[[MavlinkLink], object],
) -> list[list[MavlinkLink]]:
    """Each vessel's MAVLink links: its ``mavlink`` connection and, if asked, MAVLink over zenoh.

    ``opened`` is called with every link as soon as it is open (so that the caller can close it
    whatever happens next). Raises OSError naming the vessel when an endpoint cannot be opened.
    """
    links: list[list[MavlinkLink]] = []
    for index, vessel in enumerate(scenario.vessels):
        key = None if vessel.signing_key is None else read_signing_key(vessel.signing_key)
        vessel_links: list[MavlinkLink] = []
        if vessel.mavlink is not None:
            try:
                link: MavlinkLink = PymavlinkLink(
                    vessel.mavlink, vessel.sysid, vessel.compid, signing_key=key
                )
            except OSError as exc:
                raise OSError(
                    f"vessels[{index}].mavlink: cannot open {vessel.mavlink!r}: {exc.strerror or exc}"
                ) from None
            opened(link)
            vessel_links.append(link)
        if vessel.mavlink_zenoh and session is not None:
            link = ZenohMavlinkLink(
                session,
                keys.vessel_prefix(scenario.zenoh.namespace, vessel.id),
                vessel.sysid,
                vessel.compid,
                signing_key=key,
                wakeup=wakeup.set,
            )
            opened(link)
            vessel_links.append(link)
        links.append(vessel_links)
    return links


def run_world(
    world: World,
    links: Sequence[Sequence[MavlinkLink]],
    sink: TickSink,
    options: RunOptions,
    *,
    stop: threading.Event,
    wakeup: Wakeup,
    on_status: Callable[[WorldStatus], None] | None = None,
    waiting: Callable[[float], bool] | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> WorldStatus:
    """Run until ``stop`` is set or ``options.duration_s`` of sim time has passed.

    ``links[i]`` are vessel i's links. While ``waiting(sim time)`` is true the clock goes no
    faster than real time. Returns the final status.
    """
    loop = _Loop(world, links, clock)
    try:
        loop.selector.register(wakeup.fileno(), selectors.EVENT_READ, None)
        started = clock()
        next_status = started
        speed = options.speed
        anchor_wall, anchor_sim = started, world.time_s  # where the present pace began
        next_sink_flush = started + SINK_FLUSH_EVERY_S
        while not stop.is_set():
            if options.duration_s is not None and world.time_s >= options.duration_s - 1e-9:
                break
            pace = options.speed
            if waiting is not None and waiting(world.time_s):
                pace = 1.0 if pace is None else min(pace, 1.0)
            if pace != speed:
                speed, anchor_wall, anchor_sim = pace, clock(), world.time_s
            heard = [any(link.heard for link in vessel_links) for vessel_links in links]
            tick = world.step(clock(), heard)
            sink.publish(tick)
            if speed is not None or clock() >= next_sink_flush:
                sink.flush()
                next_sink_flush = clock() + SINK_FLUSH_EVERY_S
            for vessel_index, out in tick.mavlink:
                loop.route(vessel_index, out)
            loop.flush()
            deadline = None if speed is None else anchor_wall + (world.time_s - anchor_sim) / speed
            if deadline is not None and clock() - deadline > MAX_LAG_S:
                anchor_wall, anchor_sim = clock(), world.time_s
                deadline = anchor_wall
            loop.serve(deadline, stop, wakeup)
            if on_status is not None and clock() >= next_status:
                on_status(world.status())
                next_status = clock() + options.status_interval_s
        sink.flush()
    finally:
        loop.selector.close()
    status = world.status()
    if on_status is not None:
        on_status(status)
    return status


class _Loop:
    """The runner's I/O between ticks: waiting for input, handing it over, routing replies."""

    def __init__(
        self,
        world: World,
        links: Sequence[Sequence[MavlinkLink]],
        clock: Callable[[], float],
    ) -> None:
        self.world = world
        self.links = links
        self.clock = clock
        self.selector = selectors.DefaultSelector()
        self.polled: list[tuple[int, MavlinkLink]] = []
        for vessel_index, vessel_links in enumerate(links):
            for link in vessel_links:
                fd = link.fileno()
                if fd is None:
                    self.polled.append((vessel_index, link))
                else:
                    self.selector.register(fd, selectors.EVENT_READ, (vessel_index, link))

    def route(self, vessel_index: int, out: Outgoing) -> None:
        """Send one message on its link, or on all of the vessel's links (link None)."""
        for link in self.links[vessel_index]:
            if out.link is None or out.link == link.name:
                link.send(out.message)

    def flush(self) -> None:
        """Hand every link's buffered output over."""
        for vessel_links in self.links:
            for link in vessel_links:
                link.flush()

    def _hand_over(self, vessel_index: int, link: MavlinkLink, messages: list[Any]) -> bool:
        """Hand ``messages`` to the vessel and route its replies; True if there were any."""
        for msg in messages:
            for out in self.world.handle_mavlink(vessel_index, msg, link.name, self.clock()):
                self.route(vessel_index, out)
        return bool(messages)

    def _follow(self, registered: int, vessel_index: int, link: MavlinkLink) -> None:
        """Register ``link`` by its descriptor again if a read changed it (tcpin: a ground
        station connected or hung up)."""
        fd = link.fileno()
        if fd == registered or fd is None:
            return
        self.selector.unregister(registered)
        self.selector.register(fd, selectors.EVENT_READ, (vessel_index, link))

    def serve(self, deadline: float | None, stop: threading.Event, wakeup: Wakeup) -> None:
        """Hand over whatever arrives until ``deadline`` (wall clock; None: what is there now),
        and send what the vessels' protocol timers ask for as they run out."""
        while True:
            now = self.clock()
            wakeup_s = self.world.mavlink_wakeup_s()
            timeout = 0.0 if deadline is None else max(0.0, deadline - now)
            timeout = min(timeout, max(0.0, wakeup_s - now))
            handed_over = False
            for key, _ in self.selector.select(timeout):
                if key.data is None:
                    wakeup.drain()
                else:
                    vessel_index, link = key.data
                    handed_over |= self._hand_over(vessel_index, link, link.receive())
                    self._follow(key.fd, vessel_index, link)
            for vessel_index, link in self.polled:
                handed_over |= self._hand_over(vessel_index, link, link.receive())
            # Input handed over above may have started or ended an upload: ask again only then.
            if handed_over:
                wakeup_s = self.world.mavlink_wakeup_s()
            if self.clock() >= wakeup_s:
                for vessel_index, out in self.world.poll_mavlink(self.clock()):
                    self.route(vessel_index, out)
            self.flush()
            if deadline is None or stop.is_set() or self.clock() >= deadline:
                return


class SimRunError(RuntimeError):
    """Why `mission-sim run` could not run, in one line, with its exit code (BAD_INPUT for a bad
    zenoh config or endpoint, FAILED for a session or a MAVLink endpoint that cannot be opened)."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


def simulate(
    scenario: Scenario,
    options: RunOptions,
    *,
    stop: threading.Event,
    wakeup: Wakeup,
    seed: int | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    zenoh_config_file: str | Path | None = None,
    waits: Sequence[tuple[float, str]] = (),
    on_status: Callable[[WorldStatus, str | None], None] | None = None,
) -> WorldStatus:
    """`mission-sim run`: the scenario's world on its own zenoh session (the one the other tools
    connect to) and its vessels' MAVLink endpoints, until ``stop`` or ``options.duration_s``.

    ``listen``, ``connect`` and ``zenoh_config_file`` replace the scenario's [zenoh] entries;
    ``waits`` keep the clock to real time from each sim time until a liveliness token of its key
    expression is alive (:class:`LivelinessWaits`); ``on_status`` is called with the world's
    status and the key waited for, if any, about four times a second. ``wakeup`` is set with
    ``stop`` (from a signal handler) to end a wait at once. Raises SimRunError.
    """
    import zenoh as zenoh_module

    try:
        conf = zenoh_config(
            mode=scenario.zenoh.mode,
            listen=list(listen) or scenario.zenoh.listen,
            connect=list(connect) or scenario.zenoh.connect,
            config_file=zenoh_config_file or scenario.zenoh.config_file,
            default_endpoints=True,  # the embedded session the other tools connect to
        )
    except ValueError as exc:
        raise SimRunError(f"zenoh: {exc}", BAD_INPUT) from None
    mode, _, endpoints = session_endpoints(conf)
    world = World(scenario, seed=seed)
    namespace = scenario.zenoh.namespace
    with contextlib.ExitStack() as stack:
        try:
            session = stack.enter_context(zenoh_module.open(conf))
        except zenoh_module.ZError as exc:
            raise SimRunError(
                f"zenoh: cannot open a {mode} session: {zenoh_reason(exc)}", FAILED
            ) from None
        if endpoints and reached_nobody(session):
            note(
                f"zenoh: reached none of {', '.join(endpoints)}: the simulator runs on, and joins "
                "them when they come up"
            )
        stack.enter_context(
            session.liveliness().declare_token(keys.alive(namespace, "sim", "mission-sim"))
        )
        try:
            links = open_links(
                scenario, session, wakeup, opened=lambda link: stack.callback(link.close)
            )
        except OSError as exc:
            raise SimRunError(str(exc), FAILED) from None
        gates = stack.enter_context(LivelinessWaits(session, waits, wakeup))
        report = None
        if on_status is not None:
            call = on_status

            def report(status: WorldStatus) -> None:
                call(status, gates.waiting_for(status.time_s))

        return run_world(
            world,
            links,
            ZenohPublisher(session, namespace, world),
            options,
            stop=stop,
            wakeup=wakeup,
            on_status=report,
            waiting=gates if waits else None,
        )
