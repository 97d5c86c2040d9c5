"""Generated hostile values for every key of the scenario, the planner config and every message:
each is either refused as bad input (exit 2, one line per problem naming the file, a DecodeError)
or used without a crash, within 10 s. In-process, so that many cases stay fast."""

from __future__ import annotations

import copy
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from mission_planner.cli import app
from mission_planner.service.config import ConfigError, parse_config
from mission_planner.service.daemon import PlannerDaemon
from mission_planner.service.planlog import PlanLog
from protocol import messages
from protocol.messages import DecodeError, decode, encode
from protocol.scenario import DatumTable, ScenarioError, parse_scenario
from sim.world import World
from tests.service.fakes import config_data, estimate_payload, fleet

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = tomllib.loads((ROOT / "protocol" / "scenarios" / "paper-multi.toml").read_text())
SCENARIO["planner"] = {**SCENARIO.get("planner", {}), "starts": 4}
SCENARIO["sim"] = {"ping_interval": 1.0}
SCENARIO["ekf"] = {"process_noise": 1e-4}
SCENARIO["targets"][0].update(ve=0.1, vn=0.0, weight=1.0)
SCENARIO["vessels"][0].update(heading=0.0, max_speed=2.0, loiter_radius=2.0)

HOSTILE_NUMBERS = st.one_of(
    st.sampled_from(
        [
            0,
            -1,
            1,
            2**63 - 1,
            -(2**63),
            0.0,
            -0.0,
            5e-324,
            1e-300,
            1e300,
            1e308,
            -1e308,
            math.inf,
            -math.inf,
            math.nan,
            1e-9,
            1e6,
            -1e6,
        ]
    ),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
)
HOSTILE_VALUES = st.one_of(
    HOSTILE_NUMBERS,
    st.booleans(),
    st.text(max_size=20),
    st.lists(HOSTILE_NUMBERS, max_size=4),
    st.dictionaries(st.text(max_size=5), HOSTILE_NUMBERS, max_size=2),
)
SETTINGS = settings(
    max_examples=40,
    deadline=10_000,  # ms: every case within 10 s
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=True,
)


def leaves(document: Any, path: tuple = ()) -> list[tuple]:
    """Every path to a value in a nested document (dict keys and list indices)."""
    if isinstance(document, dict):
        return [p for key, value in document.items() for p in leaves(value, (*path, key))]
    if isinstance(document, list) and document and isinstance(document[0], dict | list):
        return [p for index, value in enumerate(document) for p in leaves(value, (*path, index))]
    return [path]


def replaced(document: Any, path: tuple, value: Any) -> Any:
    changed = copy.deepcopy(document)
    where = changed
    for part in path[:-1]:
        where = where[part]
    where[path[-1]] = value
    return changed


SCENARIO_KEYS = leaves(SCENARIO)


def toml_or_none(document: dict) -> str | None:
    try:
        return tomli_w.dumps(document)
    except (TypeError, ValueError):  # TOML has no null, and no integer beyond 64 bits
        return None


@SETTINGS
@given(path=st.sampled_from(SCENARIO_KEYS), value=HOSTILE_VALUES)
def test_every_scenario_key_takes_any_value_as_bad_input_or_plans(tmp_path, path, value):
    text = toml_or_none(replaced(SCENARIO, path, value))
    if text is None:
        return
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(text)

    result = CliRunner().invoke(app, ["plan", str(scenario), "--json"])

    assert result.exit_code in (0, 2), (path, value, result.output, result.exception)
    assert "Traceback" not in result.output
    if result.exit_code == 2:
        assert all(line.startswith(str(scenario)) for line in result.stderr.splitlines())


@SETTINGS
@given(
    path=st.sampled_from(
        [p for p in SCENARIO_KEYS if p[0] in ("sim", "ekf", "targets", "vessels", "noise")]
    ),
    value=HOSTILE_VALUES,
)
def test_the_simulator_runs_every_scenario_it_accepts(path, value):
    document = replaced(SCENARIO, path, value)
    if toml_or_none(document) is None:
        return
    try:
        scenario = parse_scenario(tomllib.loads(toml_or_none(document)))
    except ScenarioError:
        return
    world = World(scenario, seed=0)
    estimates = []
    for tick in range(1, 6):
        estimates += world.step(float(tick)).estimates
    assert world.time_s == pytest.approx(5 * world.dt_s)
    states = world.states
    for values in (states.east, states.north, states.heading_deg, states.speed):
        assert np.isfinite(values).all()
    for estimate in estimates:
        assert math.isfinite(estimate.east) and math.isfinite(estimate.north)
        assert np.isfinite(estimate.covariance).all()


CONFIG = config_data()
CONFIG["limits"] = {"future_s": 5.0, "restart_s": 10.0, "max_std_m": 1000.0}
CONFIG["targets"][0]["max_speed"] = 3.0
CONFIG["vessels"][0]["max_speed"] = 2.0
CONFIG_KEYS = leaves(CONFIG)


