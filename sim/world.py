"""The simulated world: vessels, autopilots, AUVs, acoustics and EKFs on one seeded clock.

:class:`World` advances in ticks of a fixed sim-time step; each :meth:`World.step` returns what
happened (:class:`Tick`): ranges, estimates, ground truth, the clock, and the MAVLink messages the
autopilots send. It does no I/O and reads no wall clock: the caller decides how fast ticks follow
each other and hands MAVLink messages in between ticks (:meth:`World.handle_mavlink`), so that a
command takes effect from the next tick on. The same scenario and seed give the same trajectories,
ranges and estimates however fast the ticks come.

One tick, from t to t + dt:
1. at a ping time (every ``ping_interval``): every vessel ranges every target (sim.acoustics) from
   its true position, and reports the GPS fix it had then;
2. every hull moves by dt towards what its autopilot asks (sim.vessel), with the water current;
3. the GPS fixes at t + dt are drawn; the ranges that have arrived by t + dt are applied to the
   EKFs (sim.tracking), each at its own arrival time, and reported with the estimates they
   changed; a ping cycle's ranges are held until all of them have arrived (at most the longest
   travel time), so that they are applied together, but never out of time order;
4. when t + dt is a ping time, ground truth is recorded;
5. every autopilot runs with its new fix (mission progress, telemetry).

Randomness: one numpy Generator per concern and name, seeded from (seed, concern, names): each
vessel's GPS noise, each vessel-target pair's ranging noise, and each target's launch fix
(``[ekf] launch_std``), so that adding a vessel or a target leaves the draws of every other one
unchanged.

References
----------
docs/design.md, "Processes" and "Packages and what each may import" and MOOS-IvP uSimMarine's split of model and app (STYLE.md).
"""

from __future__ import annotations

import functools
import math
import zlib
from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import TypeAdapter

from protocol.geo import Datum, surface_enu2geodetic
from protocol.messages import (
    RangeMeasurement,
    SimClock,
    TargetEstimate,
    TargetTruth,
    VesselState,
)
from protocol.scenario import Scenario
from sim import acoustics, targets, vessel
from sim.autopilot import AutopilotConfig, Fix, RoverAutopilot
from sim.mission_server import Outgoing
from sim.tracking import RangeBatch, TargetTracker

__all__ = ["MAX_TICK_S", "ArrivedRanges", "Tick", "Truth", "World", "WorldStatus", "concern_rng"]

MAX_TICK_S = 0.25
"""The longest sim-time step (a 4 Hz GPS, guidance and physics loop; a 2 m/s boat moves 0.5 m);
the step divides the ping interval exactly."""

_GPS = 1
_ACOUSTICS = 2
_LAUNCH = 3
_RANGE_LIST = TypeAdapter(list[RangeMeasurement])
_ESTIMATE_LIST = TypeAdapter(list[TargetEstimate])
_SQRT_HALF = math.sqrt(0.5)


def concern_rng(seed: int, concern: int, *names: str) -> np.random.Generator:
    """The Generator of one concern (an int) for the named things, derived from ``seed`` alone."""
    words = [zlib.crc32(name.encode()) for name in names]
    return np.random.default_rng(np.random.SeedSequence([seed, concern, *words]))


@dataclass(frozen=True)
class Tick:
    """What one step produced, at sim time ``time_s`` (its end).

    ``ranges``, the ranges that arrived in the tick as messages, and ``target_truth`` and
    ``vessel_truth``, the ground truth at a ping time as messages, are built (and validated) when
    first asked for: a sink that has nobody to hear them, as when only the planner listens (it
    takes the estimates), does not pay for some 100 000 range and 20 000 truth messages a 1000 s
    run of ten by ten.
    """

    time_s: float
    clock: SimClock
    arrived: ArrivedRanges | None
    estimates: list[TargetEstimate]
    truth: Truth | None
    """The ground truth at ``time_s``, a ping time (None between pings)."""
    mavlink: list[tuple[int, Outgoing]]
    """(vessel index, message) for every MAVLink message the autopilots send."""

    @functools.cached_property
    def ranges(self) -> list[RangeMeasurement]:
        return [] if self.arrived is None else self.arrived.messages()

    @functools.cached_property
    def target_truth(self) -> list[TargetTruth]:
        return [] if self.truth is None else self.truth.target_messages()

    @functools.cached_property
    def vessel_truth(self) -> list[VesselState]:
        return [] if self.truth is None else self.truth.vessel_messages()


