"""Typed messages between the processes: JSON on the wire, with a schema version.

Every message is a frozen pydantic model. ``encode`` turns one into UTF-8 JSON bytes (field ``schema``
carries :data:`SCHEMA_VERSION`); ``decode`` turns bytes back into the expected model or raises
:class:`DecodeError`, whose ``cause`` names the kind of fault, so that a receiver can count rejected
input per cause. Numbers must be finite; covariances must be symmetric positive definite.

References
----------
docs/design.md, "zenoh keys" and "Messages".
"""

from __future__ import annotations

import json
import math
import re
import unicodedata
from typing import Annotated, Any, Literal, TypeVar

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator

from protocol.files import MAX_NESTING, nests_deeper
from protocol.limits import (
    MAX_DEPTH_M,
    MAX_OFFSET_M,
    MAX_TARGET_SPEED_M_S,
    MAX_TARGETS,
    MAX_VESSEL_SPEED_M_S,
    MAX_WEIGHT,
)
from protocol.scenario import DatumTable, Noise, Planner, Policy
from protocol.vocabulary import PlanMode

__all__ = [
    "ENCODING",
    "MAX_PAYLOAD_BYTES",
    "MAX_SOLVE_PAYLOAD_BYTES",
    "SCHEMA_VERSION",
    "ControlReply",
    "ControlRequest",
    "DecodeError",
    "EstimateCounts",
    "FormationPlan",
    "Message",
    "Part",
    "PathPoint",
    "PlanReport",
    "PlannerStatus",
    "PolicyMemory",
    "RangeMeasurement",
    "RejectedCounts",
    "ReplanError",
    "ReplanRequest",
    "SimClock",
    "SlotAssignment",
    "SolveCase",
    "SolveOutcome",
    "SolveReply",
    "SolveRequest",
    "SolveVessel",
    "TargetBound",
    "TargetEstimate",
    "TargetStatus",
    "TargetTruth",
    "ThreadStatus",
    "VesselPath",
    "VesselState",
    "VesselStatus",
    "decode",
    "encode",
]

SCHEMA_VERSION: Literal[1] = 1
ENCODING = "application/json"
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_SOLVE_PAYLOAD_BYTES = 16 * 1024 * 1024
"""The bound of a SolveRequest or SolveReply: one carries many cases (a Monte Carlo study's runs)."""
MAX_SOLVE_CASES = 10_000

Id = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.\-]+$", min_length=1, max_length=64)]
Cov2 = tuple[tuple[float, float], tuple[float, float]]
Offset = Annotated[float, Field(ge=-MAX_OFFSET_M, le=MAX_OFFSET_M)]
Velocity = Annotated[float, Field(ge=-MAX_TARGET_SPEED_M_S, le=MAX_TARGET_SPEED_M_S)]
Text = Annotated[str, Field(max_length=1000)]


def _printable(text: str) -> str:
    if any(unicodedata.category(character) == "Cc" for character in text):
        raise ValueError(
            "no control characters (a newline, a tab, an escape): the text goes into the "
            "daemon's log lines and onto the operator's terminal as it is"
        )
    return text


OperatorText = Annotated[str, Field(max_length=200), AfterValidator(_printable)]
"""An operator's words (a replan's or a pause's reason): at most 200 characters, printable."""


class Part(BaseModel):
    """Base of every message and of the records inside one: frozen, finite; a field it does not
    know is left out (a newer peer's addition: docs/design.md, "Messages")."""

    # Ignored, not refused: a console or a CLI a version behind the daemon refused every status
    # and plan, and reported a replan it had asked for, carried out, as failed. Our own code
    # cannot misspell one: the pydantic mypy plugin's init_forbid_extra (pyproject.toml).
    model_config = ConfigDict(
        frozen=True, extra="ignore", allow_inf_nan=False, populate_by_name=True
    )


class Message(Part):
    """Base of every top-level message: a Part with a schema version."""

    schema_version: Literal[1] = Field(default=SCHEMA_VERSION, alias="schema")