@SETTINGS
@given(path=st.sampled_from(CONFIG_KEYS), value=HOSTILE_VALUES)
def test_every_planner_config_key_takes_any_value_as_bad_input_or_plans(tmp_path, path, value):
    document = replaced(CONFIG, path, value)
    text = toml_or_none(document)
    if text is None:
        return
    try:
        config = parse_config(tomllib.loads(text), base=tmp_path)
    except ConfigError as exc:
        problems = exc.problems
    else:
        problems = []
    assert all(key and message for key, message in problems)
    if problems:
        return
    log = PlanLog(tmp_path / f"plans-{abs(hash((path, repr(value))))}.sqlite")
    ports = {entry.id: port for entry, port in zip(config.vessels, fleet().values(), strict=False)}
    if len(ports) < len(config.vessels):
        log.close()
        return
    daemon = PlannerDaemon(config, ports, log)
    try:
        for target in config.targets:
            daemon.ingest_estimate(*estimate_payload(target.id, 0.0, 10.0))
        daemon.step()
        daemon.status()
    finally:
        log.close()


MESSAGES = {
    messages.TargetEstimate: estimate_payload("auv1", 1.0, 2.0, ve=0.5, vn=0.1)[1],
    messages.RangeMeasurement: encode(
        messages.RangeMeasurement(
            vessel="asv1",
            target="auv1",
            time=1.0,
            sent_time=0.9,
            vessel_east=1.0,
            vessel_north=2.0,
            range_m=50.0,
            std_m=0.1,
        )
    ),
    messages.VesselState: encode(
        messages.VesselState(
            vessel="asv1",
            time=1.0,
            east=1.0,
            north=2.0,
            lat=47.0,
            lon=8.0,
            speed=1.0,
            mode="AUTO",
            mission_current=1,
        )
    ),
    messages.SimClock: encode(messages.SimClock(time=1.0)),
    messages.ReplanRequest: encode(messages.ReplanRequest(reason="x", commit="p")),
    messages.ControlRequest: encode(messages.ControlRequest(reason="x")),
    messages.ControlReply: encode(messages.ControlReply(paused=True, vessels={"asv1": "ok"})),
    messages.ReplanError: encode(messages.ReplanError(error="x")),
    messages.TargetTruth: encode(
        messages.TargetTruth(target="auv1", time=1.0, east=1.0, north=2.0, depth=50.0)
    ),
    messages.PlannerStatus: encode(
        messages.PlannerStatus(
            time=1.0,
            state="paused",
            paused=True,
            objective_now=1.0,
            datum=(47.0, 8.0),
            area=[(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)],
            vessels=[messages.VesselStatus(vessel="asv1", online="online", east=1.0, heading=9.0)],
            targets=[messages.TargetStatus(target="auv1", age_s=1.0, crlb_rmse_now=1.0)],
            threads=[messages.ThreadStatus(name="planner-loop", alive=True)],
        )
    ),
    messages.FormationPlan: encode(
        messages.FormationPlan(
            plan_id="p",
            time=1.0,
            objective=1.0,
            method="global",
            slots=[
                messages.SlotAssignment(
                    vessel="asv1", east=1.0, north=2.0, lat=47.0, lon=8.0, travel=3.0
                )
            ],
            targets=[
                messages.TargetBound(id="auv1", east=1.0, north=2.0, depth=50.0, crlb_rmse=1.0)
            ],
        )
    ),
    messages.PlanReport: encode(
        messages.PlanReport(
            plan_id="p",
            time=0.0,
            objective=1.0,
            method="global",
            slots=[
                messages.SlotAssignment(
                    vessel="asv1", east=1.0, north=2.0, lat=47.0, lon=8.0, travel=3.0
                )
            ],
            targets=[
                messages.TargetBound(id="auv1", east=1.0, north=2.0, depth=50.0, crlb_rmse=1.0)
            ],
            elapsed_s=0.5,
            success=True,
            max_violation=0.0,
            message="converged",
        )
    ),
    messages.SolveRequest: encode(
        messages.SolveRequest(
            kind="policy",
            datum=DatumTable(lat=47.0, lon=8.0),
            weights=[1.0],
            cases=[
                messages.SolveCase(
                    time=1.0,
                    estimates=[
                        decode(messages.TargetEstimate, estimate_payload("auv1", 1.0, 2.0)[1])
                    ],
                    vessels=[messages.SolveVessel(id="asv1", east=1.0, north=2.0, max_speed=2.0)],
                    memory=messages.PolicyMemory(plan_id="p", floor=0.1, last_drift_replan=1.0),
                )
            ],
        )
    ),
    messages.SolveReply: encode(
        messages.SolveReply(
            outcomes=[messages.SolveOutcome(replanned=False, reason="holding", gap=0.01)],
            elapsed_s=0.1,
        )
    ),
}


