"""The scenario file (TOML): the fields every tool reads, checked whole before anything runs.

A scenario names the datum, the acoustic noise model, the AUVs ("targets"), the surface vessels, and
optional tables for the planner, the simulator, its EKF and the zenoh session. Every table is
closed: an unknown key, a missing field, a wrong type, a non-finite number or a value out of range is
an error that names the file and the key. All errors of a file are reported together, and a file
with any error yields no scenario at all.

References
----------
docs/design.md, "Scenario and config files"; README.md, "Scenario format".
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
import tomli_w
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from protocol.connections import check_connection
from protocol.files import MAX_NESTING, InputFileError, check_nesting, read_bytes, read_text
from protocol.geo import Datum
from protocol.keys import DEFAULT_NAMESPACE
from protocol.limits import (
    MAX_DEPTH_M,
    MAX_HORIZON_STEPS,
    MAX_OFFSET_M,
    MAX_RADIUS_M,
    MAX_SEED,
    MAX_STARTS,
    MAX_TARGET_SPEED_M_S,
    MAX_TARGETS,
    MAX_VESSEL_SPEED_M_S,
    MAX_WEIGHT,
)
from protocol.noise import NoiseModel
from protocol.vocabulary import Criterion, Method, PlanMode

if TYPE_CHECKING:
    # shapely only where a scenario has an area: 14 ms of every command's start-up otherwise.
    from shapely.geometry import Polygon

__all__ = [
    "SIGNING_KEY_BYTES",
    "DatumTable",
    "Ekf",
    "Horizon",
    "KeyedError",
    "Noise",
    "Planner",
    "Policy",
    "Scenario",
    "ScenarioError",
    "Sim",
    "Table",
    "Target",
    "Vessel",
    "ZenohTable",
    "check_unique",
    "load_scenario",
    "parse_scenario",
    "read_signing_key",
    "read_toml",
    "signing_key_paths",
    "validation_problems",
    "write_toml",
]

SIGNING_KEY_BYTES = 32
_SIGNING_KEY_FILE_CAP = 4096  # read no more of a "key file" than this, to say how long it is

Id = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.\-]+$", min_length=1, max_length=64)]
Offset = Annotated[float, Field(ge=-MAX_OFFSET_M, le=MAX_OFFSET_M)]
Point2 = Annotated[list[Offset], Field(min_length=2, max_length=2)]
Probability = Annotated[float, Field(ge=0.0, lt=1.0)]
Radius = Annotated[float, Field(gt=0.0, le=MAX_RADIUS_M)]
Seed = Annotated[int, Field(ge=0, le=MAX_SEED)]
Weight = Annotated[float, Field(gt=0.0, le=MAX_WEIGHT)]
TargetVelocity = Annotated[float, Field(ge=-MAX_TARGET_SPEED_M_S, le=MAX_TARGET_SPEED_M_S)]


class Table(BaseModel):
    """Base of every table: closed (unknown keys are errors), strict types, finite numbers."""

    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False, frozen=True)


class DatumTable(Table):
    """[datum]: the origin of the ENU frame, degrees (and metres for ``alt``)."""

    lat: float = Field(ge=-90.0, le=90.0)
    lon: float = Field(ge=-180.0, le=180.0)
    alt: float = Field(default=0.0, ge=-500.0, le=6000.0)

    def geo(self) -> Datum:
        """This datum for protocol.geo."""
        return Datum(self.lat, self.lon, self.alt)


MIN_RANGE_STD_M = 1e-6
"""The smallest ``[noise] sigma``: a micrometre, far below any acoustic modem's; below about
1e-10 m the filters' covariances and the horizon's information were no longer invertible."""


class Noise(Table):
    """[noise]: range noise std s(r) = sigma * (1 + eta * r^gamma), metres (docs/math.md, "Range noise")."""

    sigma: float = Field(default=0.1, ge=MIN_RANGE_STD_M, le=100.0)
    eta: float = Field(default=0.05, ge=0.0, le=10.0)
    gamma: float = Field(default=1.0, ge=0.0, le=3.0)

    def model(self) -> NoiseModel:
        """This table as the shared noise model."""
        return NoiseModel(self.sigma, self.eta, self.gamma)


class Target(Table):
    """[[targets]]: an AUV at depth; static, constant velocity (ve, vn), or along waypoints."""

    id: Id
    east: Offset
    north: Offset
    depth: float = Field(gt=0.0, le=MAX_DEPTH_M)
    ve: TargetVelocity = 0.0
    vn: TargetVelocity = 0.0
    weight: Weight = 1.0
    waypoints: list[Point2] | None = Field(default=None, max_length=10_000)
    speed: float | None = Field(default=None, gt=0.0, le=MAX_TARGET_SPEED_M_S)

    @model_validator(mode="after")
    def _motion(self) -> Target:
        if self.waypoints is not None:
            if not self.waypoints:
                raise ValueError("waypoints is empty")
            if self.speed is None:
                raise ValueError("waypoints need a speed (m/s)")
            if self.ve or self.vn:
                raise ValueError("give either waypoints or a velocity (ve, vn), not both")
        elif self.speed is not None:
            raise ValueError("speed is only used with waypoints")
        return self


class Vessel(Table):
    """[[vessels]]: a surface vessel, its MAVLink ids and its start position (ENU metres).

    ``heading`` is in degrees clockwise from north, ``max_speed`` (m/s, also its cruise speed),
    ``max_accel`` (m/s^2) and ``max_turn_rate`` (deg/s) bound its motion. ``mavlink`` is the
    pymavlink connection string the simulator opens for it (e.g. ``udpin:127.0.0.1:14561``);
    ``mavlink_zenoh`` also serves its MAVLink over zenoh under ``{ns}/vessels/{id}/mavlink_raw``.
    ``signing_key`` is the path of a file holding the 32-byte MAVLink 2 signing key (relative to
    the scenario file); when set, the vessel signs what it sends and accepts only signed frames.
    ``loiter_radius`` (ArduPilot LOIT_RADIUS, m) is the station-keeping radius when a loiter does
    not give one; ``waypoint_radius`` (WP_RADIUS, m) the acceptance radius when a waypoint does not.
    """

    id: Id
    sysid: int = Field(ge=1, le=254)
    compid: int = Field(default=1, ge=1, le=255)
    east: Offset
    north: Offset
    heading: float = Field(default=0.0, ge=-360.0, le=360.0)
    max_speed: float = Field(default=2.0, gt=0.0, le=MAX_VESSEL_SPEED_M_S)
    max_accel: float = Field(default=0.5, gt=0.0, le=20.0)
    max_turn_rate: float = Field(default=30.0, gt=0.0, le=360.0)
    mavlink: str | None = Field(default=None, min_length=1)
    mavlink_zenoh: bool = False
    signing_key: str | None = Field(default=None, min_length=1)
    loiter_radius: Radius = 2.0
    waypoint_radius: Radius = 2.0

    @field_validator("mavlink")
    @classmethod
    def _documented_form(cls, value: str | None) -> str | None:
        return None if value is None else check_connection(value)


class Horizon(Table):
    """[planner.horizon]: receding-horizon paths (``[planner] mode = "horizon"``).

    Each re-plan, every ``period_s`` seconds, chooses each vessel's positions at the next
    ``horizon_s / step_s`` steps, ``step_s`` apart (docs/math.md, the horizon objective).
    ``execution`` is how a vessel is driven along its path: ``guided`` (GUIDED mode, a position
    target streamed about once a second) or ``mission`` (the path uploaded as waypoints with
    DO_CHANGE_SPEED, for links that cannot stream).
    """

    horizon_s: float = Field(default=120.0, gt=0.0, le=3600.0)
    step_s: float = Field(default=10.0, ge=1.0, le=600.0)
    period_s: float = Field(default=10.0, ge=1.0, le=3600.0)
    execution: Literal["guided", "mission"] = "guided"

    @model_validator(mode="after")
    def _whole_steps(self) -> Horizon:
        steps = self.horizon_s / self.step_s
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ValueError(
                f"horizon_s ({self.horizon_s:g}) must be a whole number of steps of step_s "
                f"({self.step_s:g})"
            )
        if round(steps) > MAX_HORIZON_STEPS:
            raise ValueError(
                f"horizon_s / step_s is {round(steps)} steps, at most {MAX_HORIZON_STEPS}"
            )
        return self

    @property
    def steps(self) -> int:
        """The number of planned steps K."""
        return round(self.horizon_s / self.step_s)


class Planner(Table):
    """[planner]: how the formation is chosen and what constrains it.

    ``mode`` is ``static`` (one formation of slots, re-placed when it drifts) or ``horizon``
    (each vessel's path over the next minutes, re-planned every ``[planner.horizon] period_s``).
    Without an ``area``, slots stay within ``max_distance`` (m) of the targets' bounding box.
    """

    mode: PlanMode = "static"
    horizon: Horizon = Field(default_factory=Horizon)
    method: Method = "global"
    criterion: Criterion = "D"
    full_gaussian: bool = False
    min_separation: float = Field(default=0.0, ge=0.0, le=10_000.0)
    area: list[Point2] | None = Field(default=None, max_length=1000)
    max_range: float | None = Field(default=None, gt=0.0, le=MAX_OFFSET_M)
    max_distance: float = Field(default=2000.0, gt=0.0, le=MAX_OFFSET_M)
    starts: int = Field(default=16, ge=1, le=MAX_STARTS)
    seed: Seed = 0
    mu: float = Field(default=0.999, gt=0.0, le=0.99999)
    hops: int | None = Field(default=None, ge=0, le=MAX_STARTS)
    acceptance_radius: Radius = 2.0
    loiter_radius: Radius = 5.0


class Sim(Table):
    """[sim]: the simulator's acoustics, environment and clock."""

    ping_interval: float = Field(default=1.0, ge=0.1, le=3600.0)
    sound_speed: float = Field(default=1500.0, ge=1300.0, le=1800.0)
    dropout: Probability = 0.0
    outlier_probability: Probability = 0.0
    outlier_std: float = Field(default=10.0, gt=0.0, le=10_000.0)
    gps_std: float = Field(default=0.0, ge=0.0, le=100.0)
    current_east: float = Field(default=0.0, ge=-5.0, le=5.0)
    current_north: float = Field(default=0.0, ge=-5.0, le=5.0)
    seed: Seed = 0


class Ekf(Table):
    """[ekf]: the simulator's range-only tracker.

    A filter starts from the multilateration of its first ranges (sim/ekf.py); with
    ``launch_std`` (m) it starts at t = 0 from the AUV's launch fix instead (its GPS fix at the
    surface before it dives, this uncertain per axis): what one vessel needs, whose ranges from
    where it waits can never fix a position. A filter whose gate has refused ranges for
    ``lost_after_s`` seconds, never taking three in a row, has lost its target and starts again
    from its latest round of ranges.
    """

    process_noise: float = Field(default=1e-4, ge=0.0, le=100.0)
    gate_probability: float = Field(default=0.999, gt=0.0, le=0.999999)
    initial_velocity_std: float = Field(default=0.5, ge=0.0, le=MAX_TARGET_SPEED_M_S)
    launch_std: float | None = Field(default=None, gt=0.0, le=MAX_RADIUS_M)
    lost_after_s: float = Field(default=5.0, gt=0.0, le=3600.0)


_DAY_S = 86_400.0
Seconds = Annotated[float, Field(ge=0.0, le=_DAY_S)]


class Policy(Table):
    """[policy]: when to replan in static mode (the planner daemon's, and the policy study's).

    A drift replan happens when what re-placing the fleet would gain in F (for the targets where
    they will be when it arrives) exceeds by more than ``replan_threshold`` (nats) the least it
    gained since the current plan was made (hysteresis that re-arms with every plan), at most
    once per ``min_interval_s`` (mission_planner/service/policy.py). Estimates older than
    ``estimate_timeout_s`` are not used. ``check_interval_s`` bounds how often drift is
    evaluated. The first plan waits up to ``first_plan_grace_s`` (wall seconds since start) for
    every vessel to come online, then plans with the ``min_online_vessels`` or more that are.
    """

    replan_threshold: float = Field(default=0.1, gt=0.0, le=1000.0)
    min_interval_s: Seconds = 20.0
    check_interval_s: float = Field(default=0.25, ge=0.0, le=60.0)
    estimate_timeout_s: float = Field(default=60.0, gt=0.0, le=_DAY_S)
    predict_arrival: bool = True
    min_online_vessels: int = Field(default=2, ge=2, le=254)
    first_plan_grace_s: float = Field(default=5.0, ge=0.0, le=3600.0)


class ZenohTable(Table):
    """[zenoh]: the session the tools open: namespace prefix, mode, endpoints, zenoh config file.

    ``config_file`` is a zenoh JSON5 config (TLS, user/password authentication, access control
    and anything else zenoh offers; relative to this file), and ``mode``, ``listen`` and
    ``connect`` are laid over it (protocol.zenoh_config). ``mode`` defaults to the file's, else
    ``peer``. A ``peer`` that other processes should reach must listen; a ``client`` reaches
    everything through the peer or router it connects to.
    """

    mode: Literal["peer", "client"] | None = None
    namespace: str = Field(
        default=DEFAULT_NAMESPACE, pattern=r"^[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*$"
    )
    listen: list[str] = Field(default_factory=list)
    connect: list[str] = Field(default_factory=list)
    config_file: str | None = Field(default=None, min_length=1)

    def resolved(self, base: Path) -> ZenohTable:
        """This table with ``config_file`` taken from directory ``base`` and made absolute."""
        if self.config_file is None:
            return self
        return self.model_copy(update={"config_file": str((base / self.config_file).resolve())})


class Scenario(Table):
    """A whole scenario file."""

    datum: DatumTable
    noise: Noise = Field(default_factory=Noise)
    targets: list[Target] = Field(min_length=1, max_length=MAX_TARGETS)
    vessels: list[Vessel] = Field(min_length=1, max_length=254)
    planner: Planner = Field(default_factory=Planner)
    sim: Sim = Field(default_factory=Sim)
    ekf: Ekf = Field(default_factory=Ekf)
    policy: Policy = Field(default_factory=Policy)
    zenoh: ZenohTable = Field(default_factory=ZenohTable)

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        check_unique([t.id for t in self.targets], "targets", "id")
        check_unique([v.id for v in self.vessels], "vessels", "id")
        check_unique([v.sysid for v in self.vessels], "vessels", "sysid")
        check_unique([v.mavlink for v in self.vessels], "vessels", "mavlink")
        shared = {t.id for t in self.targets} & {v.id for v in self.vessels}
        if shared:
            raise KeyedError("targets", f"ids used by both a target and a vessel: {sorted(shared)}")
        polygon = _check_area(self.planner.area) if self.planner.area is not None else None
        _check_fit(self, polygon)
        return self

    @property
    def area_polygon(self) -> Polygon | None:
        """The planner's area as a shapely Polygon, or None when unbounded."""
        if self.planner.area is None:
            return None
        from shapely.geometry import Polygon

        return Polygon(self.planner.area)


class KeyedError(ValueError):
    """A cross-field error that belongs to a known key."""

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}")
        self.key = key
        self.message = message