@dataclass(frozen=True)
class WorldStatus:
    """A summary for a status line: sim time (s), vessels' modes, EKF errors against truth (m)."""

    time_s: float
    modes: dict[str, str]
    armed: dict[str, bool]
    estimate_errors_m: dict[str, float]
    ranges_delivered: int
    ranges_lost: int
    ranges_rejected: int
    tracks_reinitialised: int

    @property
    def mean_error_m(self) -> float | None:
        """The mean horizontal error of the targets that have an estimate, or None."""
        errors = list(self.estimate_errors_m.values())
        return float(np.mean(errors)) if errors else None


class World:
    """A scenario brought to life (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        Vessels, targets, noise, [sim] and [ekf] settings.
    seed : int, optional
        Overrides ``[sim] seed``.
    """

    def __init__(self, scenario: Scenario, *, seed: int | None = None) -> None:
        self.scenario = scenario
        self.seed = scenario.sim.seed if seed is None else seed
        sim = scenario.sim
        self.datum = scenario.datum.geo()
        self.ping_every = max(1, math.ceil(sim.ping_interval / MAX_TICK_S - 1e-9))
        self.dt_s = sim.ping_interval / self.ping_every
        self._ticks = 0
        self.vessel_ids = [v.id for v in scenario.vessels]
        self.tracks = targets.tracks_from_scenario(scenario.targets)
        self.current_en = (sim.current_east, sim.current_north)
        self.gps_std_m = sim.gps_std
        self.channel = acoustics.AcousticChannel(
            noise=scenario.noise.model(),
            sound_speed_m_s=sim.sound_speed,
            max_range_m=scenario.planner.max_range,
            dropout=sim.dropout,
            outlier_probability=sim.outlier_probability,
            outlier_std_m=sim.outlier_std,
        )
        vessels = scenario.vessels
        self.limits = vessel.VesselLimits(
            max_speed=np.array([v.max_speed for v in vessels]),
            max_accel=np.array([v.max_accel for v in vessels]),
            max_turn_rate=np.array([v.max_turn_rate for v in vessels]),
        )
        self.states = vessel.VesselStates(
            east=np.array([v.east for v in vessels], dtype=float),
            north=np.array([v.north for v in vessels], dtype=float),
            heading_deg=np.array([v.heading for v in vessels], dtype=float) % 360.0,
            speed=np.zeros(len(vessels)),
        )
        self._gps_draws = _NormalDraws(
            [concern_rng(self.seed, _GPS, v.id) for v in vessels], (len(vessels),), 2
        )
        self._ping_draws = _NormalDraws(
            [
                concern_rng(self.seed, _ACOUSTICS, v.id, t.id)
                for v in vessels
                for t in scenario.targets
            ],
            (len(vessels), len(scenario.targets)),
            4,
        )
        self.fix_en = self._draw_fixes()
        fixes = self._fixes(self._fix_geodetic())
        self.autopilots = [
            RoverAutopilot(
                AutopilotConfig(
                    sysid=v.sysid,
                    compid=v.compid,
                    cruise_speed=v.max_speed,
                    loiter_radius_m=v.loiter_radius,
                    waypoint_radius_m=v.waypoint_radius,
                    max_accel=v.max_accel,
                ),
                self.datum,
                fix,
            )
            for v, fix in zip(vessels, fixes, strict=True)
        ]
        ekf = scenario.ekf
        launch_fix = None
        if ekf.launch_std is not None:  # each AUV's GPS fix at the surface, before it dives
            launch_fix = self.tracks.start_en + ekf.launch_std * np.stack(
                [concern_rng(self.seed, _LAUNCH, t.id).standard_normal(2) for t in scenario.targets]
            )
        self.tracker = TargetTracker(
            self.tracks.depth_m,
            self.channel.noise,
            process_noise=ekf.process_noise,
            gate_probability=ekf.gate_probability,
            initial_velocity_std=ekf.initial_velocity_std,
            launch_fix_en=launch_fix,
            launch_std_m=ekf.launch_std,
            lost_after_s=ekf.lost_after_s,
        )
        self._pending = _PendingRanges()
        self._errors_m: dict[str, float] = {}
        self._delivered = 0
        self._lost = 0

    @property
    def time_s(self) -> float:
        """Sim time, seconds since the start."""
        return self._ticks * self.dt_s

    def handle_mavlink(
        self, vessel_index: int, msg: Any, link: Hashable, link_time_s: float
    ) -> list[Outgoing]:
        """Hand one MAVLink message to a vessel's autopilot now; returns its replies."""
        return self.autopilots[vessel_index].handle(msg, link, self.time_s, link_time_s)

    def mavlink_wakeup_s(self) -> float:
        """The link time at which a vessel's MAVLink protocol timer runs out (inf: none)."""
        wakeup_s = math.inf
        for autopilot in self.autopilots:
            wakeup_s = min(wakeup_s, autopilot.protocol_wakeup_s())
        return wakeup_s

    def poll_mavlink(self, link_time_s: float) -> list[tuple[int, Outgoing]]:
        """What the vessels' protocol timers send at ``link_time_s`` (between ticks: no sim time
        passes, so nothing the world computes depends on when)."""
        return [
            (index, out)
            for index, autopilot in enumerate(self.autopilots)
            for out in autopilot.poll_protocol(link_time_s)
        ]

    def step(self, link_time_s: float, heard: Sequence[bool] | None = None) -> Tick:
        """Advance one tick (module docstring); ``link_time_s`` drives MAVLink protocol timeouts.

        ``heard[i]`` False: nobody hears vessel i (no ground station, no subscriber), so its
        telemetry is kept to its schedule but not built (None: every vessel is heard).
        """
        heard = [True] * len(self.autopilots) if heard is None else heard
        if self._ticks % self.ping_every == 0:
            self._ping(self.time_s)
        self.states = vessel.step(
            self.states, *self._steer(), self.limits, self.current_en, self.dt_s
        )
        self._ticks += 1
        t1 = self.time_s
        self.fix_en = self._draw_fixes()
        arrived, estimates = self._deliver(t1)
        fix_due = any(
            vessel_heard and autopilot.position_due(t1)
            for vessel_heard, autopilot in zip(heard, self.autopilots, strict=True)
        )
        fixes = self._fixes(self._fix_geodetic() if fix_due else None)
        truth = self._truth(t1) if self._ticks % self.ping_every == 0 else None
        mavlink = [
            (index, out)
            for index, (autopilot, fix, vessel_heard) in enumerate(
                zip(self.autopilots, fixes, heard, strict=True)
            )
            for out in autopilot.update(fix, t1, link_time_s, heard=vessel_heard)
        ]
        return Tick(
            time_s=t1,
            clock=SimClock(time=t1),
            arrived=arrived,
            estimates=estimates,
            truth=truth,
            mavlink=mavlink,
        )

    def status(self) -> WorldStatus:
        """The present state in brief."""
        return WorldStatus(
            time_s=self.time_s,
            modes={i: a.mode.name for i, a in zip(self.vessel_ids, self.autopilots, strict=True)},
            armed={i: a.armed for i, a in zip(self.vessel_ids, self.autopilots, strict=True)},
            estimate_errors_m=dict(self._errors_m),
            ranges_delivered=self._delivered,
            ranges_lost=self._lost,
            ranges_rejected=int(self.tracker.rejected.sum()),
            tracks_reinitialised=int(self.tracker.reinitialised.sum()),
        )

    # -- the parts of a tick --------------------------------------------------------------------

    def _draw_fixes(self) -> np.ndarray:
        if self.gps_std_m == 0.0:
            return vessel.gps_fix(self.states, 0.0, np.zeros((len(self.vessel_ids), 2)))
        return vessel.gps_fix(self.states, self.gps_std_m, self._gps_draws.next())

    def _fix_geodetic(self) -> tuple[list[float], list[float]]:
        """The GPS fixes' WGS84 latitudes and longitudes (degrees), without pymap3d's per-call
        overhead (it was a tenth of a run)."""
        lat, lon = surface_enu2geodetic(self.fix_en[:, 0], self.fix_en[:, 1], self.datum)
        return lat.tolist(), lon.tolist()

    def _fixes(self, geodetic: tuple[list[float], list[float]] | None) -> list[Fix]:
        """Each autopilot's view of its boat, with WGS84 latitudes and longitudes if given."""
        # One array of the fields, one list per field (a Fix is a tuple of them): every tick.
        east, north, ve, vn, heading = np.column_stack(
            (
                self.fix_en,
                vessel.ground_velocity(self.states, self.current_en),
                self.states.heading_deg,
            )
        ).T.tolist()
        lat, lon = ((None,) * len(east),) * 2 if geodetic is None else geodetic
        return list(map(Fix, east, north, lat, lon, ve, vn, heading))

    def _steer(self) -> tuple[np.ndarray, np.ndarray]:
        # One array of every vessel's guidance (kind, east, north, radius_m, speed, reverse: a
        # Guidance is a tuple of them) rather than one per field: this runs every tick.
        kind, east, north, radius_m, speed, reverse = np.array(
            [autopilot.guidance for autopilot in self.autopilots], dtype=float
        ).T
        return vessel.steer(
            self.fix_en[:, 0],
            self.fix_en[:, 1],
            self.states.heading_deg,
            kind,
            east,
            north,
            radius_m,
            speed,
            self.limits.max_accel,
            reverse != 0.0,
        )

    def _ping(self, t_s: float) -> None:
        # Four standard normal draws per pair; two become U[0, 1) through the normal CDF,
        # Phi(z) = erfc(-z / sqrt 2) / 2 (the standard library's: scipy.special's ndtr would cost
        # a tenth of a second of start-up), mapped over the cycle's draws rather than looped in
        # Python (z times -1 / sqrt 2 is the same double as -z times 1 / sqrt 2).
        draws = self._ping_draws.next()
        uniform = 0.5 * np.array(
            list(map(math.erfc, (draws[..., 2:] * -_SQRT_HALF).ravel().tolist()))
        ).reshape(draws[..., 2:].shape)
        normal = draws[..., :2]
        pings = acoustics.ping(
            np.stack((self.states.east, self.states.north), axis=-1),
            targets.positions(self.tracks, t_s),
            targets.velocities(self.tracks, t_s),
            self.tracks.depth_m,
            self.channel,
            uniform,
            normal,
        )
        vessel_index, target_index = np.nonzero(pings.received)
        self._lost += pings.received.size - vessel_index.size
        self._pending.add(
            receive_time_s=t_s + pings.travel_time_s[vessel_index, target_index],
            sent_time_s=np.full(vessel_index.size, t_s),
            vessel=vessel_index,
            target=target_index,
            vessel_en=self.fix_en[vessel_index],
            range_m=pings.range_m[vessel_index, target_index],
            std_m=pings.std_m[vessel_index, target_index],
        )

    def _deliver(self, t_s: float) -> tuple[ArrivedRanges | None, list[TargetEstimate]]:
        arrived = self._pending.pop_until(t_s)
        if arrived is None:
            return None, []
        self._delivered += arrived.target.size
        changed = self.tracker.apply(
            RangeBatch(
                target=arrived.target,
                time_s=arrived.receive_time_s,
                vessel_en=arrived.vessel_en,
                range_m=arrived.range_m,
            )
        )
        return ArrivedRanges(arrived, self.vessel_ids, self.tracks.ids), self._estimates(changed)

    def _estimates(self, changed: np.ndarray) -> list[TargetEstimate]:
        """The estimates of the ``changed`` targets, each at its own time, as messages (one
        validation of the list, as for ranges); their errors against the truth noted."""
        time_s = self.tracker.time_s[changed]
        x, P = self.tracker.estimate(changed)
        truth = targets.positions(self.tracks, self.tracker.time_s)[changed]
        errors = np.hypot(x[:, 0] - truth[:, 0], x[:, 1] - truth[:, 1])
        ids = [self.tracks.ids[j] for j in changed.tolist()]
        self._errors_m.update(zip(ids, errors.tolist(), strict=True))
        return _ESTIMATE_LIST.validate_python(
            [
                {
                    "target": target_id,
                    "time": time,
                    "east": east,
                    "north": north,
                    "depth": depth,
                    "covariance": ((cov[0][0], cov[0][1]), (cov[1][0], cov[1][1])),
                    "ve": ve,
                    "vn": vn,
                    "velocity_covariance": ((cov[2][2], cov[2][3]), (cov[3][2], cov[3][3])),
                }
                for target_id, time, (east, north, ve, vn), cov, depth in zip(
                    ids,
                    time_s.tolist(),
                    x.tolist(),
                    P.tolist(),
                    self.tracks.depth_m[changed].tolist(),
                    strict=True,
                )
            ]
        )

    def _truth(self, t_s: float) -> Truth:
        return Truth(
            time_s=t_s,
            tracks=self.tracks,
            vessel_ids=self.vessel_ids,
            states=self.states,
            current_en=self.current_en,
            modes=[autopilot.mode.name for autopilot in self.autopilots],
            armed=[autopilot.armed for autopilot in self.autopilots],
            mission_current=[autopilot.mission_seq for autopilot in self.autopilots],
            datum=self.datum,
        )