def test_every_message_model_has_a_generated_case():
    models = {
        value
        for value in vars(messages).values()
        if isinstance(value, type)
        and issubclass(value, messages.Message)
        and value is not messages.Message
    }
    assert models == set(MESSAGES)


@st.composite
def mutated_messages(draw):
    kind = draw(st.sampled_from(sorted(MESSAGES, key=lambda k: k.__name__)))
    document = json.loads(MESSAGES[kind])
    path = draw(st.sampled_from(leaves(document)))
    return kind, json.dumps(replaced(document, path, draw(HOSTILE_VALUES))).encode()


@settings(max_examples=300, deadline=1000, derandomize=True)
@given(case=mutated_messages())
def test_every_message_field_takes_any_value_as_a_decode_error_or_a_message(case):
    kind, payload = case
    try:
        decoded = decode(kind, payload)
    except DecodeError as exc:
        cause = exc.cause
    else:
        cause = None
    assert cause in {None, "oversize", "too_deep", "not_json", "schema", "non_finite",
                     "not_positive_definite", "invalid"}  # fmt: skip
    if cause is not None:
        return
    assert decode(kind, encode(decoded)) == decoded


def test_the_daemon_ingests_any_generated_estimate_without_raising(tmp_path):
    log = PlanLog(tmp_path / "plans.sqlite")
    daemon = PlannerDaemon(parse_config(config_data()), fleet(), log)

    @settings(max_examples=300, deadline=1000, derandomize=True)
    @given(case=mutated_messages())
    def ingest(case):
        _, payload = case
        daemon.ingest_estimate("auvloc/targets/auv1/estimate", payload)

    try:
        ingest()
        status = daemon.status()
    finally:
        log.close()
    assert status.rejected.total + status.estimates.accepted + status.estimates.stale > 0


@pytest.mark.parametrize("depth", [40, 1000, 100_000])
def test_deep_payloads_are_refused_before_parsing(depth):
    payload = b'{"schema": 1, "time": ' + b"[" * depth + b"]" * depth + b"}"
    with pytest.raises(DecodeError) as raised:
        decode(messages.TargetEstimate, payload[: messages.MAX_PAYLOAD_BYTES])
    assert raised.value.cause == "too_deep"


@pytest.mark.parametrize(
    "kind", sorted(MESSAGES, key=lambda k: k.__name__), ids=lambda k: k.__name__
)
def test_an_integer_too_long_for_python_to_read_is_not_json(kind):
    # 5 KB, under the payload cap; json.loads raised a bare ValueError that no receiver caught
    # (the console's bus thread died of it, and `mission-planner solver` stopped).
    payload = b'{"schema": 1, "time": ' + b"1" * 5000 + b"}"
    with pytest.raises(DecodeError) as raised:
        decode(kind, payload)
    assert raised.value.cause == "not_json"


def string_leaves(document: Any, path: tuple = ()) -> list[tuple]:
    if isinstance(document, dict):
        return [p for key, value in document.items() for p in string_leaves(value, (*path, key))]
    if isinstance(document, list):
        return [p for i, value in enumerate(document) for p in string_leaves(value, (*path, i))]
    return [path] if isinstance(document, str) else []


STRING_FIELDS = [
    (kind, path)
    for kind in sorted(MESSAGES, key=lambda k: k.__name__)
    for path in string_leaves(json.loads(MESSAGES[kind]))
]


@pytest.mark.parametrize(
    ("kind", "path"),
    STRING_FIELDS,
    ids=[f"{k.__name__}-{'.'.join(map(str, p))}" for k, p in STRING_FIELDS],
)
def test_half_a_surrogate_pair_in_any_string_is_not_json(kind, path):
    # Decoded, a plan whose reason held one could not be encoded again, and the console, which
    # keeps the last plans, failed every page's frame from then on.
    document = json.loads(MESSAGES[kind])
    with pytest.raises(DecodeError) as raised:
        decode(kind, json.dumps(replaced(document, path, "lost \udfff half")).encode())
    assert raised.value.cause == "not_json"
    # A whole pair, escaped, is the one character it writes.
    whole = replaced(document, path, "\U0001f600")
    try:
        decoded = decode(kind, json.dumps(whole).encode())
    except DecodeError as exc:
        cause = exc.cause  # a field that takes no such character
    else:
        cause = None
        assert decode(kind, encode(decoded)) == decoded
    assert cause != "not_json"


@pytest.mark.parametrize("schema", [True, 1.0, "1", None, 2])
def test_only_the_integer_schema_version_is_that_schema(schema):
    document = json.loads(MESSAGES[messages.TargetEstimate])
    document["schema"] = schema
    with pytest.raises(DecodeError) as raised:
        decode(messages.TargetEstimate, json.dumps(document).encode())
    assert raised.value.cause == "schema"