def check_unique(values: list[Any], table: str, field: str) -> None:
    """Raise KeyedError at the second occurrence of a value (None, an unset field, may repeat)."""
    seen: dict[Any, int] = {}
    for index, value in enumerate(values):
        if value is None:
            continue
        if value in seen:
            raise KeyedError(
                f"{table}[{index}].{field}",
                f"duplicate {field} {value!r} (also {table}[{seen[value]}])",
            )
        seen[value] = index


def _check_area(vertices: list[list[float]]) -> Polygon:
    from shapely.geometry import LinearRing, Polygon

    if len(vertices) < 3:
        raise KeyedError(
            "planner.area", f"a polygon needs at least 3 vertices, got {len(vertices)}"
        )
    ring = LinearRing(vertices)
    if not ring.is_simple:
        raise KeyedError("planner.area", "the polygon intersects itself")
    polygon = Polygon(vertices)
    if polygon.area <= 0.0:
        raise KeyedError("planner.area", "the polygon has no area")
    return polygon


def _check_fit(scenario: Scenario, polygon: Polygon | None) -> None:
    planner = scenario.planner
    separation = planner.min_separation
    n_vessels = len(scenario.vessels)
    if polygon is not None and separation > 0.0:
        # Two necessary conditions: no pair can be farther apart than the area's diameter, and disks
        # of radius s/2 around the vessels are disjoint and lie in the area grown by s/2.
        corners = np.asarray(polygon.exterior.coords)
        diameter = float(np.max(np.linalg.norm(corners[:, None] - corners[None, :], axis=2)))
        room = polygon.buffer(separation / 2.0).area
        needed = n_vessels * math.pi * (separation / 2.0) ** 2
        if separation > diameter or needed > room:
            raise KeyedError(
                "planner.min_separation",
                f"{n_vessels} vessels {separation:g} m apart cannot fit in planner.area",
            )
    if planner.max_range is not None:
        for index, target in enumerate(scenario.targets):
            if target.depth >= planner.max_range:
                raise KeyedError(
                    f"targets[{index}].depth",
                    f"target {target.id!r} at depth {target.depth:g} m is beyond "
                    f"planner.max_range {planner.max_range:g} m of every surface position",
                )
            if polygon is not None:
                from shapely.geometry import Point

                reach = math.sqrt(planner.max_range**2 - target.depth**2)
                if polygon.distance(Point(target.east, target.north)) > reach:
                    raise KeyedError(
                        f"targets[{index}]",
                        f"target {target.id!r} is out of planner.max_range from all of planner.area",
                    )