@dataclass(frozen=True)
class Truth:
    """The ground truth at one ping time: the targets' tracks and the hulls' states (immutable)
    with the autopilots' modes then, made into positions and messages only when asked for (most
    runs have nobody to hear them)."""

    time_s: float
    tracks: targets.TargetTracks
    vessel_ids: Sequence[str]
    states: vessel.VesselStates
    """The hulls' true states at ``time_s``."""
    current_en: tuple[float, float]
    """The water current (east, north), m/s."""
    modes: list[str]
    armed: list[bool]
    mission_current: list[int]
    datum: Datum

    def target_messages(self) -> list[TargetTruth]:
        """One TargetTruth per target."""
        return [
            TargetTruth(
                target=target_id, time=self.time_s, east=e, north=n, depth=depth, ve=ve, vn=vn
            )
            for target_id, (e, n), depth, (ve, vn) in zip(
                self.tracks.ids,
                targets.positions(self.tracks, self.time_s).tolist(),
                self.tracks.depth_m.tolist(),
                targets.velocities(self.tracks, self.time_s).tolist(),
                strict=True,
            )
        ]

    def vessel_messages(self) -> list[VesselState]:
        """One VesselState per vessel, with its WGS84 position."""
        states = self.states
        velocity = vessel.ground_velocity(states, self.current_en)
        lat, lon = surface_enu2geodetic(states.east, states.north, self.datum)
        rows = zip(
            self.vessel_ids,
            states.east.tolist(),
            states.north.tolist(),
            lat.tolist(),
            lon.tolist(),
            np.hypot(velocity[:, 0], velocity[:, 1]).tolist(),
            states.heading_deg.tolist(),
            self.modes,
            self.armed,
            self.mission_current,
            strict=True,
        )
        return [
            VesselState(
                vessel=vessel_id,
                time=self.time_s,
                east=east,
                north=north,
                lat=lat_deg,
                lon=lon_deg,
                speed=speed,
                heading=heading,
                mode=mode,
                armed=armed,
                mission_current=seq,
            )
            for vessel_id, east, north, lat_deg, lon_deg, speed, heading, mode, armed, seq in rows
        ]