def _check_covariance(value: Cov2) -> Cov2:
    (a, b), (c, d) = value
    if not math.isclose(b, c, rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError("covariance is not symmetric")
    # A symmetric 2x2 matrix is positive definite iff its leading minors are positive (Sylvester);
    # written out because this runs for every estimate a tracker publishes.
    if not (a > 0.0 and a * d - b * c > 0.0):
        raise ValueError("covariance is not positive definite")
    return value


class TargetEstimate(Message):
    """A tracker's estimate of one AUV: ENU metres, depth positive down, 2x2 covariance in m^2."""

    target: Id
    time: float
    east: Offset
    north: Offset
    depth: float = Field(gt=0.0, le=MAX_DEPTH_M)
    covariance: Cov2
    ve: Velocity | None = None
    vn: Velocity | None = None
    velocity_covariance: Cov2 | None = None

    @field_validator("covariance", "velocity_covariance")
    @classmethod
    def _positive_definite(cls, value: Cov2 | None) -> Cov2 | None:
        return None if value is None else _check_covariance(value)


class TargetTruth(Message):
    """The simulator's ground truth of one AUV (``{ns}/sim/truth/targets/{id}``), for tests only."""

    target: Id
    time: float
    east: float
    north: float
    depth: float
    ve: float = 0.0
    vn: float = 0.0


class RangeMeasurement(Message):
    """One acoustic range: sent from the vessel at ``sent_time``, received at ``time``.

    ``vessel_east``/``vessel_north`` are the vessel's GPS position when the ping was sent.
    """

    vessel: Id
    target: Id
    time: float
    sent_time: float
    vessel_east: Offset
    vessel_north: Offset
    range_m: float = Field(gt=0.0, le=MAX_OFFSET_M)
    std_m: float = Field(gt=0.0, le=MAX_OFFSET_M)


class VesselState(Message):
    """A vessel's reported state: ENU metres and WGS84 degrees, speed in m/s, heading in degrees."""

    vessel: Id
    time: float
    east: float
    north: float
    lat: float = Field(ge=-90.0, le=90.0)
    lon: float = Field(ge=-180.0, le=180.0)
    speed: float = Field(ge=0.0)
    heading: float = 0.0
    mode: str
    armed: bool = False
    mission_current: int | None = None


class SimClock(Message):
    """The simulator's time in seconds since its start."""

    time: float


class SlotAssignment(Part):
    """One vessel's place in a formation and how far it has to go to reach it (metres)."""

    vessel: Id
    east: float
    north: float
    lat: float
    lon: float
    travel: float = Field(ge=0.0)


class TargetBound(Part):
    """The Cramer-Rao bound of one target at a formation: sqrt(trace CRLB), metres."""

    id: Id
    east: float
    north: float
    depth: float
    crlb_rmse: float | None


class PathPoint(Part):
    """One planned position of a vessel: ``t`` seconds after the plan's ``time``."""

    t: float = Field(ge=0.0)
    east: float
    north: float
    lat: float
    lon: float


class VesselPath(Part):
    """One vessel's planned path over the horizon, its first point where it is now."""

    vessel: Id
    points: list[PathPoint] = Field(min_length=1)


class FormationPlan(Message):
    """A formation chosen by the planner, with the inputs' time and what it promises.

    In ``static`` mode ``slots`` are the formation; in ``horizon`` mode ``paths`` carry each
    vessel's planned path and ``slots`` its position at the end of the horizon.
    """

    plan_id: str
    time: float
    objective: float | None
    objective_before: float | None = None
    method: str
    criterion: str = "D"
    reason: str = ""
    mode: PlanMode = "static"
    slots: list[SlotAssignment]
    targets: list[TargetBound]
    paths: list[VesselPath] | None = None


class PlanReport(FormationPlan):
    """What `mission-planner plan --json` prints: the plan, and how its search went.

    ``elapsed_s`` the search took; ``success`` whether the solver says it converged;
    ``max_violation`` (m) how far the formation breaks its constraints (0: not at all);
    ``message`` the solver's own words; ``mirror_ambiguous`` the targets the slots leave mirror
    ambiguous (the vessels nearly on one line; docs/math.md, "Mirror ambiguity"). The Monte Carlo
    study and the sweep read their formations from it (sim/planner_call.py).
    """

    elapsed_s: float = Field(ge=0.0)
    success: bool
    max_violation: float = Field(ge=0.0)
    message: Text = ""
    mirror_ambiguous: list[Id] = Field(default_factory=list)


class ReplanRequest(Message):
    """Ask the planner to replan now; ``dry_run`` plans without uploading anything.

    Operator requests are rate-limited (the daemon's ``[limits]``); one over the limit is
    answered with a ReplanError that says so.

    ``commit`` names a dry run's plan id: the planner carries out that plan as it was shown, if it
    is its latest dry run and the vessels it places are still online, instead of planning anew.
    """

    reason: OperatorText = "operator"
    dry_run: bool = False
    commit: Id | None = None


class ControlRequest(Message):
    """An operator's pause, resume or hold (``{ns}/planner/pause|resume|hold``); ``reason`` is
    logged."""

    reason: OperatorText = "operator"


class ControlReply(Message):
    """The planner's answer to pause, resume or hold: whether it is paused now and, after hold,
    each vessel's result (``ok`` or why not)."""

    paused: bool
    vessels: dict[Id, Text] = Field(default_factory=dict)


class ReplanError(Message):
    """The planner's answer when it cannot replan."""

    error: Text


class SolveVessel(Part):
    """One vessel of a solve case: where it is now (ENU m), its heading (degrees clockwise from
    north), its top speed (m/s) and turn rate (deg/s)."""

    id: Id
    east: Offset
    north: Offset
    heading: float = Field(default=0.0, ge=-360.0, le=360.0)
    max_speed: float = Field(gt=0.0, le=MAX_VESSEL_SPEED_M_S)
    max_turn_rate: float | None = Field(default=None, gt=0.0, le=360.0)


class PolicyMemory(Part):
    """What the replan policy remembers from one step to the next: the plan its drift floor
    belongs to, that floor (nats; None: none measured yet), and the time of the last drift replan
    (the estimates' time base)."""

    plan_id: str | None = Field(default=None, max_length=64)
    floor: float | None = None
    last_drift_replan: float | None = None


class SolveCase(Part):
    """One problem of a SolveRequest: the estimates at ``time``, the vessels, and what the
    planner decided before (``plan``: the current plan, whose slots drift or whose paths warm-start
    the next; ``memory``: the policy's)."""

    time: float
    estimates: list[TargetEstimate] = Field(min_length=1, max_length=MAX_TARGETS)
    vessels: list[SolveVessel] = Field(min_length=1, max_length=254)
    plan: FormationPlan | None = None
    memory: PolicyMemory = Field(default_factory=PolicyMemory)


class SolveRequest(Message):
    """A stateless question to ``{ns}/planner/solve``, batched: one answer per case.

    ``kind`` ``policy``: one step of the static-mode daemon (measure the plan's drift, apply the
    replan rule of ``policy``, re-place or plan anew); ``horizon``: each vessel's path over the
    ``planner.horizon``, warm-started from the case's plan. ``weights`` are the targets' w_j, in
    the order of every case's estimates (all 1 when None); ``process_noise`` (m^2/s^3) and
    ``ping_interval`` (s) are the tracker's, for the horizon's information recursion.
    """

    kind: Literal["policy", "horizon"]
    datum: DatumTable
    noise: Noise = Field(default_factory=Noise)
    planner: Planner = Field(default_factory=Planner)
    policy: Policy = Field(default_factory=Policy)
    process_noise: float = Field(default=1e-4, ge=0.0, le=100.0)
    ping_interval: float = Field(default=1.0, ge=0.1, le=3600.0)
    weights: list[Annotated[float, Field(gt=0.0, le=MAX_WEIGHT)]] | None = Field(
        default=None, max_length=MAX_TARGETS
    )
    cases: list[SolveCase] = Field(min_length=1, max_length=MAX_SOLVE_CASES)


class SolveOutcome(Part):
    """The answer to one SolveCase: whether there is a new plan (``plan``), why (``reason``), the
    policy's memory to send with the next case, the drift gain measured (nats; None also where
    it is infinite, the plan's slots observing a target no more, as ``reason`` says), or
    ``error`` when the planner could not plan (the case's plan then stands)."""

    replanned: bool
    reason: Text = ""
    plan: FormationPlan | None = None
    memory: PolicyMemory = Field(default_factory=PolicyMemory)
    gap: float | None = None
    error: Text | None = None


class SolveReply(Message):
    """The planner's answer to a SolveRequest: one outcome per case, in order, and the planner's
    time spent (s)."""

    outcomes: list[SolveOutcome]
    elapsed_s: float = Field(ge=0.0)


class RejectedCounts(Part):
    """Input rejected by a receiver: the total and a count per cause."""

    total: int = 0
    by_cause: dict[str, int] = Field(default_factory=dict)


class VesselStatus(Part):
    """One vessel as the planner sees it.

    In horizon mode ``path_east``, ``path_north`` are where its path puts it now and
    ``off_path_m`` how far it is from there (m); ``target_east``, ``target_north`` the point it
    reports driving to or keeping station at (POSITION_TARGET_GLOBAL_INT, ENU m).
    """

    vessel: Id
    online: str
    mode: str | None = None
    east: float | None = None
    north: float | None = None
    slot_east: float | None = None
    slot_north: float | None = None
    distance_to_slot: float | None = None
    path_east: float | None = None
    path_north: float | None = None
    off_path_m: float | None = None
    target_east: float | None = None
    target_north: float | None = None
    mission: str = "none"
    last_error: str | None = None
    rejected_frames: int = 0
    heading: float | None = None
    """Degrees clockwise from north, as the vessel reports it."""


class TargetStatus(Part):
    """One target as the planner sees it: its latest estimate's age (s) and its CRLB (m)."""

    target: Id
    age_s: float | None = None
    east: float | None = None
    north: float | None = None
    crlb_rmse: float | None = None
    crlb_rmse_now: float | None = None
    """The CRLB RMSE (m) at the vessels' present positions, for the latest estimates."""


class EstimateCounts(Part):
    """Valid estimates by what became of them: used, ignored as older than the latest of their
    target (``stale``), or taken as the start of a restarted source (``restarted``)."""

    accepted: int = 0
    stale: int = 0
    restarted: int = 0


class ThreadStatus(Part):
    """One of the daemon's threads: alive, and the faults it caught and carried on after."""

    name: str
    alive: bool
    errors: int = 0
    last_error: str | None = None


class PlannerStatus(Message):
    """The planner daemon's state, published and answered on ``{ns}/planner/status``.

    ``state`` is ``waiting`` (no plan yet), ``planning`` or ``paused`` (an operator's pause or
    hold: no replans, no uploads). ``objective_now`` is F at the online vessels' present positions
    for the latest estimates (None: not measurable now). ``policy`` is the replan policy's last
    decision: why it replanned, or why it holds or waits (``holding``, ``waiting for estimates of
    auv2``, ``drift 0.300, next replan in 40 s``; None before its first). ``datum`` (lat, lon
    degrees) and ``area`` (east, north m) say where the planner works.

    ``pid``, ``host`` and ``plan_log`` say which process it is, and ``started_at`` (UNIX time,
    s) when it started: of two daemons that command the same vessels, the later one stops,
    naming the other. ``mode`` is the planner's, ``static`` or ``horizon``.
    """

    time: float
    state: str
    mode: Literal["static", "horizon"] = "static"
    paused: bool = False
    objective_now: float | None = None
    policy: str | None = None
    datum: tuple[float, float] | None = None
    area: list[tuple[float, float]] | None = None
    vessels: list[VesselStatus] = Field(default_factory=list)
    targets: list[TargetStatus] = Field(default_factory=list)
    plan: FormationPlan | None = None
    rejected: RejectedCounts = Field(default_factory=RejectedCounts)
    estimates: EstimateCounts = Field(default_factory=EstimateCounts)
    threads: list[ThreadStatus] = Field(default_factory=list)
    replans: int = 0
    uploads: int = 0
    pid: int | None = None
    host: str | None = None
    plan_log: str | None = None
    started_at: float | None = None


class DecodeError(ValueError):
    """A payload that is not a valid message; ``cause`` is a short name for the kind of fault.

    Causes: ``oversize``, ``too_deep`` (objects or arrays nested more than MAX_NESTING deep),
    ``not_json``, ``schema`` (missing or other schema version), ``non_finite``,
    ``not_positive_definite``, ``invalid`` (anything else the model refuses).
    """

    def __init__(self, cause: str, detail: str) -> None:
        super().__init__(f"{cause}: {detail}")
        self.cause = cause
        self.detail = detail


M = TypeVar("M", bound=Message)


def encode(message: Message) -> bytes:
    """The message as UTF-8 JSON bytes, with its ``schema`` version."""
    # What model_dump_json(by_alias=True) returns, without its decoding to str and our encoding
    # back: the simulator encodes some 150 000 messages a run.
    return message.__pydantic_serializer__.to_json(message, by_alias=True)


def _has_non_finite(value: Any) -> bool:
    if isinstance(value, float):
        return not math.isfinite(value)
    if isinstance(value, dict):
        return any(_has_non_finite(item) for item in value.values())
    if isinstance(value, list):
        return any(_has_non_finite(item) for item in value)
    return False


def _has_lone_surrogate(value: Any) -> bool:
    """Whether a string in ``value`` (a key too) holds half of a UTF-16 pair: JSON's escapes
    can write one, and no UTF-8 text (the message encoded again) can hold it."""
    if isinstance(value, str):
        return any("\ud800" <= char <= "\udfff" for char in value)
    if isinstance(value, dict):
        return any(_has_lone_surrogate(k) or _has_lone_surrogate(v) for k, v in value.items())
    if isinstance(value, list):
        return any(_has_lone_surrogate(item) for item in value)
    return False


_SURROGATE_ESCAPE = re.compile(rb"\\u[dD][89a-fA-F]")
"""An escape that may write half of a UTF-16 pair: only then are the strings searched."""


def _reject_constant(name: str) -> float:
    return float(name)  # NaN, Infinity, -Infinity: kept, then refused as non_finite


def decode(
    kind: type[M],
    payload: bytes | bytearray | memoryview | str,
    *,
    max_bytes: int = MAX_PAYLOAD_BYTES,
) -> M:
    """Parse ``payload`` as a ``kind`` message or raise DecodeError naming the cause; a payload
    longer than ``max_bytes`` is refused unread."""
    raw = payload.encode() if isinstance(payload, str) else bytes(payload)
    if len(raw) > max_bytes:
        raise DecodeError("oversize", f"{len(raw)} bytes > {max_bytes}")
    # Bounded before parsing: json and the validators recurse once per level.
    if nests_deeper(raw):
        raise DecodeError("too_deep", f"nested more than {MAX_NESTING} deep")
    try:
        data = json.loads(raw, parse_constant=_reject_constant)
    except RecursionError:  # brackets hidden from nests_deeper by a malformed string
        raise DecodeError("too_deep", "nested too deep to parse") from None
    except ValueError as exc:  # not UTF-8, not JSON, or an integer of more than 4300 digits
        raise DecodeError("not_json", str(exc)) from None
    if not isinstance(data, dict):
        raise DecodeError("not_json", "payload is not a JSON object")
    if _SURROGATE_ESCAPE.search(raw) and _has_lone_surrogate(data):
        raise DecodeError("not_json", "a string holds half of a UTF-16 surrogate pair")
    schema = data.get("schema")
    if type(schema) is not int or schema != SCHEMA_VERSION:  # true and 1.0 equal 1 in Python
        raise DecodeError("schema", f"schema {schema!r}, expected {SCHEMA_VERSION}")
    if _has_non_finite(data):
        raise DecodeError("non_finite", "a number is NaN or infinite")
    try:
        return kind.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(part) for part in first["loc"])
        message = first["msg"]
        cause = "not_positive_definite" if "positive definite" in message else "invalid"
        raise DecodeError(cause, f"{where}: {message}") from None