class ScenarioError(ValueError):
    """A scenario file that cannot be used: every problem, each naming the file and the key."""

    def __init__(self, source: str, problems: list[tuple[str, str]]) -> None:
        self.source = source
        self.problems = problems
        super().__init__("\n".join(f"{source}: {key}: {message}" for key, message in problems))


def _loc_to_key(loc: tuple[int | str, ...]) -> str:
    key = ""
    for part in loc:
        if isinstance(part, int):
            key += f"[{part}]"
        else:
            key += ("." if key else "") + part
    return key or "(file)"


def validation_problems(
    exc: ValidationError, removed: Mapping[str, str] | None = None
) -> list[tuple[str, str]]:
    """(key, message) for each of ``exc``'s errors; a key in ``removed`` (a key once valid, and
    why it went) says so instead of "unknown key", so that an old file reads as old, not mistyped."""
    problems = []
    for error in exc.errors():
        loc = tuple(part for part in error["loc"] if part not in ("function-after",))
        context = error.get("ctx", {}).get("error")
        if isinstance(context, KeyedError):
            # a bare field name from a table's own check: say which table (vessels[1], ...)
            bare = loc and not any(mark in context.key for mark in ".[")
            key = f"{_loc_to_key(loc)}.{context.key}" if bare else context.key
            problems.append((key, context.message))
            continue
        message = error["msg"].removeprefix("Value error, ")
        if error["type"] == "extra_forbidden":
            why = (removed or {}).get(_loc_to_key(loc))
            message = "unknown key" if why is None else f"no longer used ({why}): delete it"
        elif error["type"] == "missing":
            message = "missing field"
        problems.append((_loc_to_key(loc), message))
    return problems


