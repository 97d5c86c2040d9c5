"""The planner daemon's configuration file (TOML), validated whole like a scenario file.

It names the vessels the daemon commands (MAVLink ids, and a pymavlink connection string or a zenoh
prefix for MAVLink over zenoh, an optional signing-key file), the targets it plans for, the zenoh
session, the formation constraints (the scenario's [planner] table), the replan policy, the
execution retries and the plan log. Relative file paths are resolved against the config file's
directory.

References
----------
docs/design.md, "Scenario and config files" and "zenoh keys"; README.md, "The planner daemon" (its config, key by key).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError, field_validator, model_validator

from protocol.connections import check_connection
from protocol.limits import MAX_OFFSET_M, MAX_TARGET_SPEED_M_S, MAX_TARGETS, MAX_VESSEL_SPEED_M_S
from protocol.scenario import (
    DatumTable,
    Id,
    KeyedError,
    Noise,
    Planner,
    Policy,
    Radius,
    ScenarioError,
    Table,
    Weight,
    ZenohTable,
    check_unique,
    read_toml,
    signing_key_paths,
    validation_problems,
)

__all__ = [
    "ConfigError",
    "Execution",
    "Limits",
    "LogTable",
    "PlannerConfig",
    "Policy",
    "TargetEntry",
    "Tracker",
    "VesselEntry",
    "load_config",
    "parse_config",
]

_DAY_S = 86_400.0
REMOVED_KEYS = {
    "policy.rearm_fraction": "since 2026-12-15 the drift policy re-arms with every plan",
}
"""Keys that older configs have and this version does not: what the error says of each."""
Timeout = Annotated[float, Field(gt=0.0, le=600.0)]


class ConfigError(ScenarioError):
    """A planner config that cannot be used: every problem, naming the file and the key."""


class VesselEntry(Table):
    """[[vessels]]: a vessel the daemon commands, and how to reach it.

    Exactly one of ``connection`` (a pymavlink connection string, e.g. ``udpout:127.0.0.1:14561``)
    and ``zenoh_prefix`` (MAVLink over zenoh under ``{prefix}/mavlink_raw/in|out``).
    ``max_speed`` (m/s) times arrivals; ``loiter_radius`` is the boat's LOIT_RADIUS (m), within
    which it keeps station (Rover ignores the mission's own radius).
    ``signing_key`` signs every frame sent to it; with ``require_signed`` its frames that are
    unsigned or fail the signature are dropped (and counted), never used.
    """

    id: Id
    sysid: int = Field(ge=1, le=254)
    compid: int = Field(default=1, ge=1, le=255)
    connection: str | None = Field(default=None, min_length=1)
    zenoh_prefix: str | None = Field(
        default=None, pattern=r"^[A-Za-z0-9_.\-]+(/[A-Za-z0-9_.\-]+)*$"
    )
    signing_key: str | None = Field(default=None, min_length=1)
    require_signed: bool = False
    max_speed: float = Field(default=2.0, gt=0.0, le=MAX_VESSEL_SPEED_M_S)
    loiter_radius: Radius = 2.0

    @field_validator("connection")
    @classmethod
    def _documented_form(cls, value: str | None) -> str | None:
        return None if value is None else check_connection(value)

    @model_validator(mode="after")
    def _one_link(self) -> VesselEntry:
        if (self.connection is None) == (self.zenoh_prefix is None):
            raise ValueError("give exactly one of connection and zenoh_prefix")
        if self.require_signed and self.signing_key is None:
            raise KeyedError("require_signed", "needs a signing_key")
        return self


class TargetEntry(Table):
    """[[targets]]: a target the daemon plans for, its weight w_j in F, and the fastest it can
    move (m/s): an estimate that jumps farther than that speed and both covariances explain is
    refused (``jump``).

    Its estimates come from ``{ns}/targets/{id}/estimate`` on zenoh, or, for a vehicle that
    publishes its own navigation (ArduSub), from MAVLink: ``mavlink`` (a pymavlink connection
    string) or ``zenoh_prefix`` (MAVLink over zenoh), and its ``sysid``. ``std`` (m) is the
    horizontal 1-sigma used when the vehicle reports no uncertainty (service/mavlink_targets.py).
    """

    id: Id
    weight: Weight = 1.0
    max_speed: float = Field(default=3.0, gt=0.0, le=MAX_TARGET_SPEED_M_S)
    mavlink: str | None = Field(default=None, min_length=1)
    zenoh_prefix: str | None = Field(default=None, min_length=1)
    sysid: int | None = Field(default=None, ge=1, le=254)
    std: float | None = Field(default=None, gt=0.0, le=MAX_OFFSET_M)

    @field_validator("mavlink")
    @classmethod
    def _documented_form(cls, value: str | None) -> str | None:
        return None if value is None else check_connection(value)

    @model_validator(mode="after")
    def _link(self) -> TargetEntry:
        if self.mavlink is not None and self.zenoh_prefix is not None:
            raise ValueError("give at most one of mavlink and zenoh_prefix")
        linked = self.mavlink is not None or self.zenoh_prefix is not None
        if linked != (self.sysid is not None):
            raise ValueError("sysid goes with mavlink or zenoh_prefix, and they with a sysid")
        if self.std is not None and not linked:
            raise ValueError("std is only used with mavlink or zenoh_prefix")
        return self


class Execution(Table):
    """[execution]: getting missions onto the vessels.

    Each call to a vessel is bounded by ``upload_timeout_s``; a failed vessel is retried
    ``retries`` times, the wait doubling from ``backoff_initial_s`` to ``backoff_max_s``. With
    ``auto_start`` the mission is started after the upload (DO_SET_MISSION_CURRENT to its first
    slot item, then AUTO), arming a disarmed vessel first when ``arm`` is set (an ArduPilot boat
    drives only armed). A vessel whose mission stops matching the plan's (its MISSION_CURRENT
    counts other items; or, checked by a download every ``verify_interval_s``, 0 never, other
    items) is uploaded to again. A vessel is on station within its ``loiter_radius`` plus
    ``gps_slack_m`` of its slot.
    """

    upload_timeout_s: Timeout = 10.0
    heartbeat_timeout_s: Timeout = 5.0
    retries: int = Field(default=5, ge=0, le=100)
    backoff_initial_s: float = Field(default=1.0, gt=0.0, le=3600.0)
    backoff_max_s: float = Field(default=30.0, gt=0.0, le=3600.0)
    auto_start: bool = True
    arm: bool = True
    verify_interval_s: float = Field(default=30.0, ge=0.0, le=_DAY_S)
    gps_slack_m: float = Field(default=3.0, ge=0.0, le=100.0)


class Limits(Table):
    """[limits]: how much input the daemon takes, and how far it trusts it.

    ``operator_requests_per_minute``: replans (and pause, resume) an operator may ask for, on
    average, in bursts of as many; more are refused with the reason and counted
    (``rate_limited``); a hold is never refused: it only ever stops the fleet. Estimates more
    than ``future_s`` ahead of the clock (the simulator's, when it publishes one, else UNIX
    time) are refused (``future``); a target's estimates that go
    back in time by more than ``restart_s`` mean its source restarted (used from then on); a
    covariance whose largest standard deviation exceeds ``max_std_m`` is refused
    (``uncertain``).
    """

    operator_requests_per_minute: int = Field(default=6, ge=1, le=600)
    future_s: float = Field(default=5.0, gt=0.0, le=3600.0)
    restart_s: float = Field(default=10.0, gt=0.0, le=_DAY_S)
    max_std_m: float = Field(default=1000.0, gt=0.0, le=MAX_OFFSET_M)


class Tracker(Table):
    """[tracker]: the tracker whose estimates the daemon plans for, as horizon mode needs it: one
    range per vessel and target every ``ping_interval`` seconds, and the white-acceleration
    density ``process_noise`` (q, m^2/s^3) of its constant-velocity model (the simulator's
    [sim] ping_interval and [ekf] process_noise). Static mode does not use it."""

    ping_interval: float = Field(default=1.0, ge=0.1, le=3600.0)
    process_noise: float = Field(default=1e-4, ge=0.0, le=100.0)


class LogTable(Table):
    """[log]: the plan log (SQLite) and the daemon's own log lines.

    Dry runs are logged too, the newest ``dry_runs_kept`` of them (older ones are deleted), so
    that asking for them cannot grow the log without bound.
    """

    plan_log: str = Field(default="planner.sqlite", min_length=1)
    format: Literal["text", "json"] = "text"
    level: Literal["debug", "info", "warning", "error"] = "info"
    dry_runs_kept: int = Field(default=100, ge=0, le=100_000)


class PlannerConfig(Table):
    """A whole planner config file."""

    datum: DatumTable
    noise: Noise = Field(default_factory=Noise)
    planner: Planner = Field(default_factory=Planner)
    zenoh: ZenohTable = Field(default_factory=ZenohTable)
    policy: Policy = Field(default_factory=Policy)
    execution: Execution = Field(default_factory=Execution)
    limits: Limits = Field(default_factory=Limits)
    tracker: Tracker = Field(default_factory=Tracker)
    log: LogTable = Field(default_factory=LogTable)
    targets: list[TargetEntry] = Field(min_length=1, max_length=MAX_TARGETS)
    vessels: list[VesselEntry] = Field(min_length=1, max_length=254)

    @model_validator(mode="after")
    def _consistent(self) -> PlannerConfig:
        check_unique([t.id for t in self.targets], "targets", "id")
        check_unique([v.id for v in self.vessels], "vessels", "id")
        check_unique([v.sysid for v in self.vessels], "vessels", "sysid")
        if self.planner.mode == "horizon":
            return self  # paths for any number of vessels: min_online_vessels is capped at them
        if len(self.vessels) < 2:
            raise KeyedError(
                "vessels",
                f"a static formation needs at least 2 vessels, got {len(self.vessels)} "
                '(one vessel can be planned in [planner] mode = "horizon")',
            )
        if self.policy.min_online_vessels > len(self.vessels):
            raise KeyedError(
                "policy.min_online_vessels",
                f"{self.policy.min_online_vessels} is more than the {len(self.vessels)} vessels",
            )
        return self


def parse_config(
    data: dict[str, Any], *, source: str = "<config>", base: Path | None = None
) -> PlannerConfig:
    """Validate a config already read from TOML; relative paths are taken from ``base``."""
    try:
        config = PlannerConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(source, validation_problems(exc, REMOVED_KEYS)) from None
    if base is None:
        return config
    key_paths, problems = signing_key_paths([vessel.signing_key for vessel in config.vessels], base)
    vessels = [
        vessel.model_copy(update={"signing_key": path})
        for vessel, path in zip(config.vessels, key_paths, strict=True)
    ]
    plan_log = (base / config.log.plan_log).resolve()
    if plan_log.exists() and not plan_log.is_file():
        kind = "a directory" if plan_log.is_dir() else "not a regular file"
        problems.append(("log.plan_log", f"{plan_log} is {kind}"))
    if problems:
        raise ConfigError(source, problems)
    log = config.log.model_copy(update={"plan_log": str(plan_log)})
    return config.model_copy(
        update={"vessels": vessels, "log": log, "zenoh": config.zenoh.resolved(base)}
    )


def load_config(path: str | Path) -> PlannerConfig:
    """Read and validate a planner config file; raise ConfigError naming the file and the keys."""
    path = Path(path)
    return parse_config(read_toml(path, ConfigError), source=str(path), base=path.parent)