class _NormalDraws:
    """Standard normal draws of several Generators: ``size`` of each, shaped ``shape + (size,)``.

    The same numbers as ``rng.standard_normal(size)`` of each Generator at each call (a Generator
    keeps no state between draws but its bit generator's), drawn ``block`` calls ahead: a call per
    Generator per block rather than per tick (100 a ping cycle for 10 vessels x 10 targets).
    """

    def __init__(
        self,
        rngs: list[np.random.Generator],
        shape: tuple[int, ...],
        size: int,
        block: int = 64,
    ) -> None:
        self._rngs = rngs
        self._shape = (*shape, block, size)
        self._drawn = self._draw_block()
        self._next = 0

    def _draw_block(self) -> np.ndarray:
        block_shape = self._shape[-2:]
        return np.stack([rng.standard_normal(block_shape) for rng in self._rngs]).reshape(
            self._shape
        )

    def next(self) -> np.ndarray:
        """The next draws, shape ``shape + (size,)``."""
        if self._next == self._shape[-2]:
            self._drawn = self._draw_block()
            self._next = 0
        draws = self._drawn[..., self._next, :]
        self._next += 1
        return draws


@dataclass(frozen=True)
class _Ranges:
    receive_time_s: np.ndarray
    sent_time_s: np.ndarray
    vessel: np.ndarray
    target: np.ndarray
    vessel_en: np.ndarray
    range_m: np.ndarray
    std_m: np.ndarray