def parse_scenario(data: dict[str, Any], *, source: str = "<scenario>") -> Scenario:
    """Validate a scenario already read from TOML; raise ScenarioError naming every problem."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(source, validation_problems(exc)) from None


def read_toml(path: str | Path, error: type[ScenarioError] = ScenarioError) -> dict[str, Any]:
    """The TOML document at ``path``; ``error`` (naming the file) if it is missing, not a regular
    file, too large, not UTF-8, not TOML or nested too deep (protocol.files)."""
    try:
        text = read_text(path)
        try:
            document = tomllib.loads(text)
        except RecursionError:
            raise InputFileError(
                path, f"nests tables or arrays more than {MAX_NESTING} deep"
            ) from None
        check_nesting(document, path)
    except InputFileError as exc:
        raise error(str(path), [("(file)", exc.reason)]) from None
    except tomllib.TOMLDecodeError as exc:
        raise error(str(path), [("(file)", f"not valid TOML: {exc}")]) from None
    except ValueError as exc:  # tomllib's int() of an integer of more than 4300 digits
        raise error(str(path), [("(file)", f"not a TOML a program reads: {exc}")]) from None
    return document


def write_toml(document: Table, path: str | Path) -> Path:
    """Write a scenario, a planner config or any other file of Tables to ``path`` as TOML, the
    one writer of these files (what :func:`read_toml` and the model read back the same)."""
    path = Path(path)
    path.write_text(tomli_w.dumps(document.model_dump(mode="json", exclude_none=True)))
    return path


def read_signing_key(path: str | Path) -> bytes:
    """The MAVLink 2 signing key in file ``path``: exactly 32 raw bytes, else ValueError."""
    try:
        key = read_bytes(path, max_bytes=_SIGNING_KEY_FILE_CAP)
    except InputFileError as exc:
        raise ValueError(f"{exc.reason} ({path})") from None
    if len(key) != SIGNING_KEY_BYTES:
        raise ValueError(
            f"{str(path)!r} holds {len(key)} bytes, a signing key is {SIGNING_KEY_BYTES}"
        )
    return key


def signing_key_paths(
    keys: Sequence[str | None], base: Path
) -> tuple[list[str | None], list[tuple[str, str]]]:
    """The vessels' signing-key files (``keys``, in vessel order; None: unsigned) taken from
    ``base``, a file's directory, and each read and checked: their absolute paths, and the
    problems found as (``vessels[i].signing_key``, message)."""
    paths: list[str | None] = []
    problems = []
    for index, key in enumerate(keys):
        if key is None:
            paths.append(None)
            continue
        key_path = (base / key).resolve()
        try:
            read_signing_key(key_path)
        except ValueError as exc:
            problems.append((f"vessels[{index}].signing_key", str(exc)))
        paths.append(str(key_path))
    return paths, problems


def _resolve_signing_keys(scenario: Scenario, base: Path, source: str) -> Scenario:
    paths, problems = signing_key_paths([vessel.signing_key for vessel in scenario.vessels], base)
    if problems:
        raise ScenarioError(source, problems)
    vessels = [
        vessel.model_copy(update={"signing_key": path})
        for vessel, path in zip(scenario.vessels, paths, strict=True)
    ]
    return scenario.model_copy(update={"vessels": vessels})


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file; raise ScenarioError naming the file and the keys.

    Signing-key paths are resolved against the file's directory, checked (32 bytes), and come
    back absolute; so does ``[zenoh] config_file``.
    """
    scenario = parse_scenario(read_toml(path), source=str(path))
    base = Path(path).parent
    scenario = scenario.model_copy(update={"zenoh": scenario.zenoh.resolved(base)})
    return _resolve_signing_keys(scenario, base, str(path))