@dataclass(frozen=True)
class ArrivedRanges:
    """The ranges one tick released, with the names of their vessels and targets."""

    ranges: _Ranges
    vessel_ids: Sequence[str]
    target_ids: Sequence[str]

    def messages(self) -> list[RangeMeasurement]:
        """As RangeMeasurement messages, in arrival order."""
        ranges, vessel_ids, target_ids = self.ranges, self.vessel_ids, self.target_ids
        # Lists of Python floats first: indexing numpy arrays element by element costs more; then
        # the whole cycle validated in one call, which costs half of a model per range.
        return _RANGE_LIST.validate_python(
            [
                {
                    "vessel": vessel_ids[v],
                    "target": target_ids[j],
                    "time": time_s,
                    "sent_time": sent_time_s,
                    "vessel_east": east,
                    "vessel_north": north,
                    "range_m": range_m,
                    "std_m": std_m,
                }
                for v, j, time_s, sent_time_s, (east, north), range_m, std_m in zip(
                    ranges.vessel.tolist(),
                    ranges.target.tolist(),
                    ranges.receive_time_s.tolist(),
                    ranges.sent_time_s.tolist(),
                    ranges.vessel_en.tolist(),
                    ranges.range_m.tolist(),
                    ranges.std_m.tolist(),
                    strict=True,
                )
            ]
        )


class _PendingRanges:
    """Ranges in the water, released in order of arrival and, where order allows, by whole cycles.

    A range is released once it has arrived and every range of its ping cycle (same send time)
    has too, but never before an earlier-arriving range that is still held: the released ranges
    are always the earliest ones, so that every EKF gets its ranges in time order.
    """

    def __init__(self) -> None:
        self._ranges: _Ranges | None = None

    def add(self, **fields: np.ndarray) -> None:
        """One ping cycle's ranges."""
        if not fields["target"].size:
            return
        new = _Ranges(**fields)
        ranges = new if self._ranges is None else _concatenate(self._ranges, new)
        order = np.lexsort((ranges.target, ranges.vessel, ranges.receive_time_s))
        self._ranges = _select(ranges, order)

    def pop_until(self, t_s: float) -> _Ranges | None:
        """The ranges releasable at ``t_s``, by arrival time (then vessel, target), or None."""
        ranges = self._ranges
        if ranges is None or ranges.receive_time_s[0] > t_s:
            return None
        arrived = int(np.searchsorted(ranges.receive_time_s, t_s, side="right"))
        # The first arrived range of a cycle still partly in the water stays, and so does every
        # range after it. A set of the few send times is cheaper than np.isin on these arrays.
        sent_s = ranges.sent_time_s.tolist()
        in_the_water = set(sent_s[arrived:])
        count = next((k for k in range(arrived) if sent_s[k] in in_the_water), arrived)
        if count == 0:
            return None
        self._ranges = _select(ranges, slice(count, None)) if count < ranges.target.size else None
        return _select(ranges, slice(0, count))


def _select(ranges: _Ranges, index: np.ndarray | slice) -> _Ranges:
    return _Ranges(**{name: getattr(ranges, name)[index] for name in _Ranges.__dataclass_fields__})


def _concatenate(first: _Ranges, second: _Ranges) -> _Ranges:
    return _Ranges(
        **{
            name: np.concatenate((getattr(first, name), getattr(second, name)))
            for name in _Ranges.__dataclass_fields__
        }
    )
